"""Haptic window variables on constructed motions: known values, flags, bad input."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from common.features import HAPTIC_NAMES, to_feature_vector
from services.haptics.channels import FORCE, IDX, N_CHANNELS, POS, VEL
from services.haptics.variables import haptic_features, mean_frequency

RATE = 1000.0
HAPTICS = Path(__file__).resolve().parents[2] / "services" / "haptics"


def _sine_motion(f0: float = 2.0, amp: float = 0.05, seconds: float = 10.0) -> np.ndarray:
    """x = amp sin(2π f0 t) with its exact velocity, a force in phase with the acceleration."""
    t = np.arange(round(seconds * RATE)) / RATE
    w = 2 * np.pi * f0
    d = np.zeros((len(t), N_CHANNELS))
    d[:, IDX["x"]] = amp * np.sin(w * t)
    d[:, IDX["vx"]] = amp * w * np.cos(w * t)
    d[:, IDX["fx"]] = -5.0 * np.sin(w * t)
    return d


def test_cores_import_no_zenoh_or_asyncio():
    for name in ("variables.py", "parameters.py", "group_stats.py"):
        tree = ast.parse((HAPTICS / name).read_text())
        mods = {
            a.name.split(".")[0]
            for n in ast.walk(tree)
            if isinstance(n, ast.Import)
            for a in n.names
        }
        mods |= {
            (n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
        }
        assert not mods & {"zenoh", "asyncio"}, name


def test_mean_frequency_of_pure_sinusoids():
    d = _sine_motion(f0=2.0)
    r = haptic_features(d, RATE)
    assert all(r.valid), r.flags
    for n in ("pos_mean_freq_hz", "vel_mean_freq_hz", "acc_mean_freq_hz", "force_mean_freq_hz"):
        assert r[n] == pytest.approx(2.0, rel=0.03), n
    t = np.arange(5000) / RATE
    assert mean_frequency(np.sin(2 * np.pi * 7.3 * t), RATE) == pytest.approx(7.3, rel=0.02)


def test_mean_frequency_sums_axes():
    t = np.arange(10000) / RATE
    # equal power at 1 and 5 Hz on two axes: the mean is the midpoint
    x = np.column_stack([np.sin(2 * np.pi * 1 * t), np.sin(2 * np.pi * 5 * t)])
    assert mean_frequency(x, RATE) == pytest.approx(3.0, rel=0.03)


def test_mean_speed_acceleration_force_of_a_known_motion():
    amp, f0 = 0.05, 2.0
    w = 2 * np.pi * f0
    r = haptic_features(_sine_motion(f0, amp), RATE)
    # mean |A sin| over whole periods = 2A/π
    assert r["velocity_mean_ms"] == pytest.approx(2 * amp * w / np.pi, rel=1e-3)
    assert r["accel_mean_ms2"] == pytest.approx(2 * amp * w * w / np.pi, rel=1e-3)
    assert r["force_mean_n"] == pytest.approx(2 * 5.0 / np.pi, rel=1e-3)


def test_constant_velocity_motion():
    n = 2000
    d = np.zeros((n, N_CHANNELS))
    d[:, VEL] = (0.03, 0.04, 0.0)  # |v| = 0.05 m/s
    d[:, POS] = np.outer(np.arange(n) / RATE, (0.03, 0.04, 0.0))
    r = haptic_features(d, RATE)
    assert r["velocity_mean_ms"] == pytest.approx(0.05, rel=1e-12)
    assert r["accel_mean_ms2"] == pytest.approx(0.0, abs=1e-9)
    assert r.flags_of("vel_mean_freq_hz") == ("no_power",)
    assert r.flags_of("force_mean_freq_hz") == ("no_power",)


def test_work_of_a_known_push():
    # 10 N along y while moving 0.1 m/s for 2 s: 2 J
    n = 2001
    d = np.zeros((n, N_CHANNELS))
    d[:, IDX["vy"]] = 0.1
    d[:, IDX["fy"]] = 10.0
    d[:, IDX["y"]] = 0.1 * np.arange(n) / RATE
    r = haptic_features(d, RATE)
    assert r["work_total_j"] == pytest.approx(2.0, rel=1e-12)
    # braking (force against the motion) counts as work too
    d[:, IDX["fy"]] = -10.0
    assert haptic_features(d, RATE)["work_total_j"] == pytest.approx(2.0, rel=1e-12)


def test_too_short_window():
    r = haptic_features(np.zeros((500, N_CHANNELS)), RATE)
    assert not any(r.valid)
    assert all(f == ("window_too_short",) for f in r.flags)
    assert all(math.isnan(v) for v in r.values)
    assert haptic_features(np.zeros((0, N_CHANNELS)), RATE).flags[0] == ("window_too_short",)


def test_few_nan_samples_are_interpolated():
    d = _sine_motion()
    ref = haptic_features(d, RATE)
    d[1000:1010, IDX["vx"]] = np.nan
    d[5000, FORCE] = np.nan
    r = haptic_features(d, RATE)
    assert all(r.valid)
    assert r.n_repaired == 11
    assert r["velocity_mean_ms"] == pytest.approx(ref["velocity_mean_ms"], rel=1e-4)


def test_many_or_long_nan_runs_invalidate_the_channels_using_them():
    d = _sine_motion()
    d[1000:1200, IDX["fy"]] = np.nan  # 200 ms run in the force
    r = haptic_features(d, RATE)
    assert r.flags_of("force_mean_n") == ("nan",)
    assert r.flags_of("work_total_j") == ("nan",)
    assert r.flags_of("force_mean_freq_hz") == ("nan",)
    assert r.is_valid("velocity_mean_ms") and r.is_valid("pos_mean_freq_hz")
    d = _sine_motion()
    d[::10, IDX["x"]] = np.nan  # 10 % scattered
    r = haptic_features(d, RATE)
    assert r.flags_of("pos_mean_freq_hz") == ("nan",)
    assert r.is_valid("force_mean_n")


@pytest.mark.parametrize(
    ("data", "rate"),
    [
        (np.zeros((2000, 9)), RATE),
        (np.zeros(2000), RATE),
        (np.zeros((2000, 10)), 0.0),
        (np.zeros((2000, 10)), float("nan")),
        (np.zeros((2000, 10)), "1000"),
    ],
)
def test_malformed_input_raises(data, rate):
    with pytest.raises(ValueError):
        haptic_features(data, rate)


def test_feature_vector():
    r = haptic_features(np.zeros((500, N_CHANNELS)), RATE)
    fv = to_feature_vector(r, family="haptic", window="sliding", t_start_ns=0,
                           t_end_ns=500_000_000)
    assert fv.family == "haptic"
    assert fv.names == list(HAPTIC_NAMES)
    assert fv.flags[0] == "window_too_short"
    r = haptic_features(_sine_motion(), RATE)
    fv = to_feature_vector(r, family="haptic", window="period", t_start_ns=0,
                           t_end_ns=10**10, period=2)
    assert all(fv.valid) and fv.period == 2
