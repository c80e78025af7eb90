"""Principal components of the physiological variables, rotated by varimax (the study's
section 4.6). Pure numpy.

Definitions
-----------
Amplitude normalisation
    Each variable z-scored over the rows given (mean 0, SD 1 with ``ddof = 1``), so that
    the analysis is of the correlation matrix: no variable dominates by its unit.
Components
    The eigenvectors of the correlation matrix, largest eigenvalue first (by SVD of the
    normalised rows); the first ``k`` whose cumulative share of the variance exceeds
    ``variance`` (0.8: "more than 80 %") are kept. Each component's sign is fixed so that
    its largest loading is positive (an eigenvector's sign is arbitrary).
Loadings
    ``L = V_k · sqrt(λ_k)``, variables × components: the correlation of each variable with
    each component (the shape of the study's Table 5).
Varimax
    The study names no rotation; this is Kaiser's varimax, an orthogonal rotation ``R``
    maximising the variance of the squared loadings within each component, found by the
    usual iteration: ``R ← U Wᵀ`` from the SVD of ``Lᵀ (Λ³ − Λ · diag(mean of Λ² per
    column))`` with ``Λ = L R``, until the criterion grows by less than ``tol``
    (relative). A rotation keeps each variable's communality (row sum of squares) and the
    total variance explained; it redistributes it among the components.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.state_estimator.multiclass import available_if_base_partial_fit
from services.state_estimator.shrinkage import check_X


@dataclass(frozen=True)
class RotatedComponents:
    """What :func:`principal_components` found, rotated."""

    names: tuple[str, ...]  # the variables, in the loadings' row order
    eigenvalues: np.ndarray  # (p,) of the correlation matrix, largest first
    explained: np.ndarray  # (k,) share of the total variance per kept component, unrotated
    rotated_explained: np.ndarray  # (k,) the same after the rotation (same sum)
    loadings: np.ndarray  # (p, k) unrotated
    rotated: np.ndarray  # (p, k) after varimax
    rotation: np.ndarray  # (k, k) orthogonal

    def table(self, digits: int = 2) -> str:
        """The rotated loadings as a markdown table, with the variance explained."""
        k = self.rotated.shape[1]
        head = "| variable | " + " | ".join(f"RC{i + 1}" for i in range(k)) + " |"
        rule = "|---|" + "---:|" * k
        rows = [f"| {n} | " + " | ".join(f"{v:.{digits}f}" for v in row) + " |"
                for n, row in zip(self.names, self.rotated, strict=True)]  # fmt: skip
        share = "| variance explained | " + " | ".join(
            f"{100 * v:.1f} %" for v in self.rotated_explained) + " |"  # fmt: skip
        return "\n".join([head, rule, *rows, share]) + "\n"


def varimax(
    loadings: np.ndarray, *, tol: float = 1e-12, max_iter: int = 2000
) -> tuple[np.ndarray, np.ndarray]:
    """Kaiser's varimax rotation of ``loadings`` (p, k): ``(rotated, R)`` with
    ``rotated = loadings @ R`` and ``R`` orthogonal (see the module docstring)."""
    L = np.asarray(loadings, dtype=np.float64)
    if L.ndim != 2:
        raise ValueError(f"loadings must be (variables, components), got shape {L.shape}")
    p, k = L.shape
    R = np.eye(k)
    if k < 2:
        return L.copy(), R
    criterion = 0.0
    for _ in range(max_iter):
        rotated = L @ R
        target = rotated**3 - rotated * (rotated**2).sum(axis=0) / p
        u, s, wt = np.linalg.svd(L.T @ target)
        R = u @ wt
        new = float(s.sum())
        if criterion and new < criterion * (1.0 + tol):
            break
        criterion = new
    return L @ R, R


def _components(Z: np.ndarray, variance: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Of standardised rows ``Z``: the eigenvalues of their correlation matrix (largest
    first, one per variable), the eigenvectors as rows, and how many explain more than
    ``variance`` together."""
    _, s, vt = np.linalg.svd(Z, full_matrices=False)
    eig = s**2 / (len(Z) - 1)
    eig = np.concatenate([eig, np.zeros(Z.shape[1] - len(eig))])[: Z.shape[1]]
    share = eig / max(float(eig.sum()), 1e-300)
    k = min(int(np.searchsorted(np.cumsum(share), variance - 1e-12) + 1), len(s))
    return eig, vt, k


def principal_components(
    X: np.ndarray, names: Sequence[str], *, variance: float = 0.8
) -> RotatedComponents:
    """PCA of the amplitude-normalised columns of ``X`` (rows × variables), keeping the
    components that explain more than ``variance`` together, then varimax."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != len(names):
        raise ValueError(f"X must be (rows, {len(names)}), got shape {X.shape}")
    if not 0.0 < variance <= 1.0:
        raise ValueError(f"variance must be in (0, 1], got {variance}")
    X = X[np.isfinite(X).all(axis=1)]
    if len(X) < 3:
        raise ValueError(f"{len(X)} complete row(s); PCA needs 3 or more")
    sd = X.std(axis=0, ddof=1)
    flat = [n for n, s in zip(names, sd, strict=True) if not s > 0]
    if flat:
        raise ValueError(f"no spread in {', '.join(flat)}: leave it out")
    eig, vt, k = _components((X - X.mean(axis=0)) / sd, variance)  # eig sums to p
    V = vt[:k].T
    V = V * np.where(np.abs(V).max(axis=0) == V.max(axis=0), 1.0, -1.0)  # largest positive
    L = V * np.sqrt(eig[:k])
    rotated, R = varimax(L)
    big = np.argmax(np.abs(rotated), axis=0)
    sign = np.sign(rotated[big, np.arange(k)])
    rotated, R = rotated * sign, R * sign
    total = float(eig.sum())
    return RotatedComponents(
        names=tuple(names), eigenvalues=eig, explained=eig[:k] / total,
        rotated_explained=(rotated**2).sum(axis=0) / total, loadings=L, rotated=rotated,
        rotation=R,
    )  # fmt: skip


class PCAReduced:
    """A classifier on the principal components of its inputs (``pca-lda``, ``pca-kalda``).

    ``fit`` standardises the training rows (mean, SD with ``ddof = 1``), keeps the
    components that explain more than ``variance`` of their variance (as
    :func:`principal_components`, without the rotation: an orthogonal rotation of the
    inputs changes nothing an LDA decides) and fits ``factory()`` on the component
    scores. ``partial_fit``, where the base has it, projects each sample on the training
    components and forwards it: the components stay those of training, as the vote's
    weights do. Fitted: ``mean_``, ``scale_``, ``components_`` (k × p), ``estimators_``
    (the one base classifier), ``classes_``.
    """

    def __init__(self, factory: Any, variance: float = 0.8) -> None:
        self.factory = factory
        self.variance = variance

    def _base_factory(self) -> Any:
        return self.factory()

    def fit(self, X: np.ndarray, y: np.ndarray) -> PCAReduced:
        X = check_X(X)
        if not 0.0 < self.variance <= 1.0:
            raise ValueError(f"variance must be in (0, 1], got {self.variance}")
        if len(X) < 3:
            raise ValueError(f"{len(X)} training row(s); PCA needs 3 or more")
        self.mean_ = X.mean(axis=0)
        sd = X.std(axis=0, ddof=1)
        self.scale_ = np.where(sd > 0, sd, 1.0)  # a flat input: 0 after centring, no axis
        Z = (X - self.mean_) / self.scale_
        _, vt, k = _components(Z, self.variance)
        self.components_ = vt[:k]
        self.estimators_ = [self.factory().fit(Z @ self.components_.T, y)]
        self.classes_ = self.estimators_[0].classes_
        self.n_features_in_ = X.shape[1]
        return self

    def _scores(self, X: np.ndarray) -> np.ndarray:
        X = check_X(X, self.n_features_in_)
        return ((X - self.mean_) / self.scale_) @ self.components_.T

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.estimators_[0].predict(self._scores(X))  # type: ignore[no-any-return]

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        return self.estimators_[0].decision_function(self._scores(X))  # type: ignore[no-any-return]

    @available_if_base_partial_fit
    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> PCAReduced:
        """Project on the training components, then the base's ``partial_fit``."""
        self.estimators_[0].partial_fit(self._scores(X), y)
        return self
