"""Haptic trial parameters on constructed trials: exact values, flags, bad input."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from common.features import PARAMETER_NAMES, PERIOD_NAMES
from services.haptics.channels import GRASP, IDX, N_CHANNELS
from services.haptics.parameters import (
    ParameterSettings,
    TrialRecord,
    period_parameters,
    to_trial_parameters,
    trial_parameters,
)

RATE = 1000.0


def _trial(
    *,
    duration: float = 6.0,
    distance: float = 0.3,
    push: float = 10.0,
    ball_x: float = 0.1,
    fx: float = 3.0,
    **phases: float,
) -> tuple[np.ndarray, np.ndarray, dict[str, object]]:
    """A clean trial: reach 0.5→1 s, grasp ramp 1.5→2.5 s (0→10 N), hold, fall 4→4.5 s.

    The hand carries the ball along +y from the origin over ``distance`` (m) during
    t_grasp…t_release, pushing ``push`` N along +y; the target is 0.2 m past the end.
    """
    t = np.arange(round(duration * RATE) + 1) / RATE
    d = np.zeros((len(t), N_CHANNELS))
    times = dict(
        t_spawn=0.0, t_centre=0.5, t_catch=1.0, t_grasp=1.5, t_release=4.5, t_place=5.0
    )  # fmt: skip
    times.update(phases)
    a, b = times["t_grasp"], times["t_release"]
    frac = np.clip((t - a) / (b - a), 0.0, 1.0)
    d[:, IDX["y"]] = distance * frac
    d[:, IDX["vy"]] = np.where((t > a) & (t < b), distance / (b - a), 0.0)
    d[:, IDX["fy"]] = np.where((t >= a) & (t <= b), push, 0.0)
    d[:, IDX["fx"]] = np.where((t >= times["t_centre"]) & (t <= times["t_catch"]), fx, 0.0)
    d[:, GRASP] = np.interp(t, [0, 1.5, 2.5, 4.0, 4.5, 10], [0, 0, 10, 10, 0, 0])
    d[:, IDX["fz"]] = -0.5 * d[:, GRASP]
    kw: dict[str, object] = dict(
        **times,
        caught=True,
        placed=True,
        ball_x=ball_x,
        line_start=(0.0, 0.0, 0.0),
        line_end=(0.0, distance, 0.0),
        target=(0.0, distance + 0.2, 0.0),
    )
    return t, d, kw


def _rec(t: np.ndarray, d: np.ndarray, kw: dict[str, object]) -> TrialRecord:
    return TrialRecord(t=t, data=d, **kw)  # type: ignore[arg-type]


def test_clean_trial_every_parameter_valid():
    t, d, kw = _trial()
    # a grip ripple during the hold, so that the transport correlation has variance
    d[:, GRASP] += np.where((t > 2.5) & (t < 4.0), 0.3 * np.sin(2 * np.pi * 4 * (t - 2.5)), 0.0)
    d[:, IDX["fz"]] = -0.5 * d[:, GRASP]
    r = trial_parameters(_rec(t, d, kw))
    assert r.names == PARAMETER_NAMES
    assert all(r.valid), dict(zip(r.names, r.flags, strict=True))
    assert all(f == () for f in r.flags)


# ----- work ------------------------------------------------------------------


def test_work_constant_push_toward_target():
    r = trial_parameters(_rec(*_trial(distance=0.2, push=10.0)))
    assert r["work_toward_j"] == pytest.approx(2.0, abs=1e-9)
    assert r["work_away_j"] == 0.0


def test_work_moving_away_under_pull_is_negative():
    t, d, kw = _trial(distance=0.2, push=10.0)
    # the hand moves 0.2 m along +y pulling along +y, but the target lies behind it
    kw["target"] = (0.0, -0.2, 0.0)
    r = trial_parameters(_rec(t, d, kw))
    assert r["work_away_j"] == pytest.approx(-2.0, abs=1e-9)
    assert r["work_toward_j"] == 0.0


def test_work_back_and_forth_splits():
    t, d, kw = _trial(distance=0.2, push=10.0)
    a, b = 1.5, 4.5
    # toward the target 0.2 m, back 0.1 m: |F_t| = 10 throughout
    d[:, IDX["y"]] = np.interp(t, [a, 3.0, b], [0.0, 0.2, 0.1])
    r = trial_parameters(_rec(t, d, kw))
    assert r["work_toward_j"] == pytest.approx(2.0, abs=1e-9)
    assert r["work_away_j"] == pytest.approx(-1.0, abs=1e-9)


def test_work_uses_only_the_component_toward_the_target():
    t, d, kw = _trial(distance=0.2, push=10.0)
    d[:, IDX["fx"]] = np.where((t >= 1.5) & (t <= 4.5), 50.0, 0.0)  # lateral, no work
    r = trial_parameters(_rec(t, d, kw))
    assert r["work_toward_j"] == pytest.approx(2.0, abs=1e-9)


# ----- grasp force rise/fall -------------------------------------------------


def test_rise_and_fall_times_of_linear_ramps_are_exact():
    r = trial_parameters(_rec(*_trial()))
    assert r["grasp_rise_s"] == pytest.approx(0.8, abs=1e-9)  # 1 s ramp: 10 % → 90 %
    assert r["grasp_fall_s"] == pytest.approx(0.4, abs=1e-9)  # 0.5 s ramp
    t90r, mid, t10f = r.points
    assert t90r == pytest.approx(2.4, abs=1e-9)
    assert mid == pytest.approx(3.0)
    assert t10f == pytest.approx(4.45, abs=1e-9)


def test_rise_interpolates_between_coarse_samples():
    t, d, kw = _trial()
    t, d = t[::37], d[::37]  # 37 ms sampling: levels fall between samples
    d[:, GRASP] = np.interp(t, [0, 1.5, 2.5, 4.0, 4.5, 10], [0, 0, 10, 10, 0, 0])
    r = trial_parameters(_rec(t, d, kw), ParameterSettings(corr_half_window_s=0.5))
    # interpolation is exact wherever both straddling samples lie on the ramp
    assert r["grasp_rise_s"] == pytest.approx(0.8, abs=1e-9)
    assert r["grasp_fall_s"] == pytest.approx(0.4, abs=1e-9)


def test_grasp_already_high_at_start_is_no_rise():
    t, d, kw = _trial()
    d[:, GRASP] = np.interp(t, [0, 4.0, 4.5, 10], [10, 10, 0, 0])
    r = trial_parameters(_rec(t, d, kw))
    assert r.flags_of("grasp_rise_s") == ("no_rise",)
    assert r.flags_of("corr_grasping") == ("no_rise",)
    assert r.is_valid("grasp_fall_s")


def test_grasp_never_released_is_no_fall():
    t, d, kw = _trial()
    d[:, GRASP] = np.interp(t, [0, 1.5, 2.5, 10], [0, 0, 10, 10])
    r = trial_parameters(_rec(t, d, kw))
    assert r.flags_of("grasp_fall_s") == ("no_fall",)
    assert math.isnan(r["grasp_fall_s"])
    assert r["grasp_rise_s"] == pytest.approx(0.8, abs=1e-9)


def test_no_grasp_force():
    t, d, kw = _trial()
    d[:, GRASP] = 0.0
    r = trial_parameters(_rec(t, d, kw))
    for n in ("grasp_rise_s", "grasp_fall_s", "corr_grasping", "corr_release"):
        assert r.flags_of(n) == ("no_grasp_force",)


# ----- correlations ----------------------------------------------------------


def _window(t: np.ndarray, centre: float, h: float = 0.25) -> np.ndarray:
    return (t >= centre - h) & (t <= centre + h)


def test_correlations_plus_and_minus_one():
    t, d, kw = _trial()
    ripple = np.where((t > 2.5) & (t < 4.0), 0.5 * np.sin(2 * np.pi * 4 * (t - 2.5)), 0.0)
    d[:, GRASP] += ripple
    d[:, IDX["fz"]] = 2.0 * d[:, GRASP] + 1.0
    r = trial_parameters(_rec(t, d, kw))
    for n in ("corr_grasping", "corr_transport", "corr_release"):
        assert r[n] == pytest.approx(1.0, abs=1e-12)
    d[:, IDX["fz"]] = -3.0 * d[:, GRASP]
    r = trial_parameters(_rec(t, d, kw))
    for n in ("corr_grasping", "corr_transport", "corr_release"):
        assert r[n] == pytest.approx(-1.0, abs=1e-12)


def test_correlation_of_independent_signals_is_near_zero_and_matches_numpy():
    t, d, kw = _trial()
    rng = np.random.default_rng(7)
    d[:, GRASP] += rng.normal(0, 0.2, len(t)) * (d[:, GRASP] > 0)
    d[:, IDX["fz"]] = rng.normal(0, 1.0, len(t))
    r = trial_parameters(_rec(t, d, kw))
    for name, centre in zip(
        ("corr_grasping", "corr_transport", "corr_release"), r.points, strict=True
    ):
        m = _window(t, centre)
        ref = np.corrcoef(d[m, GRASP], d[m, IDX["fz"]])[0, 1]
        assert r[name] == pytest.approx(ref, abs=1e-12)
    # the transport window holds independent noise only: ~0 within 4 / sqrt(n)
    assert abs(r["corr_transport"]) < 4 / math.sqrt(501)


def test_constant_signal_in_transport_window():
    # plateau: grasp force (and fz = -0.5 g) constant around the grasp-release midpoint
    t, d, kw = _trial()
    r = trial_parameters(_rec(t, d, kw))
    assert r.flags_of("corr_transport") == ("constant_signal",)


# ----- deviation error -------------------------------------------------------


def test_deviation_error_of_a_known_bump():
    t, d, kw = _trial(distance=0.4)
    frac = np.clip((t - 1.5) / 3.0, 0, 1)
    d[:, IDX["x"]] = 0.02 * np.sin(np.pi * frac)  # lateral bump, 2 cm at mid-way
    r = trial_parameters(_rec(t, d, kw))
    assert r["deviation_error"] == pytest.approx(0.02 / 0.4, rel=1e-9)
    d[:, IDX["z"]] = 0.015 * np.sin(np.pi * frac)  # 3-D: hypotenuse
    r = trial_parameters(_rec(t, d, kw))
    assert r["deviation_error"] == pytest.approx(0.025 / 0.4, rel=1e-9)


def test_deviation_error_is_perpendicular_distance_to_oblique_line():
    t, d, kw = _trial()
    a, b = np.array([0.1, 0.0, 0.0]), np.array([0.4, 0.4, 0.0])  # length 0.5
    frac = np.clip((t - 1.5) / 3.0, 0, 1)[:, None]
    normal = np.array([-0.8, 0.6, 0.0])
    d[:, :3] = a + frac * (b - a) + 0.03 * np.sin(np.pi * frac) * normal
    kw.update(line_start=a, line_end=b)
    r = trial_parameters(_rec(t, d, kw))
    assert r["deviation_error"] == pytest.approx(0.03 / 0.5, rel=1e-9)


def test_straight_path_has_zero_deviation_and_degenerate_line_is_flagged():
    t, d, kw = _trial()
    assert trial_parameters(_rec(t, d, kw))["deviation_error"] == pytest.approx(0.0, abs=1e-15)
    kw.update(line_end=kw["line_start"])
    r = trial_parameters(_rec(t, d, kw))
    assert r.flags_of("deviation_error") == ("degenerate_line",)


def test_transport_window_choice():
    t, d, kw = _trial()
    # a bump between catch and grasp only counts with transport="catch"
    d[:, IDX["x"]] = np.where((t > 1.1) & (t < 1.3), 0.03, 0.0)
    assert trial_parameters(_rec(t, d, kw))["deviation_error"] == pytest.approx(0.0, abs=1e-15)
    r = trial_parameters(_rec(t, d, kw), ParameterSettings(transport="catch"))
    assert r["deviation_error"] == pytest.approx(0.1, rel=1e-9)


# ----- mean reaching force ---------------------------------------------------


def test_reaching_force_is_signed_toward_the_ball():
    assert trial_parameters(_rec(*_trial(ball_x=0.1, fx=3.0)))["reach_force_n"] == pytest.approx(
        3.0
    )
    assert trial_parameters(_rec(*_trial(ball_x=-0.1, fx=3.0)))["reach_force_n"] == pytest.approx(
        -3.0
    )
    assert trial_parameters(_rec(*_trial(ball_x=-0.1, fx=-3.0)))["reach_force_n"] == pytest.approx(
        3.0
    )


def test_reaching_force_sign_uses_hand_position_at_centre():
    t, d, kw = _trial(ball_x=0.1, fx=3.0)
    d[:, IDX["x"]] = np.where(t < 1.2, 0.2, 0.0)  # hand right of the ball at t_centre
    r = trial_parameters(_rec(t, d, kw))
    assert r["reach_force_n"] == pytest.approx(-3.0)
    d[:, IDX["x"]] = np.where(t < 1.2, 0.1, 0.0)  # hand at the ball
    assert trial_parameters(_rec(t, d, kw)).flags_of("reach_force_n") == ("no_direction",)


# ----- period aggregation ----------------------------------------------------


def test_catching_and_placing_efficiency_and_means():
    rs = [trial_parameters(_rec(*_trial(fx=f))) for f in (1.0, 2.0, 6.0)]
    missed = trial_parameters(TrialRecord(t=np.arange(10) / RATE, data=np.zeros((10, 10))))
    p = period_parameters([*rs, missed], n_balls=10, n_caught=8, n_placed=6)
    assert p.names == PERIOD_NAMES
    assert p["catching_efficiency"] == pytest.approx(0.8)
    assert p["placing_efficiency"] == pytest.approx(0.75)
    assert p["mean_reach_force_n"] == pytest.approx(3.0)
    assert p.n_valid[p.names.index("mean_reach_force_n")] == 3
    assert p["mean_grasp_rise_s"] == pytest.approx(0.8, abs=1e-9)


def test_period_nothing_caught_and_no_balls():
    p = period_parameters([], n_balls=5, n_caught=0, n_placed=0)
    assert p["catching_efficiency"] == 0.0
    assert p.flags_of("placing_efficiency") == ("nothing_caught",)
    assert math.isnan(p["placing_efficiency"])
    assert p.flags_of("mean_deviation_error") == ("no_valid_trials",)
    p = period_parameters([], n_balls=0, n_caught=0, n_placed=0)
    assert p.flags_of("catching_efficiency") == ("no_balls",)


@pytest.mark.parametrize(
    ("nb", "nc", "npl"), [(3, 4, 0), (5, 2, 3), (-1, 0, 0), (2.5, 1, 1), (True, 0, 0)]
)
def test_period_bad_counts_raise(nb, nc, npl):
    with pytest.raises(ValueError):
        period_parameters([], n_balls=nb, n_caught=nc, n_placed=npl)


# ----- bad input -------------------------------------------------------------


def test_not_caught_flags_everything():
    t, d, kw = _trial()
    kw.update(caught=False, placed=False)
    r = trial_parameters(_rec(t, d, kw))
    assert not any(r.valid)
    assert all(f == ("not_caught",) for f in r.flags)


def test_missing_phases_flag_only_what_needs_them():
    t, d, kw = _trial()
    kw.update(t_grasp=math.nan)
    r = trial_parameters(_rec(t, d, kw))
    assert r.is_valid("reach_force_n")
    for n in PARAMETER_NAMES[1:]:
        assert r.flags_of(n) == ("missing_phase",), n
    t, d, kw = _trial()
    kw.update(t_centre=math.nan)
    r = trial_parameters(_rec(t, d, kw))
    assert r.flags_of("reach_force_n") == ("missing_phase",)
    assert all(r.valid[1:6])


def test_nan_samples_flag_the_parameters_whose_window_holds_them():
    t, d, kw = _trial()
    d[700, IDX["fx"]] = math.nan  # inside the reaching window only
    r = trial_parameters(_rec(t, d, kw))
    assert r.flags_of("reach_force_n") == ("non_finite_data",)
    assert all(r.valid[1:6])
    d[3000, IDX["y"]] = math.nan  # inside the transport
    r = trial_parameters(_rec(t, d, kw))
    assert r.flags_of("deviation_error") == ("non_finite_data",)
    assert r.flags_of("work_toward_j") == ("non_finite_data",)
    assert r.is_valid("grasp_rise_s")


def test_too_short_record():
    t = np.array([0.0, 0.5, 1.0, 1.5])
    d = np.zeros((4, N_CHANNELS))
    r = trial_parameters(
        TrialRecord(
            t=t,
            data=d,
            t_centre=0.0,
            t_catch=0.2,
            t_grasp=0.6,
            t_release=1.5,
            caught=True,
            ball_x=0.1,
            line_start=(0, 0, 0),
            line_end=(0, 1, 0),
            target=(0, 1, 0),
        )
    )
    assert r.flags_of("reach_force_n") == ("too_few_samples",)
    assert r.flags_of("deviation_error") == ("too_few_samples",)
    assert not any(r.valid)


@pytest.mark.parametrize(
    "kw",
    [
        dict(t=np.zeros((3, 1)), data=np.zeros((3, 10))),
        dict(t=np.arange(3.0), data=np.zeros((3, 9))),
        dict(t=np.arange(4.0), data=np.zeros((3, 10))),
        dict(t=np.array([0.0, 2.0, 1.0]), data=np.zeros((3, 10))),
        dict(t=np.array([0.0, np.nan, 1.0]), data=np.zeros((3, 10))),
        dict(t=np.arange(3.0), data=np.zeros((3, 10)), target=(0, 1)),
    ],
)
def test_malformed_record_raises(kw):
    with pytest.raises(ValueError):
        TrialRecord(**kw)


def test_record_is_frozen_and_read_only():
    rec = _rec(*_trial())
    with pytest.raises(AttributeError):
        rec.caught = False  # type: ignore[misc]
    with pytest.raises(ValueError):
        rec.data[0, 0] = 1.0


def test_trial_parameters_message():
    r = trial_parameters(_rec(*_trial()))
    m = to_trial_parameters(r, trial=3, period=1, t_start_ns=0, t_end_ns=6_000_000_000)
    assert m.names == list(PARAMETER_NAMES)
    assert m.success is True
    assert m.values[0] == pytest.approx(3.0)


def test_extraction_rate_of_a_ten_second_trial():
    rec = _rec(*_trial(duration=10.0))
    trial_parameters(rec)
    n, t0 = 50, time.perf_counter()
    for _ in range(n):
        trial_parameters(rec)
    rate = n / (time.perf_counter() - t0)
    print(f"trial_parameters: {rate:.0f} trials/s (10 s at 1 kHz)")
    assert rate > 20
