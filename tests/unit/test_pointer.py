"""The pointer's resampler (``services/scenario_bridge/pointer.py``): browser frames → a
uniform grid on the station clock, the gap flag, and what it refuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.scenario_bridge.pointer import (
    PointerChunk,
    PointerResampler,
    pointer_stream_info,
    to_chunk_message,
)

NOW = 1_000_000_000_000  # station ns at the first frame
RATE = 60.0


def _frames(ts: list[float], fx=lambda t: 0.1 * t, fy=lambda t: 0.3 + 0.0 * t):  # type: ignore[no-untyped-def]
    return [[t, fx(t), fy(t)] for t in ts]


def _feed_all(r: PointerResampler, ts: list[float], batch: int = 3, t_first: float | None = None):  # type: ignore[no-untyped-def]
    """Feed ``ts`` in batches, each arriving when its last sample is fresh."""
    chunks: list[PointerChunk] = []
    t_map = ts[batch - 1] if t_first is None else t_first
    for i in range(0, len(ts), batch):
        part = _frames(ts[i : i + batch])
        now = NOW + round((part[-1][0] - t_map) * 1e9)
        chunks += r.feed(part, now)
    return chunks


def _concat(chunks: list[PointerChunk]) -> tuple[np.ndarray, np.ndarray]:
    first = [c.first_sample for c in chunks]
    data = np.concatenate([c.data for c in chunks])
    n = np.concatenate([np.arange(c.first_sample, c.first_sample + len(c.data)) for c in chunks])
    assert first == sorted(first)
    return n, data


def test_a_jittery_60fps_pointer_becomes_a_uniform_grid_with_linear_interpolation() -> None:
    rng = np.random.default_rng(3)
    ts = list(10.0 + np.cumsum(rng.uniform(0.012, 0.021, 200)))
    r = PointerResampler(RATE)
    chunks = _feed_all(r, ts)
    n, data = _concat(chunks)
    assert np.array_equal(n, np.arange(n[0], n[0] + len(n))), "no grid point twice or skipped"
    # the grid: t0 of each chunk is grid0 + first_sample / rate
    for c in chunks:
        assert c.t0_ns == r.grid0_ns + round(c.first_sample * 1e9 / RATE)
    # x = 0.1 t is linear: interpolation reproduces it on the grid's browser times
    t_grid = np.array([r.to_browser_s(r.grid0_ns + round(k * 1e9 / RATE)) for k in n])
    assert np.allclose(data[:, 0], 0.1 * t_grid, atol=1e-6)
    assert np.allclose(data[:, 1], 0.3, atol=1e-6)
    assert not data[:, 2].any(), "no gap at 50-80 fps"
    # never extrapolated: the last grid point is not after the last sample
    assert t_grid[-1] <= ts[-1] + 1e-9
    assert r.accepted_ == len(ts) and not r.refused_


def test_dropped_frames_set_the_gap_flag_only_where_the_nearest_frame_is_far() -> None:
    ts = [round(i / 60, 6) for i in range(60)]
    del ts[20:28]  # 8 frames dropped: a 150 ms hole
    r = PointerResampler(RATE)
    n, data = _concat(_feed_all(r, ts, batch=2))
    gap_ns = 2.5 * 1e9 / RATE
    for k, row in zip(n, data, strict=True):
        g = r.to_browser_s(r.grid0_ns + round(k * 1e9 / RATE))
        assert g is not None
        nearest = min(abs(g - t) for t in ts) * 1e9
        assert bool(row[2]) == (nearest > gap_ns + 1e3), (k, nearest)
    assert data[:, 2].sum() >= 3, "a 150 ms hole at 60 Hz flags some grid points"


def test_the_clock_mapping_is_made_at_the_first_frame_and_follows_the_station_scale() -> None:
    r = PointerResampler(RATE, scale=4.0)
    r.feed([[5.0, 0.0, 0.0], [5.02, 0.0, 0.0]], NOW)
    assert r.to_station_ns(5.02) == NOW  # the first frame's last sample is its arrival
    assert r.to_station_ns(6.02) == NOW + 4_000_000_000  # one browser second = 4 station s
    assert r.to_browser_s(NOW + 2_000_000_000) == pytest.approx(5.52)


@pytest.mark.parametrize(
    ("sample", "reason"),
    [
        ([1.1, math.nan, 0.0], "non_finite"),
        ([math.inf, 0.0, 0.0], "non_finite"),
        ([1.1, 0.0, 6.0], "out_of_range"),
        ([0.5, 0.0, 0.0], "out_of_order"),
        ([1.0, 0.0, 0.0], "out_of_order"),  # the same t again
        ([100.0, 0.0, 0.0], "ahead"),  # a page cannot send the future
        ([1.0, 0.0], "invalid"),
    ],
)
def test_bad_samples_are_refused_and_counted(sample: list[float], reason: str) -> None:
    r = PointerResampler(RATE)
    r.feed([[1.0, 0.0, 0.0]], NOW)
    before = r.emitted_
    assert r.feed([sample], NOW + 100_000_000) == []
    assert r.refused_ == {reason: 1} and r.emitted_ == before


def test_an_oversized_batch_is_refused_whole() -> None:
    r = PointerResampler(RATE, max_batch=8)
    assert r.feed(_frames([i / 60 for i in range(9)]), NOW) == []
    assert r.refused_["batch"] == 9 and r.offset is None


def test_a_long_silence_starts_a_new_segment_and_the_grid_skips_it() -> None:
    r = PointerResampler(RATE, max_hole_s=1.0)
    a = r.feed(_frames([i / 60 for i in range(12)]), NOW)
    b = r.feed(_frames([3.0 + i / 60 for i in range(12)]), NOW + 3_000_000_000)
    n_a, _ = _concat(a)
    n_b, data_b = _concat(b)
    assert n_b[0] - n_a[-1] > 150, "the 2.8 s hole is a jump of first_sample, not filled"
    assert len(n_b) <= 12 and not data_b[:, 2].any()


def test_a_new_connection_maps_its_own_clock_and_keeps_the_grid() -> None:
    r = PointerResampler(RATE)
    a = r.feed(_frames([50.0 + i / 60 for i in range(6)], fx=lambda t: 0.0), NOW)
    r.reconnect()
    # a reloaded page: performance.now() restarts near 0, two station seconds later
    later = NOW + 2_000_000_000
    b = r.feed(_frames([0.5 + i / 60 for i in range(6)], fx=lambda t: 0.0), later)
    assert r.connections_ == 2 and not r.refused_
    n_a, _ = _concat(a)
    n_b, _ = _concat(b)
    assert n_b[0] > n_a[-1] + 100
    for c in b:  # still on the first connection's grid
        assert (c.t0_ns - r.grid0_ns) == round(c.first_sample * 1e9 / RATE)


def test_the_messages_carry_the_stream_description() -> None:
    info = pointer_stream_info(RATE)
    assert (info.device, info.kind, info.channels, info.units) == (
        "pointer", "pointer", ["x", "y", "gap"], ["m", "m", "1"]
    )  # fmt: skip
    r = PointerResampler(RATE)
    (chunk,) = r.feed(_frames([0.0, 0.02, 0.04, 0.06]), NOW)
    msg = to_chunk_message(chunk, RATE)
    assert msg.device == "pointer" and msg.rate == RATE and msg.data.shape == (len(chunk.data), 3)
    assert msg.t0_ns == chunk.t0_ns and msg.first_sample == chunk.first_sample


def test_a_hostile_frame_time_is_refused_not_an_overflow() -> None:
    """A finite but absurd browser time (1e300 s) would overflow the nanosecond mapping and
    drop the game's connection: refused and counted as out of range, the stream goes on."""
    r = PointerResampler()
    T = 10**12
    r.feed([(1.0, 0.0, 0.3)], T)
    assert r.feed([(1e300, 0.0, 0.3)], T + 10**7) == []
    assert r.feed([(-1.7e308, 0.0, 0.3), (1.7e308, 0.0, 0.3)], T + 2 * 10**7) == []
    assert r.refused_["out_of_range"] == 3
    r.feed([(1.1, 0.01, 0.3), (1.2, 0.02, 0.3)], T + 2 * 10**8)
    assert r.accepted_ == 3
