"""The estimator's methods on real people's data, beside scikit-learn baselines and the
paper's own figures: the gdd_exergame table (23 people x 4 levels of an exergame).

Run with ``.venv/bin/python tests/bench/gdd_table.py [--out FILE]`` (not part of
``make bench``: about 3 minutes; scikit-learn is a test-only dependency).

For each table (every numeric column of ``features_all.csv`` but the labels; the
paper's 3, 5 and 7 selected features), task (the 4 levels; high/low where the table has
it) and normalisation (none; per subject), in the same leave-one-subject-out folds:
``mimics evaluate``'s methods (each multivariate and as a weighted vote; KALDA and ADIM
frozen and updated with each tested row's label) and scikit-learn's LDA and an RBF SVM
on standardised features. Accuracy pooled over rows (= the mean over subjects here:
every subject has one row per level).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from services.state_estimator.evaluate import evaluate_table  # noqa: E402
from services.state_estimator.table import read_table  # noqa: E402
from tests.bench.benchlib import table, write_json  # noqa: E402

DATA = REPO / "tests" / "data" / "gdd_exergame"
CASES = [
    ("all features", "features_all.csv", ("LABEL", "LABEL_HL")),
    ("3 selected", "selected_3.csv", ("LABEL",)),
    ("5 selected", "selected_5.csv", ("LABEL",)),
    ("7 selected", "selected_7.csv", ("LABEL",)),
]
#: the paper's LOSO accuracy for the 4 levels (its 5 seeds), from tests/data/README.md
PAPER = {
    "3 selected": "KNN 0.78–0.79, SVM 0.74–0.78, RF 0.66–0.72, XGB 0.69–0.71",
    "5 selected": "KNN 0.70–0.77, SVM 0.72–0.74, RF 0.67–0.74, XGB 0.69–0.73",
    "7 selected": "KNN 0.61–0.65, SVM 0.70–0.72, RF 0.67–0.71, XGB 0.69–0.72",
}


def baselines(t: Any) -> dict[str, float]:
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.model_selection import LeaveOneGroupOut, cross_val_predict
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    X = np.nan_to_num(t.X)  # scikit-learn takes no NaN; the table has none in practice
    out = {}
    for name, est in (("sklearn LDA", LinearDiscriminantAnalysis()),
                      ("sklearn SVM", make_pipeline(StandardScaler(), SVC()))):  # fmt: skip
        pred = cross_val_predict(est, X, t.y, groups=t.subject, cv=LeaveOneGroupOut())
        out[name] = float(np.mean(pred == t.y))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    results: list[dict[str, Any]] = []
    tic = time.perf_counter()
    for name, file, labels in CASES:
        for label in labels:
            other = [c for c in ("LABEL", "LABEL_HL") if c != label and file == "features_all.csv"]
            for norm in ("none", "subject"):
                t = read_table(DATA / file, subject_column="SubjectID", label_column=label,
                               exclude=other, normalise=norm)  # fmt: skip
                row: dict[str, Any] = {"features": name, "n_features": len(t.names),
                                       "task": "4 levels" if label == "LABEL" else "high/low",
                                       "normalise": norm}  # fmt: skip
                for mode, s in evaluate_table(t):
                    mode_ = "" if mode == "static" else f" {mode}"
                    row[f"{s.method}{' vote' if s.vote else ''}{mode_}"] = s.accuracy
                row.update(baselines(t))
                results.append(row)
                print(f"  {name}, {row['task']}, {norm}: done at "
                      f"{time.perf_counter() - tic:.0f} s", flush=True)  # fmt: skip
    cols = [k for k in results[0] if k not in ("features", "n_features", "task", "normalise")]
    print(table(["features", "task", "normalise", *cols],
                [[r["features"], r["task"], r["normalise"], *(f"{r[c]:.2f}" for c in cols)]
                 for r in results]))  # fmt: skip
    for name, figures in PAPER.items():
        print(f"  the paper, {name}, 4 levels: {figures}")
    if args.out:
        write_json(args.out, {"results": results, "paper": PAPER})
    return 0


if __name__ == "__main__":
    sys.exit(main())
