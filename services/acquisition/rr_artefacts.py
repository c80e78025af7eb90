"""RR-interval artefact detection and correction (Lipponen & Tarvainen 2019), pure numpy.

Reference: Lipponen, J. A., & Tarvainen, M. P. (2019). A robust algorithm for heart
rate variability time series artefact correction using novel beat classification.
J. Med. Eng. Technol., 43(3), 173–181. doi:10.1080/03091902.2019.1640306.

The output reproduces NeuroKit2 0.3.0 ``signal_fixpeaks(peaks, sampling_rate,
iterative=True, method="Kubios")`` (which ``ecg_peaks(..., correct_artifacts=True)``
calls) peak for peak, including its implementation details listed at the end; it
does not import NeuroKit2 or pandas.

Series
------
With ``RR[j] = (p[j] − p[j−1]) / rate`` (one value per peak; ``RR[0]`` is the mean of
the others so the first beat has a realistic value):

* ``dRR[j] = RR[j] − RR[j−1]`` (``dRR[0]`` = mean of the others), normalised by
  ``Th1[j] = alpha · QD(|dRR|)`` where ``QD = (Q3 − Q1) / 2`` is the quartile deviation
  over a centred window of ``window_width`` = 91 beats (truncated at the ends;
  quartiles with linear interpolation). Where ``Th1 = 0`` the normalised value is NaN.
* ``mRR[j] = RR[j] − medRR[j]``, ``medRR`` the centred running median over
  ``medfilt_order`` = 11 beats; negative values are doubled (short beats count twice),
  then normalised by ``Th2 = alpha · QD(|mRR|)`` over the same 91-beat window.
* Subspaces (``dRR`` reflected by two beats at both ends):
  ``S12[j] = max(dRR[j−1], dRR[j+1])`` if ``dRR[j] > 0``, ``min(…)`` if ``dRR[j] < 0``;
  ``S22[j] = min(dRR[j+1], dRR[j+2])`` if ``dRR[j] ≥ 0``, ``max(…)`` if ``dRR[j] < 0``
  (0 where ``dRR`` is NaN). ``alpha`` = 5.2.

Classification (Figure 1 of the paper), for beats ``j = 0 … n − 3`` in order
---------------------------------------------------------------------------
1. ``|dRR[j]| ≤ 1``: normal.
2. Ectopic if ``dRR > 1 and S12 < −c1·dRR − c2`` or ``dRR < −1 and S12 > −c1·dRR + c2``
   (``c1`` = 0.13, ``c2`` = 0.17): a short-long (or long-short) pair.
3. Otherwise beat ``j`` — and ``j + 1`` too if ``|dRR[j+1]| < |dRR[j+2]|`` — is tested:
   long if ``dRR > 1 and S22 < −1``; short if ``dRR < −1 and S22 > 1``; either if
   ``|mRR| > 3``. If none holds it is normal. A short beat with
   ``|RR[j] + RR[j+1] − medRR[j]| < Th2[j]`` is *extra*; else a long beat with
   ``|RR[j]/2 − medRR[j]| < Th2[j]`` is *missed*; else it is *long/short*.

Correction
----------
* extra: the peak is deleted (its interval merges with the next one);
* missed: a peak is inserted half-way between the two neighbours;
* ectopic and long/short: the peak is moved half-way between its neighbours (the two
  intervals become equal); positions are truncated to whole samples.
Extra beats are removed first, then missed beats inserted, then ectopic then long/short
beats moved, the remaining index lists being shifted after each deletion/insertion.
With ``iterative``, detection and correction are repeated on the corrected peaks for as
long as the number of detected artefacts strictly decreases.

Where NeuroKit2 departs from the paper (kept here for equality)
---------------------------------------------------------------
* Ectopic and long/short beats are fixed by moving the peak to the midpoint of its
  neighbours (the two adjacent RR intervals made equal), not by interpolating new
  values into the RR series as the paper describes. For a premature beat ``k`` (short
  ``RR[k]``, long ``RR[k+1]``) the ectopic index is ``k + 1``, the *correct* peak that
  closes the long interval, and it is moved too; the misplaced peak ``k`` is only fixed
  because it is also classed long/short. About 15 % of RR deviation remains around a
  70 % premature beat (33 % before).
* The iterative repetition is NeuroKit2's addition (the paper describes one pass).
* The scan stops at beat ``n − 3``: the last beat is never classified and the one
  before only as the follower of beat ``n − 3``. Artefacts at peak index 0 or 1 are
  never corrected (the guards are ``index > 1``), nor is a move of the last peak.
* When beat ``j + 1`` is tested along with ``j``, the scan advances past both, so beat
  ``j + 1`` is never tested for ectopy on its own.
* The second gate ``|dRR| > 1 or |mRR| > 3`` is always true after step 1 (unless dRR is
  NaN), so a beat whose only abnormality is ``|mRR| > 3`` is never flagged.
* When several beats are removed (or added), the other index lists are shifted one
  removal at a time against the already-shifted indices, which can leave an index one
  off after two or more extra beats; indices that end up equal are merged.
* ``ArtefactCorrection`` reports the classes found in the *input* (first pass);
  NeuroKit2's ``info`` holds those of the last pass it applied (identical when
  ``n_iterations == 1``).

Departures from NeuroKit2: fewer than four peaks are returned unchanged, and invalid
input (non-finite, non-integer or non-increasing peaks, ``rate ≤ 0``) raises
``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = ["ArtefactCorrection", "ArtefactSettings", "correct_rr_artefacts"]

_MIN_PEAKS = 4


@dataclass(frozen=True, slots=True)
class ArtefactSettings:
    """Constants of the method (defaults of the paper and of NeuroKit2).

    ``max_iterations`` caps the number of detect-and-correct passes; ``None`` (the
    NeuroKit2 behaviour) stops only when the artefact count stops decreasing, which
    always terminates because the count is a strictly decreasing non-negative integer.
    """

    alpha: float = 5.2
    window_width: int = 91
    medfilt_order: int = 11
    c1: float = 0.13
    c2: float = 0.17
    max_iterations: int | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"alpha must be positive, got {self.alpha}")
        if self.window_width < 1 or self.medfilt_order < 1:
            raise ValueError("window_width and medfilt_order must be at least 1")
        if self.max_iterations is not None and self.max_iterations < 1:
            raise ValueError(f"max_iterations must be at least 1, got {self.max_iterations}")


@dataclass(frozen=True, slots=True)
class ArtefactCorrection:
    """Corrected peaks (int64 samples) and the input indices of each artefact class."""

    peaks: np.ndarray
    ectopic: np.ndarray
    missed: np.ndarray
    extra: np.ndarray
    longshort: np.ndarray
    n_iterations: int

    @property
    def n_artefacts(self) -> int:
        """Number of artefacts found in the input."""
        return len(self.ectopic) + len(self.missed) + len(self.extra) + len(self.longshort)


@dataclass(frozen=True, slots=True)
class _Classes:
    ectopic: list[int]
    missed: list[int]
    extra: list[int]
    longshort: list[int]

    def count(self) -> int:
        return len(self.ectopic) + len(self.missed) + len(self.extra) + len(self.longshort)


def _centred_windows(x: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted centred windows (NaN-padded at the ends) and the count of real values.

    The window of ``x[i]`` is ``x[i + off + 1 − width … i + off]`` with
    ``off = (width − 1) // 2``: pandas' ``rolling(width, center=True, min_periods=1)``.
    """
    off = (width - 1) // 2
    padded = np.concatenate((np.full(width - 1 - off, np.nan), x, np.full(off, np.nan)))
    windows = np.sort(sliding_window_view(padded, width), axis=1)  # NaN sorts last
    return windows, np.count_nonzero(~np.isnan(windows), axis=1)


def _rolling_quantile(windows: np.ndarray, nobs: np.ndarray, q: float) -> np.ndarray:
    # Same arithmetic as pandas' skiplist quantile ("linear"), so thresholds agree to the
    # last bit and borderline beats are classed alike.
    pos = q * (nobs - 1)
    lo = pos.astype(np.int64)
    rows = np.arange(len(nobs))
    vlow = windows[rows, lo]
    vhigh = windows[rows, np.minimum(lo + 1, nobs - 1)]
    return np.where(pos == lo, vlow, vlow + (vhigh - vlow) * (pos - lo))


def _rolling_median(x: np.ndarray, width: int) -> np.ndarray:
    windows, nobs = _centred_windows(x, width)
    rows = np.arange(len(nobs))
    mid = nobs // 2
    upper = windows[rows, mid]
    lower = windows[rows, np.maximum(mid - 1, 0)]
    return np.where(nobs % 2 == 1, upper, (upper + lower) / 2)


def _threshold(x: np.ndarray, s: ArtefactSettings) -> np.ndarray:
    windows, nobs = _centred_windows(np.abs(x), s.window_width)
    q1 = _rolling_quantile(windows, nobs, 0.25)
    q3 = _rolling_quantile(windows, nobs, 0.75)
    return s.alpha * ((q3 - q1) / 2)


def _normalise(x: np.ndarray, th: np.ndarray) -> np.ndarray:
    # A zero threshold (e.g. perfectly regular synthetic beats) gives NaN, never inf, so
    # such beats fail every comparison instead of being flagged.
    out = np.full_like(x, np.nan)
    np.divide(x, th, out=out, where=th != 0)
    return out


def _classify(peaks: np.ndarray, rate: float, s: ArtefactSettings) -> _Classes:
    rr = np.diff(peaks, prepend=peaks[0]) / rate
    rr[0] = np.mean(rr[1:])
    drrs = np.diff(rr, prepend=rr[0])
    drrs[0] = np.mean(drrs[1:])
    drrs = _normalise(drrs, _threshold(drrs, s))

    pad = np.pad(drrs, 2, "reflect")
    prev, nxt, nxt2 = pad[1:-3], pad[3:-1], pad[4:]
    s12 = np.where(drrs > 0, np.maximum(prev, nxt), np.where(drrs < 0, np.minimum(prev, nxt), 0.0))
    s22 = np.where(drrs >= 0, np.minimum(nxt, nxt2), np.where(drrs < 0, np.maximum(nxt, nxt2), 0.0))

    medrr = _rolling_median(rr, s.medfilt_order)
    mrrs = rr - medrr
    mrrs[mrrs < 0] *= 2
    th2 = _threshold(mrrs, s)
    mrrs = _normalise(mrrs, th2)

    # Python floats: the scan is sequential and scalar numpy indexing is slow.
    d, m, r, med, t2 = drrs.tolist(), mrrs.tolist(), rr.tolist(), medrr.tolist(), th2.tolist()
    s12l, s22l = s12.tolist(), s22.tolist()
    out = _Classes([], [], [], [])
    i = 0
    while i < len(r) - 2:
        di = d[i]
        if abs(di) <= 1:
            i += 1
            continue
        if (di > 1 and s12l[i] < -s.c1 * di - s.c2) or (di < -1 and s12l[i] > -s.c1 * di + s.c2):
            out.ectopic.append(i)
            i += 1
            continue
        # Only reachable as "false" when dRR is NaN (see the module docstring).
        if not (abs(di) > 1 or abs(m[i]) > 3):
            i += 1
            continue
        candidates = [i, i + 1] if abs(d[i + 1]) < abs(d[i + 2]) else [i]
        for j in candidates:
            long_beat = d[j] > 1 and s22l[j] < -1
            short_beat = d[j] < -1 and s22l[j] > 1
            i += 1
            if not (long_beat or short_beat or abs(m[j]) > 3):
                continue
            if short_beat and abs(r[j] + r[j + 1] - med[j]) < t2[j]:
                out.extra.append(j)
            elif long_beat and abs(r[j] / 2 - med[j]) < t2[j]:
                out.missed.append(j)
            else:
                out.longshort.append(j)
    return out


def _shift(sources: list[int], targets: list[int], step: int) -> list[int]:
    # NeuroKit2 shifts against the already-shifted targets, one source at a time;
    # reproduced on purpose (see the module docstring).
    if not targets:
        return targets
    for src in sources:
        targets = [u + step if u > src else u for u in targets]
    return sorted(set(targets))


def _midpoints(peaks: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    # Float midpoint truncated towards zero: the same rounding as NeuroKit2's astype(int).
    prev = peaks[before].astype(np.float64)
    return (prev + (peaks[after] - prev) / 2).astype(np.int64)


def _move_to_midpoint(peaks: np.ndarray, idx: list[int]) -> np.ndarray:
    where = np.asarray(idx, dtype=np.int64)
    where = where[(where > 1) & (where < len(peaks) - 1)]
    if where.size == 0:
        return peaks
    moved = _midpoints(peaks, where - 1, where + 1)
    # Neighbours are read before any move, so adjacent artefacts use original positions.
    return np.sort(np.concatenate((np.delete(peaks, where), moved)), kind="stable")


def _apply(c: _Classes, peaks: np.ndarray) -> np.ndarray:
    missed, ectopic, longshort = c.missed, c.ectopic, c.longshort
    if c.extra:
        peaks = np.delete(peaks, c.extra)
        missed = _shift(c.extra, missed, -1)
        ectopic = _shift(c.extra, ectopic, -1)
        longshort = _shift(c.extra, longshort, -1)
    if missed:
        where = np.asarray(missed, dtype=np.int64)
        where = where[(where > 1) & (where < len(peaks))]
        peaks = np.insert(peaks, where, _midpoints(peaks, where - 1, where))
        # Shifted by every missed index, including any not inserted (as NeuroKit2).
        ectopic = _shift(missed, ectopic, 1)
        longshort = _shift(missed, longshort, 1)
    if ectopic:
        peaks = _move_to_midpoint(peaks, ectopic)
    if longshort:
        peaks = _move_to_midpoint(peaks, longshort)
    return peaks


def _validated(peaks: np.ndarray, rate: float) -> np.ndarray:
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive finite number, got {rate}")
    p = np.asarray(peaks)
    if p.ndim != 1:
        raise ValueError(f"peaks must be one-dimensional, got shape {p.shape}")
    if p.size and not np.issubdtype(p.dtype, np.integer):
        if not np.issubdtype(p.dtype, np.number) or not np.isfinite(p).all():
            raise ValueError("peaks must be finite sample indices")
        if not np.array_equal(p, np.round(p)):
            raise ValueError("peaks must be whole sample indices")
    out = p.astype(np.int64)
    if out.size > 1 and not (np.diff(out) > 0).all():
        raise ValueError("peaks must be strictly increasing")
    return out


def correct_rr_artefacts(
    peaks: np.ndarray,
    rate: float,
    *,
    iterative: bool = True,
    settings: ArtefactSettings | None = None,
) -> ArtefactCorrection:
    """Detect and correct extra, missed, ectopic and long/short beats in a peak series.

    Parameters
    ----------
    peaks : ndarray, shape (n_peaks,)
        Strictly increasing R-peak (or pulse) sample indices.
    rate : float
        Sampling rate of the indices, in Hz.
    iterative : bool
        Repeat detection and correction while the artefact count decreases.
    settings : ArtefactSettings, optional
        Constants of the method; the defaults are the paper's.

    Returns
    -------
    ArtefactCorrection
        ``peaks`` (int64, corrected), the input indices of each class (first pass) and
        the number of correction passes applied (0 when fewer than four peaks).

    Raises
    ------
    ValueError
        Non-finite, non-integer or non-increasing peaks, or a non-positive rate.
    """
    s = settings or ArtefactSettings()
    p = _validated(peaks, rate)
    if p.size < _MIN_PEAKS:
        empty = np.zeros(0, dtype=np.int64)
        return ArtefactCorrection(p, empty, empty, empty, empty, 0)

    first = _classify(p, rate, s)
    clean = _apply(first, p)
    n_iter = 1
    count = first.count()
    while iterative and (s.max_iterations is None or n_iter < s.max_iterations):
        if clean.size < _MIN_PEAKS:
            break
        found = _classify(clean, rate, s)
        if found.count() >= count:
            break
        count = found.count()
        clean = _apply(found, clean)
        n_iter += 1

    def arr(x: list[int]) -> np.ndarray:
        return np.asarray(x, dtype=np.int64)

    return ArtefactCorrection(
        peaks=clean,
        ectopic=arr(first.ectopic),
        missed=arr(first.missed),
        extra=arr(first.extra),
        longshort=arr(first.longshort),
        n_iterations=n_iter,
    )
