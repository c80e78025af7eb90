"""Pre-training the difficulty agent on a population (pretrain_agent, mimics rl-train):
seeded, drawn from a family of simulated people, and it learns."""

from __future__ import annotations

import argparse
import copy
import json
from dataclasses import replace

import numpy as np
import pytest

from common.sim.family import HELD_OUT_MODELS, TRAINING_MODELS, sample_person
from services.rl_agent.agent import LambdaAgent
from services.rl_agent.env import DifficultyEnv, EnvSettings
from services.rl_agent.policies import make_difficulty_agent
from services.rl_agent.pretrain import add_rl_train_arguments, pretrain_agent, rl_train_main
from services.rl_agent.settings import RlSettings

BINARY = ("harder", "easier")


def _settings(task: str = "band") -> EnvSettings:
    return RlSettings(task=task, decision_s=120.0, decisions=6).env()  # type: ignore[arg-type]


def test_pretraining_is_seeded_and_learns() -> None:
    a, summary = pretrain_agent("chronic_stroke", _settings(), sessions=12, subjects=4, seed=5)
    b, _ = pretrain_agent("chronic_stroke", _settings(), sessions=12, subjects=4, seed=5)
    c, _ = pretrain_agent("chronic_stroke", _settings(), sessions=12, subjects=4, seed=6)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert not np.array_equal(a.weights, c.weights)
    assert not np.array_equal(a.weights, make_difficulty_agent(0, task="band").weights)
    assert summary["decisions"] == 12 * 6 and summary["task"] == "band"
    assert summary["models"] == list(TRAINING_MODELS)
    assert 0.0 <= summary["in_band_first"] <= 1.0 and -1.0 <= summary["mean_reward_last"] <= 1.0
    # the other tasks still pre-train
    _, summary = pretrain_agent("healthy", _settings("preference"), task="preference",
                                sessions=4, subjects=2)  # fmt: skip
    assert summary["task"] == "preference" and summary["mean_reward_last"] <= 0.0
    with pytest.raises(ValueError, match="subjects"):
        pretrain_agent("healthy", _settings(), subjects=0)
    with pytest.raises(ValueError, match="models"):
        pretrain_agent("healthy", _settings(), models=())
    with pytest.raises(ValueError, match="start_levels"):
        pretrain_agent("healthy", _settings(), start_levels=(0,))


def test_the_subjects_come_from_the_family() -> None:
    """Subject i is drawn from models[i % len(models)] with sample_person; another list of
    models is other people, so another prior."""
    settings = replace(_settings(), answer_options=BINARY)
    one, s1 = pretrain_agent("healthy", settings, sessions=6, subjects=3, seed=2,
                             models=("wide_band",))  # fmt: skip
    mixed, _ = pretrain_agent("healthy", settings, sessions=6, subjects=3, seed=2)
    assert s1["models"] == ["wide_band"] and s1["answer_options"] == list(BINARY)
    assert not np.array_equal(one.weights, mixed.weights)
    assert not set(TRAINING_MODELS) & set(HELD_OUT_MODELS)  # the default never sees these


def _greedy_in_band(agent: LambdaAgent, settings: EnvSettings) -> float:
    """The share of periods 3-6 in band, greedy and not learning, for ten new people of
    the training models (seeds disjoint from pre-training's) from levels 2 and 6."""
    hits = []
    for i in range(10):
        person = sample_person(TRAINING_MODELS[i % 5], "chronic_stroke", 900 + i, levels=(1, 7))
        for start in (2, 6):
            env = DifficultyEnv(person, settings)
            obs, _ = env.reset(seed=10 * i + start, options={"start_level": start})
            a = copy.deepcopy(agent)
            a.learning = False
            for k in range(6):
                obs, _, _, _, info = env.step(a.act(obs, greedy=True))
                if k >= 2:
                    hits.append(env.subject.in_band(info["challenge"]))
    return float(np.mean(hits))


def test_pretraining_on_the_family_with_binary_answers_learns() -> None:
    """On the study's binary answers the band task's prior holds more periods in band than
    an untrained agent, and the in-band share rises during pre-training (seeded)."""
    settings = replace(_settings(), answer_options=BINARY)
    agent, summary = pretrain_agent("chronic_stroke", settings, sessions=120, subjects=10,
                                    seed=0, start_levels=(2, 4, 6))  # fmt: skip
    # measured: 0.40 in the first fifth of the sessions -> 0.49 in the last
    assert summary["in_band_last"] >= summary["in_band_first"] + 0.06, summary
    trained = _greedy_in_band(agent, settings)
    untrained = _greedy_in_band(make_difficulty_agent(0, task="band"), settings)
    # measured: 0.49 against 0.31 (an untrained agent's greedy ties fall at random)
    assert trained >= untrained + 0.1, (trained, untrained)


def test_evaluate_loop_prior_is_this_pretraining() -> None:
    """evaluate-loop's rl prior is pretrain_agent with its own seeding, on the family's
    training models, from levels 2, 4 and 6, asked as the evaluation asks."""
    from services.offline.evaluate_loop import POPULATIONS, RL_TASK, _pretrained_agent

    prior = _pretrained_agent("healthy", 0, 8, 120.0, 6, "binary")
    root = np.random.SeedSequence(0, spawn_key=(POPULATIONS.index("healthy"), 10**6))
    settings = replace(_settings(RL_TASK), answer_options=BINARY)
    again, _ = pretrain_agent("healthy", settings, task=RL_TASK, sessions=8,
                              subjects=20, seed=root, models=TRAINING_MODELS,
                              start_levels=(2, 4, 6))  # fmt: skip
    np.testing.assert_array_equal(prior.weights, again.weights)
    assert not np.array_equal(prior.weights, _pretrained_agent("healthy", 0, 8, 120.0, 6).weights)


def test_main_saves_an_agent_the_service_loads(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "agent.npz"
    parser = add_rl_train_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["--population", "subacute", "--out", str(out), "--sessions", "4",
                              "--subjects", "2", "--json", "--answers", "binary", "--models",
                              "reference,wide_band", "--start-levels", "2,6"])  # fmt: skip
    assert rl_train_main(args, RlSettings(task="band", decisions=6)) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["population"] == "subacute_stroke" and summary["decisions"] == 24
    assert summary["models"] == ["reference", "wide_band"] and summary["task"] == "band"
    assert summary["answer_options"] == list(BINARY)
    loaded = LambdaAgent.load(out)
    fresh = make_difficulty_agent(0, task="band")
    assert loaded.features.n_features == fresh.features.n_features
    # defaults: the training models, ternary answers
    args = parser.parse_args(["--population", "healthy", "--out", str(out), "--sessions", "1",
                              "--subjects", "1", "--json"])  # fmt: skip
    assert args.models is None and args.answers == "ternary" and args.start_levels is None
    assert rl_train_main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["models"] == list(TRAINING_MODELS)
    assert summary["answer_options"] == ["harder", "same", "easier"]
    assert parser.parse_args(["--population", "healthy", "--out", "x", "--models",
                              "training"]).models == TRAINING_MODELS  # fmt: skip
    with pytest.raises(SystemExit):
        parser.parse_args(["--population", "healthy", "--out", "x", "--models", "nobody"])
    bad = parser.parse_args(["--population", "healthy", "--out", str(tmp_path / "no/a.npz"),
                             "--sessions", "1", "--subjects", "1"])  # fmt: skip
    with pytest.raises(ValueError, match="cannot write"):
        rl_train_main(bad)
