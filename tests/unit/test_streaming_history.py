"""Streaming helpers against plain references: the History ring buffer, sosfilt_1d."""

from __future__ import annotations

import numpy as np
import pytest

from common.devices.history import History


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


def test_sosfilt_1d_equals_scipy_sosfilt_across_chunks():
    """The low-overhead path gives scipy's numbers, with the state carried chunk to chunk."""
    from scipy import signal

    from services.acquisition.streaming import sosfilt_1d

    sos = signal.butter(4, [0.5, 8.0], btype="band", fs=100.0, output="sos")
    x = np.random.default_rng(0).standard_normal(1000)
    ref, zf_ref = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])
    zi, out, i = signal.sosfilt_zi(sos) * x[0], [], 0
    for k in [1, 7, 20, 300, 672]:
        y, zi = sosfilt_1d(sos, x[i : i + k], zi)
        out.append(y)
        i += k
    np.testing.assert_allclose(np.concatenate(out), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(zi, zf_ref, rtol=0, atol=1e-12)
