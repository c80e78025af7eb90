"""mimics evaluate-loop: a tiny closed-loop run is well-formed and obeys the bridge's rules."""

from __future__ import annotations

import itertools
import json
import math

import pytest

from services.offline.evaluate_loop import (
    CONTROLLERS,
    LoopConfig,
    evaluate_loop,
    evaluate_loop_main,
)

POPS = ("healthy", "subacute_stroke", "chronic_stroke")


@pytest.fixture(scope="module")
def tiny():
    return evaluate_loop(
        POPS,
        1,
        CONTROLLERS,
        n_periods=3,
        rest_s=20.0,
        period_s=20.0,
        seed=1,
        workers=1,
        rl_pretrain=5,
    )


def test_well_formed(tiny):
    assert len(tiny.sessions) == len(POPS) * len(CONTROLLERS)
    for s in tiny.sessions:
        assert s["controller"] in CONTROLLERS and s["population"] in POPS
        assert [r["period"] for r in s["periods"]] == [1, 2, 3]
        assert s["periods"][0]["level"] == 4
        for r in s["periods"]:
            assert isinstance(r["in_band"], bool)
            assert 0.0 <= r["time_in_band"] <= 1.0
            assert math.isfinite(r["challenge"])
            assert r["answer"] in ("harder", "easier", "same")
    for c in CONTROLLERS:
        for col in (*POPS, "all"):
            cell = tiny.summary[c][col]
            assert 0.0 <= cell["in_band"] <= 1.0
            assert 0.0 <= cell["in_band_from_3"] <= 1.0
    # the same subject for every controller
    for pop in POPS:
        caps = {s["capability_start"] for s in tiny.sessions if s["population"] == pop}
        assert len(caps) == 1


def test_moves_follow_the_rules(tiny):
    for s in tiny.sessions:
        levels = [r["level"] for r in s["periods"]] + [s["periods"][-1]["next_level"]]
        for a, b in itertools.pairwise(levels):
            assert 1 <= b <= 7
            assert abs(b - a) <= 2
        for r, nxt in zip(s["periods"], s["periods"][1:], strict=False):
            assert nxt["level"] == r["next_level"]
        if s["controller"] == "fixed":
            assert set(levels) == {4}
        if s["controller"] == "rl":  # the band task's step: at most max_step (2) levels
            assert all(abs(r["next_level"] - r["level"]) <= 2 for r in s["periods"])
            # the estimator's verdict it read, and not ada's band estimate beside it
            assert all(-1 <= r["strength"] <= 1 and "band_mean" not in r for r in s["periods"])
        if s["controller"] == "ada":  # the band estimate after every period
            assert all(math.isfinite(r["band_mean"]) and r["band_sd"] > 0 for r in s["periods"])
        if s["controller"] in ("ada", "rl"):
            assert all(r["valid_variables"] > 0 for r in s["periods"])


def test_table_and_json(tiny, capsys):
    table = tiny.table()
    for label in ("fixed (level 4)", "protocol", "ada", "rl"):
        assert label in table
    for col in ("healthy", "subacute", "chronic", "all"):
        assert col in table.splitlines()[1]
    assert "PASS" in table or "MISS" in table
    text = tiny.to_json()
    data = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert set(data["summary"]) == set(CONTROLLERS)
    assert data["goal"]["verdict"] in ("PASS", "MISS")


def test_cli_json(capsys):
    rc = evaluate_loop_main(
        [
            "--subjects", "1", "--populations", "healthy", "--controllers", "fixed,protocol",
            "--periods", "3", "--period-s", "20", "--rest-s", "20", "--workers", "1", "--json",
        ]
    )  # fmt: skip
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["summary"]) == {"fixed", "protocol"}
    assert list(data["summary"]["fixed"]) == ["healthy", "all"]


def test_bad_arguments():
    with pytest.raises(ValueError):
        LoopConfig(populations=("martian",))
    with pytest.raises(ValueError):
        LoopConfig(controllers=("oracle",))
    with pytest.raises(ValueError):
        evaluate_loop_main(["--controllers", "oracle"])


def test_a_game_unlike_the_simulated_one_and_a_labs_curve(tmp_path):
    """``perf_shift`` makes every person play as if each level were harder (the same
    people, fewer balls placed); ``performance_curve`` is the curve ada reads the balls
    on (the same session's band estimate moves); bad values fail before any session."""
    from common.band import PerformanceCurve

    kw = dict(n_periods=2, rest_s=20.0, period_s=40.0, seed=3, workers=1, rl_pretrain=5)

    def periods(controller: str, **extra):
        res = evaluate_loop(("healthy",), 1, (controller,), **kw, **extra)
        return res.sessions[0]["periods"]

    same = [p["caught_placed_pct"] for p in periods("fixed")]
    harder = [p["caught_placed_pct"] for p in periods("fixed", perf_shift=1.5)]
    assert sum(harder) < sum(same) - 20, (same, harder)
    (a, mc, sc), (b, mp, sp) = PerformanceCurve().catch, PerformanceCurve().place
    PerformanceCurve(catch=(a, mc + 1.0, sc), place=(b, mp + 1.0, sp)).save(tmp_path / "c.json")
    packaged = periods("ada")[-1]["band_mean"]
    lab = periods("ada", performance_curve=str(tmp_path / "c.json"))[-1]["band_mean"]
    # the graded verdicts anchor the estimate too, so the curve moves it less than 1 level
    assert packaged - lab > 0.1, (packaged, lab)
    with pytest.raises(ValueError, match=r"missing\.json"):
        LoopConfig(performance_curve=str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="perf_shift"):
        LoopConfig(perf_shift=5.0)


def test_calibration_periods_move_as_the_protocol_while_ada_learns():
    """``calibration = 2``: the first two task periods move 1 or 2 levels in the answered
    direction (the study's data-collection protocol), while ada still fuses and learns
    from them; from the third period ada chooses."""
    res = evaluate_loop(
        ("healthy",), 2, ("ada", "fixed"), n_periods=3, rest_s=20.0, period_s=20.0, seed=4,
        workers=1, answers="binary", haptics=False, calibration=2,
    )  # fmt: skip
    fixed = [s for s in res.sessions if s["controller"] == "fixed"]
    assert fixed and all(
        r["next_level"] == 4 and "calibration" not in r for s in fixed for r in s["periods"]
    )  # only ada and rl sessions calibrate
    for s in res.sessions:
        if s["controller"] == "fixed":
            continue
        first, second, third = s["periods"]
        for r in (first, second):
            assert r["calibration"] is True
            step = r["next_level"] - r["level"]
            want = 1 if r["answer"] == "harder" else -1
            assert step * want in (1, 2) or r["next_level"] in (1, 7), r
            assert math.isfinite(r["band_mean"])  # ada observed the period
        assert "calibration" not in third
        assert s["learned"] == 3  # every answer taught the model, calibration included
    with pytest.raises(ValueError, match="calibration"):
        LoopConfig(n_periods=3, calibration=4)
    with pytest.raises(ValueError, match="calibration"):
        evaluate_loop_main(["--calibration-periods", "-1", "--controllers", "fixed"])
