"""The classifier registry, a factory, and model persistence (npz, no pickle).

Definitions
-----------
``METHODS``
    ``{"lda": LDA, "qda": QDA, "kalda": KALDA, "adim": ADIM}``; ``pca-lda``,
    ``pca-kalda``: the same on the principal components of the inputs
    (:class:`~services.state_estimator.pca.PCAReduced`, ``variance = 0.8``); ``mlp``:
    the Levenberg–Marquardt perceptron (:class:`~services.state_estimator.mlp.MLP`).
``make(method, *, vote=False, n_classes=2, multiclass="pairwise", **params)``
    The base classifier ``METHODS[method](**params)``; with ``vote=True`` a
    :class:`WeightedVote` of univariate ones; for ``n_classes ≥ 3`` wrapped in
    :class:`Pairwise` (default) or :class:`OneVsRest` (``multiclass="ovr"``). The MLP
    has as many outputs as classes (``NATIVE_MULTICLASS``: never wrapped) and no vote
    (``NO_VOTE``: a vote of one-input networks is not the study's method).
Model file (``save_model`` / ``load_model``)
    One ``.npz`` written and read with ``allow_pickle=False``: every fitted
    attribute (names ending in ``_``) that is an array is stored as its own
    array (``a0``, ``a1``, …), and ``__header__`` is a JSON string with
    ``format``, ``version`` (``FORMAT_VERSION``), the model tree (class name,
    constructor parameters, scalar fitted attributes, array keys, and the
    sub-models of ``estimators_``), the variable names and the caller's ``meta``.
    A composite's factory is not stored: on loading it is rebuilt as
    ``functools.partial`` of its first sub-model's class and parameters, which
    is what ``make`` passes in the first place. Labels (``classes_``) must be
    numbers or strings (no object arrays).
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from services.state_estimator.adim import ADIM
from services.state_estimator.fusion import Abstain, WeightedVote
from services.state_estimator.kalda import KALDA
from services.state_estimator.lda import LDA
from services.state_estimator.mlp import MLP
from services.state_estimator.multiclass import OneVsRest, Pairwise
from services.state_estimator.pca import PCAReduced
from services.state_estimator.qda import QDA

__all__ = [
    "FORMAT_VERSION",
    "METHODS",
    "NATIVE_MULTICLASS",
    "NO_VOTE",
    "LoadedModel",
    "load_model",
    "make",
    "save_model",
]

METHODS: dict[str, type] = {
    "lda": LDA, "qda": QDA, "kalda": KALDA, "adim": ADIM,
    # the same classifiers on the principal components of their inputs (pca.PCAReduced)
    "pca-lda": LDA, "pca-kalda": KALDA,
    "mlp": MLP,
}  # fmt: skip
PCA_METHODS = frozenset({"pca-lda", "pca-kalda"})
NATIVE_MULTICLASS = frozenset({"mlp"})
NO_VOTE = frozenset({"mlp"})

FORMAT = "mimics.state_estimator.model"
FORMAT_VERSION = 1

_CLASSES: dict[str, type] = {
    c.__name__: c
    for c in (LDA, QDA, KALDA, ADIM, MLP, WeightedVote, OneVsRest, Pairwise, Abstain, PCAReduced)
}
# the constructor parameter holding the sub-model factory, for the composites
_FACTORY_PARAM = {
    "WeightedVote": "factory",
    "OneVsRest": "estimator_factory",
    "Pairwise": "estimator_factory",
    "PCAReduced": "factory",
}


def make(
    method: str,
    *,
    vote: bool = False,
    n_classes: int = 2,
    multiclass: str = "pairwise",
    **params: Any,
) -> Any:
    """An unfitted estimator for ``method`` (see the module docstring)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {sorted(METHODS)}")
    cls = METHODS[method]
    allowed = set(inspect.signature(cls).parameters) | (
        {"variance"} if method in PCA_METHODS else set()
    )
    unknown = set(params) - allowed
    if unknown:
        raise ValueError(
            f"{method} has no parameter(s) {sorted(unknown)}; it takes {sorted(allowed)}"
        )
    if vote and method in NO_VOTE:
        raise ValueError(f"{method} has no weighted vote: it is one network of all its inputs")
    variance = params.pop("variance", 0.8)
    factory: Callable[[], Any] = partial(cls, **params)
    if vote:  # with PCA, a vote of the components
        factory = partial(WeightedVote, factory)
    if method in PCA_METHODS:
        factory = partial(PCAReduced, factory, variance=variance)
    if n_classes == 2 or method in NATIVE_MULTICLASS:
        if n_classes < 2:
            raise ValueError(f"n_classes must be at least 2, got {n_classes}")
        return factory()
    if n_classes < 2:
        raise ValueError(f"n_classes must be at least 2, got {n_classes}")
    if multiclass == "pairwise":
        return Pairwise(factory)
    if multiclass == "ovr":
        return OneVsRest(factory)
    raise ValueError(f'multiclass must be "pairwise" or "ovr", got {multiclass!r}')


@dataclass(frozen=True, slots=True)
class LoadedModel:
    """A loaded model: the fitted ``estimator``, its ``variables`` and the saved ``meta``."""

    estimator: Any
    variables: tuple[str, ...] | None
    meta: dict[str, Any] = field(default_factory=dict)
    version: int = FORMAT_VERSION


def _scalar(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    return v


def _encode(est: Any, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    name = type(est).__name__
    if _CLASSES.get(name) is not type(est):
        raise ValueError(f"cannot save a {name}: not one of {sorted(_CLASSES)}")
    if not hasattr(est, "classes_"):
        raise ValueError(f"cannot save an unfitted {name}: call fit first")
    params = {}
    for p in inspect.signature(type(est)).parameters:
        if p == _FACTORY_PARAM.get(name):
            continue
        params[p] = _scalar(getattr(est, p))
    node: dict[str, Any] = {"class": name, "params": params, "arrays": {}, "scalars": {}}
    for k, v in vars(est).items():
        if not k.endswith("_") or k.startswith("_"):
            continue
        if k == "estimators_":
            node["children"] = [_encode(e, arrays) for e in v]
        elif isinstance(v, np.ndarray):
            if v.dtype == object:
                v = np.asarray(v.tolist())
                if v.dtype == object:
                    raise ValueError(f"{name}.{k} holds objects; labels must be numbers or strings")
            key = f"a{len(arrays)}"
            arrays[key] = v
            node["arrays"][k] = key
        elif isinstance(v, bool | int | float | str | np.generic):
            node["scalars"][k] = _scalar(v)
        else:
            raise ValueError(f"cannot save {name}.{k} of type {type(v).__name__}")
    return node


def _model_child(node: dict[str, Any]) -> dict[str, Any]:
    """The child a composite's factory is read from: one that is not an abstaining voter."""
    children = node["children"]
    return next((c for c in children if c["class"] != "Abstain"), children[0])


def _factory(node: dict[str, Any]) -> Callable[[], Any]:
    cls = _class_of(node)
    fparam = _FACTORY_PARAM.get(node["class"])
    if fparam is None:
        return partial(cls, **node["params"])
    return partial(cls, **{fparam: _factory(_model_child(node))}, **node["params"])


def _class_of(node: dict[str, Any]) -> type:
    name = node.get("class")
    if name not in _CLASSES:
        raise ValueError(f"unknown model class {name!r} in model file; known: {sorted(_CLASSES)}")
    return _CLASSES[name]


def _decode(node: dict[str, Any], npz: Any) -> Any:
    cls = _class_of(node)
    params = dict(node["params"])
    fparam = _FACTORY_PARAM.get(node["class"])
    if fparam is not None:
        params[fparam] = _factory(_model_child(node))
    est = cls(**params)
    for k, key in node["arrays"].items():
        setattr(est, k, np.array(npz[key]))  # a writeable copy: adaptive models update in place
    for k, v in node["scalars"].items():
        setattr(est, k, v)
    if "children" in node:
        est.estimators_ = [_decode(c, npz) for c in node["children"]]
    return est


def save_model(
    path: str | Path,
    estimator: Any,
    meta: dict[str, Any] | None = None,
    *,
    variables: Sequence[str] | None = None,
) -> None:
    """Write a fitted estimator (and ``variables``, ``meta``) to ``path`` as npz, no pickle."""
    arrays: dict[str, np.ndarray] = {}
    tree = _encode(estimator, arrays)
    if variables is not None:
        variables = [str(v) for v in variables]
        n = getattr(estimator, "n_features_in_", len(variables))
        if len(variables) != n:
            raise ValueError(f"{len(variables)} variable names for a model of {n} features")
    header = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "model": tree,
        "variables": variables,
        "meta": meta or {},
    }
    try:
        text = json.dumps(header, allow_nan=True)
    except TypeError as exc:
        raise ValueError(f"meta must be JSON-serialisable: {exc}") from exc
    with open(path, "wb") as f:
        np.savez(f, __header__=np.array(text), **arrays)


def load_model(path: str | Path) -> LoadedModel:
    """Read a model written by :func:`save_model`; ValueError for a wrong format or version."""
    with np.load(path, allow_pickle=False) as npz:
        if "__header__" not in npz.files:
            raise ValueError(f"{path} is not a state-estimator model file (no header)")
        header = json.loads(str(npz["__header__"][()]))
        if header.get("format") != FORMAT:
            raise ValueError(
                f"{path} is not a state-estimator model file: {header.get('format')!r}"
            )
        if header.get("version") != FORMAT_VERSION:
            raise ValueError(
                f"{path} has model format version {header.get('version')!r}; "
                f"this code reads version {FORMAT_VERSION}"
            )
        est = _decode(header["model"], npz)
    variables = header.get("variables")
    return LoadedModel(
        estimator=est,
        variables=None if variables is None else tuple(variables),
        meta=header.get("meta") or {},
        version=header["version"],
    )
