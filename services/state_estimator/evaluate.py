"""Offline research workflow: leave-one-subject-out evaluation and the study's tables.

Pure (no zenoh, no asyncio). The classifiers come from
:mod:`services.state_estimator.methods` (``make(method, vote=..., n_classes=...)``),
the input groups from :mod:`services.state_estimator.variables` (``GROUPS``), the
periods from :mod:`services.state_estimator.dataset` (``Dataset``).

Definitions
-----------
Configuration
    A method (``lda``, ``qda``, ``kalda``, ``adim``) × one multivariate classifier or
    a weighted vote of univariate ones (``vote``) × an input group (``performance``,
    ``haptics``, ``psychophysiology``, ``performance+haptics``, ``all``): 40 in all.
Leave one subject out (LOSO)
    For each subject, a fresh classifier is fitted on every *other* subject's periods
    (rows with a NaN in the group's columns are dropped from training and counted,
    ``train_dropped``) and tested on that subject's periods in period order.
Adaptive update
    KALDA and ADIM (alone or in a vote) are updated after each test period is
    classified: ``partial_fit`` with that period's true label, as the online service
    does when the subject's answer arrives after the period. Static methods (LDA,
    QDA) are never updated. ``adaptive_update=False`` turns the update off.
Accuracy
    ``correct / classified``. A test period with a NaN in the group's columns is not
    classified (``skipped``) and not used for an update. The overall accuracy pools
    every classified period of every subject; ``subject_mean`` is the mean of the
    per-subject accuracies (subjects with no classified period left out).
Three classes
    A dataset whose labels include ``"same"`` (``simulate-dataset --answers three``)
    is evaluated as it is: ``make(..., n_classes=3)`` wraps the binary classifiers in
    :class:`~.multiclass.Pairwise` (default) or :class:`~.multiclass.OneVsRest`
    (``mimics evaluate --multiclass ovr``), and the adaptive update goes through the
    wrapper's ``partial_fit``. The balanced accuracy (mean per-class recall, chance
    1/3) and the confusion matrix (``confusion[truth][predicted]``, in the JSON for
    every configuration) say whether "same" is ever predicted; the tables' cells then
    show accuracy / balanced accuracy. A training fold that holds two classes only
    gives a binary model (it never predicts the third).
Train on / test on
    :func:`train_on_test_on` fits once on one dataset (one population's subjects) and
    tests on each subject of another; adaptive methods restart from the trained model
    for every test subject.

Every bad argument raises :class:`ValueError` with a one-line message for the CLI to
print (exit code 2).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np

from common.sim.populations import POPULATION_ALIASES
from services.state_estimator.cli_args import (
    GROUP_ORDER,
    METHOD_ORDER,
    STUDY_METHODS,
    add_evaluate_arguments,
    add_train_arguments,
)

__all__ = [
    "ADAPTIVE_METHODS",
    "GROUP_LABELS",
    "GROUP_ORDER",
    "METHOD_ORDER",
    "EvaluationResult",
    "Scores",
    "SubjectScore",
    "TextProgress",
    "add_arguments",
    "evaluate",
    "evaluate_main",
    "group_variables",
    "leave_one_subject_out",
    "load_dataset",
    "render_tables",
    "select_population",
    "to_json",
    "train_main",
    "train_on_test_on",
]

METHOD_LABELS: dict[str, str] = {
    "lda": "LDA", "qda": "QDA", "kalda": "KALDA", "adim": "ADIM",
    "pca-lda": "PCA-LDA", "pca-kalda": "PCA-KALDA", "mlp": "MLP (LM)",
}  # fmt: skip
#: methods without a weighted vote (methods.NO_VOTE; kept here so that the light
#: evaluate code needs no numerical import): their vote configurations are not run
NO_VOTE_METHODS: frozenset[str] = frozenset({"mlp"})
ADAPTIVE_METHODS: frozenset[str] = frozenset({"kalda", "adim", "pca-kalda"})
GROUP_LABELS: dict[str, str] = {
    "performance": "performance",
    "haptics": "haptics",
    "psychophysiology": "psychophysiology",
    "performance+haptics": "performance + haptics",
    "all": "all",
}
VOTE_TITLES: dict[bool, str] = {
    False: "One multivariate classifier",
    True: "Weighted vote of univariate classifiers",
}

_NAN = float("nan")


class Estimator(Protocol):
    classes_: np.ndarray

    def fit(self, X: np.ndarray, y: np.ndarray) -> Estimator: ...
    def predict(self, X: np.ndarray) -> np.ndarray: ...


#: ``factory(method, *, vote, n_classes) -> estimator``; default ``methods.make``.
Factory = Callable[..., Any]


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SubjectScore:
    """One test subject: ``correct`` of ``n`` classified periods, ``skipped`` (NaN) ones."""

    subject: str
    population: str
    correct: int
    n: int
    skipped: int
    train_rows: int
    train_dropped: int
    # (label, correct, classified) per true class, for the balanced accuracy
    per_class: tuple[tuple[str, int, int], ...] = ()
    # (truth, predicted, count) of the classified periods, sorted
    confusion: tuple[tuple[str, str, int], ...] = ()

    @property
    def accuracy(self) -> float:
        return self.correct / self.n if self.n else _NAN


@dataclass(frozen=True, slots=True)
class Scores:
    """One configuration: per-subject scores and the pooled accuracy.

    ``error`` holds a one-line message when the configuration could not be run
    (e.g. a singular covariance); the scores are then empty and the accuracy NaN.
    """

    method: str
    vote: bool
    group: str
    subjects: tuple[SubjectScore, ...] = ()
    adaptive: bool = False
    error: str | None = None

    @property
    def correct(self) -> int:
        return sum(s.correct for s in self.subjects)

    @property
    def n(self) -> int:
        return sum(s.n for s in self.subjects)

    @property
    def skipped(self) -> int:
        return sum(s.skipped for s in self.subjects)

    @property
    def train_dropped(self) -> int:
        return sum(s.train_dropped for s in self.subjects)

    @property
    def accuracy(self) -> float:
        n = self.n
        return self.correct / n if n else _NAN

    @property
    def subject_mean(self) -> float:
        accs = [s.accuracy for s in self.subjects if s.n]
        return float(np.mean(accs)) if accs else _NAN

    @property
    def subject_sd(self) -> float:
        accs = [s.accuracy for s in self.subjects if s.n]
        return float(np.std(accs)) if accs else _NAN

    @property
    def balanced_accuracy(self) -> float:
        """The mean over the true classes of each class's pooled recall."""
        correct: dict[str, int] = {}
        n: dict[str, int] = {}
        for s in self.subjects:
            for label, c, k in s.per_class:
                correct[label] = correct.get(label, 0) + c
                n[label] = n.get(label, 0) + k
        recalls = [correct[c] / n[c] for c in n if n[c]]
        return float(np.mean(recalls)) if recalls else _NAN

    @property
    def confusion(self) -> dict[str, dict[str, int]]:
        """Pooled ``confusion[truth][predicted]`` counts over the classes seen (either way)."""
        counts: dict[tuple[str, str], int] = {}
        for s in self.subjects:
            for t, p, k in s.confusion:
                counts[(t, p)] = counts.get((t, p), 0) + k
        labels = sorted({c for tp in counts for c in tp})
        return {t: {p: counts.get((t, p), 0) for p in labels} for t in labels}

    @property
    def recall(self) -> dict[str, float]:
        """Each true class's pooled recall (NaN for a class never classified)."""
        out: dict[str, float] = {}
        for t, row in self.confusion.items():
            n = sum(row.values())
            out[t] = row.get(t, 0) / n if n else _NAN
        return out

    @property
    def per_subject(self) -> dict[str, float]:
        return {s.subject: s.accuracy for s in self.subjects}

    def as_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "vote": self.vote,
            "group": self.group,
            "adaptive": self.adaptive,
            "accuracy": self.accuracy,
            "balanced_accuracy": self.balanced_accuracy,
            "subject_mean": self.subject_mean,
            "subject_sd": self.subject_sd,
            "correct": self.correct,
            "n": self.n,
            "skipped": self.skipped,
            "train_dropped": self.train_dropped,
            "error": self.error,
            "confusion": self.confusion,
            "recall": self.recall,
            "subjects": [
                {
                    "subject": s.subject,
                    "population": s.population,
                    "accuracy": s.accuracy,
                    "correct": s.correct,
                    "n": s.n,
                    "skipped": s.skipped,
                    "train_rows": s.train_rows,
                    "train_dropped": s.train_dropped,
                }
                for s in self.subjects
            ],
        }


@dataclass(frozen=True, slots=True)
class EvaluationResult:
    """Every configuration's :class:`Scores`, with how they were obtained."""

    scores: tuple[Scores, ...]
    protocol: str = "leave-one-subject-out"  # or "train on A, test on B"
    n_subjects: int = 0
    n_periods: int = 0
    elapsed_s: float = 0.0
    adaptive_update: bool = True
    info: Mapping[str, Any] = field(default_factory=dict)

    def get(self, method: str, vote: bool, group: str) -> Scores | None:
        for s in self.scores:
            if (s.method, s.vote, s.group) == (method, vote, group):
                return s
        return None

    def as_dict(self) -> dict[str, Any]:
        return {
            "protocol": self.protocol,
            "n_subjects": self.n_subjects,
            "n_periods": self.n_periods,
            "elapsed_s": self.elapsed_s,
            "adaptive_update": self.adaptive_update,
            **dict(self.info),
            "configurations": [s.as_dict() for s in self.scores],
        }


# ---------------------------------------------------------------------------
# the other modules, imported lazily
# ---------------------------------------------------------------------------


def _default_factory() -> Factory:
    from services.state_estimator import methods

    return methods.make  # type: ignore[no-any-return]


def _groups(names: Sequence[str] | None = None) -> Mapping[str, Sequence[str]]:
    from services.state_estimator import variables

    return variables.groups_for(names)  # type: ignore[no-any-return]


def group_variables(
    group: str | Sequence[str], names: Sequence[str] | None = None
) -> tuple[str, ...]:
    """The variable names of a group (``variables.GROUPS[group]``, or of
    ``variables.GAIT_GROUPS`` for a dataset with a gait station's variable ``names``);
    a sequence as is."""
    if not isinstance(group, str):
        return tuple(group)
    groups = _groups(names)
    if group not in groups:
        raise ValueError(f"unknown group {group!r}; known groups: {', '.join(groups)}")
    return tuple(groups[group])


def _group_key(group: str | Sequence[str]) -> str:
    return group if isinstance(group, str) else "+".join(group)


def _columns(dataset: Any, group: str | Sequence[str]) -> np.ndarray:
    names = list(dataset.names)
    wanted = group_variables(group, names)
    missing = [v for v in wanted if v not in names]
    if missing:
        raise ValueError(
            f"group {_group_key(group)!r}: the dataset has no variable {', '.join(missing)}"
        )
    return np.asarray([names.index(v) for v in wanted], dtype=np.intp)


def _strings(a: Any) -> np.ndarray:
    return np.asarray([str(v) for v in np.asarray(a).tolist()], dtype=str)


@dataclass(frozen=True, slots=True)
class _Table:
    """The columns of a group, and the per-row fields needed, of one dataset."""

    X: np.ndarray  # (n, k) float
    y: np.ndarray  # (n,) str
    subject: np.ndarray  # (n,) str
    population: np.ndarray  # (n,) str
    period: np.ndarray  # (n,) sort key
    valid: np.ndarray  # (n,) bool: no NaN in the group's columns
    names: tuple[str, ...] = ()  # the group's columns

    @staticmethod
    def of(dataset: Any, group: str | Sequence[str]) -> _Table:
        X = np.asarray(dataset.X, dtype=float)
        if X.ndim != 2 or X.shape[1] != len(dataset.names):
            raise ValueError(f"dataset X has shape {X.shape}, expected (n, {len(dataset.names)})")
        Xg = X[:, _columns(dataset, group)]
        n = len(X)
        y = _strings(dataset.y)
        subject = _strings(dataset.subject)
        population = _strings(dataset.population)
        period = np.asarray(dataset.period)
        for label, a in (("y", y), ("subject", subject), ("population", population)):
            if len(a) != n:
                raise ValueError(f"dataset {label} has {len(a)} rows, X has {n}")
        if len(period) != n:
            raise ValueError(f"dataset period has {len(period)} rows, X has {n}")
        valid = np.isfinite(Xg).all(axis=1) if Xg.shape[1] else np.zeros(n, dtype=bool)
        names = tuple(np.asarray(dataset.names)[_columns(dataset, group)].tolist())
        return _Table(Xg, y, subject, population, period, valid, names)


# ---------------------------------------------------------------------------
# fitting and testing
# ---------------------------------------------------------------------------


def _fit(
    table: _Table, rows: np.ndarray, method: str, vote: bool, factory: Factory
) -> tuple[Any, int, int]:
    """A fresh classifier fitted on ``rows`` minus NaN rows: ``(model, used, dropped)``."""
    keep = rows[table.valid[rows]]
    dropped = len(rows) - len(keep)
    classes = sorted(set(table.y[keep].tolist()))
    if len(classes) < 2:
        why = ""
        if len(rows) and dropped > len(rows) / 2:  # say which variables emptied the rows
            nan = (~np.isfinite(table.X[rows])).mean(axis=0)
            worst = [f"{table.names[j]} ({100 * nan[j]:.0f} %)"
                     for j in np.argsort(-nan, kind="stable")[:4] if nan[j] > 0]  # fmt: skip
            why = f"; {dropped} of {len(rows)} have invalid inputs, most in " + ", ".join(worst)
        raise ValueError(
            f"{len(keep)} valid training period(s) hold {len(classes)} class(es)"
            f" ({', '.join(classes) or 'none'}); need two{why}"
        )
    model = factory(method, vote=vote, n_classes=len(classes))
    model.fit(table.X[keep], table.y[keep])
    return model, len(keep), dropped


def _is_adaptive(method: str, model: Any) -> bool:
    return method in ADAPTIVE_METHODS and hasattr(model, "partial_fit")


_Tally = tuple[int, int, int, tuple[tuple[str, int, int], ...], tuple[tuple[str, str, int], ...]]


def _test_subject(table: _Table, rows: np.ndarray, model: Any, *, update: bool) -> _Tally:
    """Classify ``rows`` in period order: ``(correct, classified, skipped, per class,
    confusion)``. An update with a label the model was not trained on (a fold whose
    training rows lacked a class) is left out: the model cannot learn a new class."""
    rows = rows[np.argsort(table.period[rows], kind="stable")]
    correct = n = skipped = 0
    per: dict[str, list[int]] = {}
    confusion: dict[tuple[str, str], int] = {}
    known = {str(c) for c in np.asarray(model.classes_).tolist()} if update else set()
    for r in rows:
        if not table.valid[r]:
            skipped += 1
            continue
        x = table.X[r : r + 1]
        truth = table.y[r]
        pred = str(np.asarray(model.predict(x)).ravel()[0])
        n += 1
        correct += pred == truth
        tally = per.setdefault(str(truth), [0, 0])
        tally[0] += pred == truth
        tally[1] += 1
        confusion[(str(truth), pred)] = confusion.get((str(truth), pred), 0) + 1
        if update and str(truth) in known:
            # the subject's answer arrives after the period: update with the true label
            model.partial_fit(x, table.y[r : r + 1])
    return (
        correct, n, skipped, tuple((k, c, m) for k, (c, m) in sorted(per.items())),
        tuple((t, p, k) for (t, p), k in sorted(confusion.items())),
    )  # fmt: skip


def _subjects_in_order(subject: np.ndarray) -> list[str]:
    return list(dict.fromkeys(subject.tolist()))


def leave_one_subject_out(
    dataset: Any,
    method: str,
    *,
    vote: bool = False,
    group: str | Sequence[str] = "all",
    adaptive_update: bool = True,
    factory: Factory | None = None,
) -> Scores:
    """LOSO accuracy of one configuration (see the module docstring)."""
    make = factory or _default_factory()
    table = _Table.of(dataset, group)
    subjects = _subjects_in_order(table.subject)
    if len(subjects) < 2:
        raise ValueError(f"leave-one-subject-out needs two subjects or more, got {len(subjects)}")
    out: list[SubjectScore] = []
    adaptive = False
    for s in subjects:
        test = np.flatnonzero(table.subject == s)
        train = np.flatnonzero(table.subject != s)
        model, used, dropped = _fit(table, train, method, vote, make)
        adaptive = _is_adaptive(method, model)
        correct, n, skipped, per, conf = _test_subject(
            table, test, model, update=adaptive and adaptive_update
        )
        pop = str(table.population[test[0]])
        out.append(SubjectScore(s, pop, correct, n, skipped, used, dropped, per, conf))
    return Scores(method, vote, _group_key(group), tuple(out), adaptive=adaptive)


def train_on_test_on(
    train: Any,
    test: Any,
    method: str,
    *,
    vote: bool = False,
    group: str | Sequence[str] = "all",
    adaptive_update: bool = True,
    factory: Factory | None = None,
) -> Scores:
    """Fit on every period of ``train``, test on each subject of ``test``.

    No subject may be in both. Adaptive methods restart from the trained model for
    every test subject.
    """
    make = factory or _default_factory()
    tr = _Table.of(train, group)
    te = _Table.of(test, group)
    if not len(te.y):
        raise ValueError("the test set is empty")
    shared = sorted(set(tr.subject.tolist()) & set(te.subject.tolist()))
    if shared:
        raise ValueError(f"subject(s) {', '.join(shared)} in both the training and the test set")
    trained, used, dropped = _fit(tr, np.arange(len(tr.y)), method, vote, make)
    adaptive = _is_adaptive(method, trained)
    update = adaptive and adaptive_update
    out: list[SubjectScore] = []
    for s in _subjects_in_order(te.subject):
        rows = np.flatnonzero(te.subject == s)
        model = copy.deepcopy(trained) if update else trained
        correct, n, skipped, per, conf = _test_subject(te, rows, model, update=update)
        pop = str(te.population[rows[0]])
        out.append(SubjectScore(s, pop, correct, n, skipped, used, dropped, per, conf))
    return Scores(method, vote, _group_key(group), tuple(out), adaptive=adaptive)


# ---------------------------------------------------------------------------
# every configuration
# ---------------------------------------------------------------------------


class TextProgress:
    """``progress(done, total)`` as a text bar on a stream: count, elapsed, ETA.

    On a terminal the bar is redrawn in place; otherwise one line per update.
    """

    def __init__(self, stream: TextIO | None = None, *, width: int = 30) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.start = time.perf_counter()
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())

    def line(self, done: int, total: int) -> str:
        elapsed = time.perf_counter() - self.start
        frac = done / total if total else 1.0
        filled = round(self.width * frac)
        bar = "#" * filled + "-" * (self.width - filled)
        eta = elapsed / done * (total - done) if done else _NAN
        eta_text = "?" if math.isnan(eta) else _duration(eta)
        return f"[{bar}] {done}/{total} configurations  {_duration(elapsed)}  ETA {eta_text}"

    def __call__(self, done: int, total: int) -> None:
        text = self.line(done, total)
        if self.tty:
            end = "\n" if done >= total else ""
            self.stream.write("\r" + text + end)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _duration(s: float) -> str:
    if s < 60:
        return f"{s:.1f} s"
    m, sec = divmod(round(s), 60)
    return f"{m} min {sec:02d} s" if m < 60 else f"{m // 60} h {m % 60:02d} min"


def _run_config(
    dataset: Any,
    test: Any | None,
    method: str,
    vote: bool,
    group: str,
    adaptive_update: bool,
    factory: Factory | None,
) -> Scores:
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if test is None:
                return leave_one_subject_out(
                    dataset,
                    method,
                    vote=vote,
                    group=group,
                    adaptive_update=adaptive_update,
                    factory=factory,
                )
            return train_on_test_on(
                dataset,
                test,
                method,
                vote=vote,
                group=group,
                adaptive_update=adaptive_update,
                factory=factory,
            )
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        return Scores(method, vote, group, (), method in ADAPTIVE_METHODS, error=msg)


def _check_names(kind: str, given: Iterable[str], known: Iterable[str]) -> tuple[str, ...]:
    given = tuple(given)
    known = tuple(known)
    if not given:
        raise ValueError(f"no {kind}s given; known {kind}s: {', '.join(known)}")
    bad = [g for g in given if g not in known]
    if bad:
        raise ValueError(f"unknown {kind} {bad[0]!r}; known {kind}s: {', '.join(known)}")
    return tuple(dict.fromkeys(given))


def evaluate(
    dataset: Any,
    methods: Sequence[str] = STUDY_METHODS,
    groups: Sequence[str] = GROUP_ORDER,
    votes: Sequence[bool] = (False, True),
    *,
    test: Any | None = None,
    adaptive_update: bool = True,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    factory: Factory | None = None,
) -> EvaluationResult:
    """Every configuration methods × votes × groups, LOSO on ``dataset``.

    With ``test``, ``dataset`` is the training set and each configuration is
    :func:`train_on_test_on` instead. ``progress(done, total)`` is called after each
    configuration (and once with ``done=0``). ``workers > 1`` runs configurations in
    that many processes (``factory`` must then be picklable). A configuration that
    cannot be fitted is kept with its ``error``; a bad argument is a ValueError.
    """
    methods = _check_names("method", methods, _known_methods(factory))
    groups = tuple(dict.fromkeys(groups))
    if not groups:
        raise ValueError(f"no groups given; known groups: {', '.join(GROUP_ORDER)}")
    votes = tuple(dict.fromkeys(bool(v) for v in votes))
    if not votes:
        raise ValueError("no vote setting given: use (False,), (True,) or (False, True)")
    if int(workers) < 1:
        raise ValueError(f"workers must be 1 or more, got {workers!r}")
    # a bad group or an unusable dataset is an argument error, not a failed configuration
    for g in groups:
        _Table.of(dataset, g)
        if test is not None:
            _Table.of(test, g)
    jobs = [(m, v, g) for v in votes for m in methods for g in groups
            if not (v and m in NO_VOTE_METHODS)]  # fmt: skip
    total = len(jobs)
    tic = time.perf_counter()
    if progress is not None:
        progress(0, total)
    results: dict[tuple[str, bool, str], Scores] = {}
    if int(workers) == 1:
        for i, (m, v, g) in enumerate(jobs, 1):
            results[(m, v, g)] = _run_config(dataset, test, m, v, g, adaptive_update, factory)
            if progress is not None:
                progress(i, total)
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=int(workers)) as pool:
            futures = {
                pool.submit(_run_config, dataset, test, m, v, g, adaptive_update, factory): (
                    m,
                    v,
                    g,
                )
                for m, v, g in jobs
            }
            for i, fut in enumerate(as_completed(futures), 1):
                results[futures[fut]] = fut.result()
                if progress is not None:
                    progress(i, total)
    scores = tuple(results[j] for j in jobs)
    if test is None:
        protocol = "leave-one-subject-out"
        n_subjects = len(set(_strings(dataset.subject).tolist()))
        n_periods = len(dataset.y)
        info: dict[str, Any] = {}
    else:
        protocol = "train on one set, test on another"
        n_subjects = len(set(_strings(test.subject).tolist()))
        n_periods = len(test.y)
        info = {
            "train_subjects": len(set(_strings(dataset.subject).tolist())),
            "train_periods": len(dataset.y),
        }
    labels = sorted(set(_strings(dataset.y).tolist()) | (
        set(_strings(test.y).tolist()) if test is not None else set()))  # fmt: skip
    if len(labels) > 2:  # a binary evaluation's output is as it was
        info["classes"] = labels
    return EvaluationResult(
        scores,
        protocol=protocol,
        n_subjects=n_subjects,
        n_periods=n_periods,
        elapsed_s=time.perf_counter() - tic,
        adaptive_update=adaptive_update,
        info=info,
    )


def _known_methods(factory: Factory | None) -> tuple[str, ...]:
    if factory is not None:
        return METHOD_ORDER
    from services.state_estimator import methods

    return tuple(methods.METHODS)


# ---------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------


def _cell(s: Scores | None, *, show_n: bool, balanced: bool = False) -> str:
    if s is None:
        return ""
    if s.error is not None or not s.n:
        return "–"
    text = f"{100 * s.accuracy:.1f} %"
    if balanced:
        text += f" / {100 * s.balanced_accuracy:.1f} %"
    return f"{text} (n={s.n})" if show_n else text


def render_tables(result: EvaluationResult, *, show_n: bool = True) -> str:
    """The study's two accuracy tables (markdown), one per vote setting present.

    Rows LDA, QDA, KALDA, ADIM (those evaluated), columns the input groups; cells
    ``72.3 % (n=412)`` (``–``: nothing classified or the configuration failed).
    Notes (skipped periods, dropped training rows, errors) follow each table.
    """
    methods = [m for m in METHOD_ORDER if any(s.method == m for s in result.scores)]
    methods += list(dict.fromkeys(s.method for s in result.scores if s.method not in methods))
    groups = [g for g in GROUP_ORDER if any(s.group == g for s in result.scores)]
    groups += list(dict.fromkeys(s.group for s in result.scores if s.group not in groups))
    votes = [v for v in (False, True) if any(s.vote == v for s in result.scores)]
    classes = list(result.info.get("classes", ()))
    multi = len(classes) > 2
    lines: list[str] = []
    for vote in votes:
        if lines:
            lines.append("")
        lines += [f"**{VOTE_TITLES[vote]}**", ""]
        head = ["Method", *(GROUP_LABELS.get(g, g) for g in groups)]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] + [":---:"] * len(groups)) + "|")
        notes: list[str] = []
        for m in methods:
            row = [METHOD_LABELS.get(m, m.upper())]
            for g in groups:
                s = result.get(m, vote, g)
                row.append(_cell(s, show_n=show_n, balanced=multi))
                if s is None:
                    continue
                where = f"{METHOD_LABELS.get(m, m)}, {GROUP_LABELS.get(g, g)}"
                if s.error is not None:
                    notes.append(f"{where}: not evaluated: {s.error}")
                if s.skipped:
                    notes.append(f"{where}: {s.skipped} period(s) with invalid inputs skipped")
            lines.append("| " + " | ".join(row) + " |")
        dropped = {s.train_dropped for s in result.scores if s.vote == vote and s.train_dropped}
        if dropped:
            notes.append(
                "training periods with invalid inputs were dropped "
                f"({min(dropped)}–{max(dropped)} row-fits per configuration)"
                if len(dropped) > 1
                else f"training periods with invalid inputs were dropped ({dropped.pop()} row-fits)"
            )
        if notes:
            lines += ["", "Notes:", *(f"- {n}" for n in notes)]
    update = (
        "KALDA and ADIM updated after each tested period with its true label"
        if result.adaptive_update
        else "no adaptive update"
    )
    lines += [
        "",
        f"Accuracy = correct / classified periods; {result.protocol}, "
        f"{result.n_subjects} test subject(s), {result.n_periods} period(s); {update}.",
    ]
    if multi:
        lines += _multiclass_notes(result, classes)
    return "\n".join(lines) + "\n"


def _multiclass_notes(result: EvaluationResult, classes: Sequence[str]) -> list[str]:
    """How to read a table of K classes: chance, the majority class, and the per-class
    recalls of the configuration with the best balanced accuracy (a configuration that
    always says the majority class has recall 100 % there and 0 elsewhere)."""
    k = len(classes)
    how = result.info.get("multiclass", "pairwise")
    lines = [
        f"{k} classes ({', '.join(classes)}), {how} over the binary classifiers: cells are "
        f"accuracy / balanced accuracy (the mean per-class recall); chance "
        f"{100 / k:.1f} % balanced.",
    ]
    ok = [s for s in result.scores if s.error is None and s.n]
    if not ok:
        return lines
    truth = {c: sum(ok[0].confusion.get(c, {}).values()) for c in classes}
    top = max(truth, key=lambda c: truth[c])
    if sum(truth.values()):
        lines.append(f"- the majority class {top!r} is {100 * truth[top] / sum(truth.values()):.1f}"
                     f" % of the periods ({ok[0].method}, {ok[0].group}): always saying it "
                     "scores that accuracy")  # fmt: skip
    best = max(ok, key=lambda s: -1.0 if math.isnan(s.balanced_accuracy) else s.balanced_accuracy)
    where = f"{METHOD_LABELS.get(best.method, best.method)}{' vote' if best.vote else ''}, "
    where += GROUP_LABELS.get(best.group, best.group)
    recall = ", ".join(f"{c} {100 * best.recall.get(c, _NAN):.1f} %" for c in classes)
    lines.append(f"- best balanced accuracy {100 * best.balanced_accuracy:.1f} % ({where}); "
                 f"its recalls: {recall}")  # fmt: skip
    for c in classes:
        r = [s.recall.get(c, _NAN) for s in ok]
        r = [v for v in r if math.isfinite(v)]
        if r:
            lines.append(f"- recall of {c!r}, median over the configurations: "
                         f"{100 * float(np.median(r)):.1f} %")  # fmt: skip
    return lines


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.floating):
        return _nan_to_none(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, Mapping):
        return {str(k): _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_nan_to_none(v) for v in obj]
    return obj


def to_json(result: EvaluationResult, *, indent: int | None = 2) -> str:
    """Strict JSON (NaN and ±Inf → ``null``) of every configuration and subject."""
    return json.dumps(_nan_to_none(result.as_dict()), indent=indent, allow_nan=False)


# ---------------------------------------------------------------------------
# datasets
# ---------------------------------------------------------------------------


def load_dataset(paths: Sequence[str | Path]) -> Any:
    """Datasets (``.npz`` files or directories holding a ``dataset.npz``; several are
    concatenated, e.g. one per population for ``--train-on``/``--test-on``), or one or
    more ``.mcap`` sessions."""
    ps = [Path(p) for p in paths]
    if not ps:
        raise ValueError("no dataset given: a dataset.npz, a directory holding one, or .mcap files")
    mcaps = [p for p in ps if p.suffix.lower() == ".mcap"]
    if mcaps:
        if len(mcaps) != len(ps):
            other = next(p for p in ps if p.suffix.lower() != ".mcap")
            raise ValueError(f"{other}: mix of .mcap sessions and other inputs; give one kind")
        for p in mcaps:
            if not p.is_file():
                raise ValueError(f"file not found: {p}")
        from services.state_estimator.dataset import dataset_from_mcap

        return dataset_from_mcap([str(p) for p in mcaps])
    from services.state_estimator.dataset import Dataset

    parts = [Dataset.load(_dataset_file(p)) for p in ps]
    return parts[0] if len(parts) == 1 else Dataset.concat(parts)


def _dataset_file(p: Path) -> Path:
    """The dataset file behind ``p``: itself, or the ``dataset.npz`` of a directory."""
    if p.is_dir():
        candidate = p / "dataset.npz"
        if not candidate.is_file():
            found = sorted(p.glob("*.npz"))
            hint = f"; it holds {', '.join(f.name for f in found[:5])}" if found else ""
            raise ValueError(f"{p}: no dataset.npz in this directory{hint}")
        return candidate
    if not p.is_file():
        raise ValueError(f"file not found: {p}")
    if p.suffix.lower() != ".npz":
        raise ValueError(f"{p}: expected a dataset .npz, a directory or .mcap sessions")
    return p


def _subset(dataset: Any, mask: np.ndarray) -> Any:
    """The rows ``mask`` of a dataset (``Dataset.rows``; field by field for a stand-in)."""
    rows = getattr(dataset, "rows", None)
    if callable(rows):
        return rows(mask)
    changes = {
        k: np.asarray(getattr(dataset, k))[mask]
        for k in ("X", "y", "subject", "population", "period", "difficulty", "challenge")
        if hasattr(dataset, k)
    }
    return dataclasses.replace(dataset, **changes)


def select_population(dataset: Any, population: str) -> Any:
    """The periods of one population (ValueError naming the known ones otherwise)."""
    pops = _strings(dataset.population)
    known = list(dict.fromkeys(pops.tolist()))
    alias = POPULATION_ALIASES.get(population, population)
    if population not in known and alias in known:
        population = alias  # the names simulate-dataset's --population takes
    if population not in known:
        raise ValueError(
            f"no population {population!r} in the dataset; populations: {', '.join(known)}"
        )
    return _subset(dataset, pops == population)


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------


def _split_list(values: Sequence[str] | None) -> list[str] | None:
    if values is None:
        return None
    out = [v.strip() for raw in values for v in str(raw).split(",") if v.strip()]
    return out


def add_arguments(
    parser_train: argparse.ArgumentParser, parser_evaluate: argparse.ArgumentParser
) -> None:
    """The arguments of ``mimics train`` and ``mimics evaluate``."""
    add_train_arguments(parser_train)
    add_evaluate_arguments(parser_evaluate)


def train_main(args: argparse.Namespace, *, out: TextIO | None = None) -> int:
    """``mimics train``: fit one configuration on the whole dataset and save it."""
    out = sys.stdout if out is None else out
    from services.state_estimator.methods import save_model

    make = _multiclass_factory(args)
    path = Path(args.out)
    if not path.parent.is_dir():
        raise ValueError(f"--out: directory not found: {path.parent}")
    dataset = load_dataset(args.dataset)
    table = _Table.of(dataset, args.group)
    model, used, dropped = _fit(table, np.arange(len(table.y)), args.method, bool(args.vote), make)
    names = group_variables(args.group, dataset.names)
    meta = {
        "method": args.method,
        "vote": bool(args.vote),
        "group": args.group,
        "classes": [str(c) for c in np.asarray(model.classes_).tolist()],
        **(
            {"multiclass": args.multiclass}
            if len(model.classes_) > 2 and getattr(args, "multiclass", None)
            else {}
        ),
        "train_periods": used,
        "train_dropped": dropped,
        "subjects": sorted(set(table.subject.tolist())),
        "populations": sorted(set(table.population.tolist())),
    }
    save_model(path, model, meta, variables=names)
    kind = "weighted vote" if args.vote else "multivariate"
    if len(meta["classes"]) > 2:
        kind += f", {len(meta['classes'])} classes {args.multiclass}"
    print(
        f"train: {METHOD_LABELS[args.method]} ({kind}) on {args.group} ({len(names)} variables), "
        f"{used} periods of {len(set(table.subject.tolist()))} subjects"
        + (f", {dropped} with invalid inputs dropped" if dropped else "")
        + f"; saved to {path}",
        file=out,
    )
    return 0


def _multiclass_factory(args: argparse.Namespace) -> Factory:
    """``methods.make`` with the command line's ``--multiclass`` (used for 3+ classes)."""
    from functools import partial

    from services.state_estimator.methods import make

    return partial(make, multiclass=getattr(args, "multiclass", "pairwise"))


def _is_table(paths: Sequence[str]) -> bool:
    return len(paths) == 1 and str(paths[0]).lower().endswith(".csv")


def evaluate_table(
    table: Any,
    methods: Sequence[str] = METHOD_ORDER,
    votes: Sequence[bool] = (False, True),
    *,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    factory: Factory | None = None,
) -> list[tuple[str, Scores]]:
    """Every method × vote, LOSO on a feature table's features: ``[(mode, scores)]``,
    ``mode`` ``"static"`` for LDA/QDA and ``"updated"``/``"frozen"`` for the adaptive
    methods (updated with each tested row's true label, or not)."""
    group = tuple(table.names)
    run = evaluate(table, methods, [group], votes, progress=progress, workers=workers,
                   factory=factory)  # fmt: skip
    out: list[tuple[str, Scores]] = []
    adaptive = [m for m in methods if m in ADAPTIVE_METHODS]
    frozen = None
    if adaptive:
        frozen = evaluate(table, adaptive, [group], votes, adaptive_update=False,
                          workers=workers, factory=factory)  # fmt: skip
    for s in run.scores:
        if s.method in ADAPTIVE_METHODS:
            out.append(("updated", s))
            assert frozen is not None
            f = frozen.get(s.method, s.vote, s.group)
            if f is not None:
                out.append(("frozen", f))
        else:
            out.append(("static", s))
    return out


def render_table_scores(table: Any, rows: Sequence[tuple[str, Scores]]) -> str:
    """One line per configuration: accuracy, balanced accuracy, the per-subject spread."""
    classes = sorted(set(_strings(table.y).tolist()))
    head = (
        f"leave-one-subject-out on {table.source}: {len(set(_strings(table.subject).tolist()))} "
        f"subjects, {len(table.y)} rows, {len(classes)} classes ({', '.join(classes)}), "
        f"{len(table.names)} features, normalised: {table.normalise}\n"
    )
    lines = [
        "| method | vote | mode | accuracy | balanced | per subject mean ± SD | min–max | n |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for mode, s in rows:
        accs = [x.accuracy for x in s.subjects if x.n]
        if s.error or not accs:
            why = f"failed: {s.error}" if s.error else "nothing classified"
            lines.append(f"| {s.method} | {'yes' if s.vote else 'no'} | {mode} | {why} "
                         "| | | | |")  # fmt: skip
            continue
        lines.append(
            f"| {s.method} | {'yes' if s.vote else 'no'} | {mode} | {s.accuracy:.3f} | "
            f"{s.balanced_accuracy:.3f} | {s.subject_mean:.3f} ± {s.subject_sd:.3f} | "
            f"{min(accs):.2f}–{max(accs):.2f} | {s.n} |"
        )
    chance = f"chance: {1 / len(classes):.3f} (balanced)\n"
    return head + "\n".join(lines) + "\n" + chance


def evaluate_table_main(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from services.state_estimator.table import read_table

    if not args.subject_column or not args.label_column:
        raise ValueError("a table needs --subject-column and --label-column")
    for flag, given in (("--train-on", args.train_on), ("--groups", args.groups)):
        if given:
            raise ValueError(f"{flag} is for simulated datasets; a table has its own features")
    table = read_table(
        args.dataset[0], subject_column=args.subject_column, label_column=args.label_column,
        features=_split_list([args.features]) if args.features else None,
        exclude=_split_list([args.exclude]) if args.exclude else (),
        normalise=args.normalise, rest_label=args.rest_label,
    )  # fmt: skip
    methods = _split_list(args.methods) or list(METHOD_ORDER)
    votes = (True,) if args.vote_only else (False,) if args.no_vote else (False, True)
    progress = None if args.no_progress else TextProgress(err)
    tic = time.perf_counter()
    rows = evaluate_table(table, methods, votes, progress=progress, workers=args.workers,
                          factory=_multiclass_factory(args))  # fmt: skip
    if args.json:
        doc = {
            "protocol": "leave-one-subject-out", "source": table.source,
            "subjects": len(set(table.subject.tolist())), "rows": len(table.y),
            "classes": sorted(set(table.y.tolist())), "features": list(table.names),
            "left_out": list(table.left_out), "normalise": table.normalise,
            "configurations": [{**s.as_dict(), "group": "table", "mode": mode}
                               for mode, s in rows],
        }  # fmt: skip
        print(json.dumps(_nan_to_none(doc), indent=2), file=out)
    else:
        print(render_table_scores(table, rows), file=out, end="")
        if table.left_out:
            print(f"not used as features: {', '.join(table.left_out)}", file=out)
    print(f"evaluate: {len(rows)} configuration(s) in "
          f"{_duration(time.perf_counter() - tic)}", file=err)  # fmt: skip
    return 0


def evaluate_main(
    args: argparse.Namespace, *, out: TextIO | None = None, err: TextIO | None = None
) -> int:
    """``mimics evaluate``: the study's tables (or ``--json``) of a dataset."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    if _is_table(args.dataset):
        return evaluate_table_main(args, out, err)
    table_flags = ("subject_column", "label_column", "features", "exclude", "rest_label")
    given = [f"--{f.replace('_', '-')}" for f in table_flags if getattr(args, f)]
    if given or args.normalise != "none":
        raise ValueError(f"{', '.join(given) or '--normalise'} is for a .csv feature table")
    if (args.train_on is None) != (args.test_on is None):
        raise ValueError("--train-on and --test-on go together")
    if args.train_on is not None and args.train_on == args.test_on:
        raise ValueError(
            f"--train-on and --test-on are both {args.train_on!r}; "
            "leave them out for leave-one-subject-out within one population"
        )
    methods = _split_list(args.methods) or list(STUDY_METHODS)
    votes = (True,) if args.vote_only else (False,) if args.no_vote else (False, True)
    dataset = load_dataset(args.dataset)
    from services.state_estimator.variables import GAIT_GROUPS, is_gait

    default_groups = GAIT_GROUPS if is_gait(dataset.names) else GROUP_ORDER
    # a gait station's groups by default, those its variables have (a dataset made before
    # the heart-rate residual has no residual groups)
    have = set(dataset.names)
    default_groups = [g for g in default_groups if set(group_variables(g, dataset.names)) <= have]
    groups = _split_list(args.groups) or default_groups
    test = None
    if args.train_on is not None:
        train = select_population(dataset, args.train_on)
        test = select_population(dataset, args.test_on)
        dataset = train
    progress = None if args.no_progress else TextProgress(err)
    result = evaluate(
        dataset,
        methods,
        groups,
        votes,
        test=test,
        adaptive_update=not args.no_adaptive_update,
        progress=progress,
        workers=args.workers,
        factory=_multiclass_factory(args),
    )
    if "classes" in result.info:  # three labels: which wrapper made them
        result = dataclasses.replace(result, info={**result.info, "multiclass": args.multiclass})
    if args.train_on is not None:
        result = dataclasses.replace(
            result,
            protocol=f"trained on {args.train_on}, tested on {args.test_on}",
            info={**result.info, "train_on": args.train_on, "test_on": args.test_on},
        )
    if args.json:
        print(to_json(result), file=out)
    else:
        print(render_tables(result), file=out, end="")
    print(
        f"evaluate: {len(result.scores)} configuration(s) in {_duration(result.elapsed_s)}",
        file=err,
    )
    return 0
