"""The simulated game (pure): levels, the virtual player's performance and answers."""

from __future__ import annotations

import itertools

import msgspec
import pytest

from common.ball_game import level_spec
from common.game_protocol import (
    Answer,
    AskPreference,
    BallCaught,
    BallMissed,
    BallPlaced,
    BallSpawned,
    EndPeriod,
    EndSession,
    SetAssistance,
    SetDifficulty,
    StartPeriod,
    encode,
)
from common.sim.subject import SubjectParams
from services.sim_game.game import SimGame


def _player(**changes: float) -> SubjectParams:
    base = SubjectParams.sample("healthy", seed=11, levels=(1, 7))
    fixed = {"answer_noise": 0.05, "learning_rate_per_min": 0.0, "fatigue_rate_per_min": 0.02}
    return msgspec.structs.replace(base, **{**fixed, **changes})


def _task(game: SimGame, level: int, duration_s: float, t0: float = 0.0, period: int = 1):
    frames = game.on_frame(
        StartPeriod(period=period, kind="task", duration_s=duration_s, level=level), t0
    )
    return frames + game.step(t0 + duration_s + 10.0)


def _catch_rate(frames) -> float:
    caught = sum(isinstance(f, BallCaught) for f in frames)
    missed = sum(isinstance(f, BallMissed) for f in frames)
    return caught / (caught + missed)


def test_levels_get_faster_smaller_wider_and_more_frequent() -> None:
    specs = [level_spec(lv) for lv in range(1, 8)]
    for a, b in itertools.pairwise(specs):
        assert b.speed_m_s > a.speed_m_s
        assert b.radius_m < a.radius_m
        assert b.half_range_m > a.half_range_m
        assert b.interval_s < a.interval_s
    # the game's 7 levels span the simulated robot's 1..10
    assert specs[0].speed_m_s == pytest.approx(0.15)
    assert specs[-1].speed_m_s == pytest.approx(0.60)
    assert level_spec(99).level == 7 and level_spec(-3).level == 1


def test_frames_are_well_formed_and_consistent() -> None:
    game = SimGame(seed=1, params=_player(skill=4.0))
    frames = _task(game, 4, 120.0)
    for f in frames:
        encode(f)  # valid protocol frames
    times = [f.t for f in frames if hasattr(f, "t")]
    assert times == sorted(times)
    spawned = [f for f in frames if isinstance(f, BallSpawned)]
    assert len(spawned) > 20
    spec = level_spec(4)
    for s in spawned:
        assert abs(s.x) <= spec.half_range_m and s.speed == spec.speed_m_s and s.level == 4
    # every ball resolves once: missed, or caught and then placed
    for s in spawned:
        mine = [f for f in frames if getattr(f, "ball", None) == s.ball]
        kinds = [type(f).__name__ for f in mine]
        assert kinds in (["BallSpawned", "BallMissed"],
                         ["BallSpawned", "BallCaught", "BallPlaced"])  # fmt: skip
    for p in (f for f in frames if isinstance(f, BallPlaced)):
        assert (p.error_m < 0.06) == p.success
    # no ball after the period's duration
    assert max(s.t for s in spawned) < 120.0


def test_catches_fall_with_level() -> None:
    params = _player(skill=4.0, fatigue_rate_per_min=0.0)
    rates = [_catch_rate(_task(SimGame(seed=2, params=params), lv, 600.0)) for lv in range(1, 8)]
    for a, b in itertools.pairwise(rates):
        assert b <= a + 0.05
    assert rates[0] > 0.9 and rates[-1] < 0.3


def test_fatigue_lowers_performance_over_a_long_period() -> None:
    early: list = []
    late: list = []
    for seed in (0, 1):
        params = _player(skill=4.5, impairment=0.0, fatigue_rate_per_min=0.1)
        game = SimGame(seed=seed, params=params)
        frames = _task(game, 4, 1800.0)
        assert game.subject.state.fatigue > 0.4
        resolved = [f for f in frames if isinstance(f, BallCaught | BallMissed)]
        early += resolved[:60]
        late += resolved[-60:]
    assert _catch_rate(early) > _catch_rate(late) + 0.1


def _answers(skill: float, level: int, seeds=range(6)) -> list[str]:
    out: list[str] = []
    for seed in seeds:
        game = SimGame(seed=seed, params=_player(skill=skill))
        t = 0.0
        for period in range(3):
            game.on_frame(StartPeriod(period=period, kind="task", duration_s=90, level=level), t)
            t += 90.0
            game.step(t)
            game.on_frame(EndPeriod(period=period), t)
            frames = game.on_frame(AskPreference(period=period), t) + game.step(t + 2.5)
            answers = [f for f in frames if isinstance(f, Answer)]
            assert len(answers) == 1 and answers[0].period == period
            out.append(answers[0].answer)
            t += 5.0
    return out


def test_answers_follow_challenge() -> None:
    over = _answers(skill=2.0, level=7)
    under = _answers(skill=6.5, level=1)
    assert over.count("easier") >= 0.7 * len(over)
    assert under.count("harder") >= 0.7 * len(under)


def test_answer_comes_after_the_delay() -> None:
    game = SimGame(seed=4)
    assert game.on_frame(AskPreference(period=0), 10.0) == []
    assert game.step(11.9) == []
    assert [type(f) for f in game.step(12.1)] == [Answer]


def test_no_balls_outside_task_periods() -> None:
    game = SimGame(seed=5, params=_player(skill=4.0))
    assert game.step(60.0) == []  # before any period
    frames = game.on_frame(StartPeriod(period=0, kind="rest", duration_s=60, level=4), 60.0)
    frames += game.step(120.0)
    assert frames == [] and game.subject.resting
    frames = game.on_frame(StartPeriod(period=1, kind="task", duration_s=60, level=4), 120.0)
    frames += game.step(150.0)
    assert any(isinstance(f, BallSpawned) for f in frames) and not game.subject.resting
    frames = game.on_frame(EndPeriod(period=1), 150.0) + game.step(155.0)  # the last ball ends
    assert not any(isinstance(f, BallSpawned) for f in frames)
    frames = game.on_frame(StartPeriod(period=2, kind="rest", duration_s=60, level=4), 155.0)
    assert game.step(215.0) == [] and game.subject.resting


def test_difficulty_assistance_and_end_session() -> None:
    game = SimGame(seed=6, params=_player(skill=3.0))
    game.on_frame(SetDifficulty(level=6), 0.0)
    assert game.level == 6 and game.subject.difficulty == 6
    game.on_frame(SetDifficulty(level=42), 0.0)  # clipped, logged
    assert game.level == 7
    p = game.p_catch
    game.on_frame(SetAssistance(mode="haptic_guidance", enabled=True, params={"k": 1.0}), 0.0)
    assert game.assistance["haptic_guidance"] == (True, {"k": 1.0})
    assert game.p_catch > p
    game.on_frame(SetAssistance(mode="haptic_guidance", enabled=False), 0.0)
    assert game.p_catch == pytest.approx(p)
    game.on_frame(StartPeriod(period=0, kind="task", duration_s=0, level=3), 1.0)
    assert game.step(30.0)
    game.on_frame(EndSession(reason="done"), 30.0)
    assert game.ended and game.end_reason == "done" and game.step(100.0) == []


def test_seeded_and_reproducible() -> None:
    a = _task(SimGame(seed=7), 4, 200.0)
    b = _task(SimGame(seed=7), 4, 200.0)
    assert a == b
    assert SimGame(seed=7).latent().subject == SimGame(seed=7).latent().subject
