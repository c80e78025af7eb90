"""Kalman-adaptive LDA (KALDA): linear discriminant weights tracked by a Kalman filter.

Pure numpy.

Definitions
-----------
Standardised inputs
    ``x`` is first standardised with the training set's mean and SD
    (``mean_``, ``scale_``; an SD below 1e-12 counts as 1). The random walk below
    adds the *same* variance to every weight; on raw variables of different
    units (a catching rate in %, a heart rate change in bpm, a force in N) that
    would shake the weights of large-valued variables far more, relative to
    their size, than those of small-valued ones. On a simulated chronic-stroke
    dataset (12 subjects, leave-one-subject-out, multivariate) standardising
    raised KALDA's accuracies over the five input groups from 46–63 % to
    57–74 %, beside LDA's 60–76 %.
Weights and target
    ``ŵ = [b, wᵀ]ᵀ`` (``p`` = number of weights = features + 1), ``D(x) = Hŵ``
    with ``H = [1, zᵀ]``, ``z`` the standardised ``x``; the target is ``y = −1``
    for ``classes_[0]`` and ``+1`` for ``classes_[1]``; ``D > 0`` predicts
    ``classes_[1]``.
Initial state (``fit``)
    ``ŵ₀`` is the batch least-squares solution of ``y`` on ``[1, x]`` over the
    training set, ``(HᵀH)⁻¹Hᵀy``, and ``A₀ = σ₀²(HᵀH)⁻¹`` its covariance, with
    ``σ₀² = v = 1 − UC`` for ``v="fixed"`` (A is the weight covariance in units of
    the observation noise the filter assumes, so with ``UC = 0`` the filter *is*
    recursive least squares continuing the batch fit; adaptive ``v`` changes the
    noise sample by sample, which makes it a weighted least squares) and ``σ₀²`` = the residual
    variance ``RSS/(n − p)`` for ``v="adaptive"``. When ``HᵀH`` has condition
    number > 1e10 (e.g. ``n ≤ p``) the smallest ridge ``εI`` bringing it to 1e10
    is added, in both ``ŵ₀`` and ``A₀``.
Update (``partial_fit``, one sample at a time)
    ``e = y − Hŵ``, ``Q = HAHᵀ + v``, ``k = AHᵀ/Q``, ``ŵ ← ŵ + k e``,
    ``Ã = A − kHA``, ``A ← Ã + (UC · trace(Ã)/p) · I``: the random-walk noise
    added to the weights is a fraction UC of their mean variance, so forgetting
    is relative to how certain the weights already are.
Observation noise ``v``
    ``"fixed"``: ``v = 1 − UC``. ``"adaptive"``: a running estimate ``s`` of the
    innovation variance, ``s ← (1 − UC)s + UC·e²`` (started at
    ``σ₀²(1 + p/n)``, the expected training innovation variance), minus the part
    the weight uncertainty explains: ``v = max(s − HAHᵀ, V_FLOOR)`` with
    ``V_FLOOR = 1e-3`` (``E[e²] = HAHᵀ + v``; the floor keeps ``Q`` away from 0).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from services.state_estimator.shrinkage import (
    MAX_CONDITION,
    check_binary_classes,
    check_X,
    condition_floor,
    encode_binary,
)

__all__ = ["KALDA", "V_FLOOR"]

V_FLOOR: float = 1e-3


class KALDA:
    """Kalman-adaptive LDA; fitted ``classes_``, ``weights_`` ([b, w]), ``A_`` (their
    covariance), ``v_`` (observation noise used last), ``innovation_var_`` (s), ``n_updates_``."""

    def __init__(self, uc: float = 0.005, v: Literal["fixed", "adaptive"] = "fixed") -> None:
        self.uc = uc
        self.v = v

    def _check_params(self) -> None:
        if not 0.0 <= self.uc < 1.0:
            raise ValueError(f"uc must be in [0, 1), got {self.uc!r}")
        if self.v not in ("fixed", "adaptive"):
            raise ValueError(f'v must be "fixed" or "adaptive", got {self.v!r}')

    def fit(self, X: np.ndarray, y: np.ndarray) -> KALDA:
        self._check_params()
        X = check_X(X)
        classes = check_binary_classes(y, len(X))
        t = np.where(encode_binary(y, classes, len(X)), 1.0, -1.0)
        n = len(X)
        self.mean_ = X.mean(axis=0)
        sd = X.std(axis=0)
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)
        H = np.hstack([np.ones((n, 1)), (X - self.mean_) / self.scale_])
        p = H.shape[1]
        M = condition_floor(H.T @ H, MAX_CONDITION)
        Minv = np.linalg.inv(M)
        Minv = (Minv + Minv.T) / 2.0
        w = Minv @ (H.T @ t)
        if self.v == "fixed":
            s2 = 1.0 - self.uc
            s = s2
        else:
            rss = float(np.sum((t - H @ w) ** 2))
            s2 = max(rss / max(n - p, 1), V_FLOOR)
            s = s2 * (1.0 + p / n)
        self.classes_ = classes
        self.weights_ = w
        self.A_ = s2 * Minv
        self.v_ = s2
        self.innovation_var_ = s
        self.n_updates_ = 0
        self.n_features_in_ = X.shape[1]
        return self

    @property
    def intercept_(self) -> float:
        """``b`` in the original units: ``D(x) = b + wᵀx``."""
        return float(self.weights_[0] - self.weights_[1:] @ (self.mean_ / self.scale_))

    @property
    def coef_(self) -> np.ndarray:
        """``w`` in the original units."""
        return self.weights_[1:] / self.scale_

    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> KALDA:
        """Kalman update with each row of ``X`` and its label, in order (after ``fit``)."""
        if not hasattr(self, "weights_"):
            raise ValueError("KALDA.partial_fit needs a fitted model: call fit on a training set")
        X = (check_X(X, self.n_features_in_) - self.mean_) / self.scale_
        second = encode_binary(y, self.classes_, len(X))
        if not self.A_.flags.c_contiguous:
            self.A_ = np.ascontiguousarray(self.A_)
        w, A = self.weights_, self.A_
        p = len(w)
        uc, fixed = self.uc, self.v == "fixed"
        v, s = (1.0 - uc) if fixed else self.v_, self.innovation_var_
        h = np.ones(p)
        diag = A.reshape(-1)[:: p + 1]  # a view: A is updated in place
        targets = np.where(second, 1.0, -1.0).tolist()
        for i, target in enumerate(targets):
            h[1:] = X[i]
            ah = A @ h
            hah = float(h @ ah)
            e = target - float(h @ w)
            if not fixed:
                s = (1.0 - uc) * s + uc * e * e
                v = max(s - hah, V_FLOOR)
            q = hah + v
            w += ah * (e / q)
            # Ã = A − k(HA) = A − ggᵀ with g = AHᵀ/√Q: an outer product of one vector with
            # itself, so A stays exactly symmetric in floating point too
            g = ah * (1.0 / math.sqrt(q))
            A -= g[:, None] * g
            # summed afresh each step (not tracked) so that chunking cannot change the result
            diag += uc * float(diag.sum()) / p
        self.v_, self.innovation_var_ = v, s
        self.n_updates_ += len(X)
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        Z = (check_X(X, self.n_features_in_) - self.mean_) / self.scale_
        return Z @ self.weights_[1:] + self.weights_[0]

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[(self.decision_function(X) > 0).astype(np.intp)]
