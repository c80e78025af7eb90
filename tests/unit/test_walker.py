"""The virtual walker (common/sim/walker.py): walking model, tendencies, heart rate, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import SubjectLatent, decode, encode
from common.sim.subject import SubjectParams
from common.sim.walker import (
    GAIT_TEMPLATE,
    WALK_RATIO_M_PER_SPM,
    VirtualWalker,
    WalkerOutput,
    WalkerParams,
    cadence_spm,
    step_length_m,
    stride_frequency_hz,
)


def walker(impairment: float = 0.0, noise: float = 0.0, **changes: object) -> VirtualWalker:
    params = WalkerParams(subject="w", population="test", seed=3, impairment=impairment, **changes)
    return VirtualWalker(params, noise=noise)


def settle(
    w: VirtualWalker, speed: float, guidance: float, bws: float, seconds: float = 150.0
) -> WalkerOutput:
    out = w.output
    for _ in range(round(seconds)):
        out = w.step(1.0, speed, guidance, bws)
    return out


def fresh(impairment: float, speed: float, guidance: float, bws: float) -> WalkerOutput:
    return settle(walker(impairment), speed, guidance, bws)


# --- walking model and template ------------------------------------------------


def test_cadence_and_step_length_follow_the_walk_ratio() -> None:
    for v in (0.5, 1.0, 2.0, 3.2):
        c, length = cadence_spm(v), step_length_m(v)
        assert c * length == pytest.approx(v * 1000 / 60)  # speed = step length x cadence
        assert length / c == pytest.approx(WALK_RATIO_M_PER_SPM)
        assert stride_frequency_hz(v) == pytest.approx(c / 120)
    assert cadence_spm(2.0) == pytest.approx(71.6, abs=0.1)
    assert 60 < cadence_spm(1.5) < cadence_spm(3.2) < 95  # Lokomat-range cadences
    assert cadence_spm(0.0) == 0.0


def test_template_has_normal_ranges_and_two_knee_peaks() -> None:
    t = GAIT_TEMPLATE
    n = len(t.hip)
    assert t.hip.min() == pytest.approx(-10, abs=1) and t.hip.max() == pytest.approx(30, abs=1)
    assert 0.45 < t.hip.argmin() / n < 0.6
    assert t.knee.min() > 0 and t.knee.max() == pytest.approx(60, abs=1)
    peaks = [i for i in range(n) if t.knee[i] > t.knee[i - 1] and t.knee[i] >= t.knee[(i + 1) % n]]
    assert len(peaks) == 2
    stance, swing = sorted(peaks)
    assert 0.1 < stance / n < 0.2 and 12 < t.knee[stance] < 25
    assert 0.65 < swing / n < 0.8
    # the tabulated derivative is the derivative of the table
    num = np.gradient(t.knee, 1 / n)
    assert np.max(np.abs(num - t.dknee)) < 0.01 * np.max(np.abs(t.dknee)) + 1.0


# --- effort, challenge, capability --------------------------------------------

SPEEDS = (0.6, 1.2, 1.8, 2.4)
GUIDANCES = (0.0, 0.3, 0.6, 1.0)
SUPPORTS = (0.0, 0.3, 0.6)


@pytest.fixture(scope="module")
def grid() -> dict[tuple[float, float, float], WalkerOutput]:
    return {(v, g, b): fresh(0.3, v, g, b) for v in SPEEDS for g in GUIDANCES for b in SUPPORTS}


def test_effort_falls_with_guidance_and_support_and_rises_with_speed(grid) -> None:
    for g in GUIDANCES:
        for b in SUPPORTS:
            e = [grid[v, g, b].effort for v in SPEEDS]
            assert all(np.diff(e) > 0), (g, b, e)
    for v in SPEEDS:
        for b in SUPPORTS:
            e = [grid[v, g, b].effort for g in GUIDANCES]
            assert all(np.diff(e) < 0), (v, b, e)
        for g in GUIDANCES:
            e = [grid[v, g, b].effort for b in SUPPORTS]
            assert all(np.diff(e) < 0), (v, g, e)


def test_heart_rate_rises_with_speed_and_with_effort(grid) -> None:
    for g in GUIDANCES:
        for b in SUPPORTS:
            hr = [grid[v, g, b].heart_rate_bpm for v in SPEEDS]
            assert all(np.diff(hr) > 0), (g, b, hr)
    # less guidance: more effort, higher heart rate (same speed and support)
    for v in SPEEDS:
        pairs = sorted((grid[v, g, 0.0].effort, grid[v, g, 0.0].heart_rate_bpm) for g in GUIDANCES)
        assert all(np.diff([hr for _, hr in pairs]) > 0), pairs
    # plausible magnitudes: a moderately impaired walker stays well below its maximum
    assert 5 < grid[2.4, 0.0, 0.0].heart_rate_bpm - 70 < 50


def test_power_falls_with_support_and_the_other_signals_follow_load(grid) -> None:
    for v in SPEEDS:
        for g in GUIDANCES:
            p = [grid[v, g, b].power_w for b in SUPPORTS]
            assert all(np.diff(p) < 0), (v, g, p)
    lo, hi = grid[0.6, 1.0, 0.6], grid[2.4, 0.0, 0.0]
    assert hi.resp_rate_bpm > lo.resp_rate_bpm and hi.resp_depth > lo.resp_depth
    assert hi.hrv_scale < lo.hrv_scale and hi.lf_hf_ratio > lo.lf_hf_ratio
    assert hi.vo2_ml_kg_min > lo.vo2_ml_kg_min > 0


def test_challenge_follows_the_settings_and_drives_the_answers(grid) -> None:
    assert grid[2.4, 0.0, 0.0].challenge > grid[1.2, 0.0, 0.0].challenge
    assert grid[1.2, 1.0, 0.0].challenge < grid[1.2, 0.0, 0.0].challenge
    easy, hard = walker(0.3), walker(0.8)
    settle(easy, 0.6, 1.0, 0.6)
    settle(hard, 3.2, 0.0, 0.0)
    assert easy.answer_probabilities()["harder"] > 0.7
    assert hard.answer_probabilities()["easier"] > 0.7
    assert sum(easy.answer_probabilities().values()) == pytest.approx(1.0)
    assert easy.answer(np.random.default_rng(0)) in ("harder", "easier", "same")


def test_effort_collapses_far_above_capability() -> None:
    ok, far = fresh(0.8, 1.2, 0.0, 0.0), fresh(0.8, 3.2, 0.0, 0.0)
    assert ok.effort > 0.4
    assert far.challenge > 5.5 and far.effort < 0.1


def test_impairment_lowers_what_can_be_done() -> None:
    outs = [fresh(i, 1.8, 0.5, 0.2) for i in (0.0, 0.3, 0.6, 0.9)]
    cap = [o.capability_kmh for o in outs]
    assert all(np.diff(cap) < 0) and walker(0.0).capability_kmh() == pytest.approx(4.5)
    assert all(np.diff([o.active_fraction for o in outs]) < 0)
    assert all(np.diff([o.power_w for o in outs]) < 0)
    assert all(np.diff([o.deviation_paretic for o in outs]) > 0)
    assert outs[0].deviation_paretic == 0.0
    assert all(o.deviation_other == pytest.approx(0.3 * o.deviation_paretic) for o in outs)


# --- heart-rate dynamics ----------------------------------------------------


def hr_step(impairment: float, dt: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    w = walker(impairment)
    for _ in range(round(60 / dt)):
        w.step(dt, 0.0, 1.0, 0.0)
    t = np.arange(1, round(400 / dt) + 1) * dt
    hr = np.array([w.step(dt, 2.0, 0.3, 0.0).heart_rate_bpm for _ in t])
    return t, hr


def t63(t: np.ndarray, hr: np.ndarray, rest: float = 70.0) -> float:
    final = hr[-1]
    return float(t[np.argmax(hr >= rest + 0.63 * (final - rest))])


def test_heart_rate_lags_the_load_in_the_documented_range_without_overshoot() -> None:
    t, hr = hr_step(0.0)
    rise = hr[-1] - 70.0
    assert rise > 10
    assert 20 <= t63(t, hr) <= 90
    assert hr[t <= 5][-1] - 70 < 0.2 * rise  # no jump at the onset
    assert hr.max() <= hr[-1] + 1.0  # no overshoot of its own
    ti, hri = hr_step(0.6)
    assert t63(ti, hri) > t63(t, hr)  # slower kinetics after stroke


def test_fatigue_raises_heart_rate_over_a_long_session() -> None:
    w = walker(0.3, fatigue_rate_per_min=0.05)
    outs = [w.step(1.0, 2.0, 0.3, 0.1) for _ in range(40 * 60)]
    at5, at40 = outs[5 * 60 - 1], outs[-1]
    assert at40.fatigue > at5.fatigue + 0.2
    assert at40.heart_rate_bpm > at5.heart_rate_bpm + 3
    assert at40.capability_kmh < at5.capability_kmh


# --- seeds, inputs, messages --------------------------------------------------


def run_noisy(seed: int, reset_seed: int | None = None) -> list[WalkerOutput]:
    w = VirtualWalker(WalkerParams.sample("chronic_stroke", seed=seed), noise=1.0)
    w.reset(seed=reset_seed)
    return [w.step(0.5, 1.5, 0.5, 0.3) for _ in range(200)]


def test_deterministic_per_seed() -> None:
    assert run_noisy(1) == run_noisy(1)
    assert run_noisy(1) != run_noisy(2)
    assert run_noisy(1, reset_seed=7) == run_noisy(1, reset_seed=7) != run_noisy(1)
    assert WalkerParams.sample("healthy", seed=4) == WalkerParams.sample("healthy", seed=4)
    w = VirtualWalker(WalkerParams.sample("chronic_stroke", seed=1), noise=1.0)
    first = [w.step(0.5, 1.5, 0.5, 0.3) for _ in range(50)]
    w.reset(seed=w.params.seed)
    assert [w.step(0.5, 1.5, 0.5, 0.3) for _ in range(50)] == first


def test_from_subject_keeps_the_arm_subjects_physiology() -> None:
    sp = SubjectParams.sample("subacute_stroke", seed=5)
    wp = WalkerParams.from_subject(sp, body_mass_kg=80.0)
    assert (wp.impairment, wp.rest_hr_bpm, wp.rest_scl_us) == (
        sp.impairment,
        sp.rest_hr_bpm,
        sp.rest_scl_us,
    )
    assert wp.hr_max == pytest.approx(208 - 0.7 * 60)
    assert wp.vo2_peak == pytest.approx(32 * (1 - 0.5 * sp.impairment))
    w = VirtualWalker(wp, noise=0.0)
    assert w.output.heart_rate_bpm == pytest.approx(sp.rest_hr_bpm)
    assert w.output.skin_temp_c == pytest.approx(sp.rest_skin_temp_c)


def test_latent_is_a_subject_latent_the_amplifier_can_read() -> None:
    w = walker(0.4)
    settle(w, 1.5, 0.5, 0.2, seconds=60)
    lat = w.latent(seq=3, t_ns=10)
    assert isinstance(lat, SubjectLatent)
    assert lat.heart_rate_bpm == w.output.heart_rate_bpm and lat.difficulty == 1.5
    back = decode(encode(lat))
    assert back.heart_rate_bpm == lat.heart_rate_bpm and math.isnan(back.p_catch)


@pytest.mark.parametrize(
    ("dt", "speed", "guidance", "bws", "name"),
    [
        (0.0, 1.0, 0.5, 0.2, "dt"),
        (0.1, -1.0, 0.5, 0.2, "speed_kmh"),
        (0.1, math.nan, 0.5, 0.2, "speed_kmh"),
        (0.1, 1.0, 1.5, 0.2, "guidance"),
        (0.1, 1.0, 0.5, -0.1, "bws"),
    ],
)
def test_bad_inputs_are_refused(dt, speed, guidance, bws, name) -> None:
    with pytest.raises(ValueError, match=name):
        walker().step(dt, speed, guidance, bws)


def test_bad_params_are_refused() -> None:
    with pytest.raises(ValueError, match="impairment"):
        WalkerParams(subject="w", population="p", seed=0, impairment=1.5)
    with pytest.raises(ValueError, match="paretic_side"):
        WalkerParams(subject="w", population="p", seed=0, impairment=0.1, paretic_side="up")
