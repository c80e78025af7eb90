"""Weighted vote of univariate classifiers, one per variable. Pure numpy.

Definitions
-----------
Voters
    For each column ``i`` of ``X`` one binary classifier ``Cᵢ`` (from
    ``factory()``, the chosen method) is fitted on that column alone. Its vote
    is ``+1`` when it predicts ``classes_[1]`` (its decision > 0), else ``−1``. A
    variable its classifier cannot be fitted on (no spread) gets an :class:`Abstain`
    voter: decision 0, weight 0.
Weights
    ``kᵢ = max(0, 2·accᵢ − 1)`` with ``accᵢ`` the training accuracy of ``Cᵢ``
    (re-substitution on the training set): 100 % → 1, 75 % → 0.5, ≤ 50 % → 0
    (a variable no better than chance does not vote).
Decision
    ``D = Σ kᵢ Cᵢ``; ``D > 0`` predicts ``classes_[1]``. ``D = 0`` (all weights
    0, or the votes cancel exactly) is *undecided*: ``decision_function``
    returns 0 and ``predict`` gives ``classes_[0]``, as every classifier here
    does for a zero decision.
``partial_fit``
    Present only when the base classifier has it; it forwards each sample's
    column ``i`` to ``Cᵢ``, when that value is finite: each voter learns from its
    own variable, so a period with a family missing (no robot: no haptic
    variables) still teaches the voters it has. The weights stay those of
    training: re-estimating an accuracy online would need the very labels whose
    scarcity is the reason to adapt, and a weight moving with the latest samples
    would amplify their noise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from services.state_estimator.multiclass import available_if_base_partial_fit
from services.state_estimator.shrinkage import check_binary_classes, check_X, encode_binary

__all__ = ["Abstain", "Vote", "WeightedVote", "weighted_decision"]


class Abstain:
    """The voter of a variable its classifier cannot be fitted on (no spread in a class,
    e.g. a feature a person's z-scoring made 0 for everyone): decision 0, weight 0, and it
    learns nothing online, so the vote goes on without it instead of failing."""

    def fit(self, X: np.ndarray, y: np.ndarray) -> Abstain:
        self.classes_ = np.unique(np.asarray(y))
        return self

    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> Abstain:
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        return np.zeros(len(X))

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.full(len(X), self.classes_[0])


class WeightedVote:
    """One univariate classifier per variable, votes weighted by ``max(0, 2·acc − 1)``;
    fitted ``classes_``, ``estimators_`` (one per column), ``accuracies_``, ``weights_``."""

    def __init__(self, factory: Callable[[], Any]) -> None:
        self.factory = factory

    def _base_factory(self) -> Any:
        return self.factory()

    def fit(self, X: np.ndarray, y: np.ndarray) -> WeightedVote:
        X = check_X(X)
        classes = check_binary_classes(y, len(X))
        y = np.asarray(y)
        estimators, acc = [], []
        for i in range(X.shape[1]):
            col = X[:, i : i + 1]
            try:
                est = self.factory().fit(col, y)
            except ValueError:  # a degenerate variable (no spread): it does not vote
                estimators.append(Abstain().fit(col, y))
                acc.append(0.5)
                continue
            estimators.append(est)
            acc.append(float(np.mean(est.predict(col) == y)))
        self.classes_ = classes
        self.estimators_ = estimators
        self.accuracies_ = np.array(acc)
        self.weights_ = np.maximum(0.0, 2.0 * self.accuracies_ - 1.0)
        self.n_features_in_ = X.shape[1]
        return self

    @available_if_base_partial_fit
    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> WeightedVote:
        """Forward column i of each sample to classifier i where it is finite (NaN: that
        voter does not learn from that sample); the weights do not change.

        ``voter_updates_`` counts, per voter, the samples it has learnt from.
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(
                f"X must be (n_samples, {self.n_features_in_}), got shape {X.shape}"
            )
        if np.isinf(X).any():
            raise ValueError("X contains Inf; missing values are NaN")
        y = np.asarray(y)
        encode_binary(y, self.classes_, len(X))  # rejects unknown labels before any update
        ok = np.isfinite(X)
        if not hasattr(self, "voter_updates_"):
            self.voter_updates_ = np.zeros(self.n_features_in_, dtype=np.int64)
        for i, est in enumerate(self.estimators_):
            rows = ok[:, i]
            if rows.all():
                est.partial_fit(X[:, i : i + 1], y)
            elif rows.any():
                est.partial_fit(X[rows, i : i + 1], y[rows])
            self.voter_updates_[i] += int(rows.sum())
        return self

    def decisions(self, X: np.ndarray) -> np.ndarray:
        """Per-variable decisions ``Dᵢ`` of the univariate classifiers, shape (n, p)."""
        X = check_X(X, self.n_features_in_)
        out = np.empty(X.shape)
        for i, est in enumerate(self.estimators_):
            out[:, i] = est.decision_function(X[:, i : i + 1])
        return out

    def votes(self, X: np.ndarray) -> np.ndarray:
        """Per-variable votes ``Cᵢ ∈ {−1, +1}``, shape (n, p) (the service publishes them)."""
        return np.where(self.decisions(X) > 0, 1.0, -1.0)

    def soft_votes(self, X: np.ndarray) -> np.ndarray:
        """Per-variable soft votes ``clip(Dᵢ, −1, 1)``, shape (n, p).

        A binary classifier's decision ``Dᵢ`` is how far the sample lies on its
        side: for a KALDA (least squares onto ±1) it estimates ``P(c₂|x) − P(c₁|x)``.
        Summed with the vote weights, it says how *clearly* the variables vote, which
        the hard votes cannot: every one of them is ±1 as soon as the sample is on a
        side (scikit-learn's ``VotingClassifier(voting="soft")`` is the same idea).
        """
        return np.clip(self.decisions(X), -1.0, 1.0)

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        return self.votes(X) @ self.weights_

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[(self.decision_function(X) > 0).astype(np.intp)]


class Vote(NamedTuple):
    """One row's weighted vote: ``decision = Σ kᵢCᵢ``, the weighted votes ``kᵢCᵢ``, and the
    soft vote ``soft = Σ kᵢ·clip(Dᵢ, −1, 1)``."""

    decision: float
    votes: np.ndarray
    soft: float


def weighted_decision(model: WeightedVote, x: np.ndarray, valid: np.ndarray | None = None) -> Vote:
    """The hard and soft weighted votes of one row, from one pass over the classifiers.

    An invalid variable (``valid[i]`` False) does not vote, so a row with missing
    families can still be classified with what it has.
    """
    filled = x if valid is None else np.where(valid, x, 0.0)
    d = np.asarray(model.decisions(filled[None, :])[0], dtype=float)
    k = model.weights_ if valid is None else np.where(valid, model.weights_, 0.0)
    votes = np.where(d > 0, 1.0, -1.0) * k
    return Vote(float(votes.sum()), votes, float((np.clip(d, -1.0, 1.0) * k).sum()))
