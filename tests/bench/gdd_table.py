"""The estimator's methods on real people's data, beside scikit-learn baselines and the
paper's own figures: the gdd_exergame table (23 people x 4 levels of an exergame).

Run with ``.venv/bin/python tests/bench/gdd_table.py [--out FILE] [--only NAME]`` (not
part of ``make bench``: several minutes; scikit-learn is a test-only dependency).

For each table (every numeric column of ``features_all.csv`` but the labels; the
paper's 3, 5 and 7 selected features), task (the 4 levels; high/low where the table has
it) and normalisation (none; per subject), in the same leave-one-subject-out folds:
``mimics evaluate``'s methods (each multivariate and as a weighted vote; KALDA and ADIM
frozen and updated with each tested row's label) and scikit-learn's LDA and an RBF SVM
on standardised features, and its MLPClassifier (30 tanh units, adam: the
gradient-trained peer of our Levenberg–Marquardt MLP). Accuracy pooled over rows (= the
mean over subjects here: every subject has one row per level).

Beside the real table, its simulated twin (``tests/data/sim_exergame``: 28 virtual
subjects at levels 1, 3, 5, 7, one period each) through the same code: physiology only
on both sides (the real table without its game columns ``Score``, ``Performance``,
``Duration_Sec``; the simulated one's rest-relative ``d_*`` variables), and every
variable. The gap between the two is what the virtual subject still gets wrong.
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
SIM = REPO / "tests" / "data" / "sim_exergame" / "healthy_4levels.csv"
GAME = ("Score", "Performance", "Duration_Sec")  # the real table's in-game columns


def _sim_physiology() -> list[str]:
    return [c for c in SIM.read_text().splitlines()[0].split(",") if c.startswith("d_")]


#: (name, file, subject column, labels, features (None: every numeric), excluded)
CASES: list[tuple[str, Path, str, tuple[str, ...], Any, tuple[str, ...]]] = [
    ("all features", DATA / "features_all.csv", "SubjectID", ("LABEL", "LABEL_HL"), None, ()),
    ("real physiology", DATA / "features_all.csv", "SubjectID", ("LABEL",), None,
     ("LABEL_HL", *GAME)),
    ("simulated physiology", SIM, "subject", ("difficulty",), _sim_physiology, ()),
    ("simulated, all", SIM, "subject", ("difficulty",), None, ("period", "challenge")),
    ("3 selected", DATA / "selected_3.csv", "SubjectID", ("LABEL",), None, ()),
    ("5 selected", DATA / "selected_5.csv", "SubjectID", ("LABEL",), None, ()),
    ("7 selected", DATA / "selected_7.csv", "SubjectID", ("LABEL",), None, ()),
]  # fmt: skip
#: the paper's LOSO accuracy for the 4 levels (its 5 seeds), from tests/data/README.md
PAPER = {
    "3 selected": "KNN 0.78–0.79, SVM 0.74–0.78, RF 0.66–0.72, XGB 0.69–0.71",
    "5 selected": "KNN 0.70–0.77, SVM 0.72–0.74, RF 0.67–0.74, XGB 0.69–0.73",
    "7 selected": "KNN 0.61–0.65, SVM 0.70–0.72, RF 0.67–0.71, XGB 0.69–0.72",
}


def baselines(t: Any) -> dict[str, float]:
    import warnings

    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.model_selection import LeaveOneGroupOut, cross_val_predict
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    # the rows our methods classify (no NaN); the real tables have none
    ok = np.isfinite(t.X).all(axis=1)
    X, y, g = t.X[ok], t.y[ok], t.subject[ok]
    out = {}
    mlp = MLPClassifier(hidden_layer_sizes=(30,), activation="tanh", max_iter=2000,
                        random_state=0)  # fmt: skip
    for name, est in (("sklearn LDA", LinearDiscriminantAnalysis()),
                      ("sklearn SVM", make_pipeline(StandardScaler(), SVC())),
                      ("sklearn MLP", make_pipeline(StandardScaler(), mlp))):  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            pred = cross_val_predict(est, X, y, groups=g, cv=LeaveOneGroupOut())
        out[name] = float(np.mean(pred == y))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="")
    ap.add_argument("--only", default="", help="comma-separated case names")
    args = ap.parse_args()
    results: list[dict[str, Any]] = []
    tic = time.perf_counter()
    only = {x.strip() for x in args.only.split(",") if x.strip()}
    for name, file, subject, labels, features, exclude in CASES:
        if only and name not in only:
            continue
        for label in labels:
            other = [c for c in ("LABEL", "LABEL_HL") if c != label and c not in exclude
                     and file.name == "features_all.csv"]  # fmt: skip
            for norm in ("none", "subject"):
                t = read_table(file, subject_column=subject, label_column=label,
                               features=features() if callable(features) else features,
                               exclude=(*other, *exclude), normalise=norm)  # fmt: skip
                row: dict[str, Any] = {"features": name, "n_features": len(t.names),
                                       "task": "high/low" if label == "LABEL_HL" else "4 levels",
                                       "normalise": norm}  # fmt: skip
                for mode, s in evaluate_table(t):
                    mode_ = "" if mode == "static" else f" {mode}"
                    row[f"{s.method}{' vote' if s.vote else ''}{mode_}"] = s.accuracy
                row.update(baselines(t))
                results.append(row)
                print(f"  {name}, {row['task']}, {norm}: done at "
                      f"{time.perf_counter() - tic:.0f} s", flush=True)  # fmt: skip
    keys = ("features", "n_features", "task", "normalise")
    cols = list(dict.fromkeys(k for r in results for k in r if k not in keys))
    print(table(["features", "task", "normalise", *cols],
                [[r["features"], r["task"], r["normalise"],
                  *(f"{r[c]:.2f}" if c in r else "" for c in cols)]
                 for r in results]))  # fmt: skip
    for name, figures in PAPER.items():
        print(f"  the paper, {name}, 4 levels: {figures}")
    if args.out:
        write_json(args.out, {"results": results, "paper": PAPER})
    return 0


if __name__ == "__main__":
    sys.exit(main())
