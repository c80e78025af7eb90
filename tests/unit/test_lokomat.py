"""The simulated Lokomat (services/gait/lokomat.py): safety rules, gait cycle, torques, power."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.walker import (
    GAIT_TEMPLATE,
    VirtualWalker,
    WalkerParams,
    cadence_spm,
    stride_frequency_hz,
)
from services.gait.lokomat import (
    CHANNELS,
    N_CHANNELS,
    UNITS,
    LokomatSettings,
    SimulatedLokomat,
)

C = {name: i for i, name in enumerate(CHANNELS)}
QUIET = {"angle_noise_deg": 0.0, "torque_noise_nm": 0.0}


def lokomat(
    impairment: float = 0.0, *, rate: float = 50.0, seed: int = 0, **settings: object
) -> SimulatedLokomat:
    """A Lokomat at ``rate`` with a noiseless walker; fast ramps unless the test sets them."""
    s = {"rate": rate, "speed_ramp_kmh_s": 10.0, "guidance_ramp_per_s": 10.0}
    s |= {"bws_ramp_per_s": 10.0} | QUIET | settings
    walker = VirtualWalker(
        WalkerParams(subject="w", population="test", seed=seed, impairment=impairment), noise=0.0
    )
    return SimulatedLokomat(walker, seed=seed, settings=LokomatSettings(**s))


def walk_to(lk: SimulatedLokomat, speed: float, guidance: float, bws: float) -> None:
    """Step the setpoints to the targets within the step limits, one command per second."""
    for _ in range(20):
        cmd = lk.command(speed_kmh=speed, guidance=guidance, bws=bws)
        lk.run(1.0)
        if (cmd.speed_kmh, cmd.guidance, cmd.bws) == (speed, guidance, bws):
            return
    raise AssertionError("setpoints not reached")


def cycles(lk: SimulatedLokomat, n: int) -> np.ndarray:
    """Rows of ``n`` whole gait cycles from the next heel strike of the right leg."""
    f = stride_frequency_hz(lk.speed_kmh, lk.walker.params.walk_ratio)
    rows = lk.run((n + 1.2) / f)
    ph = rows[:, C["phase"]]
    strikes = np.flatnonzero(np.diff(ph) < -0.5) + 1
    return rows[strikes[0] : strikes[n]]


# --- safety -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"speed_kmh": 3.3}, r"speed_kmh 3\.3 km/h refused: above .* limit of 3\.2 km/h"),
        ({"speed_kmh": 10.0}, r"limit of 3\.2 km/h"),
        ({"speed_kmh": -0.1}, r"speed_kmh .* negative"),
        ({"speed_kmh": math.nan}, r"speed_kmh must be finite"),
        ({"guidance": 1.2}, r"guidance 1\.2 refused: .* limit of 1 \(100 %\)"),
        ({"guidance": -0.2}, r"guidance .* negative"),
        ({"bws": 0.7}, r"bws 0\.7 refused: .* body-weight support limit of 0\.6 \(60 %\)"),
        ({"bws": True}, r"bws must be a number"),
    ],
)
def test_limits_are_refused_with_the_limit_named(kwargs: dict, match: str) -> None:
    lk = lokomat()
    before = lk.setpoint
    with pytest.raises(ValueError, match=match):
        lk.command(**kwargs)
    assert lk.setpoint == before  # nothing applied


def test_a_refused_value_refuses_the_whole_command() -> None:
    lk = lokomat()
    with pytest.raises(ValueError, match=r"3\.2 km/h"):
        lk.command(guidance=0.9, speed_kmh=3.5)
    assert lk.setpoint.guidance == 1.0


def test_the_limit_itself_is_reachable() -> None:
    lk = lokomat()
    walk_to(lk, 3.2, 0.5, 0.6)
    lk.run(1.0)
    assert lk.speed_kmh == 3.2 and lk.bws == 0.6


def test_step_limits_per_command_clip_and_say_so() -> None:
    lk = lokomat()  # setpoints: speed 0, guidance 1, bws 0.3
    cmd = lk.command(speed_kmh=2.0, guidance=0.3, bws=0.6)
    assert (cmd.speed_kmh, cmd.guidance, cmd.bws) == pytest.approx((0.5, 0.8, 0.4))
    assert set(cmd.limited) == {"speed_kmh", "guidance", "bws"}
    cmd = lk.command(speed_kmh=0.9)
    assert cmd.speed_kmh == pytest.approx(0.9) and cmd.limited == ()
    assert cmd.guidance == pytest.approx(0.8)  # the others are kept


def test_step_limits_can_refuse() -> None:
    lk = lokomat(step_policy="refuse")
    with pytest.raises(ValueError, match=r"step of \+0\.6 km/h exceeds the limit of ±0\.5 km/h"):
        lk.command(speed_kmh=0.6)
    with pytest.raises(ValueError, match=r"±0\.2"):
        lk.command(guidance=0.7)
    with pytest.raises(ValueError, match=r"±0\.1"):
        lk.command(bws=0.45)
    assert lk.command(speed_kmh=0.5).speed_kmh == 0.5


def test_the_belt_ramps_sample_by_sample() -> None:
    lk = lokomat(rate=200.0, speed_ramp_kmh_s=0.2, guidance_ramp_per_s=0.2, bws_ramp_per_s=0.05)
    lk.command(speed_kmh=0.5, guidance=0.8, bws=0.2)
    rows = lk.run(4.0)
    v = np.concatenate([[0.0], rows[:, C["speed_kmh"]]])
    dv = np.diff(v)
    assert np.all(dv >= 0) and dv.max() <= 0.2 / 200 + 1e-12
    t_reach = (np.argmax(v >= 0.5 - 1e-12)) / 200
    assert t_reach == pytest.approx(2.5, abs=0.01)
    g = np.concatenate([[1.0], rows[:, C["guidance"]]])
    assert np.abs(np.diff(g)).max() <= 0.2 / 200 + 1e-12 and g[-1] == pytest.approx(0.8)
    b = np.concatenate([[0.3], rows[:, C["bws"]]])
    assert np.abs(np.diff(b)).max() <= 0.05 / 200 + 1e-12 and b[-1] == pytest.approx(0.2)
    # a new command mid-ramp: the belt turns around without a jump
    lk.command(speed_kmh=1.0)
    lk.run(0.5)
    lk.command(speed_kmh=0.5)
    v2 = lk.run(5.0)[:, C["speed_kmh"]]
    assert np.abs(np.diff(v2)).max() <= 0.2 / 200 + 1e-12


def test_stop_brakes_at_its_own_ramp_whatever_the_step_limit() -> None:
    lk = lokomat(rate=100.0, speed_ramp_kmh_s=10.0, stop_ramp_kmh_s=0.5)
    walk_to(lk, 2.0, 1.0, 0.3)
    assert lk.speed_kmh == 2.0
    assert lk.stop_belt().speed_kmh == 0.0
    v = np.concatenate([[2.0], lk.run(5.0)[:, C["speed_kmh"]]])
    assert np.abs(np.diff(v)).max() <= 0.5 / 100 + 1e-12
    assert np.argmax(v == 0.0) / 100 == pytest.approx(4.0, abs=0.02)


# --- gait cycle ---------------------------------------------------------------


def test_phase_advances_at_the_cadence_speed_implies() -> None:
    lk = lokomat()
    for v in (1.0, 2.0, 3.0):
        walk_to(lk, v, 1.0, 0.3)
        p0 = lk.phase
        rows = lk.run(20.0)
        assert lk.phase - p0 == pytest.approx(stride_frequency_hz(v) * 20.0, rel=1e-9)
        assert rows[:, C["cadence_spm"]] == pytest.approx(cadence_spm(v))
        assert rows[:, C["phase"]].min() >= 0 and rows[:, C["phase"]].max() < 1


def test_angles_are_physiological_and_the_knee_has_two_peaks() -> None:
    lk = lokomat()
    walk_to(lk, 2.0, 1.0, 0.3)
    rows = cycles(lk, 3)
    for side in ("l", "r"):
        hip, knee = rows[:, C[f"hip_{side}_deg"]], rows[:, C[f"knee_{side}_deg"]]
        assert -12 <= hip.min() <= -8 and 28 <= hip.max() <= 32
        assert knee.min() >= 0 and 58 <= knee.max() <= 62
    one = cycles(lk, 1)
    knee = one[:, C["knee_r_deg"]]
    peaks = [i for i in range(1, len(knee) - 1) if knee[i - 1] < knee[i] >= knee[i + 1]]
    ph = one[peaks, C["phase"]]
    assert len(peaks) == 2, peaks
    assert 0.1 < ph[0] < 0.2 and 0.65 < ph[1] < 0.8
    assert 12 < knee[peaks[0]] < 25 and knee[peaks[1]] > 55
    # the left leg is the right one half a cycle later
    hip_l_at_0 = one[0, C["hip_l_deg"]]
    assert hip_l_at_0 == pytest.approx(GAIT_TEMPLATE.at(one[0, C["phase"]] + 0.5)[0], abs=0.5)


def test_guidance_pulls_the_impaired_walker_to_the_reference() -> None:
    peaks, errors = [], []
    for g in (0.0, 0.4, 1.0):
        lk = lokomat(0.8)
        walk_to(lk, 1.5, g, 0.3)
        lk.run(20.0)
        rows = cycles(lk, 2)
        paretic = rows[:, C["knee_l_deg"]]  # the default paretic side
        ref = np.array([GAIT_TEMPLATE.at(p + 0.5)[1] for p in rows[:, C["phase"]]])
        peaks.append(paretic.max())
        errors.append(float(np.sqrt(np.mean((paretic - ref) ** 2))))
        assert paretic.min() >= 0 and paretic.max() <= 62
        assert rows[:, C["knee_r_deg"]].max() >= paretic.max() - 0.5  # the other leg less so
    assert peaks[0] < peaks[1] < peaks[2] == pytest.approx(60, abs=1)
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-6
    assert peaks[0] < 45  # a severely impaired walker, unguided, barely bends the knee


def torque_rms(impairment: float, guidance: float) -> float:
    lk = lokomat(impairment)
    walk_to(lk, 1.5, guidance, 0.3)
    lk.run(30.0)  # effort settles
    rows = cycles(lk, 2)
    tq = rows[:, [C["torque_hip_l_nm"], C["torque_knee_l_nm"]]]
    return float(np.sqrt(np.mean(tq**2)))


def test_interaction_torque_is_high_when_the_walker_contributes_little() -> None:
    by_g = [torque_rms(0.6, g) for g in (0.0, 0.5, 1.0)]
    assert by_g[0] == 0.0 and by_g[0] < by_g[1] < by_g[2]
    assert torque_rms(0.0, 1.0) < torque_rms(0.6, 1.0)  # a walker who works needs less


def test_power_is_the_walkers_and_falls_with_support() -> None:
    means = []
    for b in (0.0, 0.3, 0.6):
        lk = lokomat(0.3)
        walk_to(lk, 2.0, 0.5, b)
        lk.run(30.0)
        rows = cycles(lk, 2)
        p = rows[:, C["power_w"]]
        assert p.min() >= 0
        mean = float(np.mean(p))
        assert mean == pytest.approx(lk.walker.output.power_w, rel=0.03)
        means.append(mean)
    assert means[0] > means[1] > means[2] > 0


# --- a device -------------------------------------------------------------------


def test_it_is_a_ticked_device() -> None:
    lk = SimulatedLokomat(seed=1)
    assert lk.info.channels == CHANNELS and len(UNITS) == N_CHANNELS
    assert lk.info.rate == 200.0 and lk.info.kind == "gait"
    with lk:
        assert lk.running
        row = lk.tick(5)
        assert row.shape == (N_CHANNELS,) and np.all(np.isfinite(row))
        assert lk.t == pytest.approx(5 / 200)
        with pytest.raises(ValueError, match="ticks go forward"):
            lk.tick(4)
    assert not lk.running


def test_deterministic_per_seed() -> None:
    def run(seed: int) -> np.ndarray:
        lk = SimulatedLokomat(seed=seed, impairment=0.4, settings=LokomatSettings(rate=100.0))
        lk.command(speed_kmh=0.5, guidance=0.8)
        return lk.run(5.0)

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    lk = SimulatedLokomat(seed=1, impairment=0.4, settings=LokomatSettings(rate=100.0))
    lk.command(speed_kmh=0.5, guidance=0.8)
    lk.run(2.0)
    lk.reset()
    lk.command(speed_kmh=0.5, guidance=0.8)
    assert np.array_equal(lk.run(5.0), a)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="rate"):
        LokomatSettings(rate=0.0)
    with pytest.raises(ValueError, match="speed_ramp_kmh_s"):
        LokomatSettings(speed_ramp_kmh_s=0.0)
    with pytest.raises(ValueError, match=r"start_bws .* 0\.6"):
        LokomatSettings(start_bws=0.8)
    with pytest.raises(ValueError, match="step_policy"):
        LokomatSettings(step_policy="ignore")  # type: ignore[arg-type]
