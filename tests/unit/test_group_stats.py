"""Group statistics against scipy on the same numbers; the rendered results table."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from services.haptics.group_stats import group_summary, render_table

SUBACUTE = [0.12, 0.15, 0.11, 0.19, 0.14]
CHRONIC = [0.21, 0.25, 0.18, 0.30]
CONTROL = [0.05, 0.07, 0.06, 0.04, 0.08, 0.05]


def _rows() -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for group, values in (("subacute", SUBACUTE), ("chronic", CHRONIC), ("control", CONTROL)):
        for i, v in enumerate(values):
            rows.append(
                {
                    "subject": f"{group}{i}",
                    "group": group,
                    "assistance": "on" if i % 2 else "off",
                    "deviation_error": v,
                    "ce": 0.5 + v,
                }
            )
    return rows


def test_mean_sd_and_anova_match_scipy():
    table = group_summary(_rows(), ["deviation_error", "ce"], by="group")
    assert table.groups == ("subacute", "chronic", "control")
    for g, xs in (("subacute", SUBACUTE), ("chronic", CHRONIC), ("control", CONTROL)):
        c = table.cell("deviation_error", g)
        assert c.mean == pytest.approx(np.mean(xs), rel=1e-12)
        assert c.sd == pytest.approx(np.std(xs, ddof=1), rel=1e-12)
        assert c.n == len(xs) and c.n_dropped == 0
    ref = stats.f_oneway(SUBACUTE, CHRONIC, CONTROL)
    t = table.tests["deviation_error"]
    assert t.kind == "anova"
    assert t.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert t.p == pytest.approx(ref.pvalue, rel=1e-9)
    assert t.df == (2.0, 12.0)


def test_welch_t_test_matches_scipy():
    table = group_summary(_rows(), ["deviation_error"], groups=["subacute", "chronic"])
    ref = stats.ttest_ind(SUBACUTE, CHRONIC, equal_var=False)
    t = table.tests["deviation_error"]
    assert t.kind == "welch_t"
    assert t.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert t.p == pytest.approx(ref.pvalue, rel=1e-9)
    if hasattr(ref, "df"):
        assert t.df[0] == pytest.approx(float(ref.df), rel=1e-12)


def test_grouping_by_two_fields():
    rows = _rows()
    table = group_summary(
        rows, ["ce"], by=("group", "assistance"), groups=["chronic/off", "chronic/on"]
    )
    off = [0.5 + v for i, v in enumerate(CHRONIC) if i % 2 == 0]
    on = [0.5 + v for i, v in enumerate(CHRONIC) if i % 2]
    assert table.cell("ce", "chronic/off").mean == pytest.approx(np.mean(off))
    ref = stats.ttest_ind(off, on, equal_var=False)
    assert table.tests["ce"].p == pytest.approx(ref.pvalue, rel=1e-9)


def test_nan_and_missing_values_are_dropped_and_counted():
    rows = _rows()
    rows[0]["deviation_error"] = float("nan")
    rows[1]["deviation_error"] = None
    del rows[2]["deviation_error"]
    table = group_summary(rows, ["deviation_error"])
    c = table.cell("deviation_error", "subacute")
    assert c.n == 2 and c.n_dropped == 3
    assert c.mean == pytest.approx(np.mean(SUBACUTE[3:]))
    ref = stats.f_oneway(SUBACUTE[3:], CHRONIC, CONTROL)
    assert table.tests["deviation_error"].statistic == pytest.approx(ref.statistic, rel=1e-12)
    text = render_table(table)
    assert "[n=2]" in text
    assert "3 missing/NaN value(s) dropped" in text


def test_group_with_fewer_than_two_values():
    rows = _rows()
    for r in rows:
        if r["group"] == "chronic" and r["subject"] != "chronic0":
            r["deviation_error"] = float("nan")
    table = group_summary(rows, ["deviation_error"])
    c = table.cell("deviation_error", "chronic")
    assert c.n == 1 and c.mean == pytest.approx(CHRONIC[0]) and math.isnan(c.sd)
    assert c.note == "n<2"
    t = table.tests["deviation_error"]
    assert math.isnan(t.statistic) and math.isnan(t.p)
    assert "chronic" in t.note
    text = render_table(table)
    assert "0.21 ± –" in text
    assert "test: n<2 in chronic" in text


def test_group_with_no_values_and_zero_variance():
    rows = [{"group": g, "a": 1.0, "b": float("nan") if g == "x" else 2.0} for g in "xxyy"]
    table = group_summary(rows, ["a", "b"])
    assert table.tests["a"].note == "zero variance"
    assert table.cell("b", "x").note == "no values"
    assert math.isnan(table.cell("b", "x").mean)
    render_table(table)  # renders NaN as dashes without raising


def test_rendered_table_holds_the_expected_values():
    table = group_summary(_rows(), ["deviation_error", "ce"], by="group")
    text = render_table(table, digits=3, title="Table 2", labels={"ce": "Catching efficiency"})
    lines = text.splitlines()
    assert lines[0] == "**Table 2**"
    assert lines[2] == "| Parameter | subacute (n=5) | chronic (n=4) | control (n=6) | F | p |"
    row = next(line for line in lines if line.startswith("| deviation_error"))
    m, s = np.mean(SUBACUTE), np.std(SUBACUTE, ddof=1)
    assert f"{m:.3f} ± {s:.3f}" in row
    ref = stats.f_oneway(SUBACUTE, CHRONIC, CONTROL)
    assert f"| {ref.statistic:.3f} |" in row
    assert (
        row.endswith("| <0.001 |") if ref.pvalue < 0.001 else row.endswith(f"| {ref.pvalue:.3f} |")
    )
    assert any(line.startswith("| Catching efficiency") for line in lines)
    assert "one-way ANOVA" in text
    two = render_table(group_summary(_rows(), ["ce"], groups=["subacute", "control"]))
    assert "| t | p |" in two and "Welch" in two


@pytest.mark.parametrize(
    ("rows", "params", "kw"),
    [
        ([{"group": "a", "x": 1.0}, {"x": 2.0}], ["x"], {}),  # missing grouping field
        ([{"group": "a", "x": "abc"}, {"group": "b", "x": 1.0}], ["x"], {}),  # not a number
        ([{"group": "a", "x": 1.0}], ["x"], {}),  # one group only
        ([{"group": "a", "x": 1.0}, {"group": "b", "x": 1.0}], [], {}),  # no parameters
        ([{"group": "a", "x": 1.0}, {"group": "b", "x": 1.0}], ["x"], {"groups": ["a", "c"]}),
    ],
)
def test_malformed_input_raises(rows, params, kw):
    with pytest.raises(ValueError):
        group_summary(rows, params, **kw)
