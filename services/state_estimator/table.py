"""A researcher's own feature table as a dataset for ``mimics evaluate``.

A CSV with one row per observation: a subject column, a label column (2 or more
classes, any values) and numeric feature columns. :func:`read_table` turns it into the
fields the leave-one-subject-out machinery of :mod:`services.state_estimator.evaluate`
reads (``X``, ``names``, ``y``, ``subject``, ``population``, ``period``), in the
table's row order (a subject's rows are tested in the order they appear).

Features: ``features`` names them; otherwise every column but the subject and label
columns and ``exclude`` whose cells are all numbers (or empty, read as NaN), except a
column empty in every row (listed with the columns not used). A column that is named
but holds text is an error naming its first bad cell.

Normalisation, per subject and feature, before anything is fitted:

- ``none``: the values as they are;
- ``subject``: z-scored by the subject's own mean and SD over all its rows (uses no
  label; the usual way to compare people; a feature constant for a subject becomes 0);
- ``rest``: z-scored by the mean and SD of the subject's rows whose label is
  ``rest_label`` (its baseline); those rows are then left out of the evaluation.

Every problem is a :class:`ValueError` with one line naming the column, line or
subject, for the CLI to print (exit code 2).
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

NORMALISATIONS = ("none", "subject", "rest")


@dataclass(frozen=True)
class FeatureTable:
    """A table read for evaluation (the fields a simulated ``Dataset`` has, too)."""

    X: np.ndarray  # (rows, features) float, NaN where a cell was empty
    names: tuple[str, ...]
    y: np.ndarray  # (rows,) str labels
    subject: np.ndarray  # (rows,) str
    population: np.ndarray  # (rows,) str: the file's name, for the reports
    period: np.ndarray  # (rows,) int: the row's place within its subject
    source: str = ""
    normalise: str = "none"
    left_out: tuple[str, ...] = ()  # columns not used as features (text, or excluded)


def _number(cell: str) -> float | None:
    text = cell.strip()
    if not text or text.lower() in ("nan", "na"):
        return math.nan
    try:
        return float(text)
    except ValueError:
        return None


def read_table(
    path: str | Path,
    *,
    subject_column: str,
    label_column: str,
    features: Sequence[str] | None = None,
    exclude: Sequence[str] = (),
    normalise: str = "none",
    rest_label: str | None = None,
) -> FeatureTable:
    """Read ``path`` for leave-one-subject-out evaluation (see the module docstring)."""
    path = Path(path)
    if normalise not in NORMALISATIONS:
        raise ValueError(f"--normalise {normalise!r}: use one of {', '.join(NORMALISATIONS)}")
    if normalise == "rest" and rest_label is None:
        raise ValueError("--normalise rest needs --rest-label (the label of the rest rows)")
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            rows = [(i, r) for i, r in enumerate(reader, 2) if any(c.strip() for c in r)]
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a UTF-8 text table") from None
    if not header:
        raise ValueError(f"{path}: empty, no header line")
    header = [h.strip() for h in header]
    for line, r in rows:
        if len(r) != len(header):
            raise ValueError(f"{path} line {line}: {len(r)} cells, the header has {len(header)}")
    for what, name in (("subject", subject_column), ("label", label_column)):
        if name not in header:
            raise ValueError(f"{path}: no {what} column {name!r} (columns: {', '.join(header)})")
    missing = [c for c in [*(features or ()), *exclude] if c not in header]
    if missing:
        raise ValueError(f"{path}: no column {', '.join(map(repr, missing))}")
    col = {h: j for j, h in enumerate(header)}
    reserved = {subject_column, label_column, *exclude}
    left_out: list[str] = [c for c in header if c in exclude]
    if features:
        names = list(dict.fromkeys(features))
        clash = [c for c in names if c in (subject_column, label_column)]
        if clash:
            raise ValueError(f"{path}: {clash[0]!r} is the subject or label column, not a feature")
    else:
        names = []
        for h in header:
            if h in reserved:
                continue
            if all(_number(r[col[h]]) is not None for _, r in rows):
                names.append(h)
            else:
                left_out.append(h)
        if not names:
            raise ValueError(f"{path}: no numeric column besides the subject and label columns")
    X = np.empty((len(rows), len(names)))
    for i, (line, r) in enumerate(rows):
        for j, h in enumerate(names):
            v = _number(r[col[h]])
            if v is None:
                raise ValueError(f"{path} line {line}: column {h!r}: {r[col[h]]!r} is not a number")
            X[i, j] = v
    if not features:  # a column empty in every row is no feature (named ones are kept)
        empty = ~np.isfinite(X).any(axis=0) if len(X) else np.zeros(len(names), dtype=bool)
        left_out += [n for n, e in zip(names, empty, strict=True) if e]
        names = [n for n, e in zip(names, empty, strict=True) if not e]
        X = X[:, ~empty]
        if not names:
            raise ValueError(f"{path}: every numeric column is empty")
    subject = np.asarray([r[col[subject_column]].strip() for _, r in rows], dtype=str)
    y = np.asarray([r[col[label_column]].strip() for _, r in rows], dtype=str)
    for line, r in rows:
        for what, name in (("subject", subject_column), ("label", label_column)):
            if not r[col[name]].strip():
                raise ValueError(f"{path} line {line}: the {what} column {name!r} is empty")
    keep = np.ones(len(rows), dtype=bool)
    if normalise == "subject":
        X = _z_by(X, subject, np.ones(len(rows), dtype=bool))
    elif normalise == "rest":
        rest = y == str(rest_label)
        for s in dict.fromkeys(subject.tolist()):
            if not rest[subject == s].any():
                raise ValueError(f"{path}: subject {s!r} has no rest row (label {rest_label!r})")
        X = _z_by(X, subject, rest)
        keep = ~rest
    X, y, subject = X[keep], y[keep], subject[keep]
    classes = sorted(set(y.tolist()))
    if len(classes) < 2:
        raise ValueError(
            f"{path}: the label column {label_column!r} holds one class "
            f"({classes[0] if classes else 'none'}); need two or more"
        )
    period = np.zeros(len(y), dtype=int)
    for s in dict.fromkeys(subject.tolist()):
        idx = np.flatnonzero(subject == s)
        if len(idx) < 2:
            raise ValueError(f"{path}: subject {s!r} has one row; leave-one-subject-out needs two")
        period[idx] = np.arange(len(idx))
    if len(set(subject.tolist())) < 2:
        raise ValueError(f"{path}: one subject; leave-one-subject-out needs two or more")
    return FeatureTable(
        X=X, names=tuple(names), y=y, subject=subject,
        population=np.full(len(y), path.stem), period=period, source=str(path),
        normalise=normalise, left_out=tuple(left_out),
    )  # fmt: skip


def _z_by(X: np.ndarray, subject: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Each subject's rows z-scored by the mean and SD (ddof 0) of its ``reference`` rows;
    a feature with no spread there becomes 0 (it tells that subject's rows nothing)."""
    out = np.full_like(X, np.nan)
    for s in dict.fromkeys(subject.tolist()):
        rows = subject == s
        ref = X[rows & reference]
        with warnings.catch_warnings():  # a feature empty for a subject: NaN, said so
            warnings.simplefilter("ignore", RuntimeWarning)
            mu = np.nanmean(ref, axis=0) if len(ref) else np.full(X.shape[1], np.nan)
            sd = np.nanstd(ref, axis=0) if len(ref) else np.full(X.shape[1], np.nan)
        flat = ~(sd > 1e-12)
        z = (X[rows] - mu) / np.where(flat, 1.0, sd)
        z[:, flat] = np.where(np.isnan(X[rows][:, flat]), np.nan, 0.0)
        out[rows] = z
    return out
