"""ADIM: adaptive QDA tracking the inverse of each class's extended covariance.

Pure numpy.

Definitions
-----------
Extended covariance
    For ``d = [1, xᵀ]ᵀ`` the extended covariance of a class is ``E = mean(d dᵀ)``::

        E = [[1, μᵀ          ],
             [μ, Σ + μμᵀ     ]]

    with ``μ`` the mean and ``Σ`` the *biased* covariance (a plain mean, ``ddof=0``).
    Its inverse is, by the block (Schur complement) formula,
    ``E⁻¹ = [[1 + μᵀΣ⁻¹μ, −μᵀΣ⁻¹], [−Σ⁻¹μ, Σ⁻¹]]``, hence

        dᵀE⁻¹d = 1 + μᵀΣ⁻¹μ − 2xᵀΣ⁻¹μ + xᵀΣ⁻¹x = 1 + (x − μ)ᵀΣ⁻¹(x − μ),

    so ``dᵀE⁻¹d − 1`` is the squared Mahalanobis distance to the class: one
    matrix holds the mean and the covariance, and one rank-one update moves both.
Update (``partial_fit``)
    Each sample updates the class of its label: ``E ← (1 − UC)E + UC·ddᵀ`` (the
    top-left entry stays 1). Its inverse ``P = E⁻¹`` is updated exactly by
    Sherman–Morrison: with ``g = Pd`` and ``q = dᵀg``,
    ``P ← (P − UC/(1 − UC + UC·q) · ggᵀ)/(1 − UC)``; no matrix is inverted per step.
    ``P`` is symmetrised after each step (a guard: the update is symmetric in
    floating point, the outer product ``ggᵀ`` being so).
Initial state (``fit``)
    ``E`` of each class from its training samples, with ``Σ`` regularised by the
    shrinkage rule of :mod:`.shrinkage` when singular or ill-conditioned.
Decision
    ``D = √d₁ − √d₂`` (``dᵢ`` the distance to ``classes_[i]``, floored at 0 against
    rounding): positive → ``classes_[1]``; ``D = 0`` gives ``classes_[0]``.
"""

from __future__ import annotations

import math

import numpy as np

from services.state_estimator.shrinkage import (
    Shrinkage,
    check_binary_classes,
    check_X,
    encode_binary,
    regularised_covariance,
)

__all__ = ["ADIM", "extended_inverse"]


def extended_inverse(mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``E⁻¹`` for ``E = [[1, μᵀ], [μ, Σ + μμᵀ]]`` by the block formula."""
    p = len(mu)
    S = np.linalg.inv(sigma)
    S = (S + S.T) / 2.0
    Smu = S @ mu
    P = np.empty((p + 1, p + 1))
    P[0, 0] = 1.0 + mu @ Smu
    P[0, 1:] = -Smu
    P[1:, 0] = -Smu
    P[1:, 1:] = S
    return P


class ADIM:
    """Adaptive QDA on tracked inverse extended covariances; fitted ``classes_``,
    ``inv_ext_`` (shape (2, p+1, p+1), ``E⁻¹`` per class), ``shrinkage_``, ``n_updates_``
    (per class)."""

    def __init__(self, uc: float = 0.005, shrinkage: Shrinkage = None) -> None:
        self.uc = uc
        self.shrinkage = shrinkage

    def fit(self, X: np.ndarray, y: np.ndarray) -> ADIM:
        if not 0.0 <= self.uc < 1.0:
            raise ValueError(f"uc must be in [0, 1), got {self.uc!r}")
        X = check_X(X)
        classes = check_binary_classes(y, len(X))
        y = np.asarray(y)
        invs, alphas = [], []
        for c in classes:
            Xc = X[y == c]
            S, a = regularised_covariance(Xc, self.shrinkage)
            invs.append(extended_inverse(Xc.mean(axis=0), S))
            alphas.append(a)
        self.classes_ = classes
        self.inv_ext_ = np.array(invs)
        self.shrinkage_ = np.array(alphas)
        self.n_updates_ = np.zeros(2, dtype=np.int64)
        self.n_features_in_ = X.shape[1]
        return self

    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> ADIM:
        """Update the class of each row's label with that row, in order (after ``fit``)."""
        if not hasattr(self, "inv_ext_"):
            raise ValueError("ADIM.partial_fit needs a fitted model: call fit on a training set")
        X = check_X(X, self.n_features_in_)
        second = encode_binary(y, self.classes_, len(X))
        u = self.uc
        inv_keep = 1.0 / (1.0 - u)
        P2 = self.inv_ext_
        d = np.ones(X.shape[1] + 1)
        for i, sec in enumerate(second.tolist()):
            P = P2[int(sec)]
            d[1:] = X[i]
            g = P @ d
            q = float(d @ g)
            g *= math.sqrt(u / (1.0 - u + u * q))
            P -= g[:, None] * g  # ggᵀ: exactly symmetric
            P *= inv_keep
            P += P.T
            P *= 0.5
        self.n_updates_ += np.bincount(second.astype(np.intp), minlength=2)
        return self

    def mahalanobis(self, X: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distances, shape (n, 2), column i for ``classes_[i]``."""
        X = check_X(X, self.n_features_in_)
        D = np.hstack([np.ones((len(X), 1)), X])
        out = np.einsum("ij,cjk,ik->ic", D, self.inv_ext_, D) - 1.0
        return np.maximum(out, 0.0)

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        d = np.sqrt(self.mahalanobis(X))
        return d[:, 0] - d[:, 1]

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[(self.decision_function(X) > 0).astype(np.intp)]
