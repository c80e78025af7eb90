"""services.offline.gdd_compare against outside references: pandas/scipy on the real
table, scikit-learn's own leave-one-group-out scores, and a small simulated cohort."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pandas as pd
import pytest
from scipy import stats
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.model_selection import LeaveOneGroupOut, cross_val_score
from sklearn.multiclass import OneVsOneClassifier
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from common.ball_game import GAME_LEVELS
from common.sim.subject import SubjectParams
from services.offline import gdd_compare as g
from tests.support import DATA

CSV = DATA / "gdd_exergame" / "features_all.csv"


@pytest.fixture(scope="module")
def real() -> g.LevelTable:
    return g.read_real(CSV)


@pytest.fixture(scope="module")
def frame() -> pd.DataFrame:
    return pd.read_csv(CSV).sort_values(["SubjectID", "LABEL"])


def _wide(frame: pd.DataFrame, column: str) -> pd.DataFrame:
    return frame.pivot(index="SubjectID", columns="LABEL", values=column)


def test_read_real_is_the_csv(real: g.LevelTable, frame: pd.DataFrame) -> None:
    assert len(real.subjects) == 23 and real.levels == (1, 2, 3, 4)
    assert real.names == tuple(g.FEATURES)
    for name, (column, _) in g.FEATURES.items():
        wide = _wide(frame, column).loc[list(real.subjects)]
        np.testing.assert_array_equal(real.feature(name), wide.to_numpy())


@pytest.mark.parametrize("name", list(g.FEATURES))
def test_feature_stats_match_scipy_and_least_squares(
    real: g.LevelTable, frame: pd.DataFrame, name: str
) -> None:
    (st,) = g.feature_stats(real.select((name,)))
    wide = _wide(frame, g.FEATURES[name][0])
    n = len(wide)
    # paired effect size: scipy's paired t is d_z sqrt(n)
    for k, d in zip((2, 3, 4), st.d_vs_first, strict=True):
        t = stats.ttest_rel(wide[k], wide[1]).statistic
        assert d == pytest.approx(t / math.sqrt(n), rel=1e-10)
    for k, d in zip((2, 3, 4), st.d_step, strict=True):
        t = stats.ttest_rel(wide[k], wide[k - 1]).statistic
        assert d == pytest.approx(t / math.sqrt(n), rel=1e-10)
    # residual: ordinary least squares on person and level dummies
    y = frame[g.FEATURES[name][0]].to_numpy()
    design = np.column_stack(
        [pd.get_dummies(frame["SubjectID"]).to_numpy(float),
         pd.get_dummies(frame["LABEL"]).to_numpy(float)[:, 1:]]
    )  # fmt: skip
    _, ss_res, rank, _ = np.linalg.lstsq(design, y, rcond=None)
    assert rank == n + 3
    assert st.residual_sd == pytest.approx(math.sqrt(ss_res[0] / (len(y) - rank)), rel=1e-9)
    level_means = frame.groupby("LABEL")[g.FEATURES[name][0]].mean()
    rng = level_means.max() - level_means.min()
    person_sd = frame.groupby("SubjectID")[g.FEATURES[name][0]].mean().std(ddof=1)
    assert st.spread == pytest.approx(person_sd / rng, rel=1e-10)
    assert st.noise == pytest.approx(st.residual_sd / rng, rel=1e-10)


def test_the_real_cohort_shows_what_the_comparison_rests_on(real: g.LevelTable) -> None:
    """Skin conductance rises level by level; heart rate barely moves and is noisy."""
    scl = g.feature_stats(g.per_subject_z(real.select(("scl",))))[0]
    hr = g.feature_stats(real.select(("hr",)))[0]
    assert all(d > 0.5 for d in scl.d_step)
    assert scl.d_vs_first[0] < scl.d_vs_first[1] < scl.d_vs_first[2]
    assert max(abs(d) for d in hr.d_vs_first) < 0.5
    assert hr.spread > 2 and hr.noise > 1 and scl.noise < 0.3


def _xyg(table: g.LevelTable, feats: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    t = table.select(feats).complete()
    n_s, n_k, n_f = t.values.shape
    return (
        t.values.reshape(n_s * n_k, n_f),
        np.tile(np.asarray(t.levels), n_s),
        np.repeat(np.arange(n_s), n_k),
    )


def test_loso_matches_sklearn(real: g.LevelTable) -> None:
    logo = LeaveOneGroupOut()
    # per-person scaling, every matched feature: the z-scored table, the plain classifiers
    feats = tuple(g.FEATURES)
    X, y, groups = _xyg(g.per_subject_z(real.select(feats)), feats)
    for clf, ref in (
        ("knn", KNeighborsClassifier(5)),
        ("lda", OneVsOneClassifier(LinearDiscriminantAnalysis())),
    ):
        want = cross_val_score(ref, X, y, groups=groups, cv=logo).mean()
        got = g.loso_accuracy(real, feats, classifier=clf, scaling="subject")
        assert got == pytest.approx(want, abs=1e-12), clf
    # global scaling (skin conductance still per person), the pair: the folds' scaler
    feats = g.PAIR
    zt = real.select(feats)
    zt = g.LevelTable(zt.subjects, zt.levels, zt.names, zt.values.copy())
    if "scl" in feats:
        j = feats.index("scl")
        zt.values[:, :, j] = g.per_subject_z(zt).values[:, :, j]
    X, y, groups = _xyg(zt, feats)
    for clf, ref in (
        ("knn", KNeighborsClassifier(5)),
        ("lda", OneVsOneClassifier(LinearDiscriminantAnalysis())),
    ):
        pipe = make_pipeline(StandardScaler(), ref)
        want = cross_val_score(pipe, X, y, groups=groups, cv=logo).mean()
        got = g.loso_accuracy(real, feats, classifier=clf, scaling="global")
        assert got == pytest.approx(want, abs=1e-12), clf
    assert 0.5 < g.loso_accuracy(real, feats) < 0.95  # well above chance (0.25), not perfect


def test_closer_params_keep_the_person_and_widen_the_spread() -> None:
    base = SubjectParams.sample("healthy", seed=11, levels=GAME_LEVELS, subject="x")
    spec = g.CloserSpec()
    a = g.closer_params(base, np.random.default_rng(5), spec)
    b = g.closer_params(base, np.random.default_rng(5), spec)
    assert a == b and a.model == "gdd_closer"
    changed = {"rest_hr_bpm", "rest_hrv_scale", "hr_gain", "hrv_gain", "eda_gain",
               "eda_habituation_per_min", "model"}  # fmt: skip
    same = {f: getattr(base, f) for f in base.__struct_fields__ if f not in changed}
    assert same == {f: getattr(a, f) for f in same}
    # the drawn deviation from the preset's 70 bpm, rescaled from its SD 10 to 14
    assert a.rest_hr_bpm - 70.0 == pytest.approx((base.rest_hr_bpm - 70.0) * 1.4)
    # the reference person is untouched by drawing a closer one
    assert base == msgspec.structs.replace(a, **{f: getattr(base, f) for f in changed})


def test_a_small_simulated_cohort_moves_toward_the_real_one() -> None:
    kw = {"seed": 3, "rest_s": 15.0, "period_s": 15.0}
    default = g.simulate_levels(3, **kw)
    closer = g.simulate_levels(3, closer=g.CloserSpec(), **kw)
    assert default.values.shape == closer.values.shape == (3, 4, 4)
    assert np.isfinite(default.values).all() and np.isfinite(closer.values).all()
    assert default.subjects == closer.subjects
    hr_d, hr_c = (g.feature_stats(t.select(("hr",)))[0] for t in (default, closer))
    # the default subject's heart rate is higher at the top level for everyone, cleanly
    hr = default.feature("hr")
    assert (hr[:, -1] > hr[:, 0] + 5.0).all()
    assert hr_d.noise < 0.5 < hr_c.noise
    assert hr_c.level_range < hr_d.level_range
