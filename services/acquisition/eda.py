"""Skin conductance (EDA) features: tonic level and skin conductance responses (SCRs).

Pure computation (numpy/scipy only), streaming and offline through one code path:
:class:`EDAProcessor` is a stateful transformer fed with chunks; :func:`eda_features`
runs the same processor over a whole signal in one call.

Definitions
-----------
Cleaning
    Non-finite samples are replaced by the last finite value (they still count
    against the window's quality), then a causal 4th-order Butterworth low-pass at
    ``lowpass_hz`` (default 3 Hz, NeuroKit2's ``eda_clean`` cut-off) is applied.
    The filter starts in its steady state for the first finite sample, so there is
    no start-up transient. Event times are corrected by the filter's group delay at
    DC, which makes them comparable with zero-phase offline tools.
Detection rate
    The cleaned signal is decimated to about 20 Hz (every ``fs // 20``-th sample,
    phase kept across chunks); SCRs last seconds, so nothing is lost.
Tonic / phasic separation
    Trough-to-peak with hysteresis instead of an explicit decomposition. A trough
    is confirmed once the signal has risen ``amplitude_min`` above it; a peak is
    confirmed once the signal has fallen ``amplitude_min`` below it, or has not
    exceeded it for ``confirm_s`` (bounded look-ahead). The onset is the lowest
    point in the ``max_rise_s`` before the peak (after the trough), so a slow
    tonic drift cannot pass for a response: over ``max_rise_s`` it rises less than
    ``amplitude_min``. The tonic level at the onset is what the response is
    measured from.
SCR amplitude
    ``peak - onset`` on the cleaned signal (µS). A response counts when its
    amplitude is at least ``amplitude_min`` (default 0.05 µS, the upper end of the
    usual 0.01-0.05 µS minimum). NeuroKit2's default (``eda_peaks(amplitude_min=0.1)``)
    is *relative*: it keeps local maxima of its high-passed (0.05 Hz) phasic signal
    whose prominence is at least 10 % of the largest prominence in the recording,
    which cannot be computed causally; we use an absolute threshold instead.
Window features (:meth:`EDAProcessor.features`)
    ``scl_mean`` mean of the cleaned signal; ``scl_end`` mean over the last
    ``edge_s`` (1 s); ``scl_change`` = ``scl_end`` minus the mean over the first
    ``edge_s``; ``scr_rate`` SCRs whose peak lies in the window, per minute;
    ``scr_amp_mean`` / ``scr_amp_sd`` mean and sample SD (ddof=1) of their
    amplitudes (NaN with fewer than 1 / 2 responses, flags ``no_scr`` / ``one_scr``,
    which do not invalidate the other values).
Quality flags (any of them makes the window invalid and every value NaN)
    ``window_too_short`` (< ``min_window_s``), ``nan`` (non-finite fraction above
    ``max_nonfinite``), ``flat`` (SD < ``flat_std`` µS), ``lead_off`` (mean level
    < ``lead_off_us`` µS), ``saturated`` (a run of identical values at the
    window's maximum or minimum lasting ``saturation_run_s``, or any value beyond
    the optional ``rail_low`` / ``rail_high``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from common.devices.history import History
from services.acquisition.streaming import CausalSOS, decimation, signal_flags

__all__ = ["SCR", "EDAFeatures", "EDAProcessor", "eda_features"]

# --------------------------------------------------------------------------- EDA


@dataclass(frozen=True, slots=True)
class SCR:
    """One skin conductance response; times in stream seconds, values in µS."""

    onset_t: float
    peak_t: float
    onset_us: float
    peak_us: float

    @property
    def amplitude(self) -> float:
        return self.peak_us - self.onset_us


@dataclass(frozen=True, slots=True)
class EDAFeatures:
    """EDA features of one window; NaN marks a value that is not valid."""

    start_t: float
    end_t: float
    scl_mean: float
    scl_end: float
    scl_change: float
    scr_rate: float  # per minute
    scr_amp_mean: float
    scr_amp_sd: float
    n_scr: int
    flags: tuple[str, ...] = field(default=())

    @property
    def valid(self) -> bool:
        return not (set(self.flags) - {"no_scr", "one_scr"})


class EDAProcessor:
    """Streaming skin-conductance processor: chunks in, newly confirmed SCRs out.

    Parameters
    ----------
    fs : float
        Sampling rate (Hz).
    t0 : float
        Stream time of the first sample (s).
    amplitude_min : float
        Minimum SCR amplitude and detection hysteresis (µS).
    lowpass_hz, max_rise_s, confirm_s, history_s, min_window_s, edge_s, flat_std,
    lead_off_us, saturation_run_s, rail_low, rail_high, max_nonfinite :
        See the module docstring.

    Attributes
    ----------
    scrs_ : list of SCR
        Every SCR confirmed so far, in order.
    n_samples_ : int
        Samples received so far.
    """

    def __init__(
        self,
        *,
        fs: float,
        t0: float = 0.0,
        amplitude_min: float = 0.05,
        lowpass_hz: float = 3.0,
        max_rise_s: float = 4.0,
        confirm_s: float = 4.0,
        history_s: float = 600.0,
        min_window_s: float = 10.0,
        edge_s: float = 1.0,
        flat_std: float = 1e-4,
        lead_off_us: float = 0.05,
        saturation_run_s: float = 1.0,
        rail_low: float | None = None,
        rail_high: float | None = None,
        max_nonfinite: float = 0.0,
    ) -> None:
        self.fs = fs
        self.t0 = t0
        self.amplitude_min = amplitude_min
        self.lowpass_hz = lowpass_hz
        self.max_rise_s = max_rise_s
        self.confirm_s = confirm_s
        self.history_s = history_s
        self.min_window_s = min_window_s
        self.edge_s = edge_s
        self.flat_std = flat_std
        self.lead_off_us = lead_off_us
        self.saturation_run_s = saturation_run_s
        self.rail_low = rail_low
        self.rail_high = rail_high
        self.max_nonfinite = max_nonfinite
        self._ready = False

    # ---------------------------------------------------------------- state
    def _setup(self) -> None:
        if not (self.fs > 0 and math.isfinite(self.fs)):
            raise ValueError(f"fs must be positive, got {self.fs}")
        if not 0 < self.lowpass_hz < self.fs / 2:
            raise ValueError(f"lowpass_hz must be in (0, fs/2), got {self.lowpass_hz}")
        if self.amplitude_min <= 0:
            raise ValueError(f"amplitude_min must be positive, got {self.amplitude_min}")
        self._filt = CausalSOS(sps.butter(4, self.lowpass_hz, fs=self.fs, output="sos"))
        self._delay = self._filt.dc_delay(self.fs)
        self._dec = decimation(self.fs)
        self._raw = History(round(self.history_s * self.fs) + 1)
        self._clean = History(round(self.history_s * self.fs / self._dec) + 1)  # decimated
        self._rise = max(1, round(self.max_rise_s * self.fs / self._dec))
        self._confirm = max(1, round(self.confirm_s * self.fs / self._dec))
        self._seek_max = False
        self._ext_v = math.nan  # current running min (seek_min) or max (seek_max)
        self._ext_i = 0  # its decimated index
        self._trough_i = 0
        self.scrs_: list[SCR] = []
        self.n_samples_ = 0
        self._ready = True

    def reset(self) -> EDAProcessor:
        self._ready = False
        return self

    # ---------------------------------------------------------------- streaming
    def __call__(self, chunk: np.ndarray) -> list[SCR]:
        """Feed a chunk of raw samples (µS), shape (n,); return the SCRs it confirmed."""
        if not self._ready:
            self._setup()
        x = np.asarray(chunk, dtype=float).ravel()
        n0 = self.n_samples_
        self._raw.extend(x)
        y = self._filt(x)
        self.n_samples_ += x.size
        first = (-n0) % self._dec  # first index in chunk on the decimation grid
        yd = y[first :: self._dec]
        j0 = self._clean.n
        self._clean.extend(yd)
        return self._detect(yd, j0)

    def _t(self, j: int) -> float:
        return self.t0 + j * self._dec / self.fs - self._delay

    def _detect(self, yd: np.ndarray, j0: int) -> list[SCR]:
        new: list[SCR] = []
        amin = self.amplitude_min
        for k, v in enumerate(yd.tolist()):
            j = j0 + k
            if v != v:  # NaN: before the first finite sample
                continue
            if self._ext_v != self._ext_v:
                self._ext_v, self._ext_i = v, j
                continue
            if not self._seek_max:
                if v < self._ext_v:
                    self._ext_v, self._ext_i = v, j
                elif v > self._ext_v + amin:
                    self._trough_i = self._ext_i
                    self._seek_max = True
                    self._ext_v, self._ext_i = v, j
            elif v > self._ext_v:
                self._ext_v, self._ext_i = v, j
            elif v < self._ext_v - amin or j - self._ext_i >= self._confirm:
                scr = self._confirm_peak()
                if scr is not None:
                    new.append(scr)
                    self.scrs_.append(scr)
                self._seek_max = False
                self._ext_v, self._ext_i = v, j
        return new

    def _confirm_peak(self) -> SCR | None:
        p = self._ext_i
        i0, seg = self._clean.get(max(self._trough_i, p - self._rise), p + 1)
        if seg.size == 0 or not np.isfinite(seg).all():
            return None
        k = int(np.argmin(seg))
        onset_v = float(seg[k])
        if self._ext_v - onset_v < self.amplitude_min:
            return None
        return SCR(self._t(i0 + k), self._t(p), onset_v, float(self._ext_v))

    # ---------------------------------------------------------------- features
    def features(self, start: float | None = None, end: float | None = None) -> EDAFeatures:
        """Features over ``[start, end)`` in stream seconds (default: all held history)."""
        if not self._ready:
            self._setup()
        now = self.t0 + self.n_samples_ / self.fs
        end = now if end is None else min(end, now)
        held = self.t0 + max(0, self.n_samples_ - self._raw._buf.size) / self.fs
        start = held if start is None else max(start, held)
        dur = max(0.0, end - start)
        i0 = math.ceil((start - self.t0) * self.fs - 1e-9)
        i1 = math.ceil((end - self.t0) * self.fs - 1e-9)
        _, raw = self._raw.get(i0, i1)
        j0 = math.ceil(i0 / self._dec)
        j1 = math.ceil(i1 / self._dec)
        _, clean = self._clean.get(j0, j1)
        flags: list[str] = []
        if dur < self.min_window_s:
            flags.append("window_too_short")
        flags += signal_flags(
            raw,
            self.fs,
            max_nonfinite=self.max_nonfinite,
            flat_std=self.flat_std,
            saturation_run_s=self.saturation_run_s,
            rail_low=self.rail_low,
            rail_high=self.rail_high,
        )
        finite = raw[np.isfinite(raw)]
        if finite.size and float(np.mean(finite)) < self.lead_off_us:
            flags.append("lead_off")
        nan = math.nan
        if flags or clean.size == 0 or not np.isfinite(clean).all():
            if "nan" not in flags and (clean.size == 0 or not np.isfinite(clean).all()):
                flags.append("nan")
            return EDAFeatures(start, end, nan, nan, nan, nan, nan, nan, 0, tuple(flags))
        edge = max(1, round(self.edge_s * self.fs / self._dec))
        scl_end = float(clean[-edge:].mean())
        scrs = [s for s in self.scrs_ if start <= s.peak_t < end]
        amps = np.array([s.amplitude for s in scrs])
        if len(scrs) < 2:
            flags.append("no_scr" if not scrs else "one_scr")
        return EDAFeatures(
            start_t=start,
            end_t=end,
            scl_mean=float(clean.mean()),
            scl_end=scl_end,
            scl_change=scl_end - float(clean[:edge].mean()),
            scr_rate=len(scrs) / (dur / 60.0),
            scr_amp_mean=float(amps.mean()) if amps.size else nan,
            scr_amp_sd=float(amps.std(ddof=1)) if amps.size > 1 else nan,
            n_scr=len(scrs),
            flags=tuple(flags),
        )


def eda_features(x: np.ndarray, fs: float, **params: float | None) -> tuple[EDAFeatures, list[SCR]]:
    """Offline: features of a whole signal and all its SCRs, via :class:`EDAProcessor`.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Skin conductance (µS).
    fs : float
        Sampling rate (Hz).
    **params
        Any :class:`EDAProcessor` parameter; ``history_s`` defaults to the signal length.
    """
    x = np.asarray(x, dtype=float).ravel()
    params.setdefault("history_s", max(x.size / fs, 1.0) + 1.0)
    proc = EDAProcessor(fs=fs, **params)
    proc(x)
    return proc.features(), list(proc.scrs_)
