"""Regularised covariances, and the input checks shared by the classifiers.

Pure numpy.

Definitions
-----------
Shrunk covariance
    ``shrunk_covariance(S, α) = (1 − α) S + α · trace(S)/p · I``: the eigenvalues are
    pulled towards their mean ``trace(S)/p`` while the trace is kept.
Ledoit–Wolf shrinkage (``α = "auto"``)
    The α minimising the expected Frobenius error of the shrunk *biased* sample
    covariance (Ledoit & Wolf 2004), computed from the centred data exactly as
    ``sklearn.covariance.ledoit_wolf_shrinkage`` does (0 for a single feature).
The shrinkage rule (``shrinkage=None``: "only when needed")
    A class covariance is used as it is unless it is singular or ill-conditioned:
    ``n ≤ p`` (fewer samples than features: singular by construction) or
    condition number ``> MAX_CONDITION`` (1e10). Then it is shrunk with the
    Ledoit–Wolf α, raised if need be to the smallest α that brings the condition
    number down to ``MAX_CONDITION`` (Ledoit–Wolf can return a tiny α on nearly
    collinear data). ``shrinkage="auto"`` always applies Ledoit–Wolf (same floor);
    a float in [0, 1] is used as given (0: never shrink).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

__all__ = [
    "MAX_CONDITION",
    "Shrinkage",
    "check_X",
    "check_binary_classes",
    "condition_floor",
    "encode_binary",
    "ledoit_wolf_shrinkage",
    "regularised_covariance",
    "shrunk_covariance",
]

MAX_CONDITION: float = 1e10

Shrinkage = float | Literal["auto"] | None


def shrunk_covariance(S: np.ndarray, alpha: float) -> np.ndarray:
    """``(1 − α) S + α · trace(S)/p · I`` for a square ``S`` and ``0 ≤ α ≤ 1``."""
    S = np.asarray(S, dtype=np.float64)
    if S.ndim != 2 or S.shape[0] != S.shape[1]:
        raise ValueError(f"S must be a square matrix, got shape {S.shape}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"shrinkage alpha must be in [0, 1], got {alpha!r}")
    p = S.shape[0]
    out = (1.0 - alpha) * S
    out.flat[:: p + 1] += alpha * np.trace(S) / p
    return out


def ledoit_wolf_shrinkage(X: np.ndarray) -> float:
    """Ledoit–Wolf α for the rows of ``X`` (n, p); equals scikit-learn's on the same data."""
    X = check_X(X)
    n, p = X.shape
    if p == 1:
        return 0.0
    Xc = X - X.mean(axis=0)
    X2 = Xc**2
    emp_cov_trace = X2.sum(axis=0) / n
    mu = emp_cov_trace.sum() / p
    beta_ = float(np.sum(X2.T @ X2))
    delta_ = float(np.sum((Xc.T @ Xc) ** 2)) / n**2
    beta = (beta_ / n - delta_) / (p * n)
    delta = (delta_ - 2.0 * mu * emp_cov_trace.sum() + p * mu**2) / p
    beta = min(beta, delta)
    return 0.0 if beta == 0 else float(beta / delta)


def _alpha_for_condition(S: np.ndarray, max_cond: float) -> float:
    """Smallest α with cond(shrunk_covariance(S, α)) ≤ max_cond (0 if already so)."""
    lam = np.linalg.eigvalsh(S)
    lo, hi = float(lam[0]), float(lam[-1])
    m = float(np.trace(S)) / S.shape[0]
    excess = hi - max_cond * lo
    if excess <= 0 or m <= 0:
        return 0.0
    # (1−α)hi + αm ≤ K((1−α)lo + αm)  ⇔  α ≥ excess / (excess + m(K − 1))
    return min(1.0, excess / (excess + m * (max_cond - 1.0)) * (1.0 + 1e-9))


def _condition(S: np.ndarray) -> float:
    lam = np.linalg.eigvalsh(S)
    return np.inf if lam[0] <= 0 else float(lam[-1] / lam[0])


def regularised_covariance(
    X: np.ndarray, shrinkage: Shrinkage = None, *, ddof: int = 0
) -> tuple[np.ndarray, float]:
    """Covariance of the rows of ``X`` under the shrinkage rule; returns ``(cov, α)``.

    ``ddof=0`` (default) is the maximum-likelihood covariance, divided by ``n``, which
    LDA, QDA and ADIM use (scikit-learn's QDA and LDA and ``ledoit_wolf`` do too);
    ``ddof=1`` the unbiased one. Raises ValueError for fewer than 2 samples or a
    class with no variance at all (nothing to shrink towards).
    """
    X = check_X(X)
    n, p = X.shape
    if n < 2:
        raise ValueError(f"a class needs at least 2 samples to estimate a covariance, got {n}")
    Xc = X - X.mean(axis=0)
    S = (Xc.T @ Xc) / (n - ddof)
    if not np.trace(S) > 0:
        raise ValueError("a class has zero variance in every feature; its covariance is singular")
    if shrinkage is None:
        needed = n <= p or _condition(S) > MAX_CONDITION
        if not needed:
            return S, 0.0
        shrinkage = "auto"
    if shrinkage == "auto":
        alpha = ledoit_wolf_shrinkage(X)
        alpha = max(alpha, _alpha_for_condition(shrunk_covariance(S, alpha), MAX_CONDITION))
        alpha = min(alpha, 1.0)
        return shrunk_covariance(S, alpha), alpha
    if isinstance(shrinkage, str):
        raise ValueError(f'shrinkage must be None, "auto" or a float in [0, 1], got {shrinkage!r}')
    alpha = float(shrinkage)
    return shrunk_covariance(S, alpha), alpha


def condition_floor(M: np.ndarray, max_cond: float = MAX_CONDITION) -> np.ndarray:
    """``M + εI`` with the smallest ε ≥ 0 making cond ≤ ``max_cond`` (symmetric PSD ``M``)."""
    lam = np.linalg.eigvalsh(M)
    eps = max(0.0, (float(lam[-1]) - max_cond * float(lam[0])) / (max_cond - 1.0))
    if eps == 0.0:
        return M
    if lam[-1] <= 0:
        raise ValueError("matrix is zero; cannot regularise it")
    out = M.copy()
    out.flat[:: M.shape[0] + 1] += eps * (1.0 + 1e-9)
    return out


# ---- input checks shared by lda, qda, kalda, adim, multiclass, fusion -----------------------


def check_X(X: np.ndarray, n_features: int | None = None) -> np.ndarray:
    """``X`` as a finite float64 (n, p) array; ValueError with the reason otherwise."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"X must be 2-D (n_samples, n_features), got shape {X.shape}")
    # count_nonzero, not .all(): this check runs on every single-sample partial_fit
    if np.count_nonzero(~np.isfinite(X)):
        bad = "NaN" if np.isnan(X).any() else "Inf"
        raise ValueError(f"X contains {bad}; filter non-finite samples before the classifier")
    if n_features is not None and X.shape[1] != n_features:
        raise ValueError(f"X has {X.shape[1]} features, the model was fitted with {n_features}")
    return X


def check_binary_classes(y: np.ndarray, n: int) -> np.ndarray:
    """The two sorted class labels of ``y`` (length ``n``); ValueError unless exactly two."""
    y = np.asarray(y)
    if y.ndim != 1 or len(y) != n:
        raise ValueError(f"y must be 1-D with one label per row of X ({n}), got shape {y.shape}")
    classes = np.unique(y)
    if len(classes) != 2:
        raise ValueError(f"a binary classifier needs exactly 2 classes, got {len(classes)}")
    return classes


def encode_binary(y: np.ndarray, classes: np.ndarray, n: int) -> np.ndarray:
    """Boolean array, True where ``y == classes[1]``; ValueError for labels not in ``classes``."""
    y = np.asarray(y)
    if y.ndim != 1 or len(y) != n:
        raise ValueError(f"y must be 1-D with one label per row of X ({n}), got shape {y.shape}")
    second = y == classes[1]
    if np.count_nonzero(second | (y == classes[0])) != n:
        unknown = np.setdiff1d(y, classes)
        raise ValueError(f"labels {unknown.tolist()} are not among the classes {classes.tolist()}")
    return second
