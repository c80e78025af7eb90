"""Quadratic discriminant analysis in Mahalanobis form. Pure numpy.

Definitions
-----------
Distances
    ``dᵢ(x) = (x − μᵢ)ᵀ Σᵢ⁻¹ (x − μᵢ)`` with ``μᵢ``, ``Σᵢ`` the mean and
    maximum-likelihood covariance (divided by ``nᵢ``) of class ``i`` (the estimates
    of scikit-learn 1.9's ``QuadraticDiscriminantAnalysis(store_covariance=True)``
    ``means_`` and ``covariance_`` with ``reg_param=0``; older releases divided by
    ``nᵢ − 1``), regularised by the shrinkage rule of
    :mod:`.shrinkage` when singular or ill-conditioned.
Decision
    ``D(x) = √d₁ − √d₂``: positive when ``x`` is closer (in its own class's
    metric) to class 2 = ``classes_[1]``; ``D = 0`` gives ``classes_[0]``.
Relation to scikit-learn
    scikit-learn's QDA compares ``dᵢ + log det Σᵢ − 2 log πᵢ``; this one compares
    distances only, so the two agree when the class covariances and sizes are
    equal, and may differ near the boundary otherwise. At ``fit`` its distances are
    ADIM's (same means and covariances).
"""

from __future__ import annotations

import numpy as np

from services.state_estimator.shrinkage import (
    Shrinkage,
    check_binary_classes,
    check_X,
    regularised_covariance,
)

__all__ = ["QDA"]


class QDA:
    """Binary QDA, ``D = √d₁ − √d₂``; fitted ``classes_``, ``means_``, ``covariances_``,
    ``precisions_`` (their inverses), ``shrinkage_`` (α per class)."""

    def __init__(self, shrinkage: Shrinkage = None) -> None:
        self.shrinkage = shrinkage

    def fit(self, X: np.ndarray, y: np.ndarray) -> QDA:
        X = check_X(X)
        classes = check_binary_classes(y, len(X))
        y = np.asarray(y)
        means, covs, precs, alphas = [], [], [], []
        for c in classes:
            Xc = X[y == c]
            S, a = regularised_covariance(Xc, self.shrinkage)
            P = np.linalg.inv(S)
            means.append(Xc.mean(axis=0))
            covs.append(S)
            precs.append((P + P.T) / 2.0)
            alphas.append(a)
        self.classes_ = classes
        self.means_ = np.array(means)
        self.covariances_ = np.array(covs)
        self.precisions_ = np.array(precs)
        self.shrinkage_ = np.array(alphas)
        self.n_features_in_ = X.shape[1]
        return self

    def mahalanobis(self, X: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distances ``dᵢ``, shape (n, 2), column i for ``classes_[i]``."""
        X = check_X(X, self.n_features_in_)
        out = np.empty((len(X), 2))
        for i in range(2):
            diff = X - self.means_[i]
            out[:, i] = np.einsum("ij,jk,ik->i", diff, self.precisions_[i], diff)
        return np.maximum(out, 0.0)  # rounding can make a zero distance slightly negative

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        d = np.sqrt(self.mahalanobis(X))
        return d[:, 0] - d[:, 1]

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[(self.decision_function(X) > 0).astype(np.intp)]
