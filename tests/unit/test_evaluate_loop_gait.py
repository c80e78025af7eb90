"""mimics evaluate-loop --station-type gait: a tiny run is well-formed, obeys the bridge's
rules, and rl's effort gain is rl minus fixed guidance on the same walkers and seeds.

Tiny: 2 walkers, three 15 s periods after a 10 s rest, the Lokomat at 8 Hz, ada trained on
2 walkers, rl on 1 effort session of 3 decisions of 10 s after a 110 s warm-up. The full run
and its figures: ``tests/bench/evaluate_loop_gait.py``.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from services.offline.evaluate_loop import evaluate_loop_main
from services.offline.evaluate_loop_gait import (
    ADA_SEED_OFFSET,
    EFFORT_SEED_OFFSET,
    GaitLoopConfig,
    evaluate_loop_gait,
    evaluate_loop_gait_main,
    run_effort_session,
    train_effort_agent,
)
from services.rl_agent.gait_env import GaitEnvSettings

SEED = 1
EFFORT = GaitEnvSettings(
    n_decisions=3,
    decision_s=10.0,
    # shorter warm-ups leave the heart-rate model's refinement iterating for seconds
    warmup=((20.0, 0.0, 1.0), (30.0, 1.0, 1.0), (30.0, 1.6, 1.0), (30.0, 1.6, 0.7)),
)
TINY = dict(
    n_periods=3, rest_s=10.0, period_s=15.0, seed=SEED, robot_rate=8.0, ada_model="train",
    ada_train=2, effort_train=1, effort=EFFORT,
)  # fmt: skip


@pytest.fixture(scope="module")
def tiny():
    return evaluate_loop_gait(("chronic",), 2, workers=1, **TINY)


def _of(res, controller):
    return [s for s in res.sessions if s["controller"] == controller]


def test_a_tiny_run_is_well_formed(tiny) -> None:
    """Every walker under every controller and fixed guidance; the report's rows, the
    held-out walkers named; the JSON strict."""
    assert len(tiny.sessions) == 2 * 5
    evaluated = {s["subject"] for s in tiny.sessions}
    assert evaluated == {f"chronic-gait-{SEED}-000", f"chronic-gait-{SEED}-001"}
    for s in tiny.sessions:
        assert [r["period"] for r in s["periods"]] == [1, 2, 3]
        for r in s["periods"]:
            assert math.isfinite(r["challenge"]) and r["in_band"] == (abs(r["challenge"]) <= 1)
            assert 0 <= r["time_in_band"] <= 1 and 0 <= r["hr_in_band"] <= 1
            assert 0 < r["effort"] <= 1
    for s in _of(tiny, "ada"):
        assert all(r["valid_variables"] > 0 and r["band_sd"] > 0 for r in s["periods"])
    # nothing is trained on the evaluated walkers
    assert not set(tiny.ada["subjects"]) & evaluated
    assert all(f"-gait-{SEED + ADA_SEED_OFFSET}-" in n for n in tiny.ada["subjects"])
    table = tiny.table()
    for label in ("fixed (level 4)", "protocol", "ada", "fixed guidance", "rl over fixed"):
        assert label in table
    assert f"seed {SEED + EFFORT_SEED_OFFSET}" in table and f"--seed {SEED}" in table
    data = json.loads(tiny.to_json(), parse_constant=lambda c: pytest.fail(f"non-strict {c}"))
    assert list(data["summary"]) == ["fixed", "protocol", "ada", "hold", "rl"]
    for row in data["summary"].values():
        assert 0 <= row["in_band"] <= 1 and 0 <= row["hr_in_band"] <= 1


def test_fixed_holds_and_protocol_moves_the_answered_way(tiny) -> None:
    """fixed: level 4 throughout; protocol: 1 or 2 levels toward the answer (a random
    direction on "same"), within the gait levels; every move within the arbiter's step."""
    for s in _of(tiny, "fixed"):
        assert {r["level"] for r in s["periods"]} | {r["next_level"] for r in s["periods"]} == {4}
    moved = 0
    for s in _of(tiny, "protocol") + _of(tiny, "ada"):
        for a, b in itertools.pairwise(s["periods"]):
            assert b["level"] == a["next_level"]
        for r in s["periods"]:
            step = r["next_level"] - r["level"]
            assert 1 <= r["next_level"] <= 7 and abs(step) <= 2
            if s["controller"] != "protocol":
                continue
            want = {"harder": 1, "easier": -1}.get(r["answer"])
            if want is None:  # "same": a random direction, clipped at the ends only
                assert step != 0 or r["level"] in (1, 7), r
            elif r["level"] + want in range(1, 8):
                assert np.sign(step) == want, r
            else:
                assert step == 0, r
            moved += step != 0
    assert moved >= 3


def test_rl_gain_is_rl_minus_fixed_guidance_on_the_same_walkers(tiny) -> None:
    """The gain is the mean over walkers of rl's latent effort minus fixed guidance's, on
    the same walker with the same seed (the same warm-up: the task's band is the same), and
    a session is the same when run again."""
    rl, hold = _of(tiny, "rl"), _of(tiny, "hold")
    pairs = list(zip(rl, hold, strict=True))
    assert all(r["subject"] == h["subject"] and r["seed"] == h["seed"] for r, h in pairs)
    assert all(r["task_band"] == h["task_band"] for r, h in pairs)
    gains = [
        np.mean([p["effort"] for p in r["periods"]]) - np.mean([p["effort"] for p in h["periods"]])
        for r, h in pairs
    ]
    assert tiny.summary["rl"]["effort_gain"] == pytest.approx(np.mean(gains), abs=1e-12)
    assert tiny.summary["hold"].get("effort_gain") is None
    cfg = GaitLoopConfig(**TINY)
    assert run_effort_session("chronic", 1, "hold", cfg)["periods"] == hold[1]["periods"]
    # rl's second walker as in the run, where it came after the first with the same agent
    agent = train_effort_agent("chronic", cfg)
    assert run_effort_session("chronic", 1, "rl", cfg, agent)["periods"] == rl[1]["periods"]
    # fixed guidance holds the warm-up's last setting
    assert {(p["speed_kmh"], p["guidance"]) for h in hold for p in h["periods"]} == {(1.6, 0.7)}


def test_the_command_line(capsys) -> None:
    """``mimics evaluate-loop --station-type gait --json``; a bad controller name and an
    arm-only option are one-line errors."""
    rc = evaluate_loop_main(
        ["--station-type", "gait", "--subjects", "1", "--controllers", "fixed", "--periods",
         "1", "--period-s", "10", "--rest-s", "10", "--workers", "1", "--json"]
    )  # fmt: skip
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert data["station"] == "gait" and list(data["summary"]) == ["fixed"]
    assert data["sessions"][0]["population"] == "chronic_stroke"
    for argv in (["--controllers", "fixed,oracle"], ["--family"], ["--ada-train", "1"]):
        with pytest.raises(ValueError) as err:
            evaluate_loop_gait_main(argv)
        assert "\n" not in str(err.value) and str(err.value)
    with pytest.raises(ValueError, match="oracle"):
        GaitLoopConfig(controllers=("ada", "oracle"))


def test_a_model_trained_on_an_evaluated_walker_is_refused(tmp_path) -> None:
    """ada's model must hold none of the evaluated walkers: a file that does is a one-line
    error naming the walker; one that does not is used as it is."""
    from services.offline.evaluate_loop_gait import _ada_model, fit_ada_model
    from services.state_estimator.methods import save_model
    from services.state_estimator.variables import GAIT_VARIABLES

    rng = np.random.default_rng(0)
    y = np.array(["harder", "easier"] * 10)
    X = rng.normal(size=(20, len(GAIT_VARIABLES))) + (y == "harder")[:, None]
    rows = [{"X": X, "y": y, "subject": np.array(["chronic-gait-1-000"] * 20)}]
    model = fit_ada_model(rows)
    path = tmp_path / "m.npz"
    save_model(path, model.estimator, model.meta, variables=model.variables)
    cfg = GaitLoopConfig(ada_model=str(path))
    with pytest.raises(ValueError, match="chronic-gait-1-000") as err:
        _ada_model(cfg, {"chronic-gait-1-000", "chronic-gait-1-001"})
    assert "\n" not in str(err.value)
    loaded, info = _ada_model(cfg, {"chronic-gait-0-000"})
    assert loaded.variables == model.variables and info["subjects"] == ["chronic-gait-1-000"]
