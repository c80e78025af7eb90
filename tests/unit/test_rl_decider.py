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
    settings = RlSettings().env()  # the preference task: calibrate, answer_weight 1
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
