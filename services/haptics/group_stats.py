"""Group statistics of haptic parameters, and the results table of a study.

Pure numpy/scipy. Input is a sequence of rows (mappings), one per session or per
subject, holding parameter values and grouping fields (``group`` = subacute /
chronic / control, ``assistance`` = on / off, …). :func:`group_summary` computes,
per parameter, the mean ± SD of each group and a test between the groups;
:func:`render_table` prints it shaped like a study's results table (rows =
parameters, columns = groups, then the statistic and p).

Definitions
-----------
Groups
    The group of a row is the value of its ``by`` field, or the values of several
    fields joined by ``"/"`` (``by=("group", "assistance")`` → ``"chronic/on"``).
    Without ``groups``, the groups are those present, in order of first appearance.
    A row missing a grouping field is a ValueError (the table would silently lie).
Values
    A parameter value is converted with ``float``; a missing key, ``None``, NaN or
    ±Inf is *dropped* and counted (``n_dropped``); a value ``float`` cannot read is
    a ValueError.
Mean ± SD
    Arithmetic mean and sample SD (``ddof=1``) of a group's kept values. One value:
    the mean, SD NaN (note ``n<2``); none: both NaN (note ``no values``).
Test
    Two groups: Welch's t-test (``scipy.stats.ttest_ind(a, b, equal_var=False)``,
    the first group minus the second), with the Welch–Satterthwaite degrees of
    freedom. Three or more: one-way ANOVA (``scipy.stats.f_oneway``), df
    ``(k − 1, N − k)``. Every group must hold at least 2 values, otherwise the test
    is NaN with a note naming the groups; so is a test with no variance within
    the groups (``zero variance``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import stats

__all__ = [
    "GroupCell",
    "GroupTable",
    "GroupTest",
    "group_summary",
    "render_table",
]

_NAN = float("nan")


@dataclass(frozen=True, slots=True)
class GroupCell:
    """One parameter in one group: mean, SD (ddof=1), kept ``n``, ``n_dropped``, ``note``."""

    mean: float
    sd: float
    n: int
    n_dropped: int = 0
    note: str = ""


@dataclass(frozen=True, slots=True)
class GroupTest:
    """A between-group test: ``kind`` (``welch_t``/``anova``), statistic, p, df, note."""

    kind: Literal["welch_t", "anova"]
    statistic: float
    p: float
    df: tuple[float, ...] = ()
    note: str = ""


@dataclass(frozen=True, slots=True)
class GroupTable:
    """Per-parameter group cells and tests; ``n_rows[g]`` rows were in group ``g``."""

    parameters: tuple[str, ...]
    groups: tuple[str, ...]
    cells: Mapping[tuple[str, str], GroupCell]
    tests: Mapping[str, GroupTest]
    n_rows: Mapping[str, int]

    def cell(self, parameter: str, group: str) -> GroupCell:
        return self.cells[(parameter, group)]


def _group_of(row: Mapping[str, object], by: tuple[str, ...]) -> str:
    missing = [f for f in by if f not in row]
    if missing:
        raise ValueError(f"row lacks grouping field(s) {missing}: {dict(row)!r}")
    return "/".join(str(row[f]) for f in by)


def _value(row: Mapping[str, object], name: str) -> float:
    v = row.get(name)
    if v is None:
        return _NAN
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {v!r} is not a number") from None


def _welch_df(a: np.ndarray, b: np.ndarray) -> float:
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    den = va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)
    return float((va + vb) ** 2 / den) if den > 0 else _NAN


def _test(samples: dict[str, np.ndarray]) -> GroupTest:
    kind: Literal["welch_t", "anova"] = "welch_t" if len(samples) == 2 else "anova"
    small = [g for g, x in samples.items() if len(x) < 2]
    if small:
        return GroupTest(kind, _NAN, _NAN, note=f"n<2 in {', '.join(small)}")
    xs = list(samples.values())
    if all(np.ptp(x) == 0 for x in xs):
        return GroupTest(kind, _NAN, _NAN, note="zero variance")
    with warnings.catch_warnings():
        # scipy warns (and returns NaN/inf) on degenerate input; the note says it instead
        warnings.simplefilter("ignore")
        if kind == "welch_t":
            r = stats.ttest_ind(xs[0], xs[1], equal_var=False)
            df: tuple[float, ...] = (_welch_df(xs[0], xs[1]),)
        else:
            r = stats.f_oneway(*xs)
            n_total = sum(len(x) for x in xs)
            df = (float(len(xs) - 1), float(n_total - len(xs)))
    stat, p = float(r.statistic), float(r.pvalue)
    note = "" if math.isfinite(stat) and math.isfinite(p) else "not computable"
    return GroupTest(kind, stat, p, df, note)


def group_summary(
    rows: Sequence[Mapping[str, object]],
    parameters: Sequence[str],
    by: str | Sequence[str] = "group",
    groups: Sequence[str] | None = None,
) -> GroupTable:
    """Mean ± SD per group and the between-group test, for each parameter.

    Parameters
    ----------
    rows : sequence of mappings
        One per session or subject: grouping fields and parameter values.
    parameters : sequence of str
        The parameters (table rows), in order.
    by : str or sequence of str
        The grouping field(s).
    groups : sequence of str, optional
        The groups to compare, in column order (others are left out); default:
        all present, in order of first appearance.

    Raises
    ------
    ValueError
        No parameters, fewer than two groups, a row without a grouping field, a
        non-numeric value, or a requested group with no rows.
    """
    fields = (by,) if isinstance(by, str) else tuple(by)
    if not fields:
        raise ValueError("by must name at least one grouping field")
    params = tuple(parameters)
    if not params:
        raise ValueError("no parameters given")
    labels = [_group_of(r, fields) for r in rows]
    present = list(dict.fromkeys(labels))
    chosen = tuple(present if groups is None else (str(g) for g in groups))
    if len(chosen) < 2:
        raise ValueError(f"need at least two groups to compare, got {list(chosen)}")
    absent = [g for g in chosen if g not in present]
    if absent:
        raise ValueError(f"no rows in group(s) {absent}; present: {present}")
    members = {g: [r for r, lab in zip(rows, labels, strict=True) if lab == g] for g in chosen}
    cells: dict[tuple[str, str], GroupCell] = {}
    tests: dict[str, GroupTest] = {}
    for p in params:
        samples: dict[str, np.ndarray] = {}
        for g in chosen:
            raw = np.array([_value(r, p) for r in members[g]], dtype=np.float64)
            x = raw[np.isfinite(raw)]
            dropped = len(raw) - len(x)
            samples[g] = x
            if len(x) == 0:
                cells[(p, g)] = GroupCell(_NAN, _NAN, 0, dropped, "no values")
            elif len(x) == 1:
                cells[(p, g)] = GroupCell(float(x[0]), _NAN, 1, dropped, "n<2")
            else:
                cells[(p, g)] = GroupCell(float(x.mean()), float(x.std(ddof=1)), len(x), dropped)
        tests[p] = _test(samples)
    return GroupTable(
        parameters=params,
        groups=chosen,
        cells=cells,
        tests=tests,
        n_rows={g: len(members[g]) for g in chosen},
    )


def _num(x: float, digits: int) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "–"
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def render_table(
    table: GroupTable,
    *,
    digits: int = 2,
    title: str | None = None,
    labels: Mapping[str, str] | None = None,
) -> str:
    """The results table as markdown: ``| Parameter | g1 (n=…) | … | t or F | p |``.

    Cells are ``mean ± SD`` (``–`` for NaN); a cell whose kept ``n`` differs from
    its group's row count shows ``[n=k]``. Notes (dropped values, groups too small,
    degenerate tests) follow the table. ``labels`` renames parameters.
    """
    kinds = {t.kind for t in table.tests.values()}
    stat_name = "t" if kinds == {"welch_t"} else "F"
    head = ["Parameter", *(f"{g} (n={table.n_rows[g]})" for g in table.groups), stat_name, "p"]
    lines: list[str] = []
    if title:
        lines += [f"**{title}**", ""]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join(["---"] + [":---:"] * (len(head) - 1)) + "|")
    notes: list[str] = []
    for p in table.parameters:
        name = (labels or {}).get(p, p)
        row = [name]
        for g in table.groups:
            c = table.cell(p, g)
            text = f"{_num(c.mean, digits)} ± {_num(c.sd, digits)}"
            if c.n != table.n_rows[g]:
                text += f" [n={c.n}]"
            row.append(text)
            if c.n_dropped:
                notes.append(f"{name}, {g}: {c.n_dropped} missing/NaN value(s) dropped")
            if c.note:
                notes.append(f"{name}, {g}: {c.note}")
        t = table.tests[p]
        row += [_num(t.statistic, digits), _p(t.p)]
        if t.note:
            notes.append(f"{name}, test: {t.note}")
        lines.append("| " + " | ".join(row) + " |")
    test_text = "Welch's t-test (first group − second)" if stat_name == "t" else "one-way ANOVA"
    lines += ["", f"Values are mean ± SD; {test_text}."]
    if notes:
        lines += ["", "Notes:", *(f"- {n}" for n in notes)]
    return "\n".join(lines) + "\n"
