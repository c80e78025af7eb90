"""services.state_estimator.mlp: Levenberg–Marquardt against a teacher network, gradient
descent, scipy's MINPACK LM and finite differences; MATLAB's damping schedule and stops;
the classifier's API; and leave-one-subject-out on the real gdd_exergame table beside
scikit-learn's MLPClassifier (a test-only reference)."""

from __future__ import annotations

import ast
import inspect
import math
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import least_squares
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPClassifier
from threadpoolctl import threadpool_limits

from services.state_estimator.mlp import (
    MIN_SPLIT_ROWS,
    MLP,
    STOP_REASONS,
    Network,
    levenberg_marquardt,
    nguyen_widrow,
)
from tests.support import DATA

MODULE = Path(__file__).resolve().parents[2] / "services" / "state_estimator" / "mlp.py"
SELECTED_7 = DATA / "gdd_exergame" / "selected_7.csv"


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread() -> Iterator[None]:
    # 364×364 systems: multi-threaded OpenBLAS is slower at this size, much slower on a
    # loaded machine (a parallel test run), so pin one thread for this file's timing.
    with threadpool_limits(1):
        yield


def _teacher() -> tuple[Network, np.ndarray, np.ndarray]:
    """A 2-4-2 net's outputs on 30 inputs: a student of the same shape can fit them exactly."""
    net = Network(2, 4, 2)
    Z = np.random.default_rng(7).uniform(-1.0, 1.0, (30, 2))
    T = net.outputs(nguyen_widrow(Z, 4, 2, np.random.default_rng(100)), Z)
    return net, Z, T


def _start(Z: np.ndarray) -> np.ndarray:
    return nguyen_widrow(Z, 4, 2, np.random.default_rng(0))


def _sse(e: np.ndarray) -> float:
    return float(e @ e)


def _blobs(n: int = 40, k: int = 3, p: int = 3, seed: int = 0, sep: float = 3.0):
    """``n`` rows per class, class ``c`` centred at ``sep`` along axis ``c`` (p ≥ k)."""
    r = np.random.default_rng(seed)
    y = np.repeat(np.arange(k), n)
    X = sep * np.eye(k, max(p, k))[y] + r.normal(0.0, 1.0, (n * k, max(p, k)))
    return X, y


def test_product_code_does_not_import_sklearn() -> None:
    for node in ast.walk(ast.parse(MODULE.read_text())):
        if isinstance(node, ast.Import | ast.ImportFrom):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]
            assert not any((m or "").split(".")[0] == "sklearn" for m in mods)


# ---- 1. precision on a problem a net can fit exactly --------------------------------------


def test_lm_fits_a_teacher_network_to_machine_precision() -> None:
    net, Z, T = _teacher()
    w0 = _start(Z)
    res = levenberg_marquardt(lambda w: net.residuals(w, Z, T), lambda w: net.jacobian(w, Z), w0)
    assert _sse(net.residuals(w0, Z, T)) > 10.0  # a real start, far from the teacher
    assert res.sse < 1e-12
    assert res.sse == pytest.approx(_sse(net.residuals(res.w, Z, T)), rel=1e-9, abs=1e-30)
    assert res.stop_reason in ("min_grad", "goal")
    assert res.n_epochs < 50  # measured: 8 epochs to 2e-19
    np.testing.assert_allclose(net.outputs(res.w, Z), T, atol=1e-8)


# ---- 2. LM against gradient descent, same start -------------------------------------------


def test_lm_needs_far_fewer_epochs_than_gradient_descent() -> None:
    """Measured: LM reaches SSE 4.7e-5 in 5 epochs; gradient descent at its best rate
    (0.01; 0.02 diverges) needs 17 736 epochs, 3 500 times more (LM's SSE after 3 epochs,
    0.088: GD 427 epochs; after 8 epochs, 2e-19: GD not in 100 000)."""
    net, Z, T = _teacher()
    w0 = _start(Z)

    def fun(w: np.ndarray) -> np.ndarray:
        return net.residuals(w, Z, T)

    n_lm = 5
    res = levenberg_marquardt(fun, lambda w: net.jacobian(w, Z), w0, max_epochs=n_lm)
    assert res.stop_reason == "max_epochs" and res.n_epochs == n_lm
    target = res.sse
    start = _sse(fun(w0))
    assert target < 1e-4 * start
    budget = 50 * n_lm
    best_gd = math.inf
    for lr in (1e-3, 3e-3, 1e-2, 2e-2, 3e-2):  # E = eᵀe, ∇E = 2Jᵀe
        w = w0.copy()
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(budget):
                w = w - lr * 2.0 * net.jacobian(w, Z).T @ fun(w)
            s = _sse(fun(w))
        if np.isfinite(s):
            best_gd = min(best_gd, s)
    assert best_gd < 0.1 * start  # gradient descent does work...
    assert best_gd > target  # ...but 50× LM's epochs do not reach LM's error


# ---- 3. outside references: MINPACK LM and finite differences -----------------------------


def test_scipy_minpack_lm_from_the_same_start_also_reaches_zero() -> None:
    net, Z, T = _teacher()
    w0 = _start(Z)

    def fun(w: np.ndarray) -> np.ndarray:
        return net.residuals(w, Z, T)

    def jac(w: np.ndarray) -> np.ndarray:
        return net.jacobian(w, Z)

    ours = levenberg_marquardt(fun, jac, w0)
    ref = least_squares(fun, w0, jac=jac, method="lm")
    assert ref.success
    assert 2.0 * ref.cost < 1e-12 and ours.sse < 1e-12
    # the same minimum (the teacher's function), not just the same error
    np.testing.assert_allclose(net.outputs(ours.w, Z), net.outputs(ref.x, Z), atol=1e-8)


@pytest.mark.parametrize("shape", [(3, 4, 2), (1, 1, 2), (5, 7, 4)])
def test_analytic_jacobian_equals_central_differences(shape: tuple[int, int, int]) -> None:
    net = Network(*shape)
    r = np.random.default_rng(sum(shape))
    Z = r.normal(0.0, 1.0, (6, net.n_in))
    T = r.normal(0.0, 1.0, (6, net.n_out))
    w = r.normal(0.0, 0.8, net.n_params)
    J = net.jacobian(w, Z)
    assert J.shape == (6 * net.n_out, net.n_params)
    h = 1e-6
    Jn = np.empty_like(J)
    for i in range(net.n_params):
        d = np.zeros(net.n_params)
        d[i] = h
        Jn[:, i] = (net.residuals(w + d, Z, T) - net.residuals(w - d, Z, T)) / (2.0 * h)
    assert np.max(np.abs(J - Jn)) <= 1e-6 * np.max(np.abs(J))


def test_pack_unpack_round_trip_and_layout() -> None:
    net = Network(3, 5, 2)
    w = np.arange(net.n_params, dtype=float)
    W1, b1, W2, b2 = net.unpack(w)
    assert (W1.shape, b1.shape, W2.shape, b2.shape) == ((3, 5), (5,), (5, 2), (2,))
    np.testing.assert_array_equal(net.pack(W1, b1, W2, b2), w)
    Z = np.random.default_rng(0).normal(size=(4, 3))
    np.testing.assert_allclose(net.outputs(w * 1e-2, Z), _manual(w * 1e-2, net, Z))


def _manual(w: np.ndarray, net: Network, Z: np.ndarray) -> np.ndarray:
    W1, b1, W2, b2 = net.unpack(w)
    out = np.empty((len(Z), net.n_out))
    for r, z in enumerate(Z):
        h = [math.tanh(sum(z[i] * W1[i, j] for i in range(net.n_in)) + b1[j]) for j in range(5)]
        for k in range(net.n_out):
            out[r, k] = sum(h[j] * W2[j, k] for j in range(5)) + b2[k]
    return out


# ---- 4. the damping schedule and the stopping rules ---------------------------------------


def test_mu_rises_tenfold_after_a_failed_trial_and_falls_tenfold_after_a_success() -> None:
    net, Z, T = _teacher()
    res = levenberg_marquardt(
        lambda w: net.residuals(w, Z, T), lambda w: net.jacobian(w, Z), _start(Z)
    )
    mus, ok, ep = res.mu_tried, res.accepted, res.trial_epoch
    assert mus[0] == 1e-3
    assert ok.sum() >= 5 and (~ok).sum() >= 2  # this start has failed trials
    for i in range(1, len(mus)):
        if ok[i - 1]:  # success: next epoch, μ × 0.1
            assert ep[i] == ep[i - 1] + 1 and mus[i] == mus[i - 1] * 0.1
        else:  # failure: same epoch, μ × 10
            assert ep[i] == ep[i - 1] and mus[i] == mus[i - 1] * 10.0
    assert res.mu == mus[-1] * 0.1  # it ended on a success
    assert np.all(np.diff(res.sse_history) < 0)  # every epoch took a step that lowered E
    # one accepted trial per epoch
    np.testing.assert_array_equal(np.bincount(ep[ok]), [0] + [1] * res.n_epochs)


def test_custom_schedule_factors_are_used() -> None:
    net, Z, T = _teacher()
    res = levenberg_marquardt(
        lambda w: net.residuals(w, Z, T),
        lambda w: net.jacobian(w, Z),
        _start(Z),
        mu=0.5,
        mu_dec=0.25,
        mu_inc=4.0,
        max_epochs=15,
    )
    mus, ok = res.mu_tried, res.accepted
    assert mus[0] == 0.5
    for i in range(1, len(mus)):
        assert mus[i] == mus[i - 1] * (0.25 if ok[i - 1] else 4.0)


def test_mu_max_stop_when_every_step_fails() -> None:
    """A sign-flipped Jacobian makes every LM step an ascent step on a linear problem."""
    r = np.random.default_rng(3)
    M = r.normal(size=(12, 4))
    b = r.normal(size=12)
    w0 = np.zeros(4)
    res = levenberg_marquardt(lambda w: M @ w - b, lambda w: -M, w0, mu_max=1e3)
    assert res.stop_reason == "mu_max"
    np.testing.assert_allclose(res.mu_tried, 10.0 ** np.arange(-3, 4), rtol=1e-12)
    assert not res.accepted.any() and res.n_epochs == 1
    assert res.mu > 1e3
    np.testing.assert_array_equal(res.w, w0)
    # the right Jacobian solves the same linear problem (Gauss–Newton step: exact)
    good = levenberg_marquardt(lambda w: M @ w - b, lambda w: M, w0)
    np.testing.assert_allclose(good.w, np.linalg.lstsq(M, b, rcond=None)[0], atol=1e-9)


def test_max_epochs_stop() -> None:
    X, y = _blobs()
    m = MLP(hidden=6, max_epochs=3, validation_fraction=0.0).fit(X, y)
    assert m.stop_reason_ == "max_epochs" and m.n_epochs_ == 3 and m.best_epoch_ == 3


def test_validation_stop_keeps_the_best_validation_weights() -> None:
    """A 1-10-1 net on 20 noisy points overfits; 6 epochs without a better validation
    error stop it, and the weights returned are those of the best validation epoch."""
    r = np.random.default_rng(5)
    net = Network(1, 10, 1)
    Z = r.uniform(-2.0, 2.0, (40, 1))
    T = np.sin(2.0 * Z) + r.normal(0.0, 0.3, (40, 1))
    Ztr, Ttr, Zva, Tva = Z[:20], T[:20], Z[20:], T[20:]
    seen: list[tuple[np.ndarray, float]] = []
    res = levenberg_marquardt(
        lambda w: net.residuals(w, Ztr, Ttr),
        lambda w: net.jacobian(w, Ztr),
        nguyen_widrow(Ztr, 10, 1, np.random.default_rng(0)),
        validation=lambda w: _sse(net.residuals(w, Zva, Tva)),
        callback=lambda epoch, w, sse, val: seen.append((w.copy(), val)),
    )
    assert res.stop_reason == "max_fail"
    assert res.n_epochs == res.best_epoch + 6 and len(seen) == res.n_epochs + 1
    vals = np.array([v for _, v in seen])
    np.testing.assert_array_equal(vals, res.val_history)
    assert res.best_epoch == int(np.argmin(vals)) and res.val_sse == vals.min()
    assert np.all(vals[res.best_epoch + 1 :] >= res.val_sse)
    np.testing.assert_array_equal(res.w, seen[res.best_epoch][0])
    assert res.sse == res.sse_history[res.best_epoch]
    # training kept improving after the best validation epoch: it was overfitting
    assert res.sse_history[-1] < res.sse


def test_classifier_reports_its_stop_and_split_errors() -> None:
    X, y = _blobs(n=50, k=3, sep=1.0, seed=2)
    m = MLP(hidden=20).fit(X, y)
    assert m.stop_reason_ in STOP_REASONS
    assert np.isfinite(m.val_sse_) and np.isfinite(m.train_sse_)
    assert 0.0 <= m.test_score_ <= 1.0
    assert 0 <= m.best_epoch_ <= m.n_epochs_


# ---- 5. real data: leave-one-subject-out beside scikit-learn ------------------------------


def test_loso_on_selected_7_is_close_to_sklearn_mlp() -> None:
    """23 subjects × 4 levels, 7 features z-scored per subject, leave one subject out.

    Measured (3 seeds each): ours ``MLP(hidden=10, test_fraction=0)`` 0.768 (0.804,
    0.783, 0.717); ``MLPClassifier((10,), tanh, lbfgs)`` 0.764 (0.750, 0.804, 0.739). The
    left-out subject is the test set here, so the MLP's own 20 % test part is not held
    out as well (with it, hidden=10: 0.649). MATLAB's full default, hidden=30 with
    60/20/20, is poor on 88 rows (364 weights, 53 training rows): 0.596 over 5 seeds
    (0.52–0.65), beside ``MLPClassifier((30,), lbfgs)`` 0.735 (0.72–0.76). Chance: 0.25.
    """
    frame = pd.read_csv(SELECTED_7)
    subject = frame.pop("SubjectID").to_numpy()
    y = frame.pop("LABEL").to_numpy()
    by = frame.groupby(subject)  # per-subject z-score (SD with n − 1)
    X = ((frame - by.transform("mean")) / by.transform("std")).to_numpy()
    assert X.shape == (92, 7) and len(np.unique(subject)) == 23

    def loso(make) -> float:
        pred = np.empty_like(y)
        for s in np.unique(subject):
            out = subject == s
            pred[out] = make().fit(X[~out], y[~out]).predict(X[out])
        return float(np.mean(pred == y))

    seeds = (0, 1, 2)
    ours = [loso(lambda s=s: MLP(hidden=10, test_fraction=0.0, random_state=s)) for s in seeds]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        ref = [
            loso(
                lambda s=s: MLPClassifier(
                    (10,), activation="tanh", solver="lbfgs", max_iter=2000, random_state=s
                )
            )
            for s in seeds
        ]
    print(f"LOSO selected_7: ours {np.round(ours, 3)}, sklearn {np.round(ref, 3)}")
    assert np.mean(ours) >= np.mean(ref) - 0.1
    assert min(ours) > 0.25 + 0.25  # well above chance in every seed


# ---- 6. the classifier's API ----------------------------------------------------------------


def test_same_random_state_same_weights_other_state_other_weights() -> None:
    X, y = _blobs()
    a, b, c = (MLP(hidden=8, random_state=s).fit(X, y) for s in (3, 3, 4))
    for k in ("W1_", "b1_", "W2_", "b2_"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert not np.array_equal(a.W1_, c.W1_)


def test_proba_rows_sum_to_one_and_agree_with_predict() -> None:
    X, y = _blobs(k=4, sep=1.5)
    m = MLP(hidden=8).fit(X, y)
    P = m.predict_proba(X)
    assert P.shape == (len(X), 4) and np.all(P >= 0)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(m.classes_[np.argmax(P, axis=1)], m.predict(X))
    assert m.decision_function(X).shape == (len(X), 4)
    # a row whose outputs are all ≤ 0 falls back to the softmax, still summing to 1
    m.b2_ = m.b2_ - 100.0
    P = m.predict_proba(X[:5])
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(m.classes_[np.argmax(P, axis=1)], m.predict(X[:5]))


def test_two_classes_decision_sign_means_second_class_and_string_labels() -> None:
    X, yi = _blobs(k=2, sep=3.0, seed=1)
    y = np.array(["low", "high"])[yi]
    m = MLP(hidden=5).fit(X, y)
    assert m.classes_.tolist() == ["high", "low"]
    d = m.decision_function(X)
    assert d.shape == (len(X),)
    np.testing.assert_array_equal(m.predict(X), np.where(d > 0, "low", "high"))
    P = m.predict_proba(X)
    np.testing.assert_array_equal(P[:, 1] > P[:, 0], d > 0)
    assert m.score(X, y) > 0.8


def test_split_is_stratified_60_20_20_and_small_data_trains_on_all() -> None:
    X, y = _blobs(n=50, k=2, sep=4.0)
    m = MLP(hidden=4).fit(X, y)
    assert np.isfinite(m.test_score_) and m.test_score_ > 0.9 and np.isfinite(m.val_sse_)
    rows = np.r_[0:5, 50:54]  # both classes, MIN_SPLIT_ROWS − 1 rows
    assert len(rows) == MIN_SPLIT_ROWS - 1
    small = MLP(hidden=3).fit(X[rows], y[rows])
    assert math.isnan(small.test_score_) and math.isnan(small.val_sse_)
    none = MLP(hidden=3, validation_fraction=0.0, test_fraction=0.0).fit(X, y)
    assert math.isnan(none.test_score_) and math.isnan(none.val_sse_)
    assert none.stop_reason_ != "max_fail"


def test_split_sizes() -> None:
    from services.state_estimator.mlp import _split

    yi = np.repeat(np.arange(3), [20, 10, 2])
    tr, va, te = _split(yi, 3, 0.2, 0.2, np.random.default_rng(0))
    assert sorted(np.concatenate([tr, va, te]).tolist()) == list(range(32))
    assert np.bincount(yi[va], minlength=3).tolist() == [4, 2, 0]
    assert np.bincount(yi[te], minlength=3).tolist() == [4, 2, 0]
    assert np.bincount(yi[tr], minlength=3).tolist() == [12, 6, 2]


@pytest.mark.parametrize(
    ("X", "y", "match"),
    [
        (np.array([[0.0, np.nan], [1.0, 2.0]] * 5), np.array([0, 1] * 5), "NaN"),
        (np.ones((10, 2)), np.zeros(10), "at least 2 classes"),
        (np.ones((10, 2)), np.array([0, 1] * 4), "one label per row"),
        (np.ones(10), np.array([0, 1] * 5), "2-D"),
    ],
)
def test_bad_fit_inputs_are_value_errors(X, y, match) -> None:
    with pytest.raises(ValueError, match=match):
        MLP(hidden=2).fit(X, y)


def test_bad_predict_inputs_and_params_are_value_errors() -> None:
    X, y = _blobs()
    m = MLP(hidden=3).fit(X, y)
    with pytest.raises(ValueError, match="features"):
        m.predict(X[:, :2])
    with pytest.raises(ValueError, match="NaN"):
        m.predict_proba(np.full((1, 3), np.nan))
    with pytest.raises(ValueError, match="hidden"):
        MLP(hidden=0).fit(X, y)
    with pytest.raises(ValueError, match="fraction"):
        MLP(validation_fraction=0.5, test_fraction=0.5).fit(X, y)


def test_rebuilt_from_params_and_fitted_attributes_predicts_identically() -> None:
    """As the model saver does: every ``*_`` attribute is an array or a scalar, and a model
    built from the constructor parameters with those attributes set is the same model."""
    X, y = _blobs(k=3)
    y = np.array(["a", "b", "c"])[y]
    m = MLP(hidden=7, mu=3e-3, max_fail=4, random_state=11).fit(X, y)
    params = {p: getattr(m, p) for p in inspect.signature(MLP).parameters}
    assert params["hidden"] == 7 and params["mu"] == 3e-3
    fitted = {k: v for k, v in vars(m).items() if k.endswith("_") and not k.startswith("_")}
    for k in ("classes_", "n_features_in_", "W1_", "b1_", "W2_", "b2_", "mean_", "scale_"):
        assert k in fitted
    for k in ("n_epochs_", "stop_reason_", "train_sse_", "val_sse_", "mu_", "test_score_"):
        assert k in fitted
    for k, v in fitted.items():
        array = isinstance(v, np.ndarray) and v.dtype != object
        assert array or isinstance(v, bool | int | float | str), k
    clone = MLP(**params)
    for k, v in fitted.items():
        setattr(clone, k, np.array(v) if isinstance(v, np.ndarray) else v)
    Xn = np.random.default_rng(9).normal(size=(25, 3))
    np.testing.assert_array_equal(clone.predict(Xn), m.predict(Xn))
    np.testing.assert_array_equal(clone.predict_proba(Xn), m.predict_proba(Xn))
    np.testing.assert_array_equal(clone.decision_function(Xn), m.decision_function(Xn))


def test_init_stores_parameters_only() -> None:
    m = MLP()
    assert not [k for k in vars(m) if k.endswith("_")]
    defaults = {p: v.default for p, v in inspect.signature(MLP).parameters.items()}
    assert defaults == {
        "hidden": 30,
        "mu": 1e-3,
        "mu_dec": 0.1,
        "mu_inc": 10.0,
        "mu_max": 1e10,
        "max_epochs": 1000,
        "max_fail": 6,
        "validation_fraction": 0.2,
        "test_fraction": 0.2,
        "random_state": 0,
        "standardise": True,
    }
    assert vars(m) == defaults


def test_standardise_stores_training_mean_and_sd() -> None:
    X, y = _blobs()
    X = X * [1.0, 100.0, 0.01] + [0.0, 5.0, -3.0]
    m = MLP(hidden=4).fit(X, y)
    np.testing.assert_allclose(m.mean_, X.mean(axis=0))
    np.testing.assert_allclose(m.scale_, X.std(axis=0))
    raw = MLP(hidden=4, standardise=False).fit(X, y)
    np.testing.assert_array_equal(raw.mean_, 0.0)
    np.testing.assert_array_equal(raw.scale_, 1.0)


def test_nguyen_widrow_spreads_hidden_units_over_the_input_range() -> None:
    Z = np.random.default_rng(0).uniform([-3.0, 0.0, 5.0], [1.0, 2.0, 5.0], (50, 3))
    net = Network(3, 6, 2)
    W1, _, W2, b2 = net.unpack(nguyen_widrow(Z, 6, 2, np.random.default_rng(1)))
    np.testing.assert_array_equal(W1[2], 0.0)  # the constant input gets no weight
    # with the two varying inputs mapped to [−1, 1], each unit's weights have norm
    # 2 · 0.7 · 6^(1/2) (tanh's active range [−2, 2])
    span = Z.max(axis=0) - Z.min(axis=0)
    mapped = W1[:2] * (span[:2] / 2.0)[:, None]
    np.testing.assert_allclose(np.linalg.norm(mapped, axis=0), 2 * 0.7 * 6**0.5)
    assert np.all(np.abs(W2) <= 1.0) and np.all(np.abs(b2) <= 1.0)
