"""Pre-training the difficulty agent on a population (pretrain_agent, mimics rl-train)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from services.rl_agent.agent import LambdaAgent
from services.rl_agent.policies import make_difficulty_agent
from services.rl_agent.pretrain import add_rl_train_arguments, pretrain_agent, rl_train_main
from services.rl_agent.settings import RlSettings


def _settings():  # type: ignore[no-untyped-def]
    return RlSettings(decision_s=120.0, decisions=6).env()


def test_pretraining_is_seeded_and_learns() -> None:
    a, summary = pretrain_agent("chronic_stroke", _settings(), sessions=12, subjects=4, seed=5)
    b, _ = pretrain_agent("chronic_stroke", _settings(), sessions=12, subjects=4, seed=5)
    c, _ = pretrain_agent("chronic_stroke", _settings(), sessions=12, subjects=4, seed=6)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert not np.array_equal(a.weights, c.weights)
    assert not np.array_equal(a.weights, make_difficulty_agent(0, task="preference").weights)
    assert summary["decisions"] == 12 * 6 and summary["task"] == "preference"
    assert 0.0 <= summary["in_band_first"] <= 1.0 and summary["mean_reward_last"] <= 0.0
    with pytest.raises(ValueError, match="subjects"):
        pretrain_agent("healthy", _settings(), subjects=0)


def test_evaluate_loop_prior_is_this_pretraining() -> None:
    """evaluate-loop's rl prior is pretrain_agent with its own seeding."""
    from services.offline.evaluate_loop import POPULATIONS, _pretrained_agent

    prior = _pretrained_agent("healthy", 0, 8, 120.0, 6)
    root = np.random.SeedSequence(0, spawn_key=(POPULATIONS.index("healthy"), 10**6))
    from dataclasses import replace

    again, _ = pretrain_agent(
        "healthy", replace(_settings(), start_level=4), sessions=8, subjects=20, seed=root
    )
    np.testing.assert_array_equal(prior.weights, again.weights)


def test_main_saves_an_agent_the_service_loads(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "agent.npz"
    parser = add_rl_train_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["--population", "subacute", "--out", str(out), "--sessions", "4",
                              "--subjects", "2", "--json"])  # fmt: skip
    assert rl_train_main(args, RlSettings(decisions=6)) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["population"] == "subacute_stroke" and summary["decisions"] == 24
    loaded = LambdaAgent.load(out)
    fresh = make_difficulty_agent(0, task="preference")
    assert loaded.features.n_features == fresh.features.n_features
    bad = parser.parse_args(["--population", "healthy", "--out", str(tmp_path / "no/a.npz"),
                             "--sessions", "1", "--subjects", "1"])  # fmt: skip
    with pytest.raises(ValueError, match="cannot write"):
        rl_train_main(bad)
