"""The twenty psychophysiological variables of a window, streaming and offline.

Pure numpy/scipy (no zenoh, no asyncio). :class:`PhysioFeatureExtractor` is a
stateful transformer fed with ``(n, channels)`` chunks; it drives the per-modality
cores (:mod:`.ecg` + :mod:`.hrv`, :mod:`.eda`, :mod:`.resp`, :mod:`.temperature`)
and answers :meth:`~PhysioFeatureExtractor.window` for any interval it still holds.
:func:`physio_windows` runs the very same extractor over a whole recording, so a
window computed offline equals the one computed live.

Variables (:data:`PHYSIO_NAMES`, in this order)
-----------------------------------------------
======================  =====  ======================================================
name                    unit   definition
======================  =====  ======================================================
``mean_hr_bpm``         bpm    60000 / mean NN interval
``nn_min_ms``           ms     shortest NN interval
``nn_max_ms``           ms     longest NN interval
``nn_range_ms``         ms     longest − shortest
``sdnn_ms``             ms     sample SD of NN (ddof=1)
``rmssd_ms``            ms     RMS of successive differences of adjacent NN
``pnn50_pct``           %      100 × #(abs(ΔNN) > 50 ms) / #NN
``hf_ms2``              ms²    NN power 0.15–0.4 Hz (cubic spline at 100 Hz, Welch)
``lf_ms2``              ms²    NN power 0.04–0.15 Hz
``lf_hf``               –      ``lf_ms2 / hf_ms2``
``scl_mean_us``         µS     mean cleaned skin conductance
``scl_end_us``          µS     mean over the last second of the window
``scl_change_us``       µS     ``scl_end`` − mean over the first second
``scr_rate_per_min``    1/min  SCRs whose peak lies in the window, per minute
``scr_amp_mean_us``     µS     mean SCR amplitude (peak − onset)
``scr_amp_sd_us``       µS     sample SD of SCR amplitudes
``resp_rate_mean_bpm``  1/min  breaths per minute (60 / mean breath duration)
``resp_rate_sd_bpm``    1/min  sample SD of the instantaneous breathing rates
``temp_mean_c``         °C     mean skin temperature
``temp_end_c``          °C     mean over the last second of the window
======================  =====  ======================================================

The exact definitions (NN rejection, the RR resampling for the spectrum, SCR and
breath detection) are in the docstrings of :mod:`.hrv`, :mod:`.eda`, :mod:`.resp`
and :mod:`.temperature`.

Windows
-------
Stream time: sample ``i`` of the stream is at ``i / rate`` seconds (``i`` is the
absolute sample index given with each chunk). A window ``[t_start, t_end)`` holds
the samples whose time falls in it, clipped to what has been received and to the
``horizon_s`` of history that is kept. HRV uses the R peaks whose times fall in the
window (RR intervals between two of them); SCRs and breaths count when their peak
falls in it. Events are counted once their core has confirmed them, so a window
asked for at its end time lacks the beats still inside the R-peak detector's
look-ahead (~0.35 s); :meth:`~PhysioFeatureExtractor.finish` (end of a recording)
flushes them. :func:`physio_windows` computes each window right after the sample
at its end has been fed, exactly as a live service does.

Validity
--------
Every variable has a validity bit and, when invalid, a tuple of flags; the value is
then NaN. Flags come from the cores (``too_few_beats``, ``window_too_short``,
``too_many_artefacts``, ``zero_hf``, ``no_scr``, ``one_scr``, ``too_few_breaths``,
``lead_off``, ``out_of_range``) and from the raw-signal checks (``nan``, ``flat``,
``saturated``, applied to the ECG too). A modality without a channel gives
``no_channel`` for all of its variables. EDA: ``no_scr`` invalidates only the SCR
amplitudes (a rate of zero is a valid rate), ``one_scr`` only their SD.

Bad input
---------
A chunk whose first sample index lies ahead of the expected one leaves a gap,
filled with NaN samples (the cores hold the last value; the windows covering the
gap are flagged ``nan``) when shorter than the horizon, otherwise the extractor
restarts at the new index. Samples already received (an index going backwards)
are dropped and counted in ``n_dropped_``. A chunk with too few columns raises
ValueError.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from common.checks import check_rate
from common.devices.history import History
from common.features import (
    ECG_NAMES,
    EDA_NAMES,
    PHYSIO_NAMES,
    RSP_NAMES,
    TEMP_NAMES,
    Flags,
    NamedValues,
)
from services.acquisition.ecg import RPeakDetector
from services.acquisition.eda import EDAProcessor
from services.acquisition.hrv import HRV_NAMES, hrv_features
from services.acquisition.resp import RespProcessor
from services.acquisition.rr_artefacts import correct_rr_artefacts
from services.acquisition.streaming import signal_flags
from services.acquisition.temperature import TemperatureProcessor

__all__ = [
    "ROLES",
    "RR_ARTEFACT_MODES",
    "OfflineResult",
    "PhysioFeatureExtractor",
    "PhysioWindow",
    "physio_offline",
    "physio_windows",
]

ROLES: tuple[str, ...] = ("ECG", "EDA", "RSP", "TEMP")

#: how beats are cleaned before HRV (see PhysioFeatureExtractor)
RR_ARTEFACT_MODES: tuple[str, ...] = ("reject", "correct")

_MODALITY_NAMES = {"ECG": ECG_NAMES, "EDA": EDA_NAMES, "RSP": RSP_NAMES, "TEMP": TEMP_NAMES}
# HRV core name -> our name (same order)
_HRV_MAP = dict(zip(HRV_NAMES, ECG_NAMES, strict=True))

@dataclass(frozen=True, slots=True)
class PhysioWindow(NamedValues):
    """The twenty variables over one window (stream seconds ``[t_start_s, t_end_s)``).

    ``values[i]`` is NaN whenever ``valid[i]`` is False, and ``flags[i]`` then says
    why. ``n_beats``/``n_scr``/``n_breaths`` count the R peaks, SCRs and breaths
    (with a rate) found in the window.
    """

    t_start_s: float
    t_end_s: float
    names: tuple[str, ...]
    values: tuple[float, ...]
    valid: tuple[bool, ...]
    flags: tuple[Flags, ...]
    n_beats: int = 0
    n_scr: int = 0
    n_breaths: int = 0

    def bounds_ns(self, t0_ns: int) -> tuple[int, int]:
        """The window's bounds in ns since the epoch, stream sample 0 being at ``t0_ns``."""
        return int(t0_ns) + round(self.t_start_s * 1e9), int(t0_ns) + round(self.t_end_s * 1e9)


def _check_channels(channels: Mapping[str, int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for role, col in channels.items():
        r = str(role).upper()
        if r not in ROLES:
            raise ValueError(f"unknown channel role {role!r}; expected one of {', '.join(ROLES)}")
        if r in out:
            raise ValueError(f"channel role {r} given twice")
        if isinstance(col, bool) or not isinstance(col, int | np.integer) or col < 0:
            raise ValueError(f"column index of {r} must be an int >= 0, got {col!r}")
        out[r] = int(col)
    return out


class PhysioFeatureExtractor:
    """Streaming extractor of the twenty variables (stateful transformer).

    Parameters
    ----------
    rate : float
        Sampling rate of every channel, Hz.
    channels : mapping of str to int
        Role (``ECG``, ``EDA``, ``RSP``, ``TEMP``; any subset) to column index in
        the chunks.
    horizon_s : float
        History kept, s (default 600): windows reach back at most this far, and
        beats, SCRs and breaths older than this are forgotten.
    ecg_flat_std, ecg_saturation_run_s, ecg_max_nonfinite : float
        Raw-ECG checks per window (``flat``: SD below ``ecg_flat_std`` in the ECG's
        unit; ``saturated``: identical extreme values for that long; ``nan``:
        non-finite fraction above ``ecg_max_nonfinite``).
    rr_artefacts : {"reject", "correct"}
        ``reject`` (default): the NN rules of :mod:`~services.acquisition.hrv` drop
        ectopic and artefactual intervals. ``correct``: the window's beats first go
        through the Lipponen & Tarvainen correction
        (:func:`~services.acquisition.rr_artefacts.correct_rr_artefacts`, as Kubios
        and NeuroKit2's ``correct_artifacts``), then the same rules drop what is
        still out of range.

    Attributes
    ----------
    n_samples_ : int
        Absolute index of the next expected sample (0 before the first chunk).
    n_dropped_ : int
        Samples dropped because they had been received already.
    n_gap_ : int
        NaN samples inserted for gaps in the sample index.
    """

    def __init__(
        self,
        *,
        rate: float,
        channels: Mapping[str, int],
        horizon_s: float = 600.0,
        ecg_flat_std: float = 1e-6,
        ecg_saturation_run_s: float = 1.0,
        ecg_max_nonfinite: float = 0.0,
        rr_artefacts: str = "reject",
    ) -> None:
        self.rate = check_rate(rate)
        if rr_artefacts not in RR_ARTEFACT_MODES:
            raise ValueError(
                f"rr_artefacts must be one of {', '.join(RR_ARTEFACT_MODES)}, got {rr_artefacts!r}"
            )
        self.rr_artefacts = rr_artefacts
        self.channels = _check_channels(channels)
        if not (math.isfinite(horizon_s) and horizon_s > 0):
            raise ValueError(f"horizon_s must be > 0, got {horizon_s!r}")
        self.horizon_s = float(horizon_s)
        self.ecg_flat_std = ecg_flat_std
        self.ecg_saturation_run_s = ecg_saturation_run_s
        self.ecg_max_nonfinite = ecg_max_nonfinite
        self.n_dropped_ = 0
        self.n_gap_ = 0
        self._start(0)

    # ------------------------------------------------------------------ state
    def _start(self, first: int) -> None:
        """(Re)build every core for a stream whose first sample has index ``first``."""
        fs, h, t0 = self.rate, self.horizon_s, first / self.rate
        ch = self.channels
        self._first = first
        self.n_samples_ = first
        self._started = False
        self._finished = False
        self._ecg = RPeakDetector(rate=fs) if "ECG" in ch else None
        self._ecg_raw = History(round(h * fs) + 1) if "ECG" in ch else None
        self._peaks: list[int] = []  # absolute sample indices
        self._eda = EDAProcessor(fs=fs, t0=t0, history_s=h) if "EDA" in ch else None
        self._rsp = RespProcessor(fs=fs, t0=t0, history_s=h) if "RSP" in ch else None
        self._temp = TemperatureProcessor(fs=fs, t0=t0, history_s=h) if "TEMP" in ch else None

    def reset(self) -> PhysioFeatureExtractor:
        """Forget the stream; the next chunk starts a new one. Returns ``self``."""
        self.n_dropped_ = 0
        self.n_gap_ = 0
        self._start(0)
        return self

    @property
    def peaks_(self) -> np.ndarray:
        """R peaks still held (absolute sample indices), int64, shape (n_peaks,)."""
        return np.asarray(self._peaks, dtype=np.int64)

    @property
    def now_s(self) -> float:
        """Stream time just after the last sample received."""
        return self.n_samples_ / self.rate

    # ------------------------------------------------------------------ feeding
    def __call__(self, chunk: np.ndarray, first_sample: int | None = None) -> np.ndarray:
        """Feed ``chunk`` (shape (n, n_columns)) whose first row has index ``first_sample``.

        ``first_sample`` defaults to the next expected index. Returns the R peaks
        confirmed during this call (absolute sample indices, int64).
        """
        x = np.asarray(chunk, dtype=np.float64)
        if x.ndim == 1 and len(self.channels) == 1 and max(self.channels.values()) == 0:
            x = x[:, None]
        if x.ndim != 2:
            raise ValueError(f"chunk must have shape (n, n_columns), got {x.shape}")
        need = max(self.channels.values(), default=-1) + 1
        if x.shape[1] < need:
            raise ValueError(
                f"chunk has {x.shape[1]} columns, channels {self.channels} need {need}"
            )
        if self._finished:
            raise ValueError("finish() was called: reset() before feeding a new stream")
        first = self.n_samples_ if first_sample is None else int(first_sample)
        if not self._started:
            if first != self._first:
                self._start(first)
            self._started = True
        elif first > self.n_samples_:
            gap = first - self.n_samples_
            if gap / self.rate > self.horizon_s:
                self._start(first)
                self._started = True
            else:
                self.n_gap_ += gap
                self._feed(np.full((gap, x.shape[1]), np.nan))
        elif first < self.n_samples_:
            skip = min(self.n_samples_ - first, len(x))
            self.n_dropped_ += skip
            x = x[skip:]
        return self._feed(x)

    def _feed(self, x: np.ndarray) -> np.ndarray:
        if len(x) == 0:
            return np.zeros(0, dtype=np.int64)
        ch = self.channels
        new = np.zeros(0, dtype=np.int64)
        if self._ecg is not None and self._ecg_raw is not None:
            col = x[:, ch["ECG"]]
            self._ecg_raw.extend(col)
            new = self._ecg(col) + self._first
            self._peaks.extend(new.tolist())
        if self._eda is not None:
            self._eda(x[:, ch["EDA"]])
        if self._rsp is not None:
            self._rsp(x[:, ch["RSP"]])
        if self._temp is not None:
            self._temp(x[:, ch["TEMP"]])
        self.n_samples_ += len(x)
        self._prune()
        return new

    def _prune(self) -> None:
        """Forget events older than the horizon (bounded memory)."""
        oldest_s = self.now_s - self.horizon_s
        oldest_i = math.floor(oldest_s * self.rate)
        if self._peaks and self._peaks[0] < oldest_i:
            k = int(np.searchsorted(self._peaks, oldest_i))
            del self._peaks[:k]
        if self._ecg is not None:
            del self._ecg.peaks_[:]  # we keep our own (pruned) copy
        if self._eda is not None:
            scrs = self._eda.scrs_
            if scrs and scrs[0].peak_t < oldest_s:
                k = next((i for i, s in enumerate(scrs) if s.peak_t >= oldest_s), len(scrs))
                del scrs[:k]
        if self._rsp is not None:
            br = self._rsp.breaths_
            if br and br[0].peak_t < oldest_s:
                k = next((i for i, b in enumerate(br) if b.peak_t >= oldest_s), len(br))
                del br[:k]

    def finish(self) -> np.ndarray:
        """End of the recording: decide the beats still in the look-ahead; returns them.

        After it, only :meth:`window` and :meth:`reset` may be called.
        """
        new = np.zeros(0, dtype=np.int64)
        if self._ecg is not None and not self._finished:
            new = self._ecg.flush() + self._first
            self._peaks.extend(new.tolist())
            del self._ecg.peaks_[:]
        self._finished = True
        return new

    # ------------------------------------------------------------------ windows
    def window(self, t_start_s: float, t_end_s: float) -> PhysioWindow:
        """The twenty variables over ``[t_start_s, t_end_s)`` (stream seconds)."""
        if not (math.isfinite(t_start_s) and math.isfinite(t_end_s)):
            raise ValueError(f"window bounds must be finite, got {t_start_s}, {t_end_s}")
        if t_end_s < t_start_s:
            raise ValueError(f"window ends ({t_end_s} s) before it starts ({t_start_s} s)")
        vals: dict[str, float] = dict.fromkeys(PHYSIO_NAMES, math.nan)
        flags: dict[str, Flags] = {}
        counts = {"n_beats": 0, "n_scr": 0, "n_breaths": 0}
        for role, names in _MODALITY_NAMES.items():
            if role not in self.channels:
                for n in names:
                    flags[n] = ("no_channel",)
        if self._ecg_raw is not None:
            counts["n_beats"] = self._ecg_window(t_start_s, t_end_s, vals, flags)
        if self._eda is not None:
            f = self._eda.features(t_start_s, t_end_s)
            counts["n_scr"] = f.n_scr
            quality = tuple(x for x in f.flags if x not in ("no_scr", "one_scr"))
            for n, v in zip(
                EDA_NAMES[:4], (f.scl_mean, f.scl_end, f.scl_change, f.scr_rate), strict=True
            ):
                vals[n], flags[n] = v, quality
            amp_fl = quality + (("no_scr",) if "no_scr" in f.flags else ())
            sd_fl = quality + tuple(x for x in f.flags if x in ("no_scr", "one_scr"))
            vals["scr_amp_mean_us"], flags["scr_amp_mean_us"] = f.scr_amp_mean, amp_fl
            vals["scr_amp_sd_us"], flags["scr_amp_sd_us"] = f.scr_amp_sd, sd_fl
        if self._rsp is not None:
            r = self._rsp.features(t_start_s, t_end_s)
            counts["n_breaths"] = r.n_breaths
            vals["resp_rate_mean_bpm"], vals["resp_rate_sd_bpm"] = r.rate_mean, r.rate_sd
            flags["resp_rate_mean_bpm"] = flags["resp_rate_sd_bpm"] = tuple(r.flags)
        if self._temp is not None:
            tf = self._temp.features(t_start_s, t_end_s)
            vals["temp_mean_c"], vals["temp_end_c"] = tf.temp_mean, tf.temp_end
            flags["temp_mean_c"] = flags["temp_end_c"] = tuple(tf.flags)
        out_v, out_ok, out_fl = [], [], []
        for n in PHYSIO_NAMES:
            fl = flags.get(n, ())
            v = vals[n]
            if not fl and not math.isfinite(v):
                fl = ("not_computable",)
            ok = not fl
            out_v.append(float(v) if ok else math.nan)
            out_ok.append(ok)
            out_fl.append(fl)
        return PhysioWindow(
            t_start_s=float(t_start_s),
            t_end_s=float(t_end_s),
            names=PHYSIO_NAMES,
            values=tuple(out_v),
            valid=tuple(out_ok),
            flags=tuple(out_fl),
            **counts,
        )

    def _ecg_window(
        self, t0: float, t1: float, vals: dict[str, float], flags: dict[str, Flags]
    ) -> int:
        raw_hist = self._ecg_raw
        if raw_hist is None:  # pragma: no cover - the caller checks
            raise RuntimeError("no ECG channel")
        fs = self.rate
        held = max(self._first, self.n_samples_ - raw_hist._buf.size)
        i0 = max(math.ceil(t0 * fs - 1e-9), held)
        i1 = min(math.ceil(t1 * fs - 1e-9), self.n_samples_)
        _, raw = raw_hist.get(i0, i1)
        quality = signal_flags(
            raw,
            fs,
            max_nonfinite=self.ecg_max_nonfinite,
            flat_std=self.ecg_flat_std,
            saturation_run_s=self.ecg_saturation_run_s,
        )
        peaks = np.asarray(self._peaks, dtype=np.int64)
        lo, hi = np.searchsorted(peaks, [i0, i1])
        sel = peaks[lo:hi]
        if self.rr_artefacts == "correct":
            sel = correct_rr_artefacts(sel, fs).peaks
        duration = max(0.0, (i1 - i0) / fs)
        res = hrv_features(sel / fs, duration_s=duration)
        for core_name, v, fl in zip(res.names, res.values, res.flags, strict=True):
            n = _HRV_MAP[core_name]
            vals[n] = v
            flags[n] = tuple(dict.fromkeys((*quality, *fl)))
        return len(sel)


# ---------------------------------------------------------------------- offline


@dataclass(frozen=True, slots=True)
class OfflineResult:
    """Windows of a whole recording and every R peak found (absolute sample indices)."""

    windows: list[PhysioWindow]
    peaks: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def _window_bounds(n: int, rate: float, window_s: float | None, step_s: float | None):
    duration = n / rate
    if window_s is None:
        if step_s is not None:
            raise ValueError("a step needs a window length")
        return [(0.0, duration)]
    for label, v in (("window", window_s), ("step", step_s)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"{label} must be > 0 s, got {v}")
    step = window_s if step_s is None else step_s
    if window_s > duration + 1e-9:
        return []
    count = math.floor((duration - window_s) / step + 1e-9) + 1
    return [(k * step, k * step + window_s) for k in range(count)]


def physio_offline(
    data: np.ndarray,
    rate: float,
    channels: Mapping[str, int],
    *,
    window_s: float | None = None,
    step_s: float | None = None,
    chunk_s: float | None = None,
    horizon_s: float | None = None,
    rr_artefacts: str = "reject",
) -> OfflineResult:
    """Run :class:`PhysioFeatureExtractor` over a whole recording, as a live service would.

    Parameters
    ----------
    data : ndarray, shape (n_samples, n_columns)
        The recording; sample ``i`` is at ``i / rate`` s.
    rate : float
        Sampling rate, Hz.
    channels : mapping of str to int
        Role to column index (see :class:`PhysioFeatureExtractor`).
    window_s, step_s : float, optional
        Sliding windows ``[k·step, k·step + window)`` that fit in the recording
        (``step`` defaults to ``window``); the whole recording when ``window_s``
        is None.
    chunk_s : float, optional
        Feed in chunks of this length (default: one chunk per window end).
    horizon_s : float, optional
        History kept; default the whole recording (plus one window).
    rr_artefacts : {"reject", "correct"}
        How beats are cleaned before HRV (see :class:`PhysioFeatureExtractor`).

    Returns
    -------
    OfflineResult
        The windows in order and every R peak of the recording.
    """
    rate = check_rate(rate)
    x = np.asarray(data, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"data must have shape (n_samples, n_columns), got {x.shape}")
    n = len(x)
    bounds = _window_bounds(n, rate, window_s, step_s)
    if horizon_s is None:
        horizon_s = n / rate + (window_s or 0.0) + 1.0
    ext = PhysioFeatureExtractor(
        rate=rate, channels=channels, horizon_s=horizon_s, rr_artefacts=rr_artefacts
    )
    peaks: list[np.ndarray] = []
    step_n = max(1, round(chunk_s * rate)) if chunk_s else None

    def feed_to(i_end: int) -> None:
        while ext.n_samples_ < i_end:
            j = i_end if step_n is None else min(i_end, ext.n_samples_ + step_n)
            peaks.append(ext(x[ext.n_samples_ : j]))

    windows: list[PhysioWindow] = []
    finished = False
    for t0, t1 in bounds:
        i_end = min(n, math.ceil(t1 * rate - 1e-9))
        feed_to(i_end)
        if i_end >= n and not finished:
            peaks.append(ext.finish())
            finished = True
        windows.append(ext.window(t0, t1))
    if not finished:
        feed_to(n)
        peaks.append(ext.finish())
    all_peaks = np.concatenate(peaks) if peaks else np.zeros(0, dtype=np.int64)
    return OfflineResult(windows, all_peaks.astype(np.int64))


def physio_windows(
    data: np.ndarray,
    rate: float,
    channels: Mapping[str, int],
    *,
    window_s: float | None = None,
    step_s: float | None = None,
) -> list[PhysioWindow]:
    """The windows of :func:`physio_offline` (whole recording when ``window_s`` is None)."""
    return physio_offline(data, rate, channels, window_s=window_s, step_s=step_s).windows
