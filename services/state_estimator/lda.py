"""Linear discriminant analysis (Fisher's, unweighted classes). Pure numpy.

Definitions
-----------
Decision
    ``D(x) = b + wᵀx`` with ``w = (Σ₁ + Σ₂)⁻¹(μ₂ − μ₁)`` and ``b = −wᵀ(μ₁ + μ₂)/2``;
    ``μᵢ``, ``Σᵢ`` are the mean and maximum-likelihood covariance (divided by
    ``nᵢ``) of class ``i`` (class 1 is
    ``classes_[0]``, class 2 ``classes_[1]``, sorted as scikit-learn sorts them).
    ``D > 0`` predicts ``classes_[1]``; ``D = 0`` gives ``classes_[0]``.
Covariances
    Each class covariance follows the shrinkage rule of :mod:`.shrinkage`
    (``shrinkage=None``: Ledoit–Wolf only when ``n ≤ p`` or cond > 1e10).
Relation to scikit-learn
    ``LinearDiscriminantAnalysis`` weights the class covariances by the priors
    (pooled covariance) and adds ``log(π₂/π₁)`` to ``b``. With equal class sizes
    ``Σ₁ + Σ₂`` is twice the pooled covariance and the log-prior is 0, so ``w``
    has the same direction and ``D`` is half scikit-learn's decision; on
    unbalanced data this LDA ignores the priors on purpose (the study's rule).
"""

from __future__ import annotations

import numpy as np

from services.state_estimator.shrinkage import (
    Shrinkage,
    check_binary_classes,
    check_X,
    regularised_covariance,
)

__all__ = ["LDA"]


class LDA:
    """Binary LDA, ``D = b + wᵀx``; fitted ``classes_``, ``means_``, ``covariances_``,
    ``shrinkage_`` (α per class), ``coef_`` (w, shape (p,)), ``intercept_`` (b)."""

    def __init__(self, shrinkage: Shrinkage = None) -> None:
        self.shrinkage = shrinkage

    def fit(self, X: np.ndarray, y: np.ndarray) -> LDA:
        X = check_X(X)
        classes = check_binary_classes(y, len(X))
        y = np.asarray(y)
        means, covs, alphas = [], [], []
        for c in classes:
            Xc = X[y == c]
            S, a = regularised_covariance(Xc, self.shrinkage)
            means.append(Xc.mean(axis=0))
            covs.append(S)
            alphas.append(a)
        self.classes_ = classes
        self.means_ = np.array(means)
        self.covariances_ = np.array(covs)
        self.shrinkage_ = np.array(alphas)
        w = np.linalg.solve(covs[0] + covs[1], means[1] - means[0])
        self.coef_ = w
        self.intercept_ = float(-w @ (means[0] + means[1]) / 2.0)
        self.n_features_in_ = X.shape[1]
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        X = check_X(X, self.n_features_in_)
        return X @ self.coef_ + self.intercept_

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[(self.decision_function(X) > 0).astype(np.intp)]
