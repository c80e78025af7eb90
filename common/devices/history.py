"""The last samples of a stream, indexed by absolute sample number.

Shared by the streaming physio cores (acquisition) and the robot's row history
(haptics): both keep a bounded window of a stream and cut windows out of it by
sample index. Pure numpy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["History"]


class History:
    """Ring buffer of the last ``capacity`` samples of a stream, indexed absolutely."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._buf = np.full(int(capacity), np.nan)
        self.n = 0  # samples appended so far

    def extend(self, x: np.ndarray) -> None:
        cap = self._buf.size
        k = x.size
        if k == 0:
            return
        if k > cap:
            self.n += k - cap
            x = x[-cap:]
            k = cap
        # at most two slices: contiguous copies, not a gather through index arrays
        at = self.n % cap
        first = min(k, cap - at)
        self._buf[at : at + first] = x[:first]
        self._buf[: k - first] = x[first:]
        self.n += k

    def get(self, i0: int, i1: int) -> tuple[int, np.ndarray]:
        """Samples with absolute indices in ``[i0, i1)`` still held, and the first index."""
        i0 = max(int(i0), self.n - self._buf.size, 0)
        i1 = min(int(i1), self.n)
        if i1 <= i0:
            return i0, np.empty(0)
        cap = self._buf.size
        a, b = i0 % cap, (i1 - 1) % cap + 1
        if a < b:
            return i0, self._buf[a:b].copy()
        return i0, np.concatenate((self._buf[a:], self._buf[:b]))
