"""Respiration rate: breath detection and per-window rate statistics.

Pure computation (numpy/scipy only), streaming and offline through one code path:
:class:`RespProcessor` takes chunks; :func:`resp_features` runs it over a whole signal.

Definitions
-----------
Filtering
    Non-finite samples are held at the last finite value (they still count against
    the window's quality); causal 2nd-order Butterworth band-pass ``band_hz``
    (default 0.1-0.7 Hz, i.e. 6-42 breaths/min), started in steady state, then
    decimated to about 20 Hz. Times are corrected by the filter's group delay at
    the centre of the band.
Breaths
    Peaks (end of inspiration) by hysteresis on the filtered signal: a trough is
    confirmed once the signal rises ``rel_amplitude_min`` times the typical
    peak-to-trough amplitude above it, a peak once it falls as much below it. The
    typical amplitude is ``2*sqrt(2)`` times a running RMS (exponential, time
    constant ``rms_tau_s``, bias-corrected at the start), so the detector is
    independent of the sensor's units. A peak closer than ``min_breath_s`` to the
    previous one is discarded (it belongs to the same breath).
Rate
    Each breath after the first has an instantaneous rate ``60 / (peak - previous
    peak)`` breaths/min. Over a window, with the breaths whose peak lies in it:
    ``rate_mean`` = 60 / mean breath duration, i.e. breaths per minute (the
    time-weighted mean rate, as NeuroKit2's mean of its rate interpolated over
    samples; the plain mean of instantaneous rates is biased upwards by short
    breaths), ``rate_sd`` = sample SD (ddof=1) of the instantaneous rates.
Quality flags (any makes the window invalid and its values NaN)
    ``window_too_short`` (< ``min_window_s``), ``nan``, ``flat`` (SD of the raw
    signal < ``flat_std``), ``saturated`` (identical values at the window's
    maximum or minimum for ``saturation_run_s``), ``too_few_breaths`` (fewer than
    2 instantaneous rates in the window).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal as sps

from common.devices.history import History
from services.acquisition.streaming import CausalSOS, decimation, signal_flags

__all__ = ["Breath", "RespFeatures", "RespProcessor", "resp_features"]


@dataclass(frozen=True, slots=True)
class Breath:
    """One breath: time of its peak (s) and its instantaneous rate (breaths/min)."""

    peak_t: float
    rate: float  # NaN for the first breath of the stream


@dataclass(frozen=True, slots=True)
class RespFeatures:
    """Respiration features of one window; NaN marks a value that is not valid."""

    start_t: float
    end_t: float
    rate_mean: float
    rate_sd: float
    n_breaths: int
    flags: tuple[str, ...] = ()

    @property
    def valid(self) -> bool:
        return not self.flags


class RespProcessor:
    """Streaming breath detector: chunks in, newly detected breaths out.

    Parameters
    ----------
    fs : float
        Sampling rate (Hz).
    t0 : float
        Stream time of the first sample (s).
    band_hz, rel_amplitude_min, min_breath_s, rms_tau_s, history_s, min_window_s,
    flat_std, saturation_run_s, max_nonfinite :
        See the module docstring.

    Attributes
    ----------
    breaths_ : list of Breath
    n_samples_ : int
    """

    def __init__(
        self,
        *,
        fs: float,
        t0: float = 0.0,
        band_hz: tuple[float, float] = (0.1, 0.7),
        rel_amplitude_min: float = 0.3,
        min_breath_s: float = 1.5,
        rms_tau_s: float = 30.0,
        history_s: float = 600.0,
        min_window_s: float = 15.0,
        flat_std: float = 1e-6,
        saturation_run_s: float = 1.0,
        max_nonfinite: float = 0.0,
    ) -> None:
        self.fs = fs
        self.t0 = t0
        self.band_hz = band_hz
        self.rel_amplitude_min = rel_amplitude_min
        self.min_breath_s = min_breath_s
        self.rms_tau_s = rms_tau_s
        self.history_s = history_s
        self.min_window_s = min_window_s
        self.flat_std = flat_std
        self.saturation_run_s = saturation_run_s
        self.max_nonfinite = max_nonfinite
        self._ready = False

    def _setup(self) -> None:
        if not (self.fs > 0 and math.isfinite(self.fs)):
            raise ValueError(f"fs must be positive, got {self.fs}")
        lo, hi = self.band_hz
        if not 0 < lo < hi < self.fs / 2:
            raise ValueError(f"band_hz must satisfy 0 < lo < hi < fs/2, got {self.band_hz}")
        sos = sps.butter(2, [lo, hi], btype="bandpass", fs=self.fs, output="sos")
        self._filt = CausalSOS(sos)
        centre = math.sqrt(lo * hi)
        # the cascade's delay is the sum of its sections' (the (b, a) form of a narrow
        # band-pass loses precision at high rates: 0.69 s instead of 0.75 s at 1 kHz)
        gd = sum(
            float(sps.group_delay((sec[:3], sec[3:]), w=[centre], fs=self.fs)[1][0]) for sec in sos
        )
        self._delay = gd / self.fs
        self._dec = decimation(self.fs)
        fsd = self.fs / self._dec
        self._raw = History(round(self.history_s * self.fs) + 1)
        self._alpha = 1.0 - math.exp(-1.0 / (self.rms_tau_s * fsd))
        self._ms = 0.0  # running mean square (bias-corrected below)
        self._w = 0.0  # running weight for the bias correction
        self._min_gap = round(self.min_breath_s * fsd)
        self._seek_max = False
        self._ext_v = math.nan
        self._ext_i = 0
        self._last_peak: int | None = None
        self._nd = 0  # decimated samples so far
        self.breaths_: list[Breath] = []
        self.n_samples_ = 0
        self._ready = True

    def reset(self) -> RespProcessor:
        self._ready = False
        return self

    def _t(self, j: int) -> float:
        return self.t0 + j * self._dec / self.fs - self._delay

    def __call__(self, chunk: np.ndarray) -> list[Breath]:
        """Feed raw respiration samples, shape (n,), any units; return new breaths."""
        if not self._ready:
            self._setup()
        x = np.asarray(chunk, dtype=float).ravel()
        n0 = self.n_samples_
        self._raw.extend(x)
        y = self._filt(x)
        self.n_samples_ += x.size
        yd = y[(-n0) % self._dec :: self._dec]
        j0 = self._nd
        self._nd += yd.size
        new: list[Breath] = []
        a = self._alpha
        k_amp = self.rel_amplitude_min * 2.0 * math.sqrt(2.0)
        for k, v in enumerate(yd.tolist()):
            j = j0 + k
            if v != v:
                continue
            self._ms += a * (v * v - self._ms)
            self._w += a * (1.0 - self._w)
            delta = k_amp * math.sqrt(self._ms / self._w)
            if self._ext_v != self._ext_v:
                self._ext_v, self._ext_i = v, j
                continue
            if not self._seek_max:
                if v < self._ext_v:
                    self._ext_v, self._ext_i = v, j
                elif v > self._ext_v + delta:
                    self._seek_max = True
                    self._ext_v, self._ext_i = v, j
            elif v > self._ext_v:
                self._ext_v, self._ext_i = v, j
            elif v < self._ext_v - delta:
                p = self._ext_i
                if self._last_peak is None or p - self._last_peak >= self._min_gap:
                    rate = (
                        math.nan
                        if self._last_peak is None
                        else 60.0 * self.fs / (self._dec * (p - self._last_peak))
                    )
                    b = Breath(self._t(p), rate)
                    new.append(b)
                    self.breaths_.append(b)
                    self._last_peak = p
                self._seek_max = False
                self._ext_v, self._ext_i = v, j
        return new

    def features(self, start: float | None = None, end: float | None = None) -> RespFeatures:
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
        flags += signal_flags(
            raw,
            self.fs,
            max_nonfinite=self.max_nonfinite,
            flat_std=self.flat_std,
            saturation_run_s=self.saturation_run_s,
        )
        rates = np.array(
            [b.rate for b in self.breaths_ if start <= b.peak_t < end and b.rate == b.rate]
        )
        if rates.size < 2:
            flags.append("too_few_breaths")
        if flags:
            return RespFeatures(start, end, math.nan, math.nan, rates.size, tuple(flags))
        return RespFeatures(
            start,
            end,
            float(rates.size / np.sum(1.0 / rates)),  # = 60 / mean breath duration
            float(rates.std(ddof=1)),
            rates.size,
            (),
        )


def resp_features(x: np.ndarray, fs: float, **params: float) -> tuple[RespFeatures, list[Breath]]:
    """Offline: features of a whole respiration signal and all its breaths.

    Parameters
    ----------
    x : ndarray, shape (n,)
    fs : float
    **params
        Any :class:`RespProcessor` parameter; ``history_s`` defaults to the signal length.
    """
    x = np.asarray(x, dtype=float).ravel()
    params.setdefault("history_s", max(x.size / fs, 1.0) + 1.0)
    proc = RespProcessor(fs=fs, **params)
    proc(x)
    return proc.features(), list(proc.breaths_)
