"""State-estimator ensembles and persistence: one-vs-rest, pairwise voting, weighted vote,
``make`` and the npz model files."""

from __future__ import annotations

import json
from functools import partial

import numpy as np
import pytest

from services.state_estimator.adim import ADIM
from services.state_estimator.fusion import WeightedVote
from services.state_estimator.kalda import KALDA
from services.state_estimator.lda import LDA
from services.state_estimator.methods import (
    FORMAT_VERSION,
    METHODS,
    load_model,
    make,
    save_model,
)
from services.state_estimator.multiclass import OneVsRest, Pairwise
from services.state_estimator.qda import QDA

LEVELS = ("under", "optimal", "over")


def _three_classes(n: int = 120, p: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    r = np.random.default_rng(seed)
    centres = np.array([[-2.5] + [0.0] * (p - 1), [0.0] * p, [2.5] + [0.5] * (p - 1)])
    X = np.vstack([r.normal(size=(n, p)) + c for c in centres])
    return X, np.repeat(np.array(LEVELS), n)


def _binary(n: int = 150, p: int = 4, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    r = np.random.default_rng(seed)
    y = np.repeat(np.array(["easier", "harder"]), n)
    shift = np.zeros(p)
    shift[: p // 2] = 1.5  # only the first half of the variables are informative
    X = r.normal(size=(2 * n, p)) + np.outer(y == "harder", shift)
    return X, y


# ---- multiclass -------------------------------------------------------------------------


@pytest.mark.parametrize("wrapper", [OneVsRest, Pairwise])
@pytest.mark.parametrize("base", [LDA, QDA, KALDA, ADIM])
def test_multiclass_three_levels(wrapper, base):
    X, y = _three_classes()
    m = wrapper(base).fit(X, y)
    assert m.classes_.tolist() == sorted(LEVELS)
    Xt, yt = _three_classes(seed=5)
    # > 0.7, not more: "optimal vs rest" is not linearly separable, which hurts linear OvR
    assert np.mean(m.predict(Xt) == yt) > 0.7
    assert m.decision_function(Xt).shape == (len(Xt), 3)
    assert len(m.estimators_) == 3
    assert hasattr(m, "partial_fit") == hasattr(base(), "partial_fit")


class _Const:
    """A stub binary classifier whose decision is a constant set after fit."""

    def __init__(self) -> None:
        self.value = 0.0

    def fit(self, X: np.ndarray, y: np.ndarray) -> _Const:
        self.classes_ = np.unique(y)
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        return np.full(len(X), self.value)


def test_pairwise_ties_broken_by_summed_decisions():
    X, y = _three_classes(n=10)
    m = Pairwise(_Const).fit(X, y)
    i_of = {c: i for i, c in enumerate(m.classes_)}  # optimal, over, under
    assert [tuple(p) for p in m.pairs_] == [(0, 1), (0, 2), (1, 2)]
    # a 1-1-1 cycle: (0,1) → 1 by 0.5, (0,2) → 0 by 2, (1,2) → 2 by 1
    for est, v in zip(m.estimators_, (0.5, -2.0, 1.0), strict=True):
        est.value = v
    np.testing.assert_array_equal(m.votes(X[:2]), [[1, 1, 1], [1, 1, 1]])
    # summed: class 0: −0.5 + 2 = 1.5, class 1: 0.5 − 1 = −0.5, class 2: −2 + 1 = −1
    assert m.predict(X[:1])[0] == m.classes_[0] and i_of["optimal"] == 0
    # a clear majority wins however large the other decisions
    for est, v in zip(m.estimators_, (100.0, 100.0, 0.1), strict=True):
        est.value = v
    # (0,1) → 1, (0,2) → 2, (1,2) → 2: two votes for class 2
    np.testing.assert_array_equal(m.votes(X[:1]), [[0, 1, 2]])
    assert m.predict(X[:1])[0] == m.classes_[2]
    assert not hasattr(m, "partial_fit")


def test_pairwise_and_ovr_forward_partial_fit():
    X, y = _three_classes()
    Xs, ys = _three_classes(n=30, seed=7)
    pw = Pairwise(partial(KALDA, uc=0.01)).fit(X, y).partial_fit(Xs, ys)
    for (i, j), est in zip(pw.pairs_, pw.estimators_, strict=True):
        mask = np.isin(y, pw.classes_[[i, j]])
        smask = np.isin(ys, pw.classes_[[i, j]])
        ref = KALDA(uc=0.01).fit(X[mask], y[mask]).partial_fit(Xs[smask], ys[smask])
        np.testing.assert_array_equal(est.weights_, ref.weights_)
    ovr = OneVsRest(ADIM).fit(X, y).partial_fit(Xs, ys)
    for c, est in zip(ovr.classes_, ovr.estimators_, strict=True):
        ref = ADIM().fit(X, (y == c).astype(int)).partial_fit(Xs, (ys == c).astype(int))
        np.testing.assert_array_equal(est.inv_ext_, ref.inv_ext_)
    with pytest.raises(ValueError, match="not among the classes"):
        pw.partial_fit(Xs[:1], np.array(["extreme"]))
    with pytest.raises(AttributeError, match="not adaptive"):
        OneVsRest(LDA).fit(X, y).partial_fit(Xs, ys)


# ---- weighted vote ----------------------------------------------------------------------


def test_weighted_vote_weights_votes_and_decision():
    X, y = _binary(p=4)
    m = WeightedVote(LDA).fit(X, y)
    for i, est in enumerate(m.estimators_):
        acc = np.mean(est.predict(X[:, i : i + 1]) == y)
        assert m.accuracies_[i] == pytest.approx(acc)
        assert est.n_features_in_ == 1
    np.testing.assert_allclose(m.weights_, np.maximum(0.0, 2 * m.accuracies_ - 1))
    assert np.all(m.weights_[:2] > 0.5) and np.all(m.weights_[2:] < 0.2)
    V = m.votes(X)
    assert V.shape == X.shape and set(np.unique(V)) <= {-1.0, 1.0}
    np.testing.assert_allclose(m.decision_function(X), V @ m.weights_)
    assert np.mean(m.predict(X) == y) > 0.75
    assert not hasattr(m, "partial_fit")


def test_weighted_vote_weight_examples_and_undecided():
    X, y = _binary(p=2)
    m = WeightedVote(LDA).fit(X, y)
    for acc, k in ((1.0, 1.0), (0.75, 0.5), (0.5, 0.0), (0.3, 0.0)):
        assert max(0.0, 2 * acc - 1) == k
    m.weights_ = np.zeros(2)  # every variable at chance: undecided
    np.testing.assert_array_equal(m.decision_function(X[:5]), 0.0)
    assert (m.predict(X[:5]) == m.classes_[0]).all()


def test_weighted_vote_partial_fit_keeps_weights():
    X, y = _binary(p=3)
    m = WeightedVote(KALDA).fit(X, y)
    w = m.weights_.copy()
    Xs, ys = _binary(n=20, p=3, seed=9)
    m.partial_fit(Xs, ys)
    np.testing.assert_array_equal(m.weights_, w)
    ref = KALDA().fit(X[:, 1:2], y).partial_fit(Xs[:, 1:2], ys)
    np.testing.assert_array_equal(m.estimators_[1].weights_, ref.weights_)
    with pytest.raises(ValueError, match="not among the classes"):
        m.partial_fit(Xs[:1], np.array(["other"]))


# ---- make and persistence ---------------------------------------------------------------


def test_make():
    assert isinstance(make("lda"), LDA)
    k = make("kalda", uc=0.01, v="adaptive")
    assert isinstance(k, KALDA) and k.uc == 0.01 and k.v == "adaptive"
    v = make("qda", vote=True)
    assert isinstance(v, WeightedVote) and isinstance(v.factory(), QDA)
    assert isinstance(make("adim", n_classes=3), Pairwise)
    assert isinstance(make("adim", n_classes=3, multiclass="ovr"), OneVsRest)
    mv = make("kalda", vote=True, n_classes=3, uc=0.02)
    assert isinstance(mv.estimator_factory(), WeightedVote)
    assert mv.estimator_factory().factory().uc == 0.02
    assert set(METHODS) == {"lda", "qda", "kalda", "adim", "pca-lda", "pca-kalda", "mlp"}
    with pytest.raises(ValueError, match="unknown method"):
        make("svm")
    with pytest.raises(ValueError, match="no parameter"):
        make("lda", uc=0.1)
    with pytest.raises(ValueError, match="n_classes"):
        make("lda", n_classes=1)
    with pytest.raises(ValueError, match="multiclass"):
        make("lda", n_classes=3, multiclass="ovo")


CASES = [
    *[(m, {}, False, 2, "pairwise") for m in METHODS],
    ("kalda", {"uc": 0.01, "v": "adaptive"}, False, 2, "pairwise"),
    ("lda", {"shrinkage": "auto"}, False, 2, "pairwise"),
    *[(m, {}, True, 2, "pairwise") for m in METHODS if m != "mlp"],  # the MLP: no vote
    *[(m, {}, False, 3, mc) for m in METHODS for mc in ("pairwise", "ovr")],
    *[("kalda", {}, True, 3, mc) for mc in ("pairwise", "ovr")],
]


@pytest.mark.parametrize(("method", "params", "vote", "n_classes", "multiclass"), CASES)
def test_model_round_trip(tmp_path, method, params, vote, n_classes, multiclass):
    X, y = _binary(p=4) if n_classes == 2 else _three_classes(p=4)
    m = make(method, vote=vote, n_classes=n_classes, multiclass=multiclass, **params).fit(X, y)
    path = tmp_path / "model.npz"
    names = ["a", "b", "c", "d"]
    save_model(path, m, {"subject": "S01", "fold": 3}, variables=names)
    with np.load(path, allow_pickle=False) as npz:  # no pickled member at all
        for k in npz.files:
            assert npz[k].dtype != object
    loaded = load_model(path)
    r = loaded.estimator
    assert type(r) is type(m)
    assert loaded.variables == tuple(names) and loaded.meta == {"subject": "S01", "fold": 3}
    assert loaded.version == FORMAT_VERSION
    np.testing.assert_array_equal(r.classes_, m.classes_)
    Xt = X[::7] + 0.1
    np.testing.assert_array_equal(r.decision_function(Xt), m.decision_function(Xt))
    np.testing.assert_array_equal(r.predict(Xt), m.predict(Xt))
    assert hasattr(r, "partial_fit") == hasattr(m, "partial_fit")
    if hasattr(m, "partial_fit"):
        m.partial_fit(X[:20], y[:20])
        r.partial_fit(X[:20], y[:20])
        np.testing.assert_array_equal(r.decision_function(Xt), m.decision_function(Xt))
    # the rebuilt factory makes the same kind of sub-model with the same parameters
    if hasattr(r, "estimators_"):
        fresh = (getattr(r, "estimator_factory", None) or r.factory)()
        assert type(fresh) is type(m.estimators_[0])


def _rewrite_header(path, edit) -> None:
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays["__header__"][()]))
    edit(header)
    arrays["__header__"] = np.array(json.dumps(header))
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_model_file_errors(tmp_path):
    X, y = _binary()
    path = tmp_path / "m.npz"
    with pytest.raises(ValueError, match="unfitted"):
        save_model(path, LDA(), {})
    with pytest.raises(ValueError, match="not one of"):
        save_model(path, _Const().fit(X, y), {})
    with pytest.raises(ValueError, match="variable names"):
        save_model(path, LDA().fit(X, y), {}, variables=["x"])
    with pytest.raises(ValueError, match="JSON"):
        save_model(path, LDA().fit(X, y), {"when": object()})

    save_model(path, make("kalda", n_classes=3).fit(*_three_classes()), {})
    _rewrite_header(path, lambda h: h.update(version=FORMAT_VERSION + 1))
    with pytest.raises(ValueError, match="version"):
        load_model(path)

    save_model(path, make("kalda", n_classes=3).fit(*_three_classes()), {})
    _rewrite_header(path, lambda h: h["model"]["children"][1].update({"class": "SVM"}))
    with pytest.raises(ValueError, match="unknown model class 'SVM'"):
        load_model(path)

    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a state-estimator model"):
        load_model(tmp_path / "other.npz")
