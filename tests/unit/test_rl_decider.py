"""Decider: one period's state and answer -> calibrate, observe, reward, learn, move."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.rl_agent.decider import Decider
from services.rl_agent.env import reward_from
from services.rl_agent.policies import make_difficulty_agent
from services.rl_agent.settings import RlSettings

NAMES = ("difficulty", "caught_placed_pct", "d_scl_mean_us")


def _decider(learning: bool = True) -> Decider:
    settings = RlSettings(task="preference").env()  # calibrate, answer_weight 1
    agent = make_difficulty_agent(2, task="preference")
    agent.learning = learning
    return Decider(agent, settings)


def test_moves_rewards_and_calibration() -> None:
    d = _decider()
    first = d.decide(NAMES, (4.0, 40.0, 0.5), answer="same", t_session_s=0.0)
    assert first is not None and first.new_episode and math.isnan(first.reward)
    assert first.target_before == 0.65 and first.target_after == pytest.approx(0.525)
    second = d.decide(NAMES, (4.0, 70.0, 0.8), answer="harder", t_session_s=120.0)
    assert second is not None and not second.new_episode
    # "harder" at 0.70 with the target at 0.525 < 0.6: unchanged; the reward is on the
    # rescaled performance and the answer
    assert second.target_after == pytest.approx(0.525)
    seen = min(1.0, 0.70 * 0.65 / 0.525)
    assert second.reward == pytest.approx(reward_from(seen, 0.8, 0.0, d.settings, "harder"))
    assert second.action in (0, 1, 2) and d.agent.stats()["updates"] >= 1
    # not observable: nothing changes
    assert d.decide(NAMES, (4.0, math.nan, 0.8), answer="same", t_session_s=240.0) is None
    assert d.target_subject == pytest.approx(0.525)


def test_learning_off_only_acts_and_a_new_session_forgets() -> None:
    d = _decider(learning=False)
    before = d.agent.weights.copy()
    for k in range(3):
        assert d.decide(NAMES, (4.0, 50.0, 0.0), answer="easier", t_session_s=k * 120.0)
    np.testing.assert_array_equal(d.agent.weights, before)
    d.new_session(forget_subject=True)
    assert d.target_subject == 0.65 and not d.in_episode
    d.agent = make_difficulty_agent(3, task="preference")
    move = d.decide(NAMES, (4.0, 50.0, 0.0), answer=None, t_session_s=0.0)
    assert move is not None and move.new_episode  # a replaced agent starts an episode


BINARY = ("harder", "easier")


def _band_decider(seed: int = 4) -> Decider:
    settings = RlSettings(task="band").env()
    assert settings.feedback == "band" and settings.max_step == 2
    return Decider(make_difficulty_agent(seed, task="band"), settings)


def test_band_decisions_read_the_estimators_verdict_by_name() -> None:
    """``strength`` in the compact state (the estimator's soft vote per unit weight) goes
    into the agent's estimate with the answer, as :class:`BandFeedback` reads it; NaN,
    absent or outside [-1, 1]: none."""
    from services.rl_agent.env import BandFeedback

    d = _band_decider()
    replay = BandFeedback(d.settings)
    names = (*NAMES, "strength")
    for k, (level, answer, strength) in enumerate(((3, "harder", 0.45), (5, "easier", -0.2))):
        move = d.decide(names, (level, 50.0, 0.0, strength), answer=answer,
                        t_session_s=120.0 * k, options=BINARY)  # fmt: skip
        replay.observe(level, answer, BINARY, None, strength)
        assert move is not None and move.band_mean == pytest.approx(replay.estimate.mean_)
    assert d.feedback.estimate.verdicts_ == 2
    d.decide(names, (4, 50.0, 0.0, math.nan), answer="harder", t_session_s=240.0, options=BINARY)
    d.decide(NAMES, (4, 50.0, 0.0), answer="harder", t_session_s=360.0, options=BINARY)
    # a value no vote per unit weight can have (a hostile or broken sender): not read
    d.decide(names, (4, 50.0, 0.0, 7.0), answer="harder", t_session_s=480.0, options=BINARY)
    assert d.feedback.estimate.verdicts_ == 2 and d.feedback.periods == 5


def test_band_decisions_feed_the_answer_into_the_estimate() -> None:
    """Each period's answer (with its options) updates the agent's own band estimate; the
    reward is 2 P(in band) - 1 at the level just played, after that answer; the move is
    sized by the estimate; a state that cannot be observed changes nothing."""
    from services.rl_agent.env import BandFeedback

    d = _band_decider()
    replay = BandFeedback(d.settings)
    played = [(2, "harder"), (4, "harder"), (6, "easier"), (5, "easier"), (5, "harder")]
    for k, (level, answer) in enumerate(played):
        # only the level is read: the performance and the SCL may be missing
        move = d.decide(NAMES, (level, math.nan, math.nan), answer=answer,
                        t_session_s=120.0 * k, options=BINARY)  # fmt: skip
        replay.observe(level, answer, BINARY)
        assert move is not None and move.new_episode == (k == 0)
        assert move.band_mean == pytest.approx(replay.estimate.mean_)
        if k:
            assert move.reward == pytest.approx(2 * replay.estimate.p_in_band(level) - 1)
        assert move.level == replay.next_level(level, move.action)
        assert abs(move.level - level) <= 2 and 1 <= move.level <= 7
        assert math.isnan(move.target_after)  # no performance target in this task
    assert 4.5 < d.feedback.estimate.mean_ < 6.0 and d.agent.stats()["updates"] == 4
    before = d.feedback.estimate.post.copy()
    bad = [
        ((9.0, 50.0, 0.0), "harder", BINARY),  # outside the levels
        ((math.nan, 50.0, 0.0), "harder", BINARY),
        ((5.0, 50.0, 0.0), "same", BINARY),  # not offered
    ]
    for values, answer, options in bad:
        assert d.decide(NAMES, values, answer=answer, t_session_s=600.0, options=options) is None
    assert not d.observable(NAMES, (9.0, 50.0, 0.0)) and d.observable(["difficulty"], [3.0])
    np.testing.assert_array_equal(d.feedback.estimate.post, before)
    assert d.feedback.periods == len(played)
    # ternary: "same" is an answer too; None (no answer) only blurs the estimate
    move = d.decide(NAMES, (5.0, 50.0, 0.0), answer="same", t_session_s=600.0)
    assert move is not None and d.feedback.estimate.answers_ == len(played) + 1
    assert d.decide(NAMES, (5.0, 50.0, 0.0), answer=None, t_session_s=720.0) is not None
    assert d.feedback.estimate.answers_ == len(played) + 1
    # a new session: a new person, a flat estimate, a new episode
    d.new_session()
    assert d.feedback.periods == 0 and d.feedback.estimate.sd_ == pytest.approx(d.feedback.sd0)
    move = d.decide(NAMES, (3.0, 50.0, 0.0), answer="easier", t_session_s=0.0, options=BINARY)
    assert move is not None and move.new_episode and math.isnan(move.reward)


def test_band_estimate_follows_the_sessions_levels() -> None:
    """Other levels are another grid: the estimate starts again; another period length only
    rescales the time input."""
    from dataclasses import replace

    d = _band_decider()
    d.decide(NAMES, (4.0, 50.0, 0.0), answer="harder", t_session_s=0.0, options=BINARY)
    fb = d.feedback
    d.settings = replace(d.settings, interval_s=60.0)
    assert d.feedback is fb and fb.periods == 1 and fb.settings.interval_s == 60.0
    d.settings = replace(d.settings, levels=(2, 9))
    assert d.feedback is not fb and d.feedback.periods == 0
    move = d.decide(NAMES, (9.0, 50.0, 0.0), answer="easier", t_session_s=0.0, options=BINARY)
    assert move is not None and 7 <= move.level <= 9


def test_band_decisions_read_the_balls_when_the_state_has_them() -> None:
    """With ``balls`` and the percentages in the state (the estimator's compact state),
    the period's counts are a reading of the agent's band estimate, as in DifficultyEnv;
    inconsistent counts are no evidence rather than wrong evidence."""
    from services.rl_agent.env import BandFeedback

    names = ("difficulty", "caught_placed_pct", "d_scl_mean_us", "balls", "caught_pct")
    d = _band_decider()
    replay = BandFeedback(d.settings)
    move = d.decide(names, (4.0, 50.0, 0.0, 32.0, 75.0), answer="harder",
                    t_session_s=0.0, options=BINARY)  # fmt: skip
    replay.observe(4, "harder", BINARY, (32, 24, 16))
    assert move is not None and d.feedback.estimate.performances_ == 1
    assert move.band_mean == pytest.approx(replay.estimate.mean_)
    move = d.decide(names, (4.0, 90.0, 0.0, 32.0, 75.0), answer="harder",
                    t_session_s=120.0, options=BINARY)  # fmt: skip
    assert move is not None and d.feedback.estimate.performances_ == 1  # placed > caught


def test_online_learning_is_the_tasks_unless_set() -> None:
    """band acts on its prior (its person-specific part is the band estimate); the tasks
    that calibrate or read a scale learn online; an explicit setting wins."""
    assert RlSettings().task == "band" and not RlSettings().learns
    assert RlSettings(task="preference").learns and RlSettings(task="performance").learns
    assert RlSettings(task="band", learning=True).learns
    assert not RlSettings(task="preference", learning=False).learns
