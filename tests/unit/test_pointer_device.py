"""The pointer device core: resampling, gap flags, velocity, no invented rows, the game's trial."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.haptics.channels import N_CHANNELS
from services.haptics.devices.pointer import MOVEMENT_NAMES, PointerRobot, movement_parameters

RATE = 60.0
NS = 1_000_000_000


def _device(delay_s: float = 0.1) -> PointerRobot:
    return PointerRobot(RATE, delay_s=delay_s, stale_s=0.5).start(start_ns=10 * NS)


def _feed(dev: PointerRobot, t0_s: float, xs: np.ndarray, ys: np.ndarray, first: int,
          gap: np.ndarray | None = None) -> None:  # fmt: skip
    g = np.zeros(len(xs)) if gap is None else gap
    data = np.column_stack([xs, ys, g]).astype(np.float32)
    dev.feed(round(t0_s * NS), RATE, first, data, ["x", "y", "gap"])


def test_rows_interpolate_the_grid_and_velocity_is_the_central_difference() -> None:
    dev = _device(delay_s=0.1)
    # a grid half a period out of phase with the ticks, moving at 0.3 m/s along x
    t = 10.0 - 0.1 + (np.arange(120) + 0.5) / RATE
    _feed(dev, t[0], 0.3 * (t - t[0]), 0.2 + 0 * t, 0)
    rows = np.array([dev.tick(k) for k in range(1, 110)])
    assert rows.shape == (109, N_CHANNELS)
    x_true = 0.3 * ((np.arange(1, 110)) / RATE - 0.5 / RATE)
    assert np.allclose(rows[:, 0], x_true, atol=1e-6)
    assert np.allclose(rows[:, 1], 0.2, atol=1e-6) and np.all(rows[:, 2] == 0.0)
    assert math.isnan(rows[0, 3])  # its first sample has no earlier neighbour
    assert np.allclose(rows[1:, 3], 0.3, atol=1e-4) and np.all(rows[1:, 5] == 0.0)
    assert np.isnan(rows[:, 6:]).all()  # no force sensor, no gripper: NaN, never 0


def test_no_rows_past_the_newest_sample_and_stale_then_back() -> None:
    dev = _device(delay_s=0.0)
    _feed(dev, 10.0, np.linspace(0, 0.1, 30), np.zeros(30), 0)
    rows = np.array([dev.tick(k) for k in range(0, 90)])
    valid = np.isfinite(rows[:, 0])
    assert valid[:29].all() and not valid[30:].any()  # not held, not extrapolated
    assert dev.counts["rows_missing"] == 60
    assert dev.stale  # 90 ticks = 1.5 s > stale_s without a chunk
    _feed(dev, 10.0 + 90 / RATE, np.full(30, 0.1), np.zeros(30), 90)
    assert not dev.stale
    assert np.isfinite(dev.tick(95)[0])


def test_gap_samples_give_nan_rows_and_nan_velocity_around_them() -> None:
    dev = _device(delay_s=0.0)
    gap = np.zeros(60)
    gap[20:25] = 1.0
    _feed(dev, 10.0, np.linspace(0, 0.2, 60), np.zeros(60), 0, gap)
    rows = np.array([dev.tick(k) for k in range(0, 58)])
    assert np.isnan(rows[19:25, 0]).all()  # the bracket of a row touches a gap sample
    assert np.isfinite(rows[25:58, 0]).all() and np.isfinite(rows[1:19, 0]).all()
    assert np.isnan(rows[18:26, 3]).all()  # the velocity's neighbours too
    assert dev.counts["rows_gap"] == 6


def test_overlapping_and_hostile_chunks() -> None:
    dev = _device(delay_s=0.0)
    _feed(dev, 10.0, np.linspace(0, 0.1, 10), np.zeros(10), 0)
    _feed(dev, 10.0, np.full(10, 9.0), np.zeros(10), 0)  # a replayed chunk: dropped
    assert dev.counts["samples"] == 10
    with pytest.raises(ValueError):
        dev.feed(10 * NS, RATE, 10, np.zeros((3, 2)), ["a", "b"])
    with pytest.raises(ValueError):
        dev.feed(10 * NS, -1.0, 10, np.zeros((3, 3)), ["x", "y", "gap"])
    bad = np.column_stack([[np.inf, 0.1, 0.1], [0, 0, 0], [0, 0, 0]])
    dev.feed(10 * NS + round(10 * NS / RATE), RATE, 10, bad, ["x", "y", "gap"])
    assert math.isnan(dev.tick(9)[0]) and dev.counts["samples_gap"] == 1
    with pytest.raises(ValueError):
        dev.command([math.nan, 0, 0])
    dev.command([1.0, 2.0, 0.0])
    assert list(dev.last_command) == [1.0, 2.0, 0.0]


def test_game_events_play_back_in_row_time_as_task_events() -> None:
    dev = _device(delay_s=0.1)
    n = 400
    t = 9.9 + np.arange(n) / RATE
    x = np.where(t < 11.5, 0.0, np.minimum(0.25, (t - 11.5) * 0.25))
    _feed(dev, t[0], -x, 0.2 + 0 * t, 0)
    dev.game_event("spawn", 10 * NS, ball=3, x=0.0, speed=0.4)
    dev.game_event("catch", round(11.5 * NS), ball=3)
    dev.game_event("place", round(12.6 * NS), ball=3, success=True)
    events = []
    for k in range(0, 200):
        dev.tick(k)
        events += dev.drain_events()
        if k == 100:
            ctx = dev.context()
            assert ctx.phase == "carrying" and ctx.target is not None and ctx.target[2] == 0.0
    kinds = [e.kind for e in events]
    assert kinds == ["spawn", "centre", "catch", "grasp", "release", "place"]
    by = {e.kind: e for e in events}
    assert by["spawn"].t == pytest.approx(0.1) and by["catch"].t == pytest.approx(1.6)
    assert by["centre"].t == pytest.approx(0.1 + 0.25 / 0.4)
    start, basket = dev.trial_line(3)  # type: ignore[misc]
    assert basket == (-0.25, 0.10, 0.0) and start[2] == 0.0
    assert dev.context().phase == "wait"


def test_movement_parameters_and_gaps() -> None:
    t = np.arange(0, 3, 1 / RATE)
    d = np.full((len(t), N_CHANNELS), math.nan)
    d[:, 0] = np.where(t < 1, 0.0, np.minimum(0.2, (t - 1) * 0.2))
    d[:, 1] = 0.0
    d[:, 3] = np.where((t > 1) & (t < 2), 0.2, 0.0)
    d[:, 4] = 0.0
    values, flags = movement_parameters(t, d, 0.0, 1.0, 2.5)
    v = dict(zip(MOVEMENT_NAMES, values, strict=True))
    assert v["reach_duration_s"] == pytest.approx(1.0) and v["reach_path_m"] == 0.0
    assert v["transport_path_m"] == pytest.approx(0.2, abs=1e-9)
    assert v["transport_peak_speed_ms"] == pytest.approx(0.2)
    assert all(f == () for f in flags)
    d[100, 0] = math.nan
    values, flags = movement_parameters(t, d, 0.0, 1.0, 2.5)
    assert math.isnan(values[4]) and flags[4] == ("gap",)  # a path across a gap: not bridged
    values, flags = movement_parameters(t, d, 0.0, math.nan, math.nan)
    assert flags[3] == ("missing_phase",) and math.isnan(values[3])
