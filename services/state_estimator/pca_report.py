"""``mimics pca``: the study's Table 5 per subject — variance explained per rotated
component and the loadings — on a simulated dataset, recorded sessions or a feature table.

Per subject (the study's section 4.6): the physiological variables of that subject's
rows, amplitude-normalised (z-scored), their principal components explaining more than
``variance`` together, rotated by varimax (:mod:`services.state_estimator.pca`). The
rows are the subject's periods (one row per period, as the estimator sees them), not
the raw signals: the components are those of how a person's responses co-vary over a
session.

Variables: for datasets and recordings, the study's six by default
(:data:`STUDY_VARIABLES`: heart rate, HRV (RMSSD), SCR count (per minute), SCL, skin
temperature, breathing rate; each as the change from the person's rest); for a table,
``--features`` (default every numeric column but the subject and label ones).

Beside each subject's loadings: the Spearman correlation of each rotated component's
scores with the rows' label, when the labels are numbers (the levels of a table, or
the dataset's difficulty): whether a component follows the demand. A subject whose
rows cannot be analysed (fewer than 3 complete rows, a variable without spread) is
listed with the reason, not dropped silently.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from services.state_estimator.pca import RotatedComponents, principal_components

__all__ = ["STUDY_VARIABLES", "SubjectPCA", "pca_by_subject", "pca_main", "render_pca"]

#: the study's six physiological variables, as the estimator's rest-relative names
STUDY_VARIABLES: tuple[str, ...] = (
    "d_mean_hr_bpm",
    "d_rmssd_ms",
    "d_scr_rate_per_min",
    "d_scl_mean_us",
    "d_temp_mean_c",
    "d_resp_rate_mean_bpm",
)


@dataclass(frozen=True)
class SubjectPCA:
    """One subject's analysis: its components, or why there are none."""

    subject: str
    n_rows: int  # complete rows analysed
    components: RotatedComponents | None
    label_rho: tuple[float, ...] = ()  # Spearman of each rotated component with the label
    error: str = ""


def _ranks(v: np.ndarray) -> np.ndarray:
    order = np.argsort(v, kind="stable")
    r = np.empty(len(v))
    r[order] = np.arange(len(v), dtype=float)
    for x in np.unique(v):  # ties share their mean rank
        tie = v == x
        r[tie] = r[tie].mean()
    return r


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (NaN when either side has no spread)."""
    ra, rb = _ranks(np.asarray(a, float)), _ranks(np.asarray(b, float))
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float(ra @ ra) * float(rb @ rb))
    return float(ra @ rb) / den if den > 0 else math.nan


def _chance(n: int) -> float:
    """P(|Spearman| >= 0.8) for ``n`` untied rows in a random order (exact up to 8 rows,
    the normal approximation beyond)."""
    if n < 2:
        return math.nan
    if n <= 8:
        import itertools

        base = np.arange(n, dtype=float)
        rhos = [spearman(base, np.asarray(p, dtype=float))
                for p in itertools.permutations(range(n))]  # fmt: skip
        return float(np.mean(np.abs(np.asarray(rhos)) >= 0.8 - 1e-12))
    return float(math.erfc(0.8 * math.sqrt(n - 1) / math.sqrt(2)))


def pca_by_subject(
    X: np.ndarray,
    names: Sequence[str],
    subject: np.ndarray,
    *,
    label: np.ndarray | None = None,
    variance: float = 0.8,
) -> list[SubjectPCA]:
    """:func:`principal_components` of each subject's complete rows, in order of appearance."""
    X = np.asarray(X, dtype=np.float64)
    out: list[SubjectPCA] = []
    for s in dict.fromkeys(np.asarray(subject).astype(str).tolist()):
        rows = (np.asarray(subject).astype(str) == s) & np.isfinite(X).all(axis=1)
        Xs = X[rows]
        try:
            rc = principal_components(Xs, names, variance=variance)
        except ValueError as exc:
            out.append(SubjectPCA(s, int(rows.sum()), None, error=str(exc)))
            continue
        rho: tuple[float, ...] = ()
        if label is not None:
            z = (Xs - Xs.mean(axis=0)) / Xs.std(axis=0, ddof=1)
            # component scores by regression on the rotated loadings (Thomson's method
            # would need the correlation matrix's inverse, singular with few rows)
            scores = z @ rc.rotated
            rho = tuple(spearman(scores[:, j], label[rows]) for j in range(scores.shape[1]))
        out.append(SubjectPCA(s, int(rows.sum()), rc, rho))
    return out


def render_pca(results: Sequence[SubjectPCA], *, source: str, variance: float) -> str:
    """Each subject's Table 5 (markdown), then a summary over subjects."""
    lines = [f"PCA + varimax per subject on {source}: components explaining more than "
             f"{100 * variance:.0f} % of the variance of the amplitude-normalised variables",
             ""]  # fmt: skip
    for r in results:
        if r.components is None:
            lines += [f"### {r.subject}: not analysed ({r.n_rows} complete rows): {r.error}", ""]
            continue
        rc = r.components
        lines += [f"### {r.subject} ({r.n_rows} rows): {rc.rotated.shape[1]} components, "
                  f"{100 * rc.rotated_explained.sum():.1f} % of the variance", ""]  # fmt: skip
        table = rc.table()
        if r.label_rho:
            table += "| Spearman with the label | " + " | ".join(
                "–" if math.isnan(x) else f"{x:+.2f}" for x in r.label_rho) + " |\n"  # fmt: skip
        lines += [table]
    done = [r for r in results if r.components is not None]
    if done:
        ks = [r.components.rotated.shape[1] for r in done if r.components is not None]
        first = [float(r.components.rotated_explained[0]) for r in done if r.components]
        lines.append(
            f"summary: {len(done)} of {len(results)} subjects analysed; components kept "
            f"{min(ks)}–{max(ks)} (median {np.median(ks):g}); the first rotated component "
            f"explains {100 * np.mean(first):.1f} % on average (range "
            f"{100 * min(first):.1f}–{100 * max(first):.1f} %)"
        )
        rho = [max(r.label_rho, key=lambda x: -1 if math.isnan(x) else abs(x))
               for r in done if r.label_rho]  # fmt: skip
        strong = sum(1 for x in rho if abs(x) >= 0.8)
        if rho:
            chance = sum(1.0 - (1.0 - _chance(r.n_rows)) ** len(r.label_rho)
                         for r in done if r.label_rho)  # fmt: skip
            lines.append(
                f"a component follows the label with |Spearman| >= 0.8 for {strong} of "
                f"{len(rho)} subjects ({chance:.1f} expected if every component's order of "
                "the rows were random: with few rows per subject this is a weak test)"
            )
    return "\n".join(lines) + "\n"


def _as_json(results: Sequence[SubjectPCA], *, source: str, variance: float) -> dict[str, Any]:
    def one(r: SubjectPCA) -> dict[str, Any]:
        d: dict[str, Any] = {"subject": r.subject, "rows": r.n_rows}
        if r.components is None:
            return {**d, "error": r.error}
        rc = r.components
        return {
            **d,
            "variables": list(rc.names),
            "eigenvalues": rc.eigenvalues.tolist(),
            "explained": rc.explained.tolist(),
            "rotated_explained": rc.rotated_explained.tolist(),
            "loadings": rc.loadings.tolist(),
            "rotated_loadings": rc.rotated.tolist(),
            "label_spearman": [None if math.isnan(x) else x for x in r.label_rho],
        }

    return {"source": source, "variance": variance, "rotation": "varimax",
            "subjects": [one(r) for r in results]}  # fmt: skip


def _numeric(labels: np.ndarray) -> np.ndarray | None:
    try:
        v = np.asarray(labels, dtype=np.float64)
    except ValueError:
        return None
    return v if np.isfinite(v).all() else None


def pca_main(
    args: argparse.Namespace, *, out: TextIO | None = None, err: TextIO | None = None
) -> int:
    """``mimics pca``: see the module docstring."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    from services.state_estimator.evaluate import _is_table, _split_list, load_dataset

    if not 0.0 < args.variance <= 1.0:
        raise ValueError(f"--variance must be in (0, 1], got {args.variance}")
    features = _split_list([args.features]) if args.features else None
    if _is_table(args.data):
        from services.state_estimator.table import read_table

        if not args.subject_column or not args.label_column:
            raise ValueError("a table needs --subject-column and --label-column")
        t = read_table(args.data[0], subject_column=args.subject_column,
                       label_column=args.label_column, features=features)  # fmt: skip
        X, names, subject, label, source = t.X, t.names, t.subject, _numeric(t.y), t.source
    else:
        if args.subject_column or args.label_column:
            raise ValueError("--subject-column and --label-column are for a .csv table")
        ds = load_dataset(args.data)
        names = tuple(features or STUDY_VARIABLES)
        unknown = [n for n in names if n not in ds.names]
        if unknown:
            raise ValueError(f"no variable {unknown[0]!r}; known: {', '.join(ds.names)}")
        X = ds.X[:, [ds.names.index(n) for n in names]]
        subject, label = ds.subject, ds.difficulty.astype(np.float64)
        source = ", ".join(map(str, args.data))
    if args.subjects:
        keep = set(_split_list([args.subjects]) or ())
        unknown = sorted(keep - set(np.asarray(subject).astype(str).tolist()))
        if unknown:
            raise ValueError(f"no subject {unknown[0]!r} in {source}")
        rows = np.isin(np.asarray(subject).astype(str), sorted(keep))
        X, subject = X[rows], subject[rows]
        label = None if label is None else label[rows]
    results = pca_by_subject(X, names, subject, label=label, variance=args.variance)
    if args.json:
        print(json.dumps(_as_json(results, source=source, variance=args.variance), indent=2),
              file=out)  # fmt: skip
    else:
        print(render_pca(results, source=source, variance=args.variance), file=out, end="")
    failed = sum(1 for r in results if r.components is None)
    if failed:
        print(f"pca: {failed} of {len(results)} subjects not analysed (see above)", file=err)
    return 0
