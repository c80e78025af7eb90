"""``mimics pca``: the study's Table 5 per subject, on the real exergame table."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from services.cli import build_parser
from services.state_estimator.pca import principal_components
from services.state_estimator.pca_report import _chance, pca_by_subject, pca_main, spearman
from services.state_estimator.table import read_table

GDD = Path(__file__).resolve().parents[1] / "data" / "gdd_exergame" / "features_all.csv"
#: heart rate, HRV, SCR count, SCL, breathing rate (the table has no skin temperature)
PHYSIO = "bpm,rmssd,SMNA_nburst,EDA_Mean,breathingrate"


def _run(*argv: str) -> tuple[int, str, str]:
    args = build_parser().parse_args(["pca", *argv])
    out, err = io.StringIO(), io.StringIO()
    return pca_main(args, out=out, err=err), out.getvalue(), err.getvalue()


def test_spearman_and_its_chance_match_scipy() -> None:
    rng = np.random.default_rng(1)
    for n in (4, 7, 30):
        a, b = rng.normal(size=n), rng.normal(size=n)
        b[: n // 3] = b[0]  # ties
        assert spearman(a, b) == pytest.approx(stats.spearmanr(a, b).statistic, abs=1e-12)
    # 4 rows: 24 orders, |rho| >= 0.8 for the 2 + 6 of rho = ±1 and ±0.8
    assert _chance(4) == pytest.approx(8 / 24)


def test_each_subjects_table_is_its_own_pca_on_the_real_table() -> None:
    code, out, _ = _run(str(GDD), "--subject-column", "SubjectID", "--label-column", "LABEL",
                        "--features", PHYSIO, "--json")  # fmt: skip
    assert code == 0
    doc = json.loads(out)
    assert doc["rotation"] == "varimax" and len(doc["subjects"]) == 23
    t = read_table(GDD, subject_column="SubjectID", label_column="LABEL",
                   features=PHYSIO.split(","))  # fmt: skip
    for s in doc["subjects"][:5]:
        rows = t.subject == s["subject"]
        rc = principal_components(t.X[rows], t.names, variance=0.8)
        np.testing.assert_allclose(s["rotated_loadings"], rc.rotated, atol=1e-12)
        assert sum(s["explained"]) > 0.8 and sum(s["explained"][:-1]) <= 0.8
        assert sum(s["rotated_explained"]) == pytest.approx(sum(s["explained"]))
        level = t.y[rows].astype(float)
        z = (t.X[rows] - t.X[rows].mean(0)) / t.X[rows].std(0, ddof=1)
        want = [stats.spearmanr(z @ rc.rotated[:, j], level).statistic
                for j in range(rc.rotated.shape[1])]  # fmt: skip
        np.testing.assert_allclose(s["label_spearman"], want, atol=1e-12)


def test_the_markdown_has_table_5_per_subject_and_a_summary() -> None:
    code, out, _ = _run(str(GDD), "--subject-column", "SubjectID", "--label-column", "LABEL",
                        "--features", PHYSIO, "--subjects", "SBJ_01,SBJ_49")  # fmt: skip
    assert code == 0
    assert out.count("### ") == 2 and "| variable | RC1 |" in out
    assert "| variance explained |" in out and "| Spearman with the label |" in out
    assert "summary: 2 of 2 subjects analysed" in out and "expected if" in out


def test_a_subject_that_cannot_be_analysed_is_listed_with_why() -> None:
    X = np.array([[1.0, 2.0], [2.0, 4.1], [3.0, 5.9], [1.0, 1.0], [1.0, 2.0], [1.0, 3.0]])
    res = pca_by_subject(X, ("a", "b"), np.array(["s1"] * 3 + ["s2"] * 3))
    assert res[0].components is not None and res[1].components is None
    assert "no spread in a" in res[1].error


@pytest.mark.parametrize(("argv", "message"), [
    (["--subject-column", "SubjectID"], "needs --subject-column and --label-column"),
    (["--subject-column", "SubjectID", "--label-column", "LABEL", "--features", "bpm,nope"],
     "no column 'nope'"),
    (["--subject-column", "SubjectID", "--label-column", "LABEL", "--variance", "1.5"],
     "--variance must be in"),
    (["--subject-column", "SubjectID", "--label-column", "LABEL", "--subjects", "SBJ_99"],
     "no subject 'SBJ_99'"),
])  # fmt: skip
def test_bad_arguments_are_one_line_errors(argv: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _run(str(GDD), *argv)


def test_a_dataset_gets_the_studys_six_variables(tmp_path: Path) -> None:
    from services.state_estimator.dataset import Dataset
    from services.state_estimator.pca_report import STUDY_VARIABLES
    from services.state_estimator.variables import ALL_NAMES

    rng = np.random.default_rng(3)
    n = 12
    X = rng.normal(size=(n, len(ALL_NAMES)))
    hr = ALL_NAMES.index("d_mean_hr_bpm")
    X[:, ALL_NAMES.index("d_rmssd_ms")] = -X[:, hr] + 0.1 * rng.normal(size=n)  # one factor
    ds = Dataset(X=X, names=ALL_NAMES, y=np.array(["easier", "harder"] * 6),
                 subject=np.repeat(["a", "b"], 6), population=np.full(n, "healthy"),
                 period=np.tile(np.arange(1, 7), 2), difficulty=np.tile(np.arange(1, 7), 2),
                 challenge=np.zeros(n))  # fmt: skip
    ds.save(tmp_path / "dataset.npz")
    code, out, _ = _run(str(tmp_path), "--json")
    doc = json.loads(out)
    assert code == 0 and [s["subject"] for s in doc["subjects"]] == ["a", "b"]
    first = doc["subjects"][0]
    assert tuple(first["variables"]) == STUDY_VARIABLES
    loads = np.asarray(first["rotated_loadings"])
    # heart rate and RMSSD load on one component, with opposite signs
    j = int(np.argmax(np.abs(loads[0])))
    assert abs(loads[0, j]) > 0.8 and abs(loads[1, j]) > 0.8 and loads[0, j] * loads[1, j] < 0
    with pytest.raises(ValueError, match=r"for a \.csv table"):
        _run(str(tmp_path), "--subject-column", "subject")
