"""Offline evaluation: LOSO, adaptive updates, accuracy, tables, JSON, train-on/test-on."""

from __future__ import annotations

import argparse
import io
import json
import math
from typing import Any, ClassVar

import numpy as np
import pytest

from services.state_estimator import evaluate as ev
from services.state_estimator.dataset import Dataset
from services.state_estimator.variables import ALL_NAMES, GROUPS

# ---------------------------------------------------------------------------
# stand-ins: a dataset with the contract's fields, groups over its columns
# ---------------------------------------------------------------------------

NAMES = ALL_NAMES
PERF = [NAMES.index(n) for n in GROUPS["performance"]]
# in the performance group, column 0 is "difficulty" and 1 is "period": the fakes below
# carry the subject's index in "difficulty"
assert GROUPS["performance"][:2] == ("difficulty", "period")


def make_dataset(
    subjects: dict[str, str],
    periods: int = 8,
    *,
    seed: int = 0,
    separation: float = 0.0,
    shuffle: bool = True,
) -> Dataset:
    """``subjects`` maps subject → population. The three percentages of the performance
    group separate the classes by ``separation`` SDs; every other variable is noise
    but "difficulty" (the subject's index) and "period" (the period)."""
    rng = np.random.default_rng(seed)
    rows = []
    for i, (s, pop) in enumerate(subjects.items()):
        for p in range(periods):
            label = "harder" if p % 2 else "easier"
            sign = 1.0 if label == "harder" else -1.0
            x = rng.standard_normal(len(NAMES))
            x[PERF[0]], x[PERF[1]] = i, p
            x[PERF[2:]] += sign * separation / 2
            rows.append((x, label, s, pop, p))
    order = rng.permutation(len(rows)) if shuffle else np.arange(len(rows))
    rows = [rows[k] for k in order]
    n = len(rows)
    return Dataset(
        X=np.array([r[0] for r in rows], dtype=float),
        names=NAMES,
        y=np.array([r[1] for r in rows]),
        subject=np.array([r[2] for r in rows]),
        population=np.array([r[3] for r in rows]),
        period=np.array([r[4] for r in rows]),
        difficulty=np.zeros(n),
        challenge=np.zeros(n),
    )


SUBJECTS = {"s1": "control", "s2": "control", "s3": "control", "s4": "chronic", "s5": "chronic"}


class Recorder:
    """Records what it is fitted on, asked about and updated with (column 0 = subject id,
    column 1 = period, in the ``performance`` group)."""

    log: ClassVar[list[tuple[Any, ...]]] = []

    def __init__(self, method: str, *, vote: bool = False, n_classes: int = 2) -> None:
        self.method = method
        self.updates = 0

    def fit(self, X: np.ndarray, y: np.ndarray) -> Recorder:
        self.classes_ = np.unique(y)
        Recorder.log.append(("fit", frozenset(X[:, 0].astype(int).tolist())))
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        Recorder.log.append(("predict", int(X[0, 0]), int(X[0, 1]), self.updates))
        return np.array(["harder"] * len(X), dtype=object)

    def partial_fit(self, X: np.ndarray, y: np.ndarray) -> Recorder:
        self.updates += 1
        Recorder.log.append(("update", int(X[0, 0]), int(X[0, 1]), str(y[0])))
        return self


@pytest.fixture
def recorder() -> type[Recorder]:
    Recorder.log = []
    return Recorder


class SkLDA:
    """scikit-learn's LDA in the contract's shape (test-only reference)."""

    def __init__(self, method: str, *, vote: bool = False, n_classes: int = 2) -> None:
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

        self.inner = LinearDiscriminantAnalysis()

    def fit(self, X: np.ndarray, y: np.ndarray) -> SkLDA:
        self.inner.fit(X, y)
        self.classes_ = self.inner.classes_
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.inner.predict(X)

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        return self.inner.decision_function(X)


class Threshold:
    """``harder`` when the first input > 0."""

    def __init__(self, method: str, *, vote: bool = False, n_classes: int = 2) -> None:
        pass

    def fit(self, X: np.ndarray, y: np.ndarray) -> Threshold:
        self.classes_ = np.array(["easier", "harder"], dtype=object)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.where(X[:, 0] > 0, "harder", "easier").astype(object)


# ---------------------------------------------------------------------------
# LOSO
# ---------------------------------------------------------------------------


def test_loso_never_trains_on_the_held_out_subject(recorder: type[Recorder]) -> None:
    ds = make_dataset(SUBJECTS)
    scores = ev.leave_one_subject_out(ds, "lda", group="performance", factory=recorder)
    all_ids = set(range(len(SUBJECTS)))
    fold_train: frozenset[int] | None = None
    tested_by_fold: dict[frozenset[int], set[int]] = {}
    for entry in recorder.log:
        if entry[0] == "fit":
            fold_train = entry[1]
            tested_by_fold[fold_train] = set()
        elif entry[0] == "predict":
            assert fold_train is not None
            assert entry[1] not in fold_train
            tested_by_fold[fold_train].add(entry[1])
    assert len(tested_by_fold) == len(SUBJECTS)
    for train, tested in tested_by_fold.items():
        assert len(tested) == 1 and train == all_ids - tested
    assert [s.subject for s in scores.subjects] == sorted(SUBJECTS, key=list(ds.subject).index)
    assert all(s.train_rows == 8 * 4 for s in scores.subjects)


@pytest.mark.parametrize("method", ["kalda", "adim"])
def test_adaptive_update_after_prediction_with_true_label_in_period_order(
    recorder: type[Recorder], method: str
) -> None:
    ds = make_dataset(SUBJECTS, shuffle=True)
    scores = ev.leave_one_subject_out(ds, method, group="performance", factory=recorder)
    assert scores.adaptive
    tests = [e for e in recorder.log if e[0] != "fit"]
    assert len(tests) == 2 * len(ds.y)
    by_subject: dict[int, list[tuple[Any, ...]]] = {}
    for e in tests:
        by_subject.setdefault(e[1], []).append(e)
    for events in by_subject.values():
        for k in range(0, len(events), 2):
            pred, upd = events[k], events[k + 1]
            period = k // 2
            assert pred[0] == "predict" and pred[2] == period
            assert pred[3] == period  # one update per earlier period, none before predicting
            assert upd[0] == "update" and upd[2] == period
            assert upd[3] == ("harder" if period % 2 else "easier")  # the true label


def test_static_methods_and_no_adaptive_update_do_not_update(recorder: type[Recorder]) -> None:
    ds = make_dataset(SUBJECTS)
    for method, update in (("lda", True), ("qda", True), ("kalda", False)):
        recorder.log = []
        ev.leave_one_subject_out(
            ds, method, group="performance", adaptive_update=update, factory=recorder
        )
        assert not [e for e in recorder.log if e[0] == "update"]
        # still classified in period order
        for sid in range(len(SUBJECTS)):
            periods = [e[2] for e in recorder.log if e[0] == "predict" and e[1] == sid]
            assert periods == sorted(periods) == list(range(8))


# ---------------------------------------------------------------------------
# accuracy arithmetic and skipped periods
# ---------------------------------------------------------------------------


def constructed() -> Dataset:
    # s1: 4 periods, predictions right on 3; s2: 5 periods, one NaN, right on 2 of 4;
    # s3: 2 periods, both NaN (nothing classified)
    p1 = [1, 1, -1, -1, 1, -1, -1, np.nan, -1, np.nan, np.nan]
    y = ["harder", "harder", "easier", "harder"]
    y += ["harder", "harder", "easier", "easier", "harder"]
    y += ["easier", "harder"]
    subject = ["s1"] * 4 + ["s2"] * 5 + ["s3"] * 2
    n = len(y)
    X = np.full((n, len(NAMES)), np.nan)
    X[:, PERF] = 1.0
    X[:, PERF[0]] = p1
    return Dataset(
        X=X,
        names=NAMES,
        y=np.array(y),
        subject=np.array(subject),
        population=np.array(["control"] * n),
        period=np.arange(n),
        difficulty=np.zeros(n),
        challenge=np.zeros(n),
    )


def test_accuracy_arithmetic_and_skipped_rows() -> None:
    scores = ev.leave_one_subject_out(constructed(), "lda", group="performance", factory=Threshold)
    s1, s2, s3 = scores.subjects
    assert (s1.correct, s1.n, s1.skipped) == (3, 4, 0)
    assert (s2.correct, s2.n, s2.skipped) == (2, 4, 1)
    assert (s3.correct, s3.n, s3.skipped) == (0, 0, 2)
    assert s1.accuracy == 0.75 and s2.accuracy == 0.5 and math.isnan(s3.accuracy)
    assert (scores.correct, scores.n, scores.skipped) == (5, 8, 3)
    assert scores.accuracy == 5 / 8
    assert scores.subject_mean == pytest.approx((0.75 + 0.5) / 2)
    # training drops the NaN rows of the other subjects and counts them
    assert (s1.train_rows, s1.train_dropped) == (4, 3)
    assert (s2.train_rows, s2.train_dropped) == (4, 2)
    assert (s3.train_rows, s3.train_dropped) == (8, 1)
    assert scores.per_subject["s1"] == 0.75


def test_bad_arguments_are_one_line_value_errors() -> None:
    ds = make_dataset({"s1": "control"})
    with pytest.raises(ValueError, match="two subjects"):
        ev.leave_one_subject_out(ds, "lda", group="all", factory=Threshold)
    ds = make_dataset(SUBJECTS)
    with pytest.raises(ValueError, match="unknown group 'nope'"):
        ev.leave_one_subject_out(ds, "lda", group="nope", factory=Threshold)
    with pytest.raises(ValueError, match="unknown method 'svm'"):
        ev.evaluate(ds, ["svm"], factory=Threshold)
    with pytest.raises(ValueError, match="no variable zz"):
        ev.leave_one_subject_out(ds, "lda", group=("difficulty", "zz"), factory=Threshold)


# ---------------------------------------------------------------------------
# the 40 configurations, tables, JSON, progress
# ---------------------------------------------------------------------------


class FailingQDA(Threshold):
    def fit(self, X: np.ndarray, y: np.ndarray) -> FailingQDA:
        raise np.linalg.LinAlgError("singular covariance\nin class harder")


def factory(method: str, *, vote: bool = False, n_classes: int = 2) -> Any:
    if method == "qda" and vote:
        return FailingQDA(method)
    return Threshold(method)


def test_evaluate_runs_every_configuration_and_renders_both_tables() -> None:
    ds = make_dataset(SUBJECTS, separation=4.0)
    calls: list[tuple[int, int]] = []
    result = ev.evaluate(ds, progress=lambda d, t: calls.append((d, t)), factory=factory)
    assert len(result.scores) == 40
    assert calls[0] == (0, 40) and calls[-1] == (40, 40) and len(calls) == 41
    keys = {(s.method, s.vote, s.group) for s in result.scores}
    assert len(keys) == 40
    failed = result.get("qda", True, "all")
    assert failed is not None and failed.error == "singular covariance in class harder"
    text = ev.render_tables(result)
    assert "One multivariate classifier" in text
    assert "Weighted vote of univariate classifiers" in text
    header_lines = [ln for ln in text.splitlines() if ln.startswith("| Method")]
    assert len(header_lines) == 2
    for h in header_lines:
        cols = [c.strip() for c in h.strip("|").split("|")]
        assert cols == [
            "Method",
            "performance",
            "haptics",
            "psychophysiology",
            "performance + haptics",
            "all",
        ]
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "Method" not in ln]
    assert [r.split("|")[1].strip() for r in rows] == ["LDA", "QDA", "KALDA", "ADIM"] * 2
    lda_perf = result.get("lda", False, "performance")
    assert lda_perf is not None
    assert f"{100 * lda_perf.accuracy:.1f} % (n=40)" in rows[0]
    assert "not evaluated: singular covariance" in text
    assert all(len(r.split("|")) == 8 for r in rows)


def test_json_is_strict_with_nulls_for_nan() -> None:
    result = ev.evaluate(constructed(), ["lda", "qda"], ["performance"], factory=factory)

    def no_constants(name: str) -> None:
        raise AssertionError(f"non-strict JSON constant {name}")

    text = ev.to_json(result)
    data = json.loads(text, parse_constant=no_constants)
    assert data["protocol"] == "leave-one-subject-out"
    assert len(data["configurations"]) == 4
    conf = next(c for c in data["configurations"] if (c["method"], c["vote"]) == ("lda", False))
    assert conf["accuracy"] == 5 / 8 and conf["n"] == 8 and conf["skipped"] == 3
    assert conf["subjects"][2]["accuracy"] is None
    bad = next(c for c in data["configurations"] if (c["method"], c["vote"]) == ("qda", True))
    assert bad["accuracy"] is None and bad["error"]


def test_workers_give_the_same_result() -> None:
    ds = make_dataset(SUBJECTS, separation=2.0)
    one = ev.evaluate(ds, ["lda", "kalda"], ["performance", "haptics"], factory=Threshold)
    two = ev.evaluate(
        ds, ["lda", "kalda"], ["performance", "haptics"], factory=Threshold, workers=2
    )
    assert [s.as_dict() for s in one.scores] == [s.as_dict() for s in two.scores]


def test_text_progress_bar() -> None:
    buf = io.StringIO()
    bar = ev.TextProgress(buf, width=10)
    bar(0, 40)
    bar(10, 40)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("[----------] 0/40") and "ETA ?" in lines[0]
    assert lines[1].startswith("[##--------] 10/40 configurations") and "ETA" in lines[1]


# ---------------------------------------------------------------------------
# train on one population, test on another
# ---------------------------------------------------------------------------


def test_train_on_test_on_uses_disjoint_populations(recorder: type[Recorder]) -> None:
    ds = make_dataset(SUBJECTS)
    train = ev.select_population(ds, "control")
    test = ev.select_population(ds, "chronic")
    assert set(train.population) == {"control"} and set(test.population) == {"chronic"}
    assert len(train.y) == 24 and len(test.y) == 16 and train.X.shape == (24, len(NAMES))
    scores = ev.train_on_test_on(train, test, "kalda", group="performance", factory=recorder)
    fits = [e for e in recorder.log if e[0] == "fit"]
    assert fits == [("fit", frozenset({0, 1, 2}))]  # s1..s3, once
    preds = [e for e in recorder.log if e[0] == "predict"]
    assert {e[1] for e in preds} == {3, 4}
    # each test subject starts from the trained model: no update carried over
    for sid in (3, 4):
        first = next(e for e in preds if e[1] == sid)
        assert first[2] == 0 and first[3] == 0
    assert [s.subject for s in scores.subjects] == sorted(
        {"s4", "s5"}, key=list(test.subject).index
    )
    assert all(s.population == "chronic" for s in scores.subjects)
    with pytest.raises(ValueError, match="in both the training and the test set"):
        ev.train_on_test_on(ds, test, "lda", group="performance", factory=recorder)
    with pytest.raises(ValueError, match=r"no population .subacute.*control, chronic"):
        ev.select_population(ds, "subacute")


def test_evaluate_main_train_on_test_on(monkeypatch: pytest.MonkeyPatch) -> None:
    ds = make_dataset(SUBJECTS, separation=4.0)
    monkeypatch.setattr(ev, "load_dataset", lambda paths: ds)
    monkeypatch.setattr(ev, "_default_factory", lambda: SkLDA)
    monkeypatch.setattr(ev, "_known_methods", lambda factory: ev.METHOD_ORDER)
    parser = argparse.ArgumentParser()
    ev.add_arguments(argparse.ArgumentParser(), parser)
    args = parser.parse_args(
        [
            "x.npz",
            "--train-on",
            "control",
            "--test-on",
            "chronic",
            "--methods",
            "lda",
            "--groups",
            "performance,haptics",
            "--no-vote",
            "--json",
            "--no-progress",
        ]
    )
    out, err = io.StringIO(), io.StringIO()
    assert ev.evaluate_main(args, out=out, err=err) == 0
    data = json.loads(out.getvalue())
    assert data["protocol"] == "trained on control, tested on chronic"
    assert data["train_subjects"] == 3 and data["n_subjects"] == 2
    assert [c["group"] for c in data["configurations"]] == ["performance", "haptics"]
    assert data["configurations"][0]["accuracy"] > 0.85
    args = parser.parse_args(["x.npz", "--train-on", "control"])
    with pytest.raises(ValueError, match="go together"):
        ev.evaluate_main(args, out=out, err=err)


# ---------------------------------------------------------------------------
# a synthetic separable dataset with a real LDA
# ---------------------------------------------------------------------------


def test_lda_is_accurate_on_the_informative_group_and_at_chance_on_noise() -> None:
    subjects = {f"s{i}": "control" for i in range(8)}
    ds = make_dataset(subjects, periods=40, separation=4.0, seed=3)
    informative = ev.leave_one_subject_out(ds, "lda", group="performance", factory=SkLDA)
    noise = ev.leave_one_subject_out(ds, "lda", group="haptics", factory=SkLDA)
    assert informative.n == 320 and informative.accuracy > 0.93
    assert 0.4 < noise.accuracy < 0.6


def test_load_dataset_errors(tmp_path: Any) -> None:
    with pytest.raises(ValueError, match="file not found"):
        ev.load_dataset([tmp_path / "missing.npz"])
    with pytest.raises(ValueError, match=r"no dataset\.npz in this directory"):
        ev.load_dataset([tmp_path])
    with pytest.raises(ValueError, match="file not found"):
        ev.load_dataset([tmp_path / "missing.mcap"])
    (tmp_path / "a.mcap").write_bytes(b"")
    with pytest.raises(ValueError, match=r"mix of \.mcap"):
        ev.load_dataset([tmp_path / "a.mcap", tmp_path / "b.npz"])
    with pytest.raises(ValueError, match="no dataset given"):
        ev.load_dataset([])


# ---------------------------------------------------------------------------
# with the real classifiers, dataset files and model files
# ---------------------------------------------------------------------------


def _parsers() -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    train, evaluate = argparse.ArgumentParser(), argparse.ArgumentParser()
    ev.add_arguments(train, evaluate)
    return train, evaluate


def test_evaluate_main_all_40_configurations_with_the_real_methods(tmp_path: Any) -> None:
    ds = make_dataset(SUBJECTS, periods=12, separation=4.0, seed=5)
    ds.save(tmp_path / "dataset.npz")
    _, parser = _parsers()
    out, err = io.StringIO(), io.StringIO()
    assert ev.evaluate_main(parser.parse_args([str(tmp_path)]), out=out, err=err) == 0
    text = out.getvalue()
    assert "updated after each tested period" in text
    assert text.count("| LDA |") == 2 and text.count("| ADIM |") == 2
    assert "40/40 configurations" in err.getvalue()
    out = io.StringIO()
    args = parser.parse_args(
        [
            *(str(tmp_path / "dataset.npz"), "--json", "--no-progress", "--groups", "performance"),
            *("--methods", "lda,kalda", "adim", "--no-adaptive-update"),
        ]
    )
    assert ev.evaluate_main(args, out=out, err=err) == 0
    data = json.loads(out.getvalue())
    assert len(data["configurations"]) == 6 and data["adaptive_update"] is False
    by = {(c["method"], c["vote"], c["group"]): c for c in data["configurations"]}
    for method in ("lda", "kalda", "adim"):
        for vote in (False, True):
            c = by[(method, vote, "performance")]
            assert c["error"] is None and c["n"] == 60, c
            assert c["accuracy"] > 0.85, c
            assert c["adaptive"] == (method != "lda")


def test_train_main_fits_the_whole_dataset_and_saves_a_model(tmp_path: Any) -> None:
    from services.state_estimator.methods import load_model

    ds = make_dataset(SUBJECTS, periods=12, separation=4.0, seed=5)
    ds.save(tmp_path / "dataset.npz")
    parser, _ = _parsers()
    model_path = tmp_path / "model.npz"
    args = parser.parse_args(
        [
            str(tmp_path),
            "--method",
            "kalda",
            "--vote",
            "--group",
            "performance",
            "--out",
            str(model_path),
        ]
    )
    out = io.StringIO()
    assert ev.train_main(args, out=out) == 0
    assert "60 periods of 5 subjects" in out.getvalue()
    loaded = load_model(model_path)
    assert loaded.variables == GROUPS["performance"]
    assert loaded.meta["method"] == "kalda" and loaded.meta["vote"] is True
    assert loaded.meta["group"] == "performance" and loaded.meta["train_periods"] == 60
    X = ds.select("performance").X
    assert np.mean(loaded.estimator.predict(X) == ds.y) > 0.85
    bad = parser.parse_args(
        [str(tmp_path), "--method", "lda", "--group", "all", "--out", str(tmp_path / "no/m.npz")]
    )
    with pytest.raises(ValueError, match="directory not found"):
        ev.train_main(bad, out=out)


def test_hold_or_step_holds_a_weak_or_contradicted_vote():
    """A soft vote under 20 % of the summed weights holds, as does a soft vote that points
    the other way than the hard one; a multivariate model always steps."""
    import math

    from services.state_estimator.verdict import HOLD_FRACTION, hold_or_step

    assert HOLD_FRACTION == 0.2
    assert hold_or_step(3.0, 10.0) == 1 and hold_or_step(-3.0, 10.0) == -1
    assert hold_or_step(1.9, 10.0) == 0 and hold_or_step(-1.9, 10.0) == 0
    # the hard vote is clear, the soft one is weak: hold; soft clear: step the hard way
    assert hold_or_step(8.0, 10.0, soft=1.9) == 0 and hold_or_step(-8.0, 10.0, soft=-1.9) == 0
    assert hold_or_step(8.0, 10.0, soft=2.1) == 1 and hold_or_step(-8.0, 10.0, soft=-2.1) == -1
    assert hold_or_step(1.0, 10.0, soft=2.1) == 1  # the hard vote's size does not matter
    assert hold_or_step(8.0, 10.0, soft=-2.1) == 0  # contradicted
    assert hold_or_step(0.01, math.nan) == 1 and hold_or_step(-0.01, math.nan) == -1


@pytest.mark.parametrize("method", ["pca-lda", "pca-kalda", "mlp"])
def test_train_offers_the_studys_other_estimators(tmp_path: Any, method: str) -> None:
    """``mimics train --method pca-lda|pca-kalda|mlp``: a model file that loads and
    predicts as the fitted model did; the MLP has no weighted vote."""
    from services.state_estimator.methods import load_model

    ds = make_dataset(SUBJECTS, periods=12, separation=4.0, seed=5)
    ds.save(tmp_path / "dataset.npz")
    parser, _ = _parsers()
    path = tmp_path / f"{method}.npz"
    argv = [str(tmp_path), "--method", method, "--group", "performance", "--out", str(path)]
    out = io.StringIO()
    assert ev.train_main(parser.parse_args(argv), out=out) == 0
    assert ev.METHOD_LABELS[method] in out.getvalue()
    loaded = load_model(path)
    assert loaded.meta["method"] == method
    X = ds.select("performance").X
    assert np.mean(loaded.estimator.predict(X) == ds.y) > 0.85
    if method == "mlp":
        with pytest.raises(ValueError, match="no weighted vote"):
            ev.train_main(parser.parse_args([*argv, "--vote"]), out=out)
