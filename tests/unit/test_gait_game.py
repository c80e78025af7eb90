"""The gait game (pure): the path on the walker's latents, its frames, performance and answers."""

from __future__ import annotations

import itertools
import math
from typing import Any

import msgspec
import numpy as np
import pytest

from common.gait_levels import GAIT_LEVELS
from common.game_protocol import (
    Answer,
    AskPreference,
    BallCaught,
    BallMissed,
    BallPlaced,
    BallSpawned,
    EndPeriod,
    EndSession,
    SetDifficulty,
    StartPeriod,
    Welcome,
    decode_game,
    encode,
)
from common.messages import SubjectLatent
from common.sim.subject import answer_distribution
from common.sim.walker import VirtualWalker, WalkerParams
from services.sim_game.gait_game import (
    GAIT_GAME_NAME,
    GAIT_TASKS,
    GaitGame,
    gait_task,
    p_clear,
    p_reach,
)
from services.sim_game.service import SimGameSettings

LONG = 1e9  # a stale_s that never runs out: one latent drives a whole test


def _latent(
    challenge: float = 0.0,
    speed_kmh: float = 2.0,
    *,
    effort: float = 0.5,
    fatigue: float = 0.0,
    impairment: float = 0.0,
    recent: float | None = None,
    noise: float = 0.08,
) -> SubjectLatent:
    """A walker's latent as the gait service publishes it (only what the game reads varies)."""
    return SubjectLatent(
        subject="w", population="healthy", difficulty=speed_kmh, skill=4.5,
        challenge=challenge, arousal=0.3, valence=0.0, effort=effort, fatigue=fatigue,
        p_catch=math.nan, p_place=math.nan, heart_rate_bpm=80.0, hrv_scale=1.0,
        lf_hf_ratio=1.5, scl_us=6.0, scr_rate_per_min=2.0, scr_amplitude_us=0.15,
        resp_rate_bpm=15.0, resp_depth=1.0, skin_temp_c=33.0, impairment=impairment,
        band=1.0, model="walker", answer_noise=noise,
        recent_challenge=challenge if recent is None else recent,
    )  # fmt: skip


def _task(game: GaitGame, t0: float, duration_s: float, level: int = 4, period: int = 1):
    return game.on_frame(StartPeriod(period=period, kind="task", duration_s=duration_s,
                                     level=level), t0)  # fmt: skip


def _walk(game: GaitGame, latent: SubjectLatent, t0: float, t1: float, dt: float = 0.1):
    """Feed ``latent`` every ``dt`` (the gait service's 10 Hz) while stepping to ``t1``."""
    out: list[Any] = []
    for t in np.arange(t0, t1, dt):
        out += game.step(float(t))
        game.observe(latent)
    return out + game.step(t1)


def _targets(frames: list[Any]) -> dict[int, list[Any]]:
    by: dict[int, list[Any]] = {}
    for f in frames:
        if hasattr(f, "ball"):
            by.setdefault(f.ball, []).append(f)
    return by


def test_levels_are_the_gait_levels_and_grow() -> None:
    assert [t.level for t in GAIT_TASKS] == [g.level for g in GAIT_LEVELS]
    for a, b in itertools.pairwise(GAIT_TASKS):
        assert b.spacing_m > a.spacing_m and b.lateral_m > a.lateral_m
        assert b.height_m > a.height_m
    # about one target every four steps at each level's belt: 5.0 s at level 1 to 2.8 s
    every = [
        t.spacing_m / (g.speed_kmh / 3.6) for t, g in zip(GAIT_TASKS, GAIT_LEVELS, strict=True)
    ]
    assert every[0] == pytest.approx(5.04, abs=0.01) and every[-1] == pytest.approx(2.76, abs=0.01)
    assert all(a > b for a, b in itertools.pairwise(every))
    assert gait_task(0).level == 1 and gait_task(99).level == 7
    with pytest.raises(ValueError, match=r"within 1\.\.7"):
        GaitGame(levels=(1, 9))


def test_frames_are_protocol_frames_on_the_path() -> None:
    """Every frame survives the wire; a target is spawned, then missed or reached then its
    obstacle placed; offsets alternate; speeds, view-to-reach times and spawn intervals are
    the path's at the belt speed; shortfalls are 0 exactly when cleared."""
    game = GaitGame(seed=3)
    lat = _latent(0.5, speed_kmh=2.4)
    v = 2.4 / 3.6
    game.observe(lat)
    frames = _task(game, 0.0, 120.0, level=3) + _walk(game, lat, 0.0, 130.0)
    frames += game.on_frame(AskPreference(period=1), 130.0) + _walk(game, lat, 130.0, 133.0)
    spec = gait_task(3)
    for f in frames:
        assert decode_game(encode(f)) == f
    times = [f.t for f in frames if hasattr(f, "t")]
    assert times == sorted(times)
    spawned = [f for f in frames if isinstance(f, BallSpawned)]
    assert len(spawned) == pytest.approx(120.0 * v / spec.spacing_m, abs=1.5)
    gaps = np.diff([s.t for s in spawned])
    assert np.allclose(gaps, spec.spacing_m / v, atol=1e-6)
    assert spawned[0].t == pytest.approx(0.5 * spec.spacing_m / v)
    signs = np.sign([s.x for s in spawned])
    assert np.all(signs[1:] == -signs[:-1])  # alternating sides
    for s in spawned:
        assert 0.8 * spec.lateral_m <= abs(s.x) <= 1.2 * spec.lateral_m
        assert s.speed == pytest.approx(v) and s.level == 3
    kinds = set()
    for mine in _targets(frames).values():
        k = tuple(type(f).__name__ for f in mine)
        kinds.add(k)
        assert k in (("BallSpawned", "BallMissed"), ("BallSpawned", "BallCaught", "BallPlaced"))
        if isinstance(mine[1], BallCaught):
            assert mine[1].reaction_time_s == pytest.approx(spec.view_m / v)
            placed = mine[2]
            assert placed.t - mine[1].t == pytest.approx(spec.gap_m / v)
            assert (placed.error_m == 0.0) == placed.success
            assert 0.0 <= placed.error_m <= spec.height_m
    assert len(kinds) == 2  # both fates occur at this challenge
    assert next(f for f in frames if isinstance(f, Answer)).period == 1
    assert game.counts["targets"] == len(spawned) == game.balls


def test_nothing_spawns_outside_a_task_period_or_while_standing() -> None:
    game = GaitGame(seed=1)
    walking, standing = _latent(0.0, 2.0), _latent(0.0, 0.05)
    out = game.on_frame(Welcome(protocol=1, session="s", level=4), 0.0)
    out += _walk(game, walking, 0.0, 30.0)  # walking, no period yet
    out += game.on_frame(StartPeriod(period=0, kind="rest", duration_s=30, level=4), 30.0)
    out += _walk(game, walking, 30.0, 60.0)  # the rest
    out += _task(game, 60.0, 60.0) + _walk(game, standing, 60.0, 90.0)  # standing in the task
    assert out == [] and not game.walking
    # walking again in the same period: targets come; no latent for a while: the path stops
    out = _walk(game, walking, 90.0, 110.0)
    assert any(isinstance(f, BallSpawned) for f in out) and game.walking
    out = game.step(111.0)  # latent of 110 s: the walker is there 2 s more
    out += game.step(140.0)
    assert not game.walking
    assert not [f for f in out if isinstance(f, BallSpawned) and f.t > 112.0 + 1e-9]
    # the period's time runs out at 120 s: nothing after, nor after an end_period
    out = _walk(game, walking, 140.0, 170.0)
    assert not [f for f in out if isinstance(f, BallSpawned)]
    out = _task(game, 170.0, 0.0, period=2) + _walk(game, walking, 170.0, 190.0)
    assert any(isinstance(f, BallSpawned) for f in out)
    out = game.on_frame(EndPeriod(period=2), 190.0) + _walk(game, walking, 190.0, 220.0)
    late = [f for f in out if isinstance(f, BallSpawned)]
    assert late == []  # a target already in view may still be walked to its end
    # a fresh game with no latent at all walks nowhere
    blind = GaitGame(seed=1)
    assert _task(blind, 0.0, 60.0) + blind.step(60.0) == [] and blind.s == 0.0


def _rates(challenge: float, seed: int, duration_s: float = 3000.0) -> tuple[float, float]:
    game = GaitGame(seed=seed, stale_s=LONG)
    game.observe(_latent(challenge, speed_kmh=3.0, effort=0.5))
    frames = _task(game, 0.0, duration_s, level=1) + game.step(duration_s + 10.0)
    c = game.counts
    assert c["targets"] == sum(isinstance(f, BallSpawned) for f in frames) > 1000
    assert c["reached"] == sum(isinstance(f, BallCaught) for f in frames)
    assert c["missed"] == sum(isinstance(f, BallMissed) for f in frames)
    assert c["obstacles"] == sum(isinstance(f, BallPlaced) for f in frames) == c["reached"]
    return c["reached"] / c["targets"], c["cleared"] / max(1, c["obstacles"])


def test_reach_and_clear_fall_with_challenge() -> None:
    """From challenge -2 to +3 both rates fall, each within 4 SE of its probability."""
    reach, clear = [], []
    for x in (-2.0, 0.0, 1.0, 3.0):
        r, c = _rates(x, seed=5)
        reach.append(r)
        clear.append(c)
        p = p_reach(x, 0.0)
        assert abs(r - p) < 4 * math.sqrt(p * (1 - p) / 1700)
    assert all(a > b for a, b in itertools.pairwise(reach)), reach
    assert all(a > b for a, b in itertools.pairwise(clear)), clear
    assert reach[0] > 0.9 and reach[-1] < 0.15
    assert [round(p_reach(x, 0.0), 2) for x in (-2, 0, 1, 3)] == [0.95, 0.79, 0.55, 0.09]


def test_obstacles_need_effort_and_suffer_impairment_and_fatigue() -> None:
    """A walker the robot carries clears fewer obstacles, an impaired or tired one too; yet
    along the walker's own levels (effort rising with challenge) both rates fall."""
    assert p_clear(0.0, 0.0, 0.0, 0.0) < 0.6 * p_clear(0.0, 0.0, 0.0, 0.66)
    assert p_clear(0.0, 0.0, 0.6, 0.5) < p_clear(0.0, 0.0, 0.0, 0.5)
    assert p_clear(0.0, 0.8, 0.0, 0.5) < p_clear(0.0, 0.0, 0.0, 0.5)
    assert p_reach(0.0, 0.8) < p_reach(0.0, 0.0)
    for impairment in (0.0, 0.5, 0.8):
        params = WalkerParams(subject="w", population="p", seed=1, impairment=impairment,
                              fatigue_rate_per_min=0.0)  # fmt: skip
        reach, clear = [], []
        for lv in GAIT_LEVELS:
            walker = VirtualWalker(params, noise=0.0)
            for _ in range(400):  # 40 s: effort's 8 s lag settled
                o = walker.step(0.1, lv.speed_kmh, lv.guidance, lv.bws)
            reach.append(p_reach(o.challenge, o.fatigue))
            clear.append(p_clear(o.challenge, o.fatigue, impairment, o.effort))
        assert all(a > b for a, b in itertools.pairwise(reach)), (impairment, reach)
        assert all(a > b for a, b in itertools.pairwise(clear)), (impairment, clear)


@pytest.mark.parametrize(("recent", "noise"), [(-2.0, 0.08), (0.3, 0.2), (2.5, 0.0)])
def test_answers_follow_the_walkers_answer_distribution(recent: float, noise: float) -> None:
    game = GaitGame(seed=7, answer_delay_s=0.0, stale_s=LONG)
    game.observe(_latent(0.0, recent=recent, noise=noise))
    n = 3000
    answers = [f.answer for k in range(n) for f in game.on_frame(AskPreference(period=k), 1.0)]
    probs = answer_distribution(recent, 1.0, noise)
    for a, p in probs.items():
        share = answers.count(a) / n
        assert abs(share - p) <= 4 * math.sqrt(p * (1 - p) / n) + 1e-9, (a, share, p)
    binary = [
        f.answer
        for k in range(n)
        for f in game.on_frame(AskPreference(period=k, options=["harder", "easier"]), 1.0)
    ]
    assert set(binary) <= {"harder", "easier"}
    p_h = probs["harder"] / (probs["harder"] + probs["easier"])
    assert abs(binary.count("harder") / n - p_h) <= 4 * math.sqrt(p_h * (1 - p_h) / n) + 1e-9
    assert game.counts["answers"] == 2 * n and game.counts["answers_without_latent"] == 0


def test_the_answer_model_is_the_walkers_own() -> None:
    """Given the walker's latent, the game answers with exactly the walker's probabilities."""
    walker = VirtualWalker(WalkerParams.sample("chronic_stroke", seed=4))
    for _ in range(900):
        walker.step(0.1, speed_kmh=2.6, guidance=0.5, bws=0.0)
    game = GaitGame()
    game.observe(walker.latent())
    probs, known = game.answer_probabilities()
    assert known and probs == walker.answer_probabilities()


def test_answers_without_a_latent_are_from_challenge_0_and_counted() -> None:
    game = GaitGame(seed=2, answer_delay_s=1.0)
    out = game.on_frame(AskPreference(period=1), 0.0) + game.step(1.0)
    assert [type(f) for f in out] == [Answer] and game.counts["answers_without_latent"] == 1
    assert game.answer_probabilities() == (answer_distribution(0.0, 1.0, 0.08), False)
    old = msgspec.structs.replace(_latent(3.0), recent_challenge=math.nan, answer_noise=math.nan)
    assert game.observe(old)  # a walker from before the fields still walks the path
    assert game.answer_probabilities() == (answer_distribution(0.0, 1.0, 0.08), False)
    game.on_frame(AskPreference(period=2), 2.0)
    game.step(3.0)
    assert game.counts["answers_without_latent"] == 2 and game.counts["answers"] == 2


def test_a_latent_that_cannot_drive_the_path_is_refused_and_counted() -> None:
    game = GaitGame()
    for bad in (_latent(speed_kmh=math.nan), _latent(speed_kmh=-1.0), _latent(math.inf),
                msgspec.structs.replace(_latent(), effort=math.nan)):  # fmt: skip
        assert not game.observe(bad)
    assert game.latent is None and game.counts["latents_rejected"] == 4
    assert game.observe(_latent()) and game.counts["latents"] == 1


def _session(seed: int) -> list[Any]:
    game = GaitGame(seed=seed)
    x = iter(np.linspace(-2, 3, 2000))
    out = game.on_frame(Welcome(protocol=1, session="s", level=2), 0.0)
    t = 0.0
    for period, level in ((1, 2), (2, 6)):
        out += _task(game, t, 60.0, level=level, period=period)
        for k in range(600):
            t += 0.1
            out += game.step(t)
            game.observe(_latent(float(next(x)), speed_kmh=1.0 + k / 300))
        out += game.on_frame(EndPeriod(period=period), t)
        out += game.on_frame(AskPreference(period=period), t)
        out += game.on_frame(SetDifficulty(level=level + 1, source="protocol"), t)
    return out + game.on_frame(EndSession(reason="done"), t + 5.0) + game.step(t + 99.0)


def test_deterministic_per_seed() -> None:
    a, b, c = _session(11), _session(11), _session(12)
    assert a == b and len(a) > 40
    assert a != c


def test_level_frames_clip_and_hello_names_the_game() -> None:
    game = GaitGame(levels=(2, 6))
    game.on_frame(SetDifficulty(level=9), 0.0)
    assert game.level == 6 and game.spec == gait_task(6)
    game.on_frame(Welcome(protocol=1, session="s", level=1), 0.0)
    assert game.level == 2
    assert game.name == GAIT_GAME_NAME == "mimics-gait-game"


@pytest.mark.parametrize(
    ("settings", "why"),
    [
        ({"game": "gait", "mode": "scripted"}, "plays only against the bridge"),
        ({"game": "gait", "levels": [1, 9], "schedule": [2]}, r"outside the gait levels 1\.\.7"),
        ({"game": "chess"}, r"Invalid enum value .chess. - at `\$.game`"),
    ],
)
def test_settings_refuse_a_gait_game_it_cannot_play(settings: dict[str, Any], why: str) -> None:
    with pytest.raises(msgspec.ValidationError, match=why):
        msgspec.convert(settings, SimGameSettings)
    assert msgspec.convert({"game": "gait"}, SimGameSettings).game == "gait"
