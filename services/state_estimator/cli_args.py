"""The options of ``mimics train`` and ``mimics evaluate``.

Kept apart from ``evaluate.py``, which imports numpy and the dataset code: every
``mimics`` process builds the parser, including each child of ``mimics up``. The
method and group names the options offer are declared here for the same reason;
:mod:`services.state_estimator.evaluate` uses (and re-exports) them.
"""

from __future__ import annotations

import argparse

__all__ = [
    "GAIT_GROUP_ORDER",
    "GROUP_ORDER",
    "METHOD_ORDER",
    "MULTICLASS",
    "STUDY_METHODS",
    "add_evaluate_arguments",
    "add_pca_arguments",
    "add_train_arguments",
]

#: the methods of the study's two accuracy tables: ``evaluate``'s default on datasets
STUDY_METHODS: tuple[str, ...] = ("lda", "qda", "kalda", "adim")
#: every method: ``evaluate``'s default on a feature table, ``train``'s choices
METHOD_ORDER: tuple[str, ...] = (*STUDY_METHODS, "pca-lda", "pca-kalda", "mlp")
GROUP_ORDER: tuple[str, ...] = (
    "performance",
    "haptics",
    "psychophysiology",
    "performance+haptics",
    "all",
)
#: the gait station's groups (``variables.GAIT_GROUPS``, in its order; a test holds them equal)
GAIT_GROUP_ORDER: tuple[str, ...] = (
    "level",
    "gait",
    "psychophysiology",
    "physio_residual",
    "level+gait",
    "all",
    "all_residual",
)

_DATASET_HELP = "dataset.npz files or directories holding one (concatenated), or .mcap sessions"


def add_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``train`` options to ``parser``."""
    p = parser
    p.add_argument("dataset", nargs="+", metavar="DATASET", help=_DATASET_HELP)
    p.add_argument(
        "--method",
        required=True,
        choices=METHOD_ORDER,
        help=f"classifier ({', '.join(METHOD_ORDER)})",
    )
    p.add_argument("--vote", action="store_true",
                   help="a weighted vote of univariate classifiers (not with mlp)")  # fmt: skip
    p.add_argument("--group", required=True,
                   choices=tuple(dict.fromkeys((*GROUP_ORDER, *GAIT_GROUP_ORDER))),
                   help="input variables (the arm's groups, or a gait dataset's: "
                   f"{','.join(GAIT_GROUP_ORDER)})")  # fmt: skip
    p.add_argument("--out", required=True, metavar="MODEL.npz", help="where to save the model")
    _add_multiclass(p)
    return parser


MULTICLASS: tuple[str, ...] = ("pairwise", "ovr")


def _add_multiclass(p: argparse.ArgumentParser) -> None:
    p.add_argument("--multiclass", choices=MULTICLASS, default="pairwise",
                   help="three labels or more (a dataset with 'same'): the binary classifiers "
                   "pairwise with a majority vote (default) or one-vs-rest")  # fmt: skip


def add_evaluate_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``evaluate`` options to ``parser``."""
    p = parser
    p.add_argument("dataset", nargs="+", metavar="DATASET", help=_DATASET_HELP)
    p.add_argument("--json", action="store_true", help="strict JSON instead of the tables")
    p.add_argument("--train-on", metavar="POP", help="train on this population's subjects …")
    p.add_argument("--test-on", metavar="POP", help="… and test on this one's (no LOSO)")
    p.add_argument(
        "--methods",
        nargs="+",
        metavar="M",
        help=f"methods, space- or comma-separated, of {','.join(METHOD_ORDER)} (default: "
        f"{','.join(STUDY_METHODS)} on datasets, all of them on a table)",
    )
    p.add_argument(
        "--groups",
        nargs="+",
        metavar="G",
        help=f"input groups (default: {','.join(GROUP_ORDER)}; on a gait dataset "
        f"{','.join(GAIT_GROUP_ORDER)})",
    )
    v = p.add_mutually_exclusive_group()
    v.add_argument("--vote-only", action="store_true", help="only the weighted votes")
    v.add_argument("--no-vote", action="store_true", help="only the multivariate classifiers")
    p.add_argument(
        "--no-adaptive-update",
        action="store_true",
        help="do not update KALDA/ADIM with each tested period's true label",
    )
    p.add_argument("--workers", type=int, default=1, metavar="N", help="processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    _add_multiclass(p)
    t = p.add_argument_group(
        "a feature table (DATASET is one .csv: one row per observation)",
        "leave-one-subject-out on a researcher's own table, every method; the adaptive "
        "ones both frozen and updated with each tested row's label",
    )
    t.add_argument("--subject-column", metavar="S", help="the column naming the subject")
    t.add_argument("--label-column", metavar="L", help="the column holding the class")
    t.add_argument("--features", metavar="A,B", help="the feature columns (default: every "
                   "numeric column but the subject, label and --exclude ones)")  # fmt: skip
    t.add_argument("--exclude", metavar="A,B", help="columns not to use as features")
    t.add_argument("--normalise", choices=("none", "subject", "rest"), default="none",
                   help="z-score each subject's features by its own rows (subject) or by its "
                   "rest rows (rest, with --rest-label); default none")  # fmt: skip
    t.add_argument("--rest-label", metavar="V", help="the rest rows' label (--normalise rest)")
    return parser


def add_pca_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``pca`` options to ``parser``."""
    p = parser
    p.add_argument("data", nargs="+", metavar="DATA",
                   help=f"{_DATASET_HELP}, or one .csv feature table")  # fmt: skip
    p.add_argument("--features", metavar="A,B", help="the variables (default: the study's six "
                   "physiological ones on datasets; every numeric column on a table)")  # fmt: skip
    p.add_argument("--variance", type=float, default=0.8, metavar="F",
                   help="keep the components explaining more than this share (0.8)")  # fmt: skip
    p.add_argument("--subjects", metavar="A,B", help="only these subjects")
    p.add_argument("--subject-column", metavar="S", help="a table's subject column")
    p.add_argument("--label-column", metavar="L", help="a table's label column (its levels)")
    p.add_argument("--json", action="store_true", help="strict JSON instead of the tables")
    return parser


__all__ += ["add_hr_model_arguments"]

_HR_COLUMNS = (
    ("--time-column", "T", "time, s (regular steps, no gaps)"),
    ("--hr-column", "H", "heart rate, bpm"),
    ("--power-column", "P", "the power the walker or rider expends, W"),
    ("--speed-column", "S", "walking speed (any unit; the model keeps it)"),
)


def add_hr_model_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``hr-model`` actions (``fit``, ``predict``) and their options to ``parser``."""
    sub = parser.add_subparsers(dest="hr_model_command", required=True, metavar="ACTION")
    fit = sub.add_parser(
        "fit", help="identify the heart-rate model on a recording, predict the rest",
        description="Identify the study's heart-rate model (PT1 of speed, DT2 of its "
        "changes, PT1 of power, a fatigue low-pass) on the first --identify-s seconds of "
        "a CSV recording, then predict the rest with the parameters fixed: the "
        "parameters, R² of the fit and of the prediction, the prediction residual's RMS. "
        "Give --power-column, --speed-column or both.",
    )  # fmt: skip
    fit.add_argument("file", metavar="FILE.csv", help="one row per sample, a header row")
    for flag, meta, what in _HR_COLUMNS:
        fit.add_argument(flag, metavar=meta, required=flag in ("--time-column", "--hr-column"),
                         help=f"the column of {what}")  # fmt: skip
    fit.add_argument("--identify-s", type=float, default=780.0, metavar="S",
                     help="identify on the first S seconds (default 780, the study's 13 "
                     "minutes), predict the rest; 0: identify on the whole recording")  # fmt: skip
    fit.add_argument("--seed", type=int, default=0, help="the global search's seed (0)")
    fit.add_argument("--out", metavar="MODEL.json", help="save the model here (versioned JSON)")
    fit.add_argument("--json", action="store_true", help="strict JSON instead of the text")
    fit.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    pred = sub.add_parser(
        "predict", help="a saved model's heart rate on a recording, and the residual",
        description="The heart rate a saved model predicts from the recording's inputs (from "
        "rest at its first row), and the residual recorded − predicted when the heart "
        "rate is given: a CSV to --out (or to stdout), figures on stdout (or on stderr).",
    )  # fmt: skip
    pred.add_argument("model", metavar="MODEL.json", help="from `mimics hr-model fit --out`")
    pred.add_argument("file", metavar="FILE.csv", help="one row per sample, a header row")
    for flag, meta, what in _HR_COLUMNS:
        pred.add_argument(flag, metavar=meta,
                          help=f"the column of {what} (default: the model's)")  # fmt: skip
    pred.add_argument("--no-hr", action="store_true",
                      help="the file has no heart rate: predict only, no residual")  # fmt: skip
    pred.add_argument("--out", metavar="OUT.csv", help="write the predictions here")
    pred.add_argument("--json", action="store_true", help="the figures as strict JSON")
    return parser
