"""The shadow subject (``services/sim_game/shadow.py``): a virtual subject whose challenge
follows a person's results in the game, read through the subject model's own curves."""

from __future__ import annotations

import math
from itertools import pairwise

import msgspec
import pytest

from common import messages as m
from common.sim.family import sample_person
from services.sim_game.service import SimGameSettings
from services.sim_game.shadow import X_MAX, X_MIN, ShadowSubject

LEVELS = (1, 7)
UNIT = (LEVELS[1] - LEVELS[0]) / 9


def _shadow(seed: int = 0, noise: float = 0.0) -> ShadowSubject:
    params = sample_person("reference", "healthy", seed, levels=LEVELS)
    return ShadowSubject(params, LEVELS, noise=noise)


def _start(sh: ShadowSubject, period: int, kind: str, level: int) -> None:
    sh.on_event(m.PeriodStart(period=period, kind=kind, difficulty=level, duration_s=60.0,
                              level_min=LEVELS[0], level_max=LEVELS[1]))  # fmt: skip


class Player:
    """Plays balls into a shadow at a fixed pace, the outcome of each given."""

    def __init__(self, sh: ShadowSubject, t: float = 0.0) -> None:
        self.sh, self.t, self.ball = sh, t, 0

    def ball_(self, caught: bool, placed: bool | None = True, every_s: float = 3.0) -> None:
        """One ball; ``placed`` None: caught but no Place (the person dropped it off-table)."""
        sh, b = self.sh, self.ball
        self.t += every_s
        sh.step(self.t)
        sh.on_event(m.Spawn(ball=b, period=sh.period, difficulty=sh.level))
        if caught:
            sh.on_event(m.Catch(ball=b, period=sh.period))
            if placed is not None:
                sh.on_event(m.Place(ball=b, period=sh.period, success=placed))
        else:
            sh.on_event(m.Miss(ball=b, period=sh.period))
        self.ball += 1

    def play(self, outcomes: str) -> list[float]:
        """``outcomes``: c caught and placed, p caught not placed, m missed; the challenge
        (reference levels) after each."""
        out = []
        for o in outcomes:
            self.ball_(o != "m", o == "c")
            out.append(self.sh.challenge / UNIT)
        return out


def test_misses_raise_the_challenge_and_catches_lower_it_within_the_bounds() -> None:
    sh = _shadow()
    _start(sh, 1, "task", 4)
    assert sh.challenge == 0.0  # the prior: the starting level suits them
    p = Player(sh)
    up = p.play("m" * 40)
    assert all(b > a for a, b in pairwise(up[:12]))  # each miss raises it
    assert 1.5 < up[5] < 2.5  # six misses: well above the band (|x| <= 1)
    assert max(up) == pytest.approx(X_MAX)  # and no further: bounded
    down = p.play("c" * 200)
    assert all(b < a for a, b in pairwise(down[:20]))
    assert down[2] < 2.0  # a few catches bring a struggling estimate down at once
    assert down[15] < 0.0
    assert min(down) == pytest.approx(X_MIN)  # bounded below too
    # a failed place after a catch is evidence too, of a smaller kind
    before = sh.challenge
    p.play("p")
    assert sh.challenge >= before


def test_the_estimate_inverts_the_models_own_catch_curve() -> None:
    """At a fixed level, catching half the balls (no places) settles the challenge where
    the subject model's own p_catch is one half: the curve inverted at the person's rate."""
    sh = _shadow()
    _start(sh, 1, "task", 5)
    p = Player(sh)
    for _ in range(40):
        p.ball_(True, placed=None)
        p.ball_(False)
    xs = []
    for _ in range(100):
        for caught in (True, False):
            p.ball_(caught, placed=None)
            xs.append(sh.challenge / UNIT)
    # the challenge at which the shadow's own subject catches half its balls
    a = sh._predict(5, -100.0, "catch")  # the amplitude A (the curve's top)
    x_star = 1.5 - 0.8 * math.log(0.5 / a / (1.0 - 0.5 / a))
    assert sum(xs) / len(xs) == pytest.approx(x_star, abs=0.15)
    assert sh.latent().p_catch == pytest.approx(0.5, abs=0.15)  # the subject agrees


def test_the_curve_read_is_the_subjects_p_catch() -> None:
    sh = _shadow()
    _start(sh, 1, "task", 3)
    Player(sh).play("mmm")
    sh.step(200.0)
    latent = sh.latent()
    assert latent.challenge == pytest.approx(sh.challenge)
    assert sh._predict(3, sh.challenge, "catch") == pytest.approx(latent.p_catch)
    assert sh._predict(3, sh.challenge, "place") == pytest.approx(latent.p_place)


def test_a_struggling_person_raises_the_physiology_an_easy_game_settles_it_rests_rest() -> None:
    """Heart rate, skin conductance and breathing: up when the person misses everything,
    settled when they catch everything, back to rest in a rest."""
    hard, easy = _shadow(), _shadow()
    for sh in (hard, easy):
        _start(sh, 0, "rest", 4)
        sh.step(60.0)
    rest = hard.latent()
    for sh, outcomes in ((hard, "m"), (easy, "c")):
        _start(sh, 1, "task", 4)
        Player(sh, 60.0).play(outcomes * 40)  # 120 s
    lh, le = hard.latent(), easy.latent()
    assert lh.heart_rate_bpm > le.heart_rate_bpm + 12.0, (lh.heart_rate_bpm, le.heart_rate_bpm)
    assert le.heart_rate_bpm < rest.heart_rate_bpm + 4.0
    assert lh.scl_us > 1.3 * le.scl_us and lh.resp_rate_bpm > le.resp_rate_bpm + 3.0
    assert lh.arousal > 0.5 > 0.3 > le.arousal
    # a rest: no play, the estimate kept, the physiology back near rest within minutes
    hard.on_event(m.PeriodEnd(period=1, kind="task", difficulty=4))
    _start(hard, 2, "rest", 4)
    x = hard.challenge
    hard.step(hard.t + 180.0)
    lr = hard.latent()
    assert hard.challenge == x and not hard.in_task
    assert lr.effort < 0.05 and abs(lr.heart_rate_bpm - rest.heart_rate_bpm) < 4.0


def test_an_easier_level_settles_it_at_once_and_levels_are_clipped() -> None:
    sh = _shadow()
    _start(sh, 1, "task", 6)
    Player(sh).play("m" * 8)
    x6 = sh.challenge
    sh.on_event(m.DifficultyApplied(period=1, level=3, previous=6, source="ada"))
    assert sh.level == 3 and sh.challenge == pytest.approx(x6 - 3.0)  # same person, easier
    sh.on_event(m.DifficultyApplied(period=1, level=99, previous=3, source="ada"))
    assert sh.level == LEVELS[1]


def test_the_same_events_give_the_same_subject_and_a_new_session_starts_again() -> None:
    def run(seed: int) -> list[m.SubjectLatent]:
        sh = _shadow(seed, noise=1.0)
        _start(sh, 0, "rest", 4)
        sh.step(10.0)
        _start(sh, 1, "task", 4)
        p, out = Player(sh, 10.0), []
        for o in "mcmmcpcm":
            p.play(o)
            out.append(sh.latent())
        return out

    assert run(3) == run(3)
    assert [x.heart_rate_bpm for x in run(3)] != [x.heart_rate_bpm for x in run(4)]
    sh = _shadow()
    _start(sh, 1, "task", 4)
    Player(sh).play("mmmm")
    _start(sh, 0, "rest", 4)  # a period already seen: another session, another person
    assert sh.estimate is None and sh.challenge == 0.0 and not sh.in_task


def test_a_shadow_joining_late_and_odd_events() -> None:
    """A Spawn of a period it never saw start joins it as a task; outcomes of unknown or
    already resolved balls change nothing (counted)."""
    sh = _shadow()
    sh.on_event(m.Spawn(ball=7, period=2, difficulty=5))
    assert sh.in_task and sh.period == 2 and sh.level == 5
    sh.on_event(m.Miss(ball=7, period=2))
    x = sh.challenge
    for ev in (m.Miss(ball=7, period=2), m.Catch(ball=8, period=2),
               m.Place(ball=9, period=2, success=True)):  # fmt: skip
        sh.on_event(ev)
    assert sh.challenge == x and sh.counts["ignored"] == 3
    sh.on_event(m.PeriodEnd(period=2, kind="task", difficulty=5))
    sh.on_event(m.Catch(ball=7, period=2))  # late, for a missed ball
    assert not sh.in_task and sh.challenge == x
    for n in range(1000):  # a flood of spawns never resolved: bounded memory
        sh.on_event(m.Spawn(ball=100 + n, period=2, difficulty=5))
    assert len(sh._balls) <= 256


def test_the_shadow_mode_settings() -> None:
    s = msgspec.convert({"mode": "shadow"}, SimGameSettings)
    assert s.mode == "shadow"
    with pytest.raises(msgspec.ValidationError, match="gait"):
        msgspec.convert({"mode": "shadow", "game": "gait"}, SimGameSettings)
