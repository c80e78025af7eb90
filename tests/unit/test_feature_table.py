"""A researcher's feature table in `mimics evaluate`: reading, normalising, refusing, and
our leave-one-subject-out LDA against scikit-learn's on real people's data (the
gdd_exergame table: 23 people x 4 levels)."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pytest

from services.state_estimator.evaluate import evaluate_table, leave_one_subject_out
from services.state_estimator.table import read_table
from tests.support import DATA

GDD = DATA / "gdd_exergame" / "features_all.csv"
#: the paper's five selected features as columns of features_all.csv (selected on the whole
#: table by its authors; its own pnn50 is relative to rest, ``oo_pnn50`` in selected_5.csv)
FIVE = ["cvxT_max", "cvxP_max", "CvxT_Range", "EDA_Mobility", "pnn50"]


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "t.csv"
    p.write_text(text, encoding="utf-8")
    return p


def test_the_real_table_is_read_with_its_text_columns_left_out() -> None:
    t = read_table(GDD, subject_column="SubjectID", label_column="LABEL",
                   exclude=["LABEL_HL", "Score"])  # fmt: skip
    assert len(t.y) == 92 and len(set(t.subject.tolist())) == 23
    assert sorted(set(t.y.tolist())) == ["1", "2", "3", "4"]
    assert "Stress" in t.left_out and "LABEL_HL" in t.left_out  # H/L text; excluded
    assert "Stress" not in t.names and "bpm" in t.names and len(t.names) == 97
    assert list(t.period[t.subject == "SBJ_01"]) == [0, 1, 2, 3]


def test_the_papers_own_selected_table_reads_as_is() -> None:
    t = read_table(DATA / "gdd_exergame" / "selected_5.csv", subject_column="SubjectID",
                   label_column="LABEL")  # fmt: skip
    assert t.names == ("$cvxT_{max}$", "$cvxP_{max}$", "$CvxT_{Range}$", "$EDA_{Mobility}$",
                       "$oo_{pnn50}$") and len(t.y) == 92  # fmt: skip


def test_per_subject_normalisation_is_each_persons_own_z_score() -> None:
    t = read_table(GDD, subject_column="SubjectID", label_column="LABEL", features=FIVE,
                   normalise="subject")  # fmt: skip
    raw = read_table(GDD, subject_column="SubjectID", label_column="LABEL", features=FIVE)
    for s in list(dict.fromkeys(t.subject.tolist()))[:3]:
        z = t.X[t.subject == s]
        assert np.allclose(np.nanmean(z, axis=0), 0.0, atol=1e-12)
        x = raw.X[raw.subject == s]
        assert np.allclose(z, (x - x.mean(axis=0)) / x.std(axis=0))


def test_rest_normalisation_uses_the_rest_rows_and_leaves_them_out(tmp_path: Path) -> None:
    p = _write(tmp_path, "s,label,a\nA,rest,1\nA,rest,3\nA,hi,4\nA,lo,2\n"
                         "B,rest,10\nB,rest,10\nB,hi,12\nB,lo,10\n")  # fmt: skip
    t = read_table(p, subject_column="s", label_column="label", normalise="rest",
                   rest_label="rest")  # fmt: skip
    assert t.y.tolist() == ["hi", "lo", "hi", "lo"]
    assert t.X[:2, 0].tolist() == [2.0, 0.0]  # A: rest mean 2, SD 1
    assert t.X[2:, 0].tolist() == [0.0, 0.0]  # B: rest SD 0 -> the feature says nothing


@pytest.mark.parametrize(
    ("text", "kwargs", "why"),
    [
        ("s,label,a\nA,1,x\nA,2,1\nB,1,1\nB,2,2\n", {"features": ["a"]},
         r"line 2: column 'a': 'x' is not a number"),
        ("s,label,a\nA,1,1\nA,2,1\nB,1,1\nB,2,2\n", {"features": ["b"]}, r"no column 'b'"),
        ("s,lab,a\nA,1,1\n", {}, r"no label column 'label'"),
        ("s,label,a\nA,1,1\nA,1,2\nB,1,1\nB,1,2\n", {}, r"holds one class \(1\)"),
        ("s,label,a\nA,1,1\nA,2,2\nB,1,1\n", {}, r"subject 'B' has one row"),
        ("s,label,a\nA,1,1\nA,2,2\n", {}, r"one subject"),
        ("s,label,a\nA,1,1\nA,2\n", {}, r"line 3: 2 cells, the header has 3"),
        ("s,label,a\nA,,1\nA,2,2\n", {}, r"line 2: the label column 'label' is empty"),
        ("s,label,a\nA,1,1\nA,2,2\nB,1,1\nB,2,2\n", {"normalise": "rest"}, r"--rest-label"),
        ("s,label,a\nA,r,1\nA,2,2\nB,1,1\nB,2,2\n", {"normalise": "rest", "rest_label": "r"},
         r"subject 'B' has no rest row"),
        ("s,label,t\nA,1,x\nA,2,y\nB,1,z\nB,2,w\n", {}, r"no numeric column"),
    ],
)
def test_a_bad_table_is_one_line_naming_what_is_wrong(
    tmp_path: Path, text: str, kwargs: dict[str, object], why: str
) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ValueError, match=why) as exc:
        read_table(p, subject_column="s", label_column="label", **kwargs)  # type: ignore[arg-type]
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("normalise", ["none", "subject"])
@pytest.mark.parametrize("label", ["LABEL", "LABEL_HL"])
def test_our_loso_lda_agrees_with_scikit_learns_on_real_people(label: str, normalise: str) -> None:
    """The same folds, the same five features: our LDA's predictions against
    scikit-learn's LinearDiscriminantAnalysis (measured: 0.750 vs 0.761, 0.804 vs 0.826
    for the 4 levels; equal for high/low)."""
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.model_selection import LeaveOneGroupOut, cross_val_predict

    t = read_table(GDD, subject_column="SubjectID", label_column=label, features=FIVE,
                   normalise=normalise)  # fmt: skip
    ours = leave_one_subject_out(t, "lda", group=t.names)
    theirs = cross_val_predict(LinearDiscriminantAnalysis(), t.X, t.y, groups=t.subject,
                               cv=LeaveOneGroupOut())  # fmt: skip
    assert ours.n == 92 and abs(ours.accuracy - float(np.mean(theirs == t.y))) <= 0.05
    assert ours.accuracy > 1.5 / len(set(t.y.tolist()))  # well above chance on real people


def test_every_method_runs_on_the_table_adaptive_ones_frozen_and_updated() -> None:
    t = read_table(GDD, subject_column="SubjectID", label_column="LABEL_HL", features=FIVE)
    rows = evaluate_table(t, votes=(False,))
    modes = [(m, s.method) for m, s in rows]
    assert modes == [("static", "lda"), ("static", "qda"), ("updated", "kalda"),
                     ("frozen", "kalda"), ("updated", "adim"), ("frozen", "adim"),
                     ("static", "pca-lda"), ("updated", "pca-kalda"), ("frozen", "pca-kalda"),
                     ("static", "mlp")]  # fmt: skip
    for _, s in rows:
        assert s.error is None and s.n == 92
        assert 0.5 < s.balanced_accuracy <= 1.0 and np.isfinite(s.subject_sd)


def test_the_cli_reports_a_table_and_refuses_in_one_line(tmp_path: Path) -> None:
    import argparse

    from services.state_estimator.cli_args import add_evaluate_arguments
    from services.state_estimator.evaluate import evaluate_main

    parser = add_evaluate_arguments(argparse.ArgumentParser())
    out, err = io.StringIO(), io.StringIO()
    args = parser.parse_args([str(GDD), "--subject-column", "SubjectID", "--label-column",
                              "LABEL_HL", "--features", ",".join(FIVE), "--methods", "lda",
                              "--no-vote", "--no-progress", "--normalise", "subject"])  # fmt: skip
    assert evaluate_main(args, out=out, err=err) == 0
    text = out.getvalue()
    assert "23 subjects, 92 rows, 2 classes (0, 1), 5 features, normalised: subject" in text
    assert re.search(r"\| lda \| no \| static \| 0\.9\d\d \|", text), text
    bad = parser.parse_args([str(GDD), "--subject-column", "SubjectID", "--no-progress"])
    with pytest.raises(ValueError, match="--label-column"):
        evaluate_main(bad, out=out, err=err)
    sim = parser.parse_args(["some/dataset", "--label-column", "LABEL"])
    with pytest.raises(ValueError, match=r"--label-column is for a \.csv feature table"):
        evaluate_main(sim, out=out, err=err)
