"""The period variables, the dataset file and the simulated data collection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.features import HAPTIC_NAMES as HAPTICS_OWN
from common.features import PHYSIO_NAMES
from common.messages import FeatureVector
from services.offline.simulate_dataset import level_range, simulate_dataset, simulate_main
from services.state_estimator.dataset import FORMAT, LABELS, Dataset
from services.state_estimator.variables import (
    ALL_NAMES,
    GROUPS,
    HAPTIC_NAMES,
    PERFORMANCE_NAMES,
    PHYSIO_REL_NAMES,
    Performance,
    period_variables,
)


def _fv(family: str, window: str, names, values, valid=None, period: int = 1) -> FeatureVector:
    valid = [math.isfinite(v) for v in values] if valid is None else valid
    return FeatureVector(
        family=family,
        window=window,
        t_start_ns=0,
        t_end_ns=1,
        names=list(names),
        values=[v if ok else math.nan for v, ok in zip(values, valid, strict=True)],
        valid=list(valid),
        flags=["" if ok else "too_few_beats" for ok in valid],
        period=period,
    )


# ---------------------------------------------------------------------- variables


def test_group_sizes_and_membership() -> None:
    assert len(PERFORMANCE_NAMES) == 5
    assert len(PHYSIO_REL_NAMES) == 20
    assert len(HAPTIC_NAMES) == 8 and HAPTIC_NAMES == HAPTICS_OWN
    assert len(ALL_NAMES) == 33 and len(set(ALL_NAMES)) == 33
    assert ALL_NAMES == PERFORMANCE_NAMES + PHYSIO_REL_NAMES + HAPTIC_NAMES
    assert tuple(f"d_{n}" for n in PHYSIO_NAMES) == PHYSIO_REL_NAMES
    assert "d_mean_hr_bpm" in PHYSIO_REL_NAMES
    sizes = {g: len(v) for g, v in GROUPS.items()}
    assert sizes == {
        "performance": 5,
        "haptics": 8,
        "psychophysiology": 20,
        "performance+haptics": 13,
        "all": 33,
    }
    assert set(GROUPS["performance+haptics"]) == set(PERFORMANCE_NAMES) | set(HAPTIC_NAMES)


def test_relative_to_rest_and_invalid_propagation() -> None:
    rest_vals = [float(i) for i in range(20)]
    per_vals = [10.0 + 2 * i for i in range(20)]
    per_vals[PHYSIO_NAMES.index("lf_ms2")] = math.nan  # invalid in the period
    rest_vals[PHYSIO_NAMES.index("scr_amp_sd_us")] = math.nan  # invalid at rest
    rest = _fv("physio", "rest", PHYSIO_NAMES, rest_vals)
    # the period's features in another order, one missing altogether
    order = [n for n in reversed(PHYSIO_NAMES) if n != "temp_end_c"]
    period = _fv("physio", "period", order, [per_vals[PHYSIO_NAMES.index(n)] for n in order])
    hap_vals = [1.0, 2.0, math.nan, 4.0, 5.0, 6.0, 7.0, 8.0]
    haptic = _fv("haptic", "period", HAPTIC_NAMES, hap_vals)
    perf = Performance.from_counts(difficulty=6, period=3, balls=20, caught=10, placed=5)

    row = period_variables(period, rest, haptic, perf)
    assert row.values.shape == (33,) and row.valid.shape == (33,) and len(row.flags) == 33
    d = row.as_dict()
    assert d["d_mean_hr_bpm"] == 10.0
    assert d["d_rmssd_ms"] == pytest.approx(10.0 + PHYSIO_NAMES.index("rmssd_ms"))
    for name, why in (
        ("d_lf_ms2", "period:"),
        ("d_scr_amp_sd_us", "rest:"),
        ("d_temp_end_c", "period:missing"),
        ("accel_mean_ms2", "too_few_beats"),
    ):
        i = ALL_NAMES.index(name)
        assert not row.valid[i] and math.isnan(row.values[i]) and why in row.flags[i]
    assert row["difficulty"] == 6 and row["period"] == 3
    assert row["caught_pct"] == 50.0
    assert row["placed_of_caught_pct"] == 50.0
    assert row["caught_placed_pct"] == 25.0
    assert row["work_total_j"] == 4.0
    assert row.valid.sum() == 33 - 4
    assert all(f == "" for f, ok in zip(row.flags, row.valid, strict=True) if ok)

    # nothing at all: every variable invalid, none fabricated
    empty = period_variables(None, None, None, None)
    assert not empty.valid.any() and np.isnan(empty.values).all()
    # no rest: all 20 relative variables invalid, the rest unaffected
    no_rest = period_variables(period, None, haptic, perf)
    assert not no_rest.valid[5:25].any() and no_rest.valid[:5].all()
    # undefined percentages
    none_caught = Performance.from_counts(difficulty=9, period=1, balls=5, caught=0, placed=0)
    assert none_caught.caught_pct == 0 and math.isnan(none_caught.placed_of_caught_pct)
    no_balls = period_variables(None, None, None, Performance.from_counts(
        difficulty=9, period=1, balls=0, caught=0, placed=0))  # fmt: skip
    assert no_balls.valid[:2].all() and not no_balls.valid[2:5].any()
    eff = Performance.from_efficiencies(
        difficulty=4, period=2, catching_efficiency=0.5, placing_efficiency=0.5
    )
    assert eff.values() == (4.0, 2.0, 50.0, 50.0, 25.0)
    with pytest.raises(ValueError):
        Performance.from_counts(difficulty=1, period=1, balls=3, caught=4, placed=0)
    with pytest.raises(ValueError):
        period_variables(haptic, rest, haptic, perf)  # a haptic vector as physio


# ---------------------------------------------------------------------- the file


def _toy(n: int = 6) -> Dataset:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(n, 33))
    X[0, 3] = np.nan
    return Dataset(
        X=X,
        names=ALL_NAMES,
        y=["harder", "easier"] * (n // 2),
        subject=[f"s{i // 3}" for i in range(n)],
        population=["healthy"] * n,
        period=[1 + i % 3 for i in range(n)],
        difficulty=[5] * n,
        challenge=rng.normal(size=n),
        info={"note": "toy"},
    )


def test_save_load_round_trip_without_pickle(tmp_path) -> None:
    ds = _toy()
    path = ds.save(tmp_path / "d.npz")
    raw = np.load(path, allow_pickle=False)
    assert str(raw["format"]) == FORMAT and raw["y"].dtype.kind == "U"
    back = Dataset.load(path)
    np.testing.assert_array_equal(back.X, ds.X)
    for k in ("y", "subject", "population", "period", "difficulty", "challenge"):
        np.testing.assert_array_equal(getattr(back, k), getattr(ds, k))
    assert back.names == ALL_NAMES and back.info == {"note": "toy"}
    assert back.subjects() == ["s0", "s1"]
    sel = back.select("haptics")
    assert sel.X.shape == (6, 8) and sel.names == HAPTIC_NAMES
    both = Dataset.concat([ds, back])
    assert len(both) == 12 and both.select("all").X.shape == (12, 33)
    with pytest.raises(ValueError, match="unknown group"):
        ds.select("everything")

    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a mimics-estimator-dataset"):
        Dataset.load(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a dataset file"):
        Dataset.load(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="labels"):
        Dataset(**{**{k: getattr(ds, k) for k in (
            "X", "names", "subject", "population", "period", "difficulty", "challenge")},
            "y": ["maybe"] * 6})  # fmt: skip


# ---------------------------------------------------------------------- simulation

SHORT = {"rest_s": 40.0, "period_s": 40.0, "n_periods": 3}


@pytest.fixture(scope="module")
def small() -> Dataset:
    return simulate_dataset(2, "chronic", seed=11, workers=1, **SHORT)


def test_simulated_dataset_shape_labels_and_protocol(small: Dataset) -> None:
    ds = small
    assert ds.X.shape == (6, 33) and ds.names == ALL_NAMES
    assert set(ds.y.tolist()) <= set(LABELS)
    assert len(ds.subjects()) == 2 and set(ds.population.tolist()) == {"chronic_stroke"}
    assert np.isfinite(ds.challenge).all()
    assert ds.valid.mean() > 0.85  # LF needs 2-min windows; a few SCR SDs are missing
    # performance and haptic variables are there for every period (the share placed of
    # those caught only when something was caught)
    assert ds.select("haptics").valid.all()
    perf = ds.select("performance")
    caught = perf.X[:, perf.names.index("caught_pct")]
    for j, name in enumerate(perf.names):
        ok = perf.valid[:, j]
        assert ok.all() or (name == "placed_of_caught_pct" and (ok == (caught > 0)).all()), name
    for s, (lo, hi) in zip(ds.subjects(), ds.info["level_ranges"], strict=True):
        assert hi - lo == 6
        rows = ds.of_subject(s)
        np.testing.assert_array_equal(rows.period, [1, 2, 3])
        assert (rows.difficulty >= lo).all() and (rows.difficulty <= hi).all()
        for k in range(len(rows) - 1):
            step = rows.difficulty[k + 1] - rows.difficulty[k]
            want = 1 if rows.y[k] == "harder" else -1
            nxt = rows.difficulty[k] + want  # blocked by the range's edge: may stay
            if lo <= nxt <= hi:
                assert step * want in (1, 2)
            else:
                assert step == 0
        np.testing.assert_array_equal(rows.X[:, 0], rows.difficulty)


def test_simulation_is_reproducible(small: Dataset) -> None:
    again = simulate_dataset(1, "chronic", seed=11, workers=1, first_index=1, **SHORT)
    one = small.of_subject(small.subjects()[1])
    np.testing.assert_array_equal(again.X, one.X)
    np.testing.assert_array_equal(again.y, one.y)
    np.testing.assert_array_equal(again.difficulty, one.difficulty)


def test_labels_carry_signal() -> None:
    """Harder answers come with a lower latent challenge than easier ones."""
    ds = simulate_dataset(4, "healthy", seed=3, workers=1, rest_s=20.0, period_s=20.0, n_periods=4)
    harder = ds.challenge[ds.y == "harder"]
    easier = ds.challenge[ds.y == "easier"]
    assert len(harder) and len(easier)
    assert harder.mean() < easier.mean()


def test_level_range_and_bad_arguments(tmp_path) -> None:
    assert level_range(5, (1, 10)) == (2, 8)
    assert level_range(1, (1, 10)) == (1, 7)
    assert level_range(10, (1, 10)) == (4, 10)
    with pytest.raises(ValueError, match="population"):
        simulate_dataset(1, "elderly", workers=1)
    with pytest.raises(ValueError, match="n_subjects"):
        simulate_dataset(0, "healthy", workers=1)
    with pytest.raises(ValueError, match="--population"):
        simulate_main(["--subjects", "1", "--population", "old", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="--subjects"):
        simulate_main(["--subjects", "0", "--population", "healthy", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="required"):
        simulate_main(["--population", "healthy"])


def test_cli_writes_dataset_readme_and_summary(tmp_path, capsys) -> None:
    out = tmp_path / "out"
    argv = ["--subjects", "1", "--population", "subacute", "--out", str(out), "--seed", "2"]
    argv += ["--workers", "1", "--periods", "1", "--period-s", "10", "--rest-s", "10"]
    assert simulate_main(argv) == 0
    ds = Dataset.load(out / "dataset.npz")
    assert ds.X.shape == (1, 33) and ds.population.tolist() == ["subacute_stroke"]
    assert (out / "README.txt").read_text().startswith("Simulated")
    assert '"rows": 1' in (out / "summary.json").read_text()
    assert "1/1 subacute-2-000" in capsys.readouterr().err


def test_dataset_from_mcap(tmp_path) -> None:
    from common import messages as m
    from common.features import PERIOD_NAMES
    from services.recorder.mcap_writer import McapRecorder
    from services.state_estimator.dataset import McapReport, dataset_from_mcap

    root = "mimics/s1/"
    msgs: list[tuple[str, m.Message]] = [
        ("game/events", m.PeriodStart(period=0, kind="rest", difficulty=5, duration_s=60)),
        ("game/events", m.PeriodEnd(period=0, kind="rest", difficulty=5)),
        ("features/physio", _fv("physio", "rest", PHYSIO_NAMES, [1.0] * 20, period=0)),
    ]
    for p, answer in ((1, "harder"), (2, "same"), (3, None)):
        msgs += [
            ("game/events", m.PeriodStart(period=p, kind="task", difficulty=4 + p, duration_s=60)),
            ("sim/subject", _latent(challenge=-1.0 * p)),
            ("game/events", m.PeriodEnd(period=p, kind="task", difficulty=4 + p)),
            ("features/physio", _fv("physio", "period", PHYSIO_NAMES, [3.0] * 20, period=p)),
            ("features/haptic", _fv("haptic", "period", HAPTIC_NAMES, [2.0] * 8, period=p)),
            ("haptics/trial", m.TrialParameters(
                trial=-1, period=p, t_start_ns=0, t_end_ns=1, success=False,
                names=list(PERIOD_NAMES),
                values=[0.8, 0.5] + [math.nan] * (len(PERIOD_NAMES) - 2))),
        ]  # fmt: skip
        if answer is not None:
            msgs.append(("game/events", m.PreferenceAnswer(period=p, answer=answer)))
    path = tmp_path / "s.mcap"
    with McapRecorder(path) as rec:
        for i, (key, msg) in enumerate(msgs):
            rec.write(root + key, m.encode(msg), log_time_ns=i + 1)
    report = McapReport()
    ds = dataset_from_mcap([path], report=report)
    assert len(ds) == 1 and ds.y.tolist() == ["harder"]
    assert report.skipped_same == 1 and report.skipped_no_label == 1
    row = dict(zip(ds.names, ds.X[0], strict=True))
    assert row["difficulty"] == 5 and row["period"] == 1
    assert row["caught_pct"] == pytest.approx(80.0) and row["caught_placed_pct"] == pytest.approx(
        40.0
    )
    assert row["d_mean_hr_bpm"] == 2.0 and row["force_mean_n"] == 2.0
    assert ds.subject.tolist() == ["virt-1"] and ds.challenge[0] == -1.0


def _latent(challenge: float):
    import msgspec

    from common.sim.subject import SubjectParams, VirtualSubject

    lat = VirtualSubject(SubjectParams.sample("healthy", seed=1, subject="virt-1")).latent()
    return msgspec.structs.replace(lat, challenge=challenge)


def test_a_fixed_schedule_and_the_dataset_as_a_feature_table(tmp_path) -> None:
    """Every subject plays the schedule's levels in order whatever it answers, and the
    CSV reads back through the table reader with the same values and labels."""
    from services.state_estimator.table import read_table

    ds = simulate_dataset(2, "healthy", seed=5, workers=1, rest_s=20.0, period_s=20.0,
                          schedule=(1, 4, 7))  # fmt: skip
    assert len(ds) == 6
    for s in ds.subjects():
        np.testing.assert_array_equal(ds.of_subject(s).difficulty, [1, 4, 7])
    with pytest.raises(ValueError, match="schedule levels"):
        simulate_dataset(1, "healthy", workers=1, schedule=(0, 3))
    path = ds.to_csv(tmp_path / "sim.csv")
    t = read_table(path, subject_column="subject", label_column="difficulty",
                   exclude=("period", "challenge"))  # fmt: skip
    assert "difficulty" not in t.names and "challenge" not in t.names
    assert {"population", "answer"} <= set(t.left_out)  # text: not features
    np.testing.assert_array_equal(t.y.astype(float), ds.difficulty.astype(float))
    cols = [ds.names.index(n) for n in t.names]
    np.testing.assert_array_equal(t.X, ds.X[:, cols])  # repr() round-trips every float
    empty = [n for n in ds.names if not np.isfinite(ds.X[:, ds.names.index(n)]).any()]
    assert set(empty) <= set(t.left_out)  # 20-s periods: no LF/HF, say so, do not use
