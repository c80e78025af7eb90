"""Skin temperature features: mean and end-of-window temperature (°C).

Pure computation (numpy only), streaming and offline through one code path:
:class:`TemperatureProcessor` takes chunks; :func:`temperature_features` runs it on a
whole signal.

Definitions: ``temp_mean`` is the mean of the finite samples of the window;
``temp_end`` the mean over its last ``edge_s`` (1 s). Quality flags (any makes the
window invalid and both values NaN): ``window_too_short`` (< ``min_window_s``),
``nan`` (non-finite fraction above ``max_nonfinite``), ``out_of_range`` (a value
outside ``[low_c, high_c]``, default 20-42 °C: a probe off the skin or disconnected),
``flat`` (peak-to-peak <= ``flat_ptp`` over a window of at least ``flat_min_s``: a
live probe always shows some noise or drift; a disconnected one often reads a
constant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.devices.history import History
from services.acquisition.streaming import signal_flags

__all__ = ["TemperatureFeatures", "TemperatureProcessor", "temperature_features"]


@dataclass(frozen=True, slots=True)
class TemperatureFeatures:
    """Skin temperature features of one window; NaN marks a value that is not valid."""

    start_t: float
    end_t: float
    temp_mean: float
    temp_end: float
    flags: tuple[str, ...] = ()

    @property
    def valid(self) -> bool:
        return not self.flags


class TemperatureProcessor:
    """Streaming skin temperature: keeps ``history_s`` of samples, features on demand.

    Parameters
    ----------
    fs : float
        Sampling rate (Hz).
    t0 : float
        Stream time of the first sample (s).
    history_s, min_window_s, edge_s, low_c, high_c, flat_ptp, flat_min_s, max_nonfinite :
        See the module docstring.
    """

    def __init__(
        self,
        *,
        fs: float,
        t0: float = 0.0,
        history_s: float = 600.0,
        min_window_s: float = 1.0,
        edge_s: float = 1.0,
        low_c: float = 20.0,
        high_c: float = 42.0,
        flat_ptp: float = 0.0,
        flat_min_s: float = 30.0,
        max_nonfinite: float = 0.0,
    ) -> None:
        self.fs = fs
        self.t0 = t0
        self.history_s = history_s
        self.min_window_s = min_window_s
        self.edge_s = edge_s
        self.low_c = low_c
        self.high_c = high_c
        self.flat_ptp = flat_ptp
        self.flat_min_s = flat_min_s
        self.max_nonfinite = max_nonfinite
        self._ready = False

    def _setup(self) -> None:
        if not (self.fs > 0 and math.isfinite(self.fs)):
            raise ValueError(f"fs must be positive, got {self.fs}")
        self._raw = History(round(self.history_s * self.fs) + 1)
        self.n_samples_ = 0
        self._ready = True

    def reset(self) -> TemperatureProcessor:
        self._ready = False
        return self

    def __call__(self, chunk: np.ndarray) -> None:
        """Feed temperature samples (°C), shape (n,)."""
        if not self._ready:
            self._setup()
        x = np.asarray(chunk, dtype=float).ravel()
        self._raw.extend(x)
        self.n_samples_ += x.size

    def features(self, start: float | None = None, end: float | None = None) -> TemperatureFeatures:
        """Features over ``[start, end)`` in stream seconds (default: all held history)."""
        if not self._ready:
            self._setup()
        now = self.t0 + self.n_samples_ / self.fs
        end = now if end is None else min(end, now)
        held = self.t0 + max(0, self.n_samples_ - self._raw._buf.size) / self.fs
        start = held if start is None else max(start, held)
        i0 = math.ceil((start - self.t0) * self.fs - 1e-9)
        i1 = math.ceil((end - self.t0) * self.fs - 1e-9)
        _, raw = self._raw.get(i0, i1)
        flags: list[str] = []
        if end - start < self.min_window_s:
            flags.append("window_too_short")
        flags += signal_flags(raw, self.fs, max_nonfinite=self.max_nonfinite)
        w = raw[np.isfinite(raw)]
        if w.size and (w.min() < self.low_c or w.max() > self.high_c):
            flags.append("out_of_range")
        if w.size and end - start >= self.flat_min_s and np.ptp(w) <= self.flat_ptp:
            flags.append("flat")
        if flags or w.size == 0:
            return TemperatureFeatures(start, end, math.nan, math.nan, tuple(flags or ["nan"]))
        edge = max(1, round(self.edge_s * self.fs))
        tail = raw[-edge:]
        return TemperatureFeatures(
            start, end, float(w.mean()), float(tail[np.isfinite(tail)].mean()), ()
        )


def temperature_features(x: np.ndarray, fs: float, **params: float) -> TemperatureFeatures:
    """Offline: temperature features of a whole signal, shape (n,), via the processor."""
    x = np.asarray(x, dtype=float).ravel()
    params.setdefault("history_s", max(x.size / fs, 1.0) + 1.0)
    proc = TemperatureProcessor(fs=fs, **params)
    proc(x)
    return proc.features()
