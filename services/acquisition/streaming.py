"""What the streaming physio cores share: a causal filter with state
carried across chunks, signal-quality flags, and the detection rate.

Pure numpy/scipy, used by eda.py, resp.py, temperature.py and features.py.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal as sps

try:  # the C kernel behind scipy.signal.sosfilt (private; the public path is the fallback)
    from scipy.signal._sosfilt import _sosfilt as _sosfilt_inplace
except ImportError:  # pragma: no cover - a scipy that moved it
    _sosfilt_inplace = None

__all__ = ["DETECTION_HZ", "CausalSOS", "decimation", "signal_flags", "sosfilt_1d"]

DETECTION_HZ = 20.0


def sosfilt_1d(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.sosfilt(sos, x, zi=zi)`` for one float64 channel; returns (y, zf).

    Same kernel, same numbers. ``sosfilt`` itself spends ~200 µs per call on axis
    bookkeeping and validation, which for a 20-sample chunk is 50× the filtering:
    with four filtered channels at 50 chunks/s that alone is several % of a core.
    """
    if _sosfilt_inplace is None:  # pragma: no cover
        return sps.sosfilt(sos, x, zi=zi)
    y = np.array(x, dtype=np.float64, order="C", ndmin=2)  # a copy: filtered in place
    z = np.array(zi, dtype=np.float64, order="C").reshape(1, -1, 2)
    _sosfilt_inplace(np.ascontiguousarray(sos, dtype=np.float64), y, z)
    return y[0], z[0]


class CausalSOS:
    """Causal IIR filter with state; non-finite input is held at the last finite value.

    Output is identical whatever the chunking. Samples before the first finite one
    come out as NaN; the filter starts in steady state for the first finite value.
    """

    def __init__(self, sos: np.ndarray) -> None:
        self.sos = sos
        self._zi: np.ndarray | None = None
        self._last = math.nan

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        out = np.full(x.shape, np.nan)
        if x.size == 0:
            return out
        bad = ~np.isfinite(x)
        if bad.any():
            x = x.copy()
            idx = np.where(bad, 0, np.arange(x.size))
            np.maximum.accumulate(idx, out=idx)
            filled = x[idx]
            lead = bad & (idx == 0) & bad[0]  # before the first finite sample of this chunk
            filled[lead] = self._last
            x = filled
        start = 0
        if self._zi is None:
            finite = np.flatnonzero(np.isfinite(x))
            if finite.size == 0:
                return out
            start = int(finite[0])
            self._zi = sps.sosfilt_zi(self.sos) * x[start]
        y, self._zi = sosfilt_1d(self.sos, x[start:], self._zi)
        out[start:] = y
        self._last = float(x[-1])
        return out

    def dc_delay(self, fs: float) -> float:
        """Group delay near DC, in seconds."""
        # summed over sections: the (b, a) form loses precision at high rates
        gd = sum(
            float(sps.group_delay((sec[:3], sec[3:]), w=[1e-4], fs=fs)[1][0]) for sec in self.sos
        )
        return gd / fs


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return int((np.flatnonzero(d == -1) - np.flatnonzero(d == 1)).max())


def signal_flags(
    raw: np.ndarray,
    fs: float,
    *,
    max_nonfinite: float = 0.0,
    flat_std: float | None = None,
    saturation_run_s: float | None = None,
    rail_low: float | None = None,
    rail_high: float | None = None,
) -> list[str]:
    """Quality flags of one window of raw samples: ``nan``, ``flat``, ``saturated``.

    Parameters
    ----------
    raw : ndarray, shape (n,)
        The raw samples of the window, non-finite ones included.
    """
    flags: list[str] = []
    finite = np.isfinite(raw)
    if raw.size == 0 or (1.0 - finite.mean()) > max_nonfinite:
        flags.append("nan")
    w = raw[finite]
    if w.size == 0:
        return flags
    if flat_std is not None and (w.size < 2 or float(np.std(w)) < flat_std):
        flags.append("flat")
    sat = (rail_low is not None and bool((w <= rail_low).any())) or (
        rail_high is not None and bool((w >= rail_high).any())
    )
    if not sat and saturation_run_s is not None:
        need = max(2, round(saturation_run_s * fs))
        at_max, at_min = raw == w.max(), raw == w.min()
        # a run needs at least ``need`` samples at the extreme: most windows stop here
        sat = any(
            int(mask.sum()) >= need and _longest_run(mask) >= need for mask in (at_max, at_min)
        )
    if sat:
        flags.append("saturated")
    return flags


def decimation(fs: float) -> int:
    """The factor that brings ``fs`` down to about DETECTION_HZ for event detection."""
    return max(1, int(fs // DETECTION_HZ))
