"""Datasets of period rows for the state estimator: npz files, and the rows of recordings.

A :class:`Dataset` holds one row per task period: the 33 variables of
:mod:`.variables` (NaN where invalid) and the subject's answer after the period,
``"harder"`` (the task was too easy) or ``"easier"`` (too hard); in a three-label
dataset (``mimics simulate-dataset --answers three``) also ``"same"`` (suitably
challenged).

Files (:meth:`Dataset.save` / :meth:`Dataset.load`) are ``.npz`` archives that load
with ``allow_pickle=False``: numbers as float64/int64, strings as fixed-width
unicode arrays, plus ``format`` (``"mimics-estimator-dataset"``) and ``version``.
A three-label file has the same format and version: only ``y`` may hold ``"same"``.
A binary file is unchanged and still reads with older code; a three-label one read
by code from before the three states fails with its label error ("labels must be
easier or harder, got ['same']"), which names the cause.

Simulated datasets are made by ``mimics simulate-dataset``
(:mod:`services.offline.simulate_dataset`); :func:`dataset_from_mcap` reads the rows
of recorded sessions.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common import messages as m
from common.features import PERIOD_NAMES
from services.state_estimator.variables import (
    ALL_NAMES,
    Performance,
    group_names,
    period_variables,
)

__all__ = [
    "ALL_LABELS",
    "FORMAT",
    "LABELS",
    "VERSION",
    "Dataset",
    "McapReport",
    "dataset_from_mcap",
]

FORMAT = "mimics-estimator-dataset"
VERSION = 1
#: the two labels; "harder" = the task was too easy, "easier" = too hard
LABELS: tuple[str, str] = ("easier", "harder")
#: every label a dataset may hold: the two, and "same" (suitably challenged) in a
#: three-label dataset; the order of ``np.unique``, so of a model's ``classes_``
ALL_LABELS: tuple[str, str, str] = ("easier", "harder", "same")
_FIELDS = ("X", "y", "subject", "population", "period", "difficulty", "challenge")


# ---------------------------------------------------------------------- the dataset


def _str_array(values: Iterable[object]) -> np.ndarray:
    a = np.asarray([str(v) for v in values], dtype=str)
    return a if a.size else np.zeros(0, dtype="<U1")


@dataclass(frozen=True, eq=False)
class Dataset:
    """Period rows: ``X`` (n, n_vars) float64 (NaN where invalid) and their labels.

    ``y`` are the answers (``"harder"``/``"easier"``, and ``"same"`` in a three-label
    dataset), ``subject``/``population``
    strings, ``period`` and ``difficulty`` ints, ``challenge`` the latent challenge
    (NaN for recorded data). Arrays are normalised and checked on construction.
    """

    X: np.ndarray
    names: tuple[str, ...]
    y: np.ndarray
    subject: np.ndarray
    population: np.ndarray
    period: np.ndarray
    difficulty: np.ndarray
    challenge: np.ndarray
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        X = np.asarray(self.X, dtype=np.float64)
        if X.ndim == 1 and X.size == 0:
            X = X.reshape(0, len(names))
        if X.ndim != 2 or X.shape[1] != len(names):
            raise ValueError(f"X must have shape (n, {len(names)}), got {X.shape}")
        if len(set(names)) != len(names):
            raise ValueError("Dataset: variable names must be unique")
        n = X.shape[0]
        cols = {
            "y": _str_array(self.y),
            "subject": _str_array(self.subject),
            "population": _str_array(self.population),
            "period": np.asarray(self.period, dtype=np.int64).reshape(-1),
            "difficulty": np.asarray(self.difficulty, dtype=np.int64).reshape(-1),
            "challenge": np.asarray(self.challenge, dtype=np.float64).reshape(-1),
        }
        for k, v in cols.items():
            if len(v) != n:
                raise ValueError(f"Dataset: {k} has {len(v)} rows, X has {n}")
        bad = sorted(set(cols["y"].tolist()) - set(ALL_LABELS))
        if bad:
            raise ValueError(f"Dataset: labels must be {', '.join(ALL_LABELS)}, got {bad}")
        object.__setattr__(self, "X", X)
        object.__setattr__(self, "names", names)
        for k, v in cols.items():
            object.__setattr__(self, k, v)

    def __len__(self) -> int:
        return int(self.X.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """Boolean (n, n_vars): the finite values."""
        return np.isfinite(self.X)

    @property
    def labels(self) -> tuple[str, ...]:
        """The labels present, sorted (``("easier", "harder")`` for a binary dataset)."""
        return tuple(sorted(set(self.y.tolist())))

    def subjects(self) -> list[str]:
        """The subjects, in order of first appearance."""
        return list(dict.fromkeys(self.subject.tolist()))

    def select(self, group: str | Sequence[str]) -> Dataset:
        """The columns of a group of :data:`~.variables.GROUPS` (or a list of names)."""
        wanted = group_names(group, self.names) if isinstance(group, str) else tuple(group)
        missing = [n for n in wanted if n not in self.names]
        if missing:
            raise ValueError(f"variables not in the dataset: {', '.join(missing)}")
        idx = [self.names.index(n) for n in wanted]
        return self._replace(X=self.X[:, idx], names=wanted)

    def rows(self, mask: np.ndarray | Sequence[int]) -> Dataset:
        """The rows selected by a boolean mask or indices."""
        sel = np.asarray(mask)
        return self._replace(**{k: getattr(self, k)[sel] for k in _FIELDS})

    def of_subject(self, subject: str) -> Dataset:
        return self.rows(self.subject == subject)

    def _replace(self, **kw: Any) -> Dataset:
        base = {k: getattr(self, k) for k in (*_FIELDS, "names", "info")}
        base.update(kw)
        return Dataset(**base)

    @staticmethod
    def concat(datasets: Sequence[Dataset]) -> Dataset:
        """Rows of several datasets with the same variables, in order."""
        ds = list(datasets)
        if not ds:
            raise ValueError("concat needs at least one dataset")
        names = ds[0].names
        for d in ds[1:]:
            if d.names != names:
                raise ValueError("concat: the datasets have different variables")
        return Dataset(
            X=np.concatenate([d.X for d in ds]),
            names=names,
            **{k: np.concatenate([getattr(d, k) for d in ds]) for k in _FIELDS[1:]},
            info={"concat": [d.info for d in ds]},
        )

    @classmethod
    def empty(cls, names: Sequence[str] = ALL_NAMES) -> Dataset:
        n = len(names)
        z = np.zeros(0)
        return cls(np.zeros((0, n)), tuple(names), z, z, z, z, z, z)

    # -- files ------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an npz (no pickles); returns the path written."""
        p = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.asarray(FORMAT),
            "version": np.asarray(VERSION, dtype=np.int64),
            "names": _str_array(self.names),
            "info": np.asarray(json.dumps(self.info, default=str)),
        }
        for k in _FIELDS:
            arrays[k] = getattr(self, k)
        with open(p, "wb") as f:
            np.savez_compressed(f, **arrays)
        return p

    #: the columns of :meth:`to_csv` before the variables (which hold ``difficulty``
    #: and ``period`` themselves)
    CSV_COLUMNS: tuple[str, ...] = ("subject", "population", "answer", "challenge")

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """The rows as a feature table for ``mimics evaluate TABLE.csv``: the columns of
        :attr:`CSV_COLUMNS` (``answer`` is ``y``; ``challenge`` is the latent ground truth,
        never a feature), then every variable (empty where NaN)."""
        import csv

        p = Path(path)
        with p.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow([*self.CSV_COLUMNS, *self.names])
            for i in range(len(self.y)):
                w.writerow([
                    self.subject[i], self.population[i], self.y[i],
                    "" if math.isnan(self.challenge[i]) else repr(float(self.challenge[i])),
                    *("" if math.isnan(v) else repr(float(v)) for v in self.X[i]),
                ])  # fmt: skip
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Dataset:
        """Read a file written by :meth:`save`; ValueError for anything else."""
        p = Path(path)
        try:
            z = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{p}: not a dataset file ({exc})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError(f"{p}: not a dataset file (a bare .npy array)")
        with z:
            keys = set(z.files)
            if "format" not in keys or str(z["format"]) != FORMAT:
                raise ValueError(f"{p}: not a {FORMAT} file")
            version = int(z["version"]) if "version" in keys else -1
            if version != VERSION:
                raise ValueError(f"{p}: dataset version {version}, this code reads {VERSION}")
            missing = sorted({*_FIELDS, "names"} - keys)
            if missing:
                raise ValueError(f"{p}: dataset file lacks {', '.join(missing)}")
            try:
                info = json.loads(str(z["info"])) if "info" in keys else {}
            except json.JSONDecodeError:
                info = {}
            return cls(
                names=tuple(z["names"].tolist()),
                info=info,
                **{k: z[k] for k in _FIELDS},
            )


# ---------------------------------------------------------------------- recordings


@dataclass
class McapReport:
    """What :func:`dataset_from_mcap` found and left out."""

    files: int = 0
    periods: int = 0  # task periods seen (PeriodStart kind task)
    rows: int = 0
    skipped_no_label: int = 0  # no PreferenceAnswer for the period
    skipped_same: int = 0  # the answer was "same"
    undecodable: int = 0
    notes: list[str] = field(default_factory=list)


_WANTED_KEYS = ("features/physio", "features/haptic", "haptics/trial", "game/events", "sim/subject")


@dataclass
class _Period:
    difficulty: int | None = None
    t_start_ns: int | None = None
    t_end_ns: int | None = None
    physio: Any = None
    haptic: Any = None
    aggregate: Any = None
    answer: str | None = None
    challenge: list[float] = field(default_factory=list)


@dataclass
class _Recording:
    """What one recording holds: its subject and the pieces of each period."""

    subject: str  # from ``sim/subject`` when recorded, else the file's stem
    population: str = "unknown"
    periods: dict[int, _Period] = field(default_factory=dict)  # task periods
    rests: dict[int, Any] = field(default_factory=dict)  # rest period -> physio rest vector
    current: int | None = None  # the task period under way (its challenge samples)

    def take(self, msg: Any, rep: McapReport) -> None:
        """File one decoded message under its period."""
        if isinstance(msg, m.PeriodStart):
            if msg.kind == "rest":
                self.current = None
                return
            rep.periods += 1
            pr = self.periods.setdefault(msg.period, _Period())
            pr.difficulty, pr.t_start_ns = msg.difficulty, msg.t_ns
            self.current = msg.period
        elif isinstance(msg, m.PeriodEnd):
            if msg.period in self.periods:
                self.periods[msg.period].t_end_ns = msg.t_ns
            self.current = None
        elif isinstance(msg, m.PreferenceAnswer):
            self.periods.setdefault(msg.period, _Period()).answer = msg.answer
        elif isinstance(msg, m.FeatureVector) and msg.window in ("rest", "period"):
            if msg.family == "physio" and msg.window == "rest":
                self.rests[msg.period] = msg
            elif msg.window == "period" and msg.family in ("physio", "haptic"):
                setattr(self.periods.setdefault(msg.period, _Period()), msg.family, msg)
        elif isinstance(msg, m.TrialParameters) and msg.trial == -1:
            self.periods.setdefault(msg.period, _Period()).aggregate = msg
        elif isinstance(msg, m.SubjectLatent):
            self.subject, self.population = msg.subject, msg.population
            if self.current is not None:
                self.periods[self.current].challenge.append(msg.challenge)


def dataset_from_mcap(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    report: McapReport | None = None,
) -> Dataset:
    """The period rows of recorded sessions (one or more ``.mcap`` files).

    Per task period (``game/events`` ``PeriodStart`` with ``kind="task"``: its
    ``difficulty`` and ``period``): the ``features/physio`` ``period`` window, the
    latest ``rest`` window of a rest period before it (the baseline), the
    ``features/haptic`` ``period`` window, the ``haptics/trial`` period aggregate
    (``trial == -1``: catching and placing efficiency give the percentages) and the
    ``PreferenceAnswer`` of that period (the label). Missing pieces make the
    variables that need them invalid; periods without a "harder"/"easier" answer
    are skipped and counted in ``report``. ``sim/subject``, when recorded, gives the
    subject, population and the challenge (mean over the period); otherwise the
    subject is the file's stem and the population ``"unknown"``.
    """
    rep = report if report is not None else McapReport()
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    columns: dict[str, list[Any]] = {k: [] for k in _FIELDS}
    for path in paths:
        rep.files += 1
        recording = _read_recording(path, rep)
        for p in sorted(recording.periods):
            row = _row(recording, p, path, rep)
            if row is None:
                continue
            for k, v in row.items():
                columns[k].append(v)
            rep.rows += 1
    if not columns["X"]:
        ds = Dataset.empty()
        return Dataset(**{**{k: getattr(ds, k) for k in (*_FIELDS, "names")}, "info": _info(rep)})
    return Dataset(X=np.asarray(columns.pop("X")), names=ALL_NAMES, info=_info(rep), **columns)


def _read_recording(path: str | os.PathLike[str], rep: McapReport) -> _Recording:
    """The pieces of every period in one file (undecodable payloads are counted)."""
    from common.recording import iter_records

    recording = _Recording(subject=Path(path).stem)
    for rec in iter_records(path):
        if not rec.key.endswith(_WANTED_KEYS):
            continue
        try:
            msg = m.decode(rec.payload)
        except m.MessageRejected:
            rep.undecodable += 1
            continue
        recording.take(msg, rep)
    return recording


def _row(
    recording: _Recording, p: int, path: str | os.PathLike[str], rep: McapReport
) -> dict[str, Any] | None:
    """Task period ``p``'s row (one value per field), None when it has no usable label."""
    pr = recording.periods[p]
    if pr.answer is None:
        rep.skipped_no_label += 1
        return None
    if pr.answer not in LABELS:
        rep.skipped_same += 1
        return None
    rest_before = [r for r in recording.rests if r < p]
    rest_fv = recording.rests[max(rest_before)] if rest_before else None
    if rest_fv is None:
        rep.notes.append(f"{path}: period {p} has no rest baseline before it")
    row = period_variables(pr.physio, rest_fv, pr.haptic, _performance(pr, p))
    return {
        "X": row.values,
        "y": pr.answer,
        "subject": recording.subject,
        "population": recording.population,
        "period": p,
        "difficulty": pr.difficulty if pr.difficulty is not None else -1,
        "challenge": float(np.mean(pr.challenge)) if pr.challenge else math.nan,
    }


def _performance(pr: _Period, p: int) -> Performance | None:
    """The period's performance from its difficulty and its aggregate's efficiencies."""
    if pr.difficulty is None:
        return None
    ce = pe = math.nan
    agg = pr.aggregate
    if agg is not None and list(agg.names[:2]) == list(PERIOD_NAMES[:2]):
        ce = agg.values[PERIOD_NAMES.index("catching_efficiency")]
        pe = agg.values[PERIOD_NAMES.index("placing_efficiency")]
    return Performance.from_efficiencies(
        difficulty=pr.difficulty, period=p, catching_efficiency=ce, placing_efficiency=pe
    )


def _info(rep: McapReport) -> dict[str, Any]:
    return {"source": "mcap", **{k: getattr(rep, k) for k in rep.__dataclass_fields__}}
