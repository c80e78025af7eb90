"""State-estimator classifier cores: shrinkage, LDA, QDA, KALDA, ADIM, against numpy and
scikit-learn (a test-only reference), and the drifting-stream comparison."""

from __future__ import annotations

import ast
import time
from pathlib import Path

import numpy as np
import pytest
from sklearn.covariance import ledoit_wolf
from sklearn.covariance import ledoit_wolf_shrinkage as sk_lw_shrinkage
from sklearn.discriminant_analysis import (
    LinearDiscriminantAnalysis,
    QuadraticDiscriminantAnalysis,
)

from services.state_estimator.adim import ADIM
from services.state_estimator.kalda import KALDA, V_FLOOR
from services.state_estimator.lda import LDA
from services.state_estimator.qda import QDA
from services.state_estimator.shrinkage import (
    MAX_CONDITION,
    ledoit_wolf_shrinkage,
    regularised_covariance,
    shrunk_covariance,
)

SE = Path(__file__).resolve().parents[2] / "services" / "state_estimator"
MINE = ("shrinkage", "lda", "qda", "kalda", "adim", "multiclass", "fusion", "methods")


def _two_gaussians(
    n: int = 200, p: int = 4, sep: float = 2.0, seed: int = 0, labels=(0, 1)
) -> tuple[np.ndarray, np.ndarray]:
    """n per class, class 2 shifted by ``sep`` along a fixed direction, different covariances."""
    r = np.random.default_rng(seed)
    d = np.linspace(1.0, -0.5, p)
    d /= np.linalg.norm(d)
    L1 = np.eye(p) + 0.3 * r.normal(size=(p, p))
    L2 = np.eye(p) + 0.3 * r.normal(size=(p, p))
    X1 = r.normal(size=(n, p)) @ L1.T
    X2 = r.normal(size=(n, p)) @ L2.T + sep * d
    y = np.array([labels[0]] * n + [labels[1]] * n)
    return np.vstack([X1, X2]), y


def _drifting_stream(
    seed: int, n: int = 2100, p: int = 5, drift: float = 4.0, sep: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """Two unit-covariance classes ``sep`` apart whose means both move ``drift`` along the
    discriminant direction over the stream (linearly in time)."""
    r = np.random.default_rng(seed)
    y = r.integers(0, 2, n)
    d = np.ones(p) / np.sqrt(p)
    t = np.arange(n) / n
    mu = np.outer(t * drift, d) + np.outer((y - 0.5) * sep, d)
    return r.normal(size=(n, p)) + mu, y


def test_product_code_does_not_import_sklearn():
    for name in MINE:
        tree = ast.parse((SE / f"{name}.py").read_text())
        for node in ast.walk(tree):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [node.module or ""]
            assert not any(m.split(".")[0] == "sklearn" for m in mods), name


# ---- shrinkage --------------------------------------------------------------------------


def test_shrunk_covariance_formula_keeps_trace():
    r = np.random.default_rng(0)
    A = r.normal(size=(6, 4))
    S = A.T @ A
    out = shrunk_covariance(S, 0.3)
    np.testing.assert_allclose(out, 0.7 * S + 0.3 * np.trace(S) / 4 * np.eye(4))
    assert np.trace(out) == pytest.approx(np.trace(S))
    np.testing.assert_allclose(shrunk_covariance(S, 1.0), np.trace(S) / 4 * np.eye(4))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        shrunk_covariance(S, 1.5)
    with pytest.raises(ValueError, match="square"):
        shrunk_covariance(A, 0.1)


@pytest.mark.parametrize("shape", [(50, 3), (20, 30), (200, 33), (5, 2)])
def test_ledoit_wolf_matches_sklearn(shape):
    r = np.random.default_rng(sum(shape))
    X = r.normal(size=shape) @ r.normal(size=(shape[1], shape[1])) + 3.0
    alpha = ledoit_wolf_shrinkage(X)
    assert alpha == pytest.approx(sk_lw_shrinkage(X), rel=1e-12, abs=1e-15)
    cov_sk, alpha_sk = ledoit_wolf(X)
    assert alpha == pytest.approx(alpha_sk, rel=1e-12, abs=1e-15)
    Xc = X - X.mean(axis=0)
    np.testing.assert_allclose(shrunk_covariance(Xc.T @ Xc / len(X), alpha), cov_sk, rtol=1e-10)


def test_shrinkage_rule_only_when_needed():
    r = np.random.default_rng(3)
    X = r.normal(size=(100, 5))
    S, a = regularised_covariance(X)
    assert a == 0.0
    np.testing.assert_allclose(S, np.cov(X.T, ddof=0))
    # n ≤ p: singular sample covariance -> Ledoit–Wolf
    Xs = r.normal(size=(10, 12))
    S, a = regularised_covariance(Xs)
    assert a == pytest.approx(ledoit_wolf_shrinkage(Xs)) and 0 < a < 1
    assert np.linalg.cond(S) <= MAX_CONDITION
    # n > p but collinear: ill-conditioned -> shrunk to cond ≤ 1e10
    Xc = np.column_stack([X, X[:, 0] + X[:, 1]])
    S, a = regularised_covariance(Xc)
    assert a > 0 and np.linalg.cond(S) <= MAX_CONDITION * 1.0001
    # "auto" always, a float as given
    assert regularised_covariance(X, "auto")[1] == pytest.approx(ledoit_wolf_shrinkage(X))
    assert regularised_covariance(X, 0.25)[1] == 0.25
    np.testing.assert_allclose(regularised_covariance(X, ddof=1)[0], np.cov(X.T, ddof=1))


def test_shrinkage_errors():
    with pytest.raises(ValueError, match="at least 2 samples"):
        regularised_covariance(np.ones((1, 3)))
    with pytest.raises(ValueError, match="zero variance"):
        regularised_covariance(np.ones((10, 3)))
    with pytest.raises(ValueError, match="shrinkage must be"):
        regularised_covariance(np.random.default_rng(0).normal(size=(10, 2)), "lw")


# ---- LDA --------------------------------------------------------------------------------


def test_lda_agrees_with_sklearn_lsqr_on_balanced_data():
    """Σ₁ + Σ₂ = 2 × sklearn's pooled (prior-weighted) covariance and the log-prior is 0,
    so D = sklearn's decision / 2."""
    n = 150
    X, y = _two_gaussians(n=n, p=5, sep=1.5, seed=1)
    ours = LDA().fit(X, y)
    sk = LinearDiscriminantAnalysis(solver="lsqr").fit(X, y)
    Xt, _ = _two_gaussians(n=500, p=5, sep=1.5, seed=2)
    np.testing.assert_array_equal(ours.predict(Xt), sk.predict(Xt))
    D, Dsk = ours.decision_function(Xt), sk.decision_function(Xt)
    assert np.all(np.sign(D) == np.sign(Dsk))
    np.testing.assert_allclose(D, Dsk / 2, rtol=1e-8, atol=1e-10)
    w, wsk = ours.coef_, sk.coef_[0]
    np.testing.assert_allclose(w / np.linalg.norm(w), wsk / np.linalg.norm(wsk), atol=1e-10)


def test_lda_definition_and_string_labels():
    X, y = _two_gaussians(n=80, p=3, seed=4, labels=("harder", "easier"))
    m = LDA().fit(X, y)
    assert m.classes_.tolist() == ["easier", "harder"]  # sorted like sklearn
    mu1, mu2 = X[y == "easier"].mean(0), X[y == "harder"].mean(0)
    S = np.cov(X[y == "easier"].T, ddof=0) + np.cov(X[y == "harder"].T, ddof=0)
    w = np.linalg.solve(S, mu2 - mu1)
    np.testing.assert_allclose(m.coef_, w)
    assert m.intercept_ == pytest.approx(-w @ (mu1 + mu2) / 2)
    assert m.predict(mu2[None])[0] == "harder" and m.decision_function(mu2[None])[0] > 0
    assert m.predict(mu1[None])[0] == "easier"


def test_classifier_input_errors():
    X, y = _two_gaussians(n=30, p=3)
    for cls in (LDA, QDA, KALDA, ADIM):
        Xn = X.copy()
        Xn[3, 1] = np.nan
        with pytest.raises(ValueError, match="NaN"):
            cls().fit(Xn, y)
        m = cls().fit(X, y)
        with pytest.raises(ValueError, match="NaN"):
            m.predict(Xn)
        with pytest.raises(ValueError, match="features"):
            m.predict(X[:, :2])
        with pytest.raises(ValueError, match="2-D"):
            m.predict(X[0])
        with pytest.raises(ValueError, match="exactly 2 classes"):
            cls().fit(X, np.arange(len(X)) % 3)
        with pytest.raises(ValueError, match="one label per row"):
            cls().fit(X, y[:-1])


def test_lda_qda_small_n_are_regularised():
    r = np.random.default_rng(5)
    X = r.normal(size=(16, 10))
    y = np.repeat([0, 1], 8)
    X[y == 1] += 1.0
    for cls in (LDA, QDA, ADIM):
        m = cls().fit(X, y)
        assert np.all(m.shrinkage_ > 0)
        assert np.isfinite(m.decision_function(X)).all()
    # KALDA: HᵀH (11 × 11 from 16 samples) is fine, from 8 samples it is singular -> ridge
    k = KALDA().fit(X[4:12], y[4:12])
    assert np.isfinite(k.weights_).all() and np.all(np.linalg.eigvalsh(k.A_) > 0)
    assert np.isfinite(k.partial_fit(X, y).decision_function(X)).all()


# ---- QDA --------------------------------------------------------------------------------


def test_qda_mahalanobis_equals_numpy_from_sklearn_fit():
    X, y = _two_gaussians(n=120, p=4, seed=6)
    ours = QDA().fit(X, y)
    sk = QuadraticDiscriminantAnalysis(store_covariance=True).fit(X, y)
    Xt, _ = _two_gaussians(n=200, p=4, seed=7)
    ref = np.column_stack(
        [
            np.einsum("ij,jk,ik->i", Xt - mu, np.linalg.inv(S), Xt - mu)
            for mu, S in zip(sk.means_, sk.covariance_, strict=True)
        ]
    )
    np.testing.assert_allclose(ours.mahalanobis(Xt), ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours.covariances_, np.array(sk.covariance_), rtol=1e-9)
    D = ours.decision_function(Xt)
    np.testing.assert_allclose(D, np.sqrt(ref[:, 0]) - np.sqrt(ref[:, 1]), rtol=1e-9, atol=1e-9)


def test_qda_predictions_agree_with_sklearn_for_equal_covariances():
    """Class 2 = class 1 shifted: identical sample covariances (equal log-dets), equal sizes
    (equal priors), so sklearn's rule reduces to comparing Mahalanobis distances."""
    r = np.random.default_rng(8)
    X1 = r.normal(size=(150, 3)) @ np.array([[1.0, 0.3, 0.0], [0.0, 1.0, 0.2], [0.0, 0.0, 0.7]])
    X = np.vstack([X1, X1 + np.array([1.2, -0.4, 0.5])])
    y = np.repeat(["low", "high"], 150)
    ours = QDA().fit(X, y)
    sk = QuadraticDiscriminantAnalysis().fit(X, y)
    Xt = r.normal(size=(2000, 3)) * 1.5 + 0.5
    np.testing.assert_array_equal(ours.predict(Xt), sk.predict(Xt))
    assert ours.predict(ours.means_[1][None])[0] == ours.classes_[1]


# ---- KALDA ------------------------------------------------------------------------------


def _stationary(n: int, p: int = 5, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    r = np.random.default_rng(seed)
    y = r.integers(0, 2, n)
    return r.normal(size=(n, p)) + np.outer(y - 0.5, np.linspace(1.0, -1.0, p)), y


def _lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    H = np.hstack([np.ones((len(X), 1)), X])
    return np.linalg.lstsq(H, 2.0 * y - 1.0, rcond=None)[0]


def _raw(m: KALDA) -> np.ndarray:
    """[b, w] in the original units (the filter works on standardised inputs)."""
    return np.r_[m.intercept_, m.coef_]


def test_kalda_fit_is_batch_least_squares():
    X, y = _stationary(300)
    m = KALDA().fit(X, y)
    np.testing.assert_allclose(_raw(m), _lstsq(X, y), rtol=1e-10, atol=1e-12)
    Z = (X - X.mean(axis=0)) / X.std(axis=0)
    H = np.hstack([np.ones((300, 1)), Z])
    np.testing.assert_allclose(m.A_, (1 - m.uc) * np.linalg.inv(H.T @ H), rtol=1e-9)
    np.testing.assert_allclose(m.decision_function(X), H @ m.weights_)
    np.testing.assert_allclose(m.decision_function(X), X @ m.coef_ + m.intercept_)


def test_kalda_uc0_is_recursive_least_squares():
    """UC = 0, fixed v: fit on 50 samples then partial_fit on the rest == batch LS on all.
    (Adaptive v weighs each sample by its own v, so it is a weighted LS: not tested here.)"""
    X, y = _stationary(1000)
    m = KALDA(uc=0.0).fit(X[:50], y[:50]).partial_fit(X[50:], y[50:])
    np.testing.assert_allclose(_raw(m), _lstsq(X, y), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("v", ["fixed", "adaptive"])
def test_kalda_small_uc_converges_to_batch_least_squares(v):
    X, y = _stationary(6000)
    ls = _lstsq(X, y)
    errs = []
    for uc in (1e-3, 1e-4, 1e-5):
        m = KALDA(uc=uc, v=v).fit(X[:100], y[:100]).partial_fit(X[100:], y[100:])
        errs.append(np.linalg.norm(_raw(m) - ls) / np.linalg.norm(ls))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 2e-3, errs


def test_kalda_adaptive_v_tracks_residual_variance():
    X, y = _stationary(6000)
    H = np.hstack([np.ones((len(X), 1)), X])
    mse = np.mean((2.0 * y - 1.0 - H @ _lstsq(X, y)) ** 2)
    m = KALDA(uc=1e-3, v="adaptive").fit(X[:100], y[:100]).partial_fit(X[100:], y[100:])
    assert m.v_ >= V_FLOOR
    assert m.v_ == pytest.approx(mse, rel=0.2)
    assert KALDA(uc=0.01).fit(X[:100], y[:100]).partial_fit(X[100:], y[100:]).v_ == 0.99


@pytest.mark.parametrize(
    ("cls", "params"),
    [
        (KALDA, {}),
        (KALDA, {"uc": 0.02}),
        (KALDA, {"v": "adaptive"}),
        (ADIM, {}),
        (ADIM, {"uc": 0.02}),
    ],
)
def test_partial_fit_one_at_a_time_equals_one_call(cls, params):
    X, y = _stationary(400, seed=9)
    a = cls(**params).fit(X[:60], y[:60])
    b = cls(**params).fit(X[:60], y[:60])
    for i in range(60, 400):
        a.partial_fit(X[i : i + 1], y[i : i + 1])
    b.partial_fit(X[60:], y[60:])
    for k in vars(a):
        if k.endswith("_"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def test_kalda_state_symmetric_and_errors():
    X, y = _stationary(500)
    m = KALDA().fit(X[:100], y[:100]).partial_fit(X[100:], y[100:])
    np.testing.assert_array_equal(m.A_, m.A_.T)
    assert np.all(np.linalg.eigvalsh(m.A_) > 0)
    assert m.n_updates_ == 400
    with pytest.raises(ValueError, match="call fit"):
        KALDA().partial_fit(X, y)
    with pytest.raises(ValueError, match="not among the classes"):
        m.partial_fit(X[:2], np.array([0, 7]))
    with pytest.raises(ValueError, match="uc"):
        KALDA(uc=1.0).fit(X, y)
    with pytest.raises(ValueError, match="v must be"):
        KALDA(v="auto").fit(X, y)


# ---- ADIM -------------------------------------------------------------------------------


def test_adim_tracked_inverse_equals_direct_update():
    """1000 Sherman–Morrison steps vs E updated directly and inverted by numpy."""
    X, y = _stationary(1200, p=6, seed=10)
    uc = 0.01
    m = ADIM(uc=uc).fit(X[:200], y[:200])
    E = []
    for c in (0, 1):
        Dc = np.hstack([np.ones((np.sum(y[:200] == c), 1)), X[:200][y[:200] == c]])
        E.append(Dc.T @ Dc / len(Dc))  # mean of d dᵀ
    for c in (0, 1):
        np.testing.assert_allclose(m.inv_ext_[c], np.linalg.inv(E[c]), rtol=1e-9, atol=1e-9)
    m.partial_fit(X[200:], y[200:])
    for x, c in zip(X[200:], y[200:], strict=True):
        d = np.concatenate([[1.0], x])
        E[c] = (1 - uc) * E[c] + uc * np.outer(d, d)
    for c in (0, 1):
        ref = np.linalg.inv(E[c])
        np.testing.assert_allclose(m.inv_ext_[c], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        np.testing.assert_array_equal(m.inv_ext_[c], m.inv_ext_[c].T)
    assert m.n_updates_.sum() == 1000

    # dᵀE⁻¹d − 1 is the Mahalanobis distance with the biased mean/covariance E encodes
    Xt = X[:50]
    for c in (0, 1):
        mu = E[c][1:, 0]
        S = E[c][1:, 1:] - np.outer(mu, mu)
        ref = np.einsum("ij,jk,ik->i", Xt - mu, np.linalg.inv(S), Xt - mu)
        np.testing.assert_allclose(m.mahalanobis(Xt)[:, c], ref, rtol=1e-8, atol=1e-9)
    d = np.sqrt(m.mahalanobis(Xt))
    np.testing.assert_allclose(m.decision_function(Xt), d[:, 0] - d[:, 1])


def test_adim_fit_distance_is_biased_mahalanobis():
    X, y = _two_gaussians(n=100, p=3, seed=11, labels=("a", "b"))
    m = ADIM().fit(X, y)
    for i, c in enumerate(m.classes_):
        Xc = X[y == c]
        mu, S = Xc.mean(0), np.cov(Xc.T, ddof=0)
        ref = np.einsum("ij,jk,ik->i", X - mu, np.linalg.inv(S), X - mu)
        np.testing.assert_allclose(m.mahalanobis(X)[:, i], ref, rtol=1e-9, atol=1e-9)
    assert m.predict(X[y == "b"].mean(0)[None])[0] == "b"
    with pytest.raises(ValueError, match="call fit"):
        ADIM().partial_fit(X, y)


# ---- drifting stream --------------------------------------------------------------------


def test_adaptive_methods_beat_static_ones_on_drifting_means():
    """Two unit-covariance classes 2 apart (p = 5) whose means both drift 4 units along the
    discriminant over 2100 samples; fit on the first 100, then predict-then-update on the next
    2000 (LDA and QDA only predict). Measured accuracies (seeds 0, 1, 2):
    LDA 0.631/0.636/0.597, QDA 0.632/0.627/0.584, KALDA 0.823/0.825/0.837,
    ADIM 0.786/0.796/0.773 (uc = 0.005)."""
    for seed in range(3):
        X, y = _drifting_stream(seed)
        acc = {}
        for name, m in (("lda", LDA()), ("qda", QDA()), ("kalda", KALDA()), ("adim", ADIM())):
            m.fit(X[:100], y[:100])
            ok = 0
            for i in range(100, 2100):
                ok += int(m.predict(X[i : i + 1])[0] == y[i])
                if hasattr(m, "partial_fit"):
                    m.partial_fit(X[i : i + 1], y[i : i + 1])
            acc[name] = ok / 2000
        static = max(acc["lda"], acc["qda"])
        assert min(acc["kalda"], acc["adim"]) > static + 0.1, acc


# ---- speed ------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [KALDA, ADIM])
def test_single_sample_partial_fit_is_fast_at_p33(cls):
    """Generous bound (1 ms) against regressions to per-step inversions; typical is tens of µs."""
    r = np.random.default_rng(12)
    X, y = r.normal(size=(600, 33)), r.integers(0, 2, 600)
    m = cls().fit(X[:200], y[:200])
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for i in range(200, 600):
            m.partial_fit(X[i : i + 1], y[i : i + 1])
        best = min(best, (time.perf_counter() - t0) / 400)
    assert best < 1e-3, f"{best * 1e6:.0f} µs per sample"


@pytest.mark.parametrize("method", ["lda", "kalda"])
def test_a_voter_that_cannot_be_fitted_abstains_and_the_vote_goes_on(tmp_path: Path, method: str):
    """A variable with no spread (as per-subject z-scoring leaves a feature constant within
    a person) made the whole vote fail; now its voter abstains: weight 0, decision 0, the
    vote's predictions those of the other variables, and the model saves and loads."""
    from services.state_estimator.fusion import Abstain
    from services.state_estimator.methods import load_model, make, save_model

    rng = np.random.default_rng(3)
    y = np.repeat(np.array(["a", "b"]), 40)
    good = rng.normal(size=(80, 2)) + (y == "b")[:, None] * 1.5
    X = np.column_stack([good[:, 0], np.zeros(80), good[:, 1]])
    vote = make(method, vote=True).fit(X, y)
    # LDA refuses a singular covariance; KALDA's regularised least squares fits it anyway
    assert isinstance(vote.estimators_[1], Abstain) == (method == "lda")
    assert vote.weights_[1] == 0.0
    without = make(method, vote=True).fit(good, y)
    assert np.array_equal(vote.predict(X), without.predict(good))
    assert np.allclose(vote.decision_function(X), without.decision_function(good))
    if method == "kalda":  # online: the others learn, the abstainer does not fail
        vote.partial_fit(X[:5], y[:5])
    save_model(tmp_path / "m.npz", vote)
    back = load_model(tmp_path / "m.npz").estimator
    assert type(back.estimators_[1]) is type(vote.estimators_[1])
    assert np.array_equal(back.predict(X), vote.predict(X))
    fresh = back.factory()  # the factory is the method's, not the abstainer's
    assert type(fresh).__name__ == method.upper()
