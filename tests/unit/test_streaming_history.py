"""The streaming History ring buffer against a plain list."""

from __future__ import annotations

import numpy as np
import pytest

from services.acquisition.streaming import History


@pytest.mark.parametrize("cap", [1, 7, 100])
def test_history_returns_what_a_list_holds(cap):
    """Random appends and reads: the samples still held in [i0, i1), wrap-around included."""
    rng = np.random.default_rng(cap)
    h, ref = History(cap), []
    for _ in range(300):
        x = rng.standard_normal(int(rng.integers(0, 2 * cap + 3)))
        h.extend(x)
        ref.extend(x.tolist())
        i0, i1 = int(rng.integers(0, len(ref) + 2)), int(rng.integers(0, len(ref) + 3))
        first, got = h.get(i0, i1)
        lo, hi = max(i0, len(ref) - cap, 0), min(i1, len(ref))
        np.testing.assert_array_equal(got, np.array(ref[lo:hi]) if hi > lo else np.empty(0))
        if hi > lo:
            assert first == lo
    assert h.n == len(ref)
