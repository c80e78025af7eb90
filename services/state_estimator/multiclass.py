"""Three (or more) classes from binary classifiers: one-vs-rest and pairwise voting.

Pure numpy. ``estimator_factory`` is a zero-argument callable returning a fresh,
unfitted binary classifier (e.g. ``functools.partial(KALDA, uc=0.01)``).

Definitions
-----------
One-vs-rest (``OneVsRest``)
    One classifier per class ``k`` on labels ``1`` (class k) / ``0`` (the rest);
    ``decision_function`` is their decisions side by side, shape (n, K), and
    ``predict`` the class of the largest (first one on an exact tie).
Pairwise (``Pairwise``)
    One classifier per pair ``i < j`` of ``classes_`` on the samples of those two
    classes; a positive decision is a vote for ``j``, otherwise for ``i``. The
    class with most votes wins; ties are broken by the summed decision values in
    favour of each class (``+D`` to ``j``, ``−D`` to ``i``), then by class order.
    ``decision_function`` returns ``votes + c/(3(|c| + 1))`` with ``c`` the summed
    values (scikit-learn's OvO form): the added term is in (−1/3, 1/3), so its
    argmax is exactly that rule; ``votes(X)`` gives the votes alone.
``partial_fit``
    Present only when the base classifier has it. One-vs-rest forwards every
    sample to every classifier; pairwise forwards each sample to the classifiers
    of the pairs containing its class (none of its pairs sees a third class).
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import combinations
from typing import Any

import numpy as np

from services.state_estimator.shrinkage import check_X

__all__ = ["OneVsRest", "Pairwise", "available_if_base_partial_fit"]


class available_if_base_partial_fit:
    """Method descriptor: the attribute exists only if the base estimator has ``partial_fit``.

    So ``hasattr(model, "partial_fit")`` tells the service whether a model adapts.
    The owner must define ``_base_factory()`` (builds an unfitted base estimator).
    """

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn = fn
        self.__doc__ = fn.__doc__

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        if not hasattr(obj._base_factory(), "partial_fit"):
            raise AttributeError(
                f"{type(obj).__name__} has no partial_fit: its base classifier is not adaptive"
            )
        return self.fn.__get__(obj, owner)


def _check_y(y: np.ndarray, n: int) -> np.ndarray:
    y = np.asarray(y)
    if y.ndim != 1 or len(y) != n:
        raise ValueError(f"y must be 1-D with one label per row of X ({n}), got shape {y.shape}")
    return y


def _check_known(y: np.ndarray, classes: np.ndarray) -> None:
    unknown = np.setdiff1d(y, classes)
    if len(unknown):
        raise ValueError(f"labels {unknown.tolist()} are not among the classes {classes.tolist()}")


class OneVsRest:
    """One binary classifier per class; fitted ``classes_``, ``estimators_`` (one per class)."""

    def __init__(self, estimator_factory: Callable[[], Any]) -> None:
        self.estimator_factory = estimator_factory

    def _base_factory(self) -> Any:
        return self.estimator_factory()

    def fit(self, X: np.ndarray, y: np.ndarray) -> OneVsRest:
        X = check_X(X)
        y = _check_y(y, len(X))
        classes = np.unique(y)
        if len(classes) < 2:
            raise ValueError(f"need at least 2 classes, got {len(classes)}")
        self.classes_ = classes
        self.estimators_ = [
            self.estimator_factory().fit(X, (y == c).astype(np.int64)) for c in classes
        ]
        self.n_features_in_ = X.shape[1]
        return self

    @available_if_base_partial_fit
    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> OneVsRest:
        """Forward every sample to every classifier (label 1 for its own class)."""
        X = check_X(X, self.n_features_in_)
        y = _check_y(y, len(X))
        _check_known(y, self.classes_)
        for c, est in zip(self.classes_, self.estimators_, strict=True):
            est.partial_fit(X, (y == c).astype(np.int64))
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        X = check_X(X, self.n_features_in_)
        return np.column_stack([est.decision_function(X) for est in self.estimators_])

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]


class Pairwise:
    """One binary classifier per pair of classes, majority vote; fitted ``classes_``,
    ``pairs_`` (index pairs ``i < j``, shape (K(K−1)/2, 2)), ``estimators_``."""

    def __init__(self, estimator_factory: Callable[[], Any]) -> None:
        self.estimator_factory = estimator_factory

    def _base_factory(self) -> Any:
        return self.estimator_factory()

    def fit(self, X: np.ndarray, y: np.ndarray) -> Pairwise:
        X = check_X(X)
        y = _check_y(y, len(X))
        classes = np.unique(y)
        if len(classes) < 2:
            raise ValueError(f"need at least 2 classes, got {len(classes)}")
        pairs = np.array(list(combinations(range(len(classes)), 2)), dtype=np.int64)
        estimators = []
        for i, j in pairs:
            mask = (y == classes[i]) | (y == classes[j])
            estimators.append(self.estimator_factory().fit(X[mask], y[mask]))
        self.classes_ = classes
        self.pairs_ = pairs
        self.estimators_ = estimators
        self.n_features_in_ = X.shape[1]
        return self

    @available_if_base_partial_fit
    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> Pairwise:
        """Forward each sample to the classifiers of the pairs containing its class."""
        X = check_X(X, self.n_features_in_)
        y = _check_y(y, len(X))
        _check_known(y, self.classes_)
        for (i, j), est in zip(self.pairs_, self.estimators_, strict=True):
            mask = (y == self.classes_[i]) | (y == self.classes_[j])
            if mask.any():
                est.partial_fit(X[mask], y[mask])
        return self

    def _votes_and_confidence(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = check_X(X, self.n_features_in_)
        k = len(self.classes_)
        votes = np.zeros((len(X), k))
        conf = np.zeros((len(X), k))
        for (i, j), est in zip(self.pairs_, self.estimators_, strict=True):
            D = est.decision_function(X)
            pos = D > 0
            votes[:, j] += pos
            votes[:, i] += ~pos
            conf[:, j] += D
            conf[:, i] -= D
        return votes, conf

    def votes(self, X: np.ndarray) -> np.ndarray:
        """Votes per class, shape (n, K)."""
        return self._votes_and_confidence(X)[0]

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        votes, conf = self._votes_and_confidence(X)
        return votes + conf / (3.0 * (np.abs(conf) + 1.0))

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]
