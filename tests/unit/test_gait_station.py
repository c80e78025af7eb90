"""The gait station (services/offline/gait_station.py) and ``simulate-dataset --station gait``:
the dataset, its heart-rate residual from each walker's own calibrated model, the
random schedule."""

from __future__ import annotations

import argparse
import io
from typing import Any

import numpy as np
import pytest

from common.features import GAIT_NAMES
from common.gait_levels import GAIT_LEVELS
from services.offline.cli_args import add_simulate_arguments
from services.offline.gait_station import CALIBRATION_WALK, GaitSimStation
from services.offline.simulate_dataset import SimConfig, simulate_dataset, simulate_main
from services.state_estimator import evaluate as ev
from services.state_estimator.dataset import Dataset
from services.state_estimator.hr_model import HeartRateModel, HrParams, period_prediction
from services.state_estimator.variables import (
    ALL_NAMES,
    GAIT_GROUPS,
    GAIT_VARIABLES,
    GROUPS,
    HR_RESIDUAL,
    PHYSIO_REL_NAMES,
    group_names,
)

SHORT = {"rest_s": 30.0, "period_s": 30.0, "workers": 1}


#: the Lokomat at 40 Hz in the fixtures (its 200 Hz stream in the CLI's test): its ramps are
#: per tick, exact at any rate, and the rows' variables need no more
@pytest.fixture(scope="module")
def binary() -> Dataset:
    return simulate_dataset(2, "subacute", seed=1, n_periods=4, start_level=4, station="gait",
                            robot_rate=40.0, **SHORT)  # fmt: skip


@pytest.fixture(scope="module")
def three() -> Dataset:
    return simulate_dataset(1, "chronic", seed=0, n_periods=6, station="gait", answers="three",
                            robot_rate=40.0, **SHORT)  # fmt: skip


def test_the_levels_go_from_easy_to_hard() -> None:
    speeds = [g.speed_kmh for g in GAIT_LEVELS]
    guid = [g.guidance for g in GAIT_LEVELS]
    assert len(GAIT_LEVELS) == 7 and [g.level for g in GAIT_LEVELS] == list(range(1, 8))
    assert speeds[0] == 1.0 and speeds[-1] == 3.0 and np.all(np.diff(speeds) > 0)
    assert guid[0] == 1.0 and guid[-1] == 0.4 and np.all(np.diff(guid) < 0)


def test_a_gait_dataset_has_the_gait_variables_answers_and_moving_levels(binary: Dataset) -> None:
    ds = binary
    assert ds.names == GAIT_VARIABLES and len(ds) == 8
    assert set(ds.y.tolist()) <= {"easier", "harder"}
    assert ds.info["config"]["station"] == "gait"
    for s in ds.subjects():
        d = ds.difficulty[ds.subject == s]
        assert d[0] == 4 and len(set(d.tolist())) > 1  # binary answers move the level
    col = {n: i for i, n in enumerate(ds.names)}
    np.testing.assert_array_equal(ds.X[:, col["level"]], ds.difficulty)
    speed = np.array([GAIT_LEVELS[d - 1].speed_kmh for d in ds.difficulty])
    assert np.all(np.abs(ds.X[:, col["speed_mean_kmh"]] - speed) < 0.6)  # belt ramps, then holds
    assert np.isfinite(ds.X[:, [col[n] for n in GAIT_NAMES]]).all()
    assert np.isfinite(ds.X[:, col["d_mean_hr_bpm"]]).all()
    assert np.isfinite(ds.challenge).all()


def test_the_residual_is_each_walkers_own_model_stepped_through_its_session(
    binary: Dataset,
) -> None:
    """``d_hr_residual_bpm`` is the period's recorded minus predicted heart rate minus the
    rest's: the walker's calibrated model (its parameters in ``info``) stepped through the
    rest (standing) and then each period with its mean speed and power held, from the
    session's measured resting rate (so the rest's residual is 0 and the variable is
    ``d_mean_hr_bpm`` less the load's predicted rise)."""
    ds = binary
    col = {n: i for i, n in enumerate(ds.names)}
    cal = {c["subject"]: c for c in ds.info["hr_calibration"]}
    assert set(cal) == set(ds.subjects())
    for s in ds.subjects():
        c = cal[s]
        assert c["rest_source"] == "measured" and c["r2"] > 0.5 and c["seconds"] > 0
        model = HeartRateModel(HrParams.from_mapping(c["params"]), hr_rest=0.0)
        assert period_prediction(model, SHORT["rest_s"]) == 0.0  # standing: no load
        X = ds.X[ds.subject == s]
        for row in X[np.argsort(ds.period[ds.subject == s])]:
            rise = period_prediction(model, SHORT["period_s"], speed=row[col["speed_mean_kmh"]],
                                     power=row[col["power_pos_mean_w"]])  # fmt: skip
            assert np.isfinite(row[col[HR_RESIDUAL]])
            assert row[col[HR_RESIDUAL]] == pytest.approx(row[col["d_mean_hr_bpm"]] - rise,
                                                          abs=1e-9)  # fmt: skip
            assert abs(rise) > 1.0  # the load was predicted, not left in the residual


def test_the_calibration_walk_is_the_effort_tasks_warm_up() -> None:
    from services.rl_agent.gait_env import WARMUP

    assert CALIBRATION_WALK == WARMUP


def test_a_random_schedule_gives_all_three_answers(tmp_path: Any) -> None:
    """``--schedule random``: every walker plays each of the 7 levels once, in a random
    order, whatever it answers; below, in and above its band, so "harder", "same" and
    "easier" all occur (the answer-driven protocol holds on "same")."""
    args = add_simulate_arguments(argparse.ArgumentParser()).parse_args(
        ["--subjects", "1", "--population", "subacute", "--out", str(tmp_path),
         "--schedule", "random"])  # fmt: skip
    assert args.schedule == "random"
    ds = simulate_dataset(1, "subacute", seed=2, first_index=1, n_periods=7, station="gait",
                          answers="three", schedule="random", rest_s=20.0, period_s=20.0,
                          robot_rate=40.0, workers=1)  # fmt: skip
    assert sorted(ds.difficulty.tolist()) == list(range(1, 8))
    assert ds.difficulty.tolist() != list(range(1, 8))  # not in order
    assert set(ds.y.tolist()) == {"harder", "same", "easier"}
    assert ds.info["config"]["random_schedule"] is True
    with pytest.raises(ValueError, match="not both"):
        SimConfig(schedule=(1, 2), n_periods=2, random_schedule=True)
    with pytest.raises(ValueError, match="'random'"):
        simulate_dataset(1, schedule="shuffled")


def test_evaluate_runs_gait_groups_arm_groups_unchanged(binary: Dataset, tmp_path: Any) -> None:
    assert group_names("all") == ALL_NAMES and group_names("all", ALL_NAMES) == ALL_NAMES
    assert group_names("psychophysiology", GAIT_VARIABLES) == PHYSIO_REL_NAMES
    assert set(GAIT_GROUPS) == {"level", "gait", "psychophysiology", "physio_residual",
                                "level+gait", "all", "all_residual"}  # fmt: skip
    assert "gait" not in GROUPS
    assert binary.select("gait").names == GAIT_NAMES
    binary.save(tmp_path / "dataset.npz")
    parser = argparse.ArgumentParser()
    ev.add_arguments(argparse.ArgumentParser(), parser)
    groups = "gait,psychophysiology,all"
    args = parser.parse_args([str(tmp_path), "--methods", "lda", "--groups", groups,
                              "--no-vote", "--no-progress"])  # fmt: skip
    out, err = io.StringIO(), io.StringIO()
    assert ev.evaluate_main(args, out=out, err=err) == 0
    text = out.getvalue()
    assert "gait" in text and "leave-one-subject-out, 2 test subject(s), 8 period(s)" in text
    # without --groups, a gait dataset gets the gait station's groups (the arm's would fail)
    args = parser.parse_args([str(tmp_path), "--methods", "lda", "--no-vote", "--no-progress"])
    out = io.StringIO()
    assert ev.evaluate_main(args, out=out, err=err) == 0
    assert "level+gait" in out.getvalue() and "haptics" not in out.getvalue()
    with pytest.raises(ValueError, match="unknown group 'haptics'"):
        ev.evaluate(binary, ("lda",), ("haptics",), (False,))


def test_three_answers_give_same_labels_that_hold_the_level(three: Dataset) -> None:
    assert "same" in three.y.tolist()
    for s in three.subjects():
        sel = three.subject == s
        y, d = three.y[sel], three.difficulty[sel]
        for i in range(len(y) - 1):
            if y[i] == "same":
                assert d[i + 1] == d[i]


def test_the_cli_writes_a_gait_dataset(tmp_path: Any) -> None:
    argv = ["--subjects", "1", "--out", str(tmp_path), "--station-type", "gait", "--periods", "2",
            "--population", "chronic", "--period-s", "20", "--rest-s", "20",
            "--workers", "1"]  # fmt: skip
    assert simulate_main(argv) == 0
    ds = Dataset.load(tmp_path / "dataset.npz")
    assert ds.names == GAIT_VARIABLES and len(ds) == 2
    assert "Station: gait" in (tmp_path / "README.txt").read_text()
    with pytest.raises(ValueError, match="station"):
        SimConfig(station="leg")
    with pytest.raises(ValueError, match="adaptive"):
        SimConfig(station="gait", adaptive=True)


def test_rest_is_standing_and_its_physio_is_the_baseline() -> None:
    from common.sim.walker import VirtualWalker, WalkerParams

    st = GaitSimStation(VirtualWalker(WalkerParams.sample("healthy", seed=3)), horizon_s=60.0)
    r = st.rest(0, 20.0)
    assert r.gait is None and st.rest_features is r.physio and st.lokomat.speed_kmh == 0.0
    m = st.task(1, 3, 20.0)
    assert (
        m.level == 3
        and m.gait is not None
        and st.lokomat.setpoint.speed_kmh == pytest.approx(GAIT_LEVELS[2].speed_kmh)
    )
