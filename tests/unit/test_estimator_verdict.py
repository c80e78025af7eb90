"""The weighted vote's hard and soft votes, and the verdict the service and evaluate-loop take."""

from __future__ import annotations

import math

import numpy as np

from services.state_estimator.fusion import WeightedVote, weighted_decision
from services.state_estimator.kalda import KALDA
from services.state_estimator.lda import LDA
from services.state_estimator.verdict import hold_or_step, verdict


def _data(n: int = 120, p: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.where(rng.random(n) < 0.5, "harder", "easier")
    X = rng.normal(size=(n, p)) + np.where(y == "harder", 1.0, -1.0)[:, None] * [1, 0.5, 0.2, 0]
    return X, y


def test_hard_and_soft_votes_from_each_classifier() -> None:
    X, y = _data()
    model = WeightedVote(KALDA).fit(X, y)
    x = X[3]
    own = np.array([e.decision_function(x[None, i : i + 1])[0] for i, e in
                    enumerate(model.estimators_)])  # fmt: skip
    vote = weighted_decision(model, x)
    np.testing.assert_allclose(vote.votes, np.sign(own) * model.weights_)
    assert vote.decision == float(model.decision_function(x[None, :])[0])
    assert math.isclose(vote.soft, float(np.clip(own, -1, 1) @ model.weights_))
    np.testing.assert_array_equal(model.soft_votes(x[None, :])[0], np.clip(own, -1, 1))
    # an invalid variable does not vote, in either sum
    valid = np.array([True, False, True, True])
    part = weighted_decision(model, x, valid)
    assert part.votes[1] == 0.0
    assert math.isclose(part.soft, float((np.clip(own, -1, 1) * model.weights_)[valid].sum()))


def test_verdict_applies_the_hold_rule() -> None:
    X, y = _data(seed=1)
    vote_model = WeightedVote(KALDA).fit(X, y)
    total = float(vote_model.weights_.sum())
    for x in X[:30]:
        v = verdict(vote_model, x)
        assert v.delta == hold_or_step(v.decision, total, soft=v.soft)
        assert v.confidence == min(1.0, abs(v.soft) / total)
    multi = LDA().fit(X, y)
    v = verdict(multi, X[0])
    assert v.votes.size == 0 and math.isnan(v.soft) and math.isnan(v.confidence)
    assert v.delta == (1 if v.decision > 0 else -1)  # a multivariate model always steps
    # a clearly easy row steps up, a row between the classes holds
    far = verdict(vote_model, np.array([4.0, 4.0, 4.0, 0.0]))
    near = verdict(vote_model, np.zeros(4))
    assert far.delta == 1 and near.delta == 0
