"""PCA with varimax (the study's section 4.6) against outside references: scikit-learn's
PCA for the components and its own varimax (``FactorAnalysis``'s rotation) for ours."""

from __future__ import annotations

import numpy as np
import pytest

from services.state_estimator.pca import principal_components, varimax


def _data(seed: int = 4, n: int = 200) -> np.ndarray:
    """Six variables driven by two latent factors (arousal-like, effort-like) plus noise."""
    rng = np.random.default_rng(seed)
    f = rng.normal(size=(n, 2))
    mix = np.array([[0.9, 0.1], [0.8, 0.2], [0.7, 0.0], [0.1, 0.9], [0.2, 0.8], [0.0, 0.6]])
    scale = np.array([10.0, 50.0, 0.5, 2.0, 1.0, 30.0])  # bpm, ms, µS, … : units apart
    return (f @ mix.T + 0.4 * rng.normal(size=(n, 6))) * scale + 100.0


NAMES = ["hr", "hrv", "scl", "scr", "temp", "resp"]


def test_components_and_variance_match_scikit_learns_pca() -> None:
    from sklearn.decomposition import PCA
    from sklearn.preprocessing import StandardScaler

    X = _data()
    ours = principal_components(X, NAMES, variance=0.8)
    Z = StandardScaler().fit_transform(X)
    sk = PCA().fit(Z)
    k = ours.loadings.shape[1]
    assert k == int(np.searchsorted(np.cumsum(sk.explained_variance_ratio_), 0.8) + 1)
    assert np.allclose(ours.explained, sk.explained_variance_ratio_[:k], atol=1e-12)
    for j in range(k):  # the same axes, up to sign
        v = ours.loadings[:, j] / np.linalg.norm(ours.loadings[:, j])
        assert abs(abs(v @ sk.components_[j]) - 1.0) < 1e-9


def test_varimax_matches_scikit_learns_rotation() -> None:
    from sklearn.decomposition._factor_analysis import _ortho_rotation

    L = principal_components(_data(), NAMES).loadings
    ours, R = varimax(L, tol=1e-13, max_iter=5000)
    theirs = _ortho_rotation(L, method="varimax", tol=1e-13, max_iter=5000).T  # (p, k)
    assert theirs.shape == ours.shape
    # the same loadings up to the order and sign of the columns
    for j in range(ours.shape[1]):
        gap = min(min(np.abs(ours[:, j] - t).max(), np.abs(ours[:, j] + t).max())
                  for t in theirs.T)  # fmt: skip
        assert gap < 1e-5, (ours, theirs)
    assert np.allclose(R @ R.T, np.eye(R.shape[0]), atol=1e-12)  # orthogonal


def test_the_rotation_keeps_communalities_and_separates_the_factors() -> None:
    pc = principal_components(_data(), NAMES)
    assert pc.rotated.shape == (6, 2)
    assert np.allclose((pc.loadings**2).sum(axis=1), (pc.rotated**2).sum(axis=1))
    assert np.isclose(pc.explained.sum(), pc.rotated_explained.sum()) and pc.explained.sum() > 0.8
    top = np.argmax(np.abs(pc.rotated), axis=1)  # each variable loads on its own factor
    assert len(set(top[:3])) == 1 and len(set(top[3:])) == 1 and top[0] != top[3]
    assert "| variance explained |" in pc.table() and "RC2" in pc.table()


def test_bad_input_is_one_line() -> None:
    X = _data()
    with pytest.raises(ValueError, match="no spread in scl"):
        principal_components(np.column_stack([X[:, :2], np.ones(200), X[:, 3:]]), NAMES)
    with pytest.raises(ValueError, match="PCA needs 3"):
        principal_components(X[:2], NAMES)
    with pytest.raises(ValueError, match="variance must be"):
        principal_components(X, NAMES, variance=1.5)


@pytest.mark.parametrize("label", ["LABEL", "LABEL_HL"])
def test_pca_lda_equals_scikit_learns_pipeline_on_real_people(label: str) -> None:
    """pca-lda by leave-one-subject-out on the real exergame table (97 features, each
    person's own z-score) against scikit-learn's StandardScaler → PCA(0.8) → LDA in the
    same folds (measured: 0.848 and 0.913 for both)."""
    from sklearn.decomposition import PCA
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.model_selection import LeaveOneGroupOut, cross_val_predict
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from services.state_estimator.evaluate import leave_one_subject_out
    from services.state_estimator.table import read_table
    from tests.support import DATA

    other = "LABEL_HL" if label == "LABEL" else "LABEL"
    t = read_table(DATA / "gdd_exergame" / "features_all.csv", subject_column="SubjectID",
                   label_column=label, exclude=[other], normalise="subject")  # fmt: skip
    ours = leave_one_subject_out(t, "pca-lda", group=t.names)
    pipe = make_pipeline(StandardScaler(), PCA(0.8, svd_solver="full"),
                         LinearDiscriminantAnalysis())  # fmt: skip
    theirs = cross_val_predict(pipe, t.X, t.y, groups=t.subject, cv=LeaveOneGroupOut())
    assert abs(ours.accuracy - float(np.mean(theirs == t.y))) <= 0.03
    assert ours.accuracy > 0.8


def test_pca_kalda_adapts_and_saves(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from services.state_estimator.methods import load_model, make, save_model
    from services.state_estimator.pca import PCAReduced

    X = _data()
    y = np.where(X[:, 0] + X[:, 3] / 5 > np.median(X[:, 0] + X[:, 3] / 5), "hi", "lo")
    model = make("pca-kalda", vote=True).fit(X[:150], y[:150])
    assert isinstance(model, PCAReduced) and model.components_.shape == (2, 6)
    before = model.predict(X[150:])
    assert np.mean(before == y[150:]) > 0.65  # chance: 0.5
    model.partial_fit(X[150:160], y[150:160])  # projected, then the vote's KALDAs learn
    save_model(tmp_path / "m.npz", model)
    back = load_model(tmp_path / "m.npz").estimator
    assert isinstance(back, PCAReduced) and back.variance == 0.8
    assert np.array_equal(back.predict(X), model.predict(X))
    assert not hasattr(make("pca-lda"), "partial_fit")  # LDA does not adapt: neither does it
    with pytest.raises(ValueError, match="no parameter"):
        make("lda", variance=0.9)
