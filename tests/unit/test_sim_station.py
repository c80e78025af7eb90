"""SimStation: the whole simulated station in simulated time (game, devices, cores)."""

from __future__ import annotations

import math

import pytest

from common import game_protocol as fr
from services.offline.station import SimStation, StationSettings
from services.sim_game.game import SimGame
from services.state_estimator.variables import (
    ALL_NAMES,
    HAPTIC_NAMES,
    PERFORMANCE_NAMES,
    period_variables,
)


def _station(measure: bool, seed: int = 5) -> SimStation:
    game = SimGame((1, 7), seed=seed, population="subacute_stroke", answer_delay_s=0.0)
    game.on_frame(fr.SetDifficulty(level=3), 0.0)
    return SimStation(
        game, horizon_s=120.0, seeds=(11, 12), settings=StationSettings(measure=measure)
    )


def _session(st: SimStation) -> list:
    out = [st.rest(0, 30.0)]
    for p, level in ((1, 3), (2, 5)):
        out.append(st.task(p, level, 30.0))
        st.send(fr.AskPreference(period=p))
    return out


@pytest.fixture(scope="module")
def measured() -> tuple[SimStation, list]:
    st = _station(True)
    return st, _session(st)


def test_periods_yield_every_family_and_the_games_performance(measured) -> None:
    st, (rest, p1, p2) = measured
    assert rest.kind == "rest" and rest.physio is not None and rest.haptic is None
    assert st.rest_features is rest.physio
    assert math.isnan(rest.challenge)
    for m, level in ((p1, 3), (p2, 5)):
        assert m.kind == "task" and m.level == level
        assert m.physio is not None and m.haptic is not None
        assert m.t_end_s - m.t_start_s == pytest.approx(30.0)
        assert m.balls > 0 and 0 <= m.placed <= m.caught <= m.balls
        # the performance is the game's frames, counted as the bridge counts them
        spawned = sum(isinstance(f, fr.BallSpawned) for f in m.frames)
        assert m.balls == spawned
        row = period_variables(m.physio, st.rest_features, m.haptic, m.performance())
        assert tuple(row.names) == tuple(ALL_NAMES)
        assert row["caught_placed_pct"] == pytest.approx(100.0 * m.placed / m.balls)
        valid = dict(zip(row.names, row.valid, strict=True))
        # each family is there (30 s is too short for some HRV bands and SCR counts)
        for name in (*PERFORMANCE_NAMES, *HAPTIC_NAMES, "d_mean_hr_bpm", "d_scl_mean_us"):
            assert valid[name] or (name == "placed_of_caught_pct" and m.caught == 0), name
    # harder level: a larger challenge, and the robot played the game's task level
    assert p2.challenge > p1.challenge + 1.0
    assert st.robot.task.level == pytest.approx(7.0)  # level 5 of 1..7 is task level 7
    assert st.t == pytest.approx(90.0)


def test_the_truth_does_not_depend_on_the_devices(measured) -> None:
    """Unmeasured, the same game gives the same balls, answers and challenge."""
    _, full = measured
    bare = _session(_station(False))
    for a, b in zip(full, bare, strict=True):
        assert (a.balls, a.caught, a.placed, a.level) == (b.balls, b.caught, b.placed, b.level)
        assert a.challenge == b.challenge or (math.isnan(a.challenge) and math.isnan(b.challenge))
        assert b.physio is None and b.haptic is None


def test_bad_settings() -> None:
    with pytest.raises(ValueError, match="whole number"):
        StationSettings(robot_rate=100.0, step_s=0.125)
    with pytest.raises(ValueError, match="positive"):
        StationSettings(step_s=0.0)
