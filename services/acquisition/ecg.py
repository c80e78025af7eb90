"""R-peak detection: a causal streaming core with bounded look-ahead, and its offline face.

Pure numpy/scipy (no zenoh, no asyncio). :class:`RPeakDetector` is a stateful
transformer: call it on chunks of any size, it returns the absolute sample indices
of the R peaks it confirmed during that call. :func:`detect_r_peaks` runs the very
same core over a whole signal, so streaming and offline give identical peaks.

Algorithm (Pan & Tompkins 1985, with a search-back bounded in time)
--------------------------------------------------------------------
1. Non-finite samples are replaced by the last finite sample (a hold), so a NaN
   never poisons the filter states.
2. Band-pass 5–15 Hz (Butterworth, order 2 per edge, causal second-order sections
   with carried state) removes baseline wander, T waves and mains/EMG noise;
   five-point derivative; squaring; moving-window integration over 150 ms (MWI, as a difference of
   running sums).
3. Candidates are the local maxima of the MWI. A candidate ``c`` is only *considered*
   if it dominates the MWI on ``[c - D, c + D]`` (``D`` = ``dominance`` = 0.2 s), so
   the decision for ``c`` is taken as soon as sample ``c + D`` has arrived.
4. Adaptive thresholds as Pan–Tompkins: running signal and noise peak levels SPKI and
   NPKI (exponential, weight 1/8), ``THR1 = NPKI + (SPKI − NPKI)/4``,
   ``THR2 = THR1/2``, initialised from the first ``learning`` seconds (2 s).
   A dominant candidate is a beat if it is past the refractory period (200 ms) after
   the previous beat, is not a T wave (within 360 ms of the previous beat with less
   than half its maximal slope), and either exceeds THR1, or exceeds THR2 while at
   least ``searchback`` × the median of the last 8 RR intervals (0.8) has elapsed:
   the classic search-back, but decided within the look-ahead instead of after
   1.66 RR. The peak level used to update SPKI is capped at twice SPKI, so a motion
   artefact cannot blind the detector; after more than ``max(2 RR, 2 s)`` without a
   beat, each rejected dominant candidate halves SPKI towards NPKI (recovery after
   lead-off or a gain change).
5. An accepted candidate is refined to the maximum of the ECG high-passed at 0.5 Hz
   (causal, order 2) within the 250 ms before the MWI peak (``polarity`` may select
   the minimum or the absolute maximum instead).

Latency: a beat is confirmed when the sample ``D`` = 0.2 s after its MWI peak
arrives, i.e. about 0.3–0.35 s after the R peak (the MWI peak lags the R peak by the
filter delay plus half the integration window). The only exception is the start of
a stream: nothing is decided before the 2 s learning period has been seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import signal as sps

from services.acquisition.streaming import sosfilt_1d

__all__ = ["RPeakDetector", "RPeakSettings", "detect_r_peaks"]


@dataclass(frozen=True, slots=True)
class RPeakSettings:
    """Parameters of :class:`RPeakDetector`, in seconds and hertz."""

    band: tuple[float, float] = (5.0, 15.0)
    integration: float = 0.150
    dominance: float = 0.200
    refractory: float = 0.200
    t_wave: float = 0.360
    learning: float = 2.0
    searchback: float = 0.8
    refine: float = 0.250
    highpass: float = 0.5
    polarity: str = "positive"


_POLARITIES = ("positive", "negative", "absolute")
# MWI level below which a local maximum is floating-point noise (a flat line gives
# ~1e-28; a 1 mV-class QRS gives ~1e2 in mV, ~1e-4 even when the ECG is in volts).
_FLOOR = 1e-18


class _Core:
    """Mutable state for one stream at one rate (rebuilt on reset)."""

    def __init__(self, rate: float, s: RPeakSettings) -> None:
        self.rate = rate
        nyq = rate / 2.0
        lo, hi = s.band
        hi = min(hi, 0.45 * rate)
        if not 0 < lo < hi < nyq:
            raise ValueError(f"band {s.band} Hz does not fit rate {rate} Hz")
        self.sos_bp = sps.butter(2, [lo, hi], btype="band", fs=rate, output="sos")
        self.sos_hp = sps.butter(2, s.highpass, btype="high", fs=rate, output="sos")
        self.b_der = np.array([2.0, 1.0, 0.0, -1.0, -2.0]) * (rate / 8.0)
        self.n_int = max(1, round(s.integration * rate))
        self.z_bp = np.zeros((len(self.sos_bp), 2))
        self.z_hp = np.zeros((len(self.sos_hp), 2))
        self.der_tail = np.zeros(len(self.b_der) - 1)  # last inputs of the FIR derivative
        # cumulative sum of the squared derivative at the last n_int samples (0 before
        # the stream), so that the MWI is a difference of two sums (see _integrate)
        self.csum_tail = np.zeros(self.n_int)
        self.last_finite = 0.0
        self.first_sample = True

        self.D = max(1, round(s.dominance * rate))
        self.refractory = round(s.refractory * rate)
        self.t_wave = round(s.t_wave * rate)
        self.learn_n = max(1, round(s.learning * rate))
        self.refine_n = max(1, round(s.refine * rate))
        self.history = max(self.D, self.refine_n, self.n_int) + 2
        self.searchback = s.searchback
        self.polarity = s.polarity

        # sample buffers, covering absolute indices [start, n)
        self.start = 0
        self.n = 0
        self.hp = np.zeros(0)
        self.sq = np.zeros(0)
        self.mwi = np.zeros(0)
        self.learn_mwi: list[np.ndarray] = []
        self.next_check = 1  # first index that may still become a candidate
        self.pending = np.zeros(0, dtype=np.int64)  # candidates awaiting their look-ahead

        # detection state
        self.initialised = False
        self.spki = 0.0
        self.npki = 0.0
        self.last_c = -(10**12)  # MWI index of the last beat
        self.last_r = -(10**12)  # R index of the last beat
        self.last_slope = 0.0
        self.rr: list[int] = []
        self.rr_med = rate  # median of ``rr`` (the rate, i.e. 1 s, while it is empty)

    # -- filtering -------------------------------------------------------------
    def _clean(self, x: np.ndarray) -> np.ndarray:
        good = np.isfinite(x)
        if good.all():
            out = x
        else:
            # forward-fill from the last finite sample (vectorised)
            idx = np.where(good, np.arange(len(x)), -1)
            np.maximum.accumulate(idx, out=idx)
            out = np.where(idx >= 0, x[np.maximum(idx, 0)], self.last_finite)
        if len(out) and self.first_sample:
            # start the filters at rest on the first value to avoid a start-up step
            first = out[0]
            self.z_hp = sps.sosfilt_zi(self.sos_hp) * first
            self.z_bp = sps.sosfilt_zi(self.sos_bp) * first
            self.first_sample = False
        if len(out):
            self.last_finite = float(out[-1])
        return out

    def _integrate(self, sq: np.ndarray) -> np.ndarray:
        """Moving mean over ``n_int`` samples as ``(S[i] − S[i − n_int]) / n_int``.

        ``S`` is the running sum of ``sq``. ``np.cumsum`` adds sequentially, so
        continuing it from the carried last value performs exactly the additions of
        one cumsum over the whole stream: chunked and offline results stay
        bit-identical, at a fifth of the cost of a 54-tap ``lfilter`` (360 Hz). ``S``
        never decreases (``sq >= 0``), so the MWI is never negative and a flat line
        gives exactly 0; its absolute rounding grows with ``S``, about 1e-10 of the
        MWI after a day at 2 kHz.
        """
        n = self.n_int
        s = np.cumsum(np.concatenate((self.csum_tail[-1:], sq)))[1:]
        full = np.concatenate((self.csum_tail, s))
        self.csum_tail = full[-n:].copy()
        return (full[n:] - full[:-n]) * (1.0 / n)

    def feed(self, x: np.ndarray) -> list[int]:
        x = self._clean(np.asarray(x, dtype=np.float64).reshape(-1))
        if len(x) == 0:
            return []
        hp, self.z_hp = sosfilt_1d(self.sos_hp, x, self.z_hp)
        bp, self.z_bp = sosfilt_1d(self.sos_bp, x, self.z_bp)
        # FIR on the carried inputs: each output sums the same products whatever the chunking
        ext = np.concatenate((self.der_tail, bp))
        der = np.convolve(ext, self.b_der, mode="valid")
        self.der_tail = ext[len(ext) - len(self.der_tail) :]
        sq = der * der
        mwi = self._integrate(sq)
        if not self.initialised and self.n < self.learn_n:
            self.learn_mwi.append(mwi[: self.learn_n - self.n])
        self.hp = np.concatenate((self.hp, hp))
        self.sq = np.concatenate((self.sq, sq))
        self.mwi = np.concatenate((self.mwi, mwi))
        self.n += len(x)
        self._find_candidates()
        beats = self._decide(final=False)
        self._trim()
        return beats

    def flush(self) -> list[int]:
        beats = self._decide(final=True)
        self._trim()
        return beats

    # -- candidates and decisions ------------------------------------------------
    def _find_candidates(self) -> None:
        lo = max(self.next_check, self.start + 1)
        hi = self.n - 1  # need i + 1 < n
        if hi <= lo:
            return
        m = self.mwi
        o = self.start
        prev = m[lo - 1 - o : hi - 1 - o]
        cur = m[lo - o : hi - o]
        nxt = m[lo + 1 - o : hi + 1 - o]
        idx = np.flatnonzero((cur > prev) & (cur >= nxt)) + lo
        self.pending = np.concatenate((self.pending, idx)) if len(self.pending) else idx
        self.next_check = hi

    def _init_thresholds(self) -> None:
        learn = np.concatenate(self.learn_mwi) if self.learn_mwi else np.zeros(1)
        self.spki = float(np.max(learn)) / 3.0
        self.npki = float(np.mean(learn)) / 2.0
        self.initialised = True
        self.learn_mwi = []

    def _decide(self, *, final: bool) -> list[int]:
        if not self.initialised:
            if self.n >= self.learn_n or (final and self.n > 0):
                self._init_thresholds()
            else:
                return []
        pending = self.pending
        # candidates whose look-ahead [c - D, c + D] is complete (all of them when final)
        k = len(pending) if final else int(np.searchsorted(pending, self.n - self.D))
        if k == 0:
            return []
        cand = pending[:k]
        self.pending = pending[k:]
        beats: list[int] = []
        for c, p, slope, r_full in self._dominant(cand):
            r = self._classify(c, p, slope, r_full)
            if r is not None:
                beats.append(r)
        return beats

    def _dominant(self, cand: np.ndarray) -> list[tuple[int, float, float, int]]:
        """The candidates that dominate the MWI on ``[c - D, c + D]``: (c, level, slope, r).

        The window is clipped to the buffered samples, and candidates at the
        floating-point noise level of a flat line are dropped. The test does not depend
        on the detection state, so it is screened for the whole batch at once; so is the
        slope, the maximum of the squared derivative over the integration window
        ``[c - n_int, c]``, and ``r``, the refined R index over the full refinement
        window ``[c - refine_n, c]`` (``-1`` where that window is clipped by the
        buffer; :meth:`_classify` also redoes it when the previous beat clips it).
        """
        o, n, d, m = self.start, self.n, self.D, self.mwi
        lo = max(int(cand[0]) - d, o)
        hi = min(int(cand[-1]) + d + 1, n)
        seg = m[lo - o : hi - o]
        p = m[cand - o]
        if np.isfinite(seg).all():
            # each candidate's window max, clipping = "nearest" padding; only at the
            # candidates, which costs far less than a running maximum over every sample
            padded = np.pad(seg, d, mode="edge")
            peak = sliding_window_view(padded, 2 * d + 1)[cand - lo].max(axis=1)
            keep = np.flatnonzero((p > _FLOOR) & (p >= peak))
            c_ok = cand[keep]
            # clipping the window to the buffer start repeats a sample already in it
            win = np.maximum(c_ok[:, None] + np.arange(-self.n_int, 1), o) - o
            slope = self.sq[win].max(axis=1)
            r = self._refine_batch(c_ok)
            return list(
                zip(c_ok.tolist(), p[keep].tolist(), slope.tolist(), r.tolist(), strict=True)
            )
        out: list[tuple[int, float, float, int]] = []  # non-finite MWI: ndarray.max semantics
        for c, pc in zip(cand.tolist(), p.tolist(), strict=True):
            if pc <= _FLOOR:
                continue  # rounding noise of a flat line, not a signal
            if pc < m[max(c - d, o) - o : min(c + d + 1, n) - o].max():
                continue  # not dominant: neither beat nor noise peak
            slope = float(self.sq[max(c - self.n_int, o) - o : c + 1 - o].max())
            out.append((c, pc, slope, -1))
        return out

    def _refine_batch(self, c: np.ndarray) -> np.ndarray:
        """R index for each candidate over ``[c - refine_n, c]``, -1 where clipped."""
        o, k = self.start, self.refine_n
        r = np.full(len(c), -1, dtype=np.int64)
        full = c - k >= o
        if not full.any():
            return r
        cf = c[full]
        win = self.hp[(cf - k - o)[:, None] + np.arange(k + 1)]
        if self.polarity == "negative":
            at = win.argmin(axis=1)
        elif self.polarity == "absolute":
            at = np.abs(win).argmax(axis=1)
        else:
            at = win.argmax(axis=1)
        r[full] = cf - k + at
        return r

    def _classify(self, c: int, p: float, slope: float, r_full: int) -> int | None:
        o = self.start
        elapsed = c - self.last_c
        thr1 = self.npki + 0.25 * (self.spki - self.npki)
        thr2 = 0.5 * thr1
        rr_med = self.rr_med
        # a T wave: close to the previous beat with less than half its slope (squared: 1/4)
        t_wave = elapsed < self.t_wave and slope < 0.25 * self.last_slope
        is_beat = (
            elapsed >= self.refractory
            and not t_wave
            and (p >= thr1 or (p >= thr2 and elapsed >= self.searchback * rr_med))
        )
        if not is_beat:
            self.npki = 0.125 * p + 0.875 * self.npki
            if elapsed > max(2.0 * rr_med, 2.0 * self.rate):
                self.spki = max(0.5 * self.spki, self.npki)
            return None
        self.spki = 0.125 * min(p, 2.0 * self.spki if self.spki > 0 else p) + 0.875 * self.spki
        lo_r = max(c - self.refine_n, self.last_r + self.refractory // 2 + 1, o)
        if r_full >= 0 and lo_r == c - self.refine_n:
            r = r_full  # the batch refinement saw exactly this window
        else:
            seg = self.hp[lo_r - o : c + 1 - o]
            if self.polarity == "negative":
                r = lo_r + int(seg.argmin())
            elif self.polarity == "absolute":
                r = lo_r + int(np.abs(seg).argmax())
            else:
                r = lo_r + int(seg.argmax())
        if self.last_r >= 0:
            self.rr.append(r - self.last_r)
            del self.rr[:-8]
            self.rr_med = _median(self.rr)
        self.last_c = c
        self.last_r = r
        self.last_slope = slope
        return r

    def _trim(self) -> None:
        if not self.initialised:
            return  # keep everything until the thresholds are learnt (≤ learning period)
        keep_from = self.n - self.history
        if len(self.pending):
            keep_from = min(keep_from, int(self.pending[0]) - self.history)
        keep_from = max(keep_from, self.start)
        cut = keep_from - self.start
        if cut > 0:
            self.hp = self.hp[cut:]
            self.sq = self.sq[cut:]
            self.mwi = self.mwi[cut:]
            self.start = keep_from


def _median(x: list[int]) -> float:
    """``float(np.median(x))`` for a short non-empty list, without numpy's overhead."""
    v = sorted(x)
    h = len(v) // 2
    return float(v[h]) if len(v) % 2 else (v[h - 1] + v[h]) / 2


class RPeakDetector:
    """Streaming R-peak detector (stateful transformer).

    Parameters
    ----------
    rate : float
        Sampling rate of the ECG in Hz (tested at 100, 360 and 1000 Hz).
    settings : RPeakSettings, optional
        Algorithm parameters; see the module docstring.

    Attributes
    ----------
    n_samples_ : int
        Samples consumed since the last reset.
    peaks_ : list of int
        Every peak confirmed since the last reset (absolute sample indices).

    Examples
    --------
    >>> det = RPeakDetector(rate=360.0)
    >>> new = det(chunk)            # doctest: +SKIP
    >>> tail = det.flush()          # at the end of a recording  # doctest: +SKIP
    """

    def __init__(self, *, rate: float, settings: RPeakSettings | None = None) -> None:
        self.rate = rate
        self.settings = settings
        self._core: _Core | None = None

    def _settings(self) -> RPeakSettings:
        s = self.settings if self.settings is not None else RPeakSettings()
        if s.polarity not in _POLARITIES:
            raise ValueError(f"polarity must be one of {_POLARITIES}, got {s.polarity!r}")
        return s

    def reset(self, rate: float | None = None) -> RPeakDetector:
        """Forget the stream (optionally switching to a new ``rate``); returns ``self``."""
        if rate is not None:
            self.rate = rate
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be a positive number, got {self.rate!r}")
        self._core = _Core(float(self.rate), self._settings())
        self.peaks_: list[int] = []
        return self

    @property
    def n_samples_(self) -> int:
        return self._core.n if self._core is not None else 0

    def __call__(self, chunk: np.ndarray, *, rate: float | None = None) -> np.ndarray:
        """Consume ``chunk`` (shape (n,)); return the peaks confirmed now, shape (k,) int64.

        Passing a ``rate`` different from the current one resets the detector first.
        """
        if self._core is None or (rate is not None and rate != self.rate):
            self.reset(rate)
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.ndim != 1:
            raise ValueError(f"chunk must be one-dimensional, got shape {chunk.shape}")
        core = self._core
        if core is None:  # pragma: no cover - reset() always builds it
            raise RuntimeError("detector has no state")
        new = core.feed(chunk)
        self.peaks_.extend(new)
        return np.asarray(new, dtype=np.int64)

    def flush(self) -> np.ndarray:
        """Decide the candidates still waiting for look-ahead (end of a recording)."""
        if self._core is None:
            return np.zeros(0, dtype=np.int64)
        new = self._core.flush()
        self.peaks_.extend(new)
        return np.asarray(new, dtype=np.int64)


def detect_r_peaks(
    signal: np.ndarray, rate: float, *, settings: RPeakSettings | None = None
) -> np.ndarray:
    """R-peak sample indices of a whole ECG, by the streaming core of :class:`RPeakDetector`.

    Parameters
    ----------
    signal : ndarray, shape (n_samples,)
        ECG in any unit; NaN/Inf are held at the last finite value.
    rate : float
        Sampling rate in Hz.

    Returns
    -------
    ndarray of int64, shape (n_peaks,)
        Sorted sample indices of the R peaks.
    """
    det = RPeakDetector(rate=rate, settings=settings)
    first = det(np.asarray(signal, dtype=np.float64))
    return np.concatenate((first, det.flush()))
