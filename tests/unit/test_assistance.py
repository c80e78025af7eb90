"""Adaptive assistance, the fixed force modes (catching, tunnel) and the force limiter."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.haptics.assistance import AdaptiveAssistance, AssistanceSettings
from services.haptics.minimum_jerk import minimum_jerk_distance, minimum_jerk_velocity
from services.haptics.modes import CatchingAssist, Tunnel
from services.haptics.safety import ForceLimiter, LimiterSettings

DT = 1e-3
START = np.array([0.05, 0.10, 0.02])
TARGET = np.array([0.25, 0.30, 0.12])
REACH = float(np.linalg.norm(TARGET - START))
U = (TARGET - START) / REACH
ZERO = np.zeros(3)


def on_reference(t: float, tf: float) -> tuple[np.ndarray, np.ndarray]:
    """Hand position and velocity exactly on the minimum-jerk reference."""
    x_r = float(minimum_jerk_distance(t, REACH, 0.0, tf))
    v_r = float(minimum_jerk_velocity(t, REACH, 0.0, tf))
    return TARGET - x_r * U, -v_r * U


# --- adaptive assistance ------------------------------------------------------------


def test_force_points_toward_target_when_lagging() -> None:
    a = AdaptiveAssistance(AssistanceSettings(stiffness_init=200.0))
    a.start_trial(0.0, START, TARGET)
    for k in range(1, 801):  # the hand stays at the start while the reference leaves
        f = a.step(k * DT, START, ZERO)
    assert a.lag_ > 0.0
    cos = float(f @ U) / np.linalg.norm(f)
    assert cos == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.norm(f) > 10.0


def test_zero_force_on_reference() -> None:
    s = AssistanceSettings(stiffness_init=300.0, completion_time=1.2)
    a = AdaptiveAssistance(s)
    a.start_trial(0.0, START, TARGET)
    for k in range(1, 1500):
        p, v = on_reference(k * DT, s.completion_time)
        f = a.step(k * DT, p, v)
        assert np.max(np.abs(f)) < 1e-9
        assert abs(a.lag_) < 1e-12
    # on the reference the stiffness only decays (0.5 /s over 1.5 s)
    assert a.stiffness_ == pytest.approx(300.0 * math.exp(-0.5 * 1.499), rel=1e-9)


def test_stiffness_term_only_when_lagging() -> None:
    s = AssistanceSettings(stiffness_init=100.0, stiffness_gain=0.0, forgetting=0.0)
    tf = s.completion_time
    t = 0.4 * tf
    for offset, expected in ((0.03, 100.0 * 0.03), (-0.03, 0.0)):  # behind, ahead
        a = AdaptiveAssistance(s)
        a.start_trial(0.0, START, TARGET)
        p, v = on_reference(t, tf)
        f = None
        for k in range(1, round(t / DT) + 1):  # only the last step matters
            f = a.step(k * DT, p - offset * U, v)
        assert a.lag_ == pytest.approx(offset, abs=1e-12)
        np.testing.assert_allclose(f, expected * U, atol=1e-9)


def test_damping_term_and_braking() -> None:
    s = AssistanceSettings(damping=20.0, stiffness_init=0.0, stiffness_gain=0.0)
    tf = s.completion_time
    for braking in (True, False):
        a = AdaptiveAssistance(
            AssistanceSettings(damping=20.0, stiffness_gain=0.0, allow_braking=braking)
        )
        a.start_trial(0.0, START, TARGET)
        n = round(0.5 * tf / DT)
        for k in range(1, n + 1):
            p, v = on_reference(k * DT, tf)
            f = a.step(k * DT, p, 1.5 * v)  # faster than the reference
        overshoot = 0.5 * float(np.linalg.norm(on_reference(n * DT, tf)[1]))
        expected = -s.damping * overshoot if braking else 0.0
        np.testing.assert_allclose(f, expected * U, atol=1e-9)


def simulate(a: AdaptiveAssistance, follow: bool, seconds: float, mass: float = 2.0) -> list[float]:
    """A point-mass hand; ``follow``: the patient tracks the reference, else is frozen."""
    a.start_trial(0.0, START, TARGET)
    p, v = START.copy(), ZERO.copy()
    tf = a.completion_time_
    ks = []
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        f = a.step(t, p, v)
        if follow:
            p_r, v_r = on_reference(t, tf)
            patient = 2000.0 * (p_r - p) + 100.0 * (v_r - v)
            v = v + DT * (f + patient) / mass
            p = p + DT * v
        ks.append(a.stiffness_)
    return ks


def test_stiffness_grows_when_hand_does_not_move() -> None:
    a = AdaptiveAssistance(AssistanceSettings(stiffness_init=0.0, stiffness_max=1e6))
    ks = simulate(a, follow=False, seconds=3.0)
    assert ks[0] == 0.0
    assert np.all(np.diff(ks[400:]) > 0.0)  # once the lag exceeds eps (~0.3 s) it only grows
    assert ks[-1] > 500.0


def test_stiffness_decays_when_hand_follows() -> None:
    a = AdaptiveAssistance(AssistanceSettings(stiffness_init=400.0))
    ks = simulate(a, follow=True, seconds=3.0)
    assert abs(a.lag_) < a._settings.lag_tolerance
    assert np.all(np.diff(ks) <= 0.0)
    assert ks[-1] == pytest.approx(400.0 * math.exp(-0.5 * 3.0), rel=1e-6)


def test_stiffness_is_capped_and_carried_across_trials() -> None:
    a = AdaptiveAssistance(AssistanceSettings(stiffness_max=50.0))
    simulate(a, follow=False, seconds=3.0)
    assert a.stiffness_ == 50.0
    a.end_trial(False, 3.0)
    a.start_trial(10.0, START, TARGET)
    assert a.stiffness_ == 50.0


def test_completion_time_mean_of_last_successes() -> None:
    a = AdaptiveAssistance(AssistanceSettings(n_trials=3, completion_time=2.0))
    assert a.completion_time_ == 2.0
    t = 0.0
    for duration, success in ((1.0, True), (2.0, True), (9.0, False), (3.0, True), (4.0, True)):
        a.start_trial(t, START, TARGET)
        a.end_trial(success, t + duration)
        t += 10.0
    assert a.completion_times_ == (2.0, 3.0, 4.0)
    assert a.completion_time_ == pytest.approx(3.0)
    # the reference of the next trial uses it: half-way at t_f / 2
    a.start_trial(100.0, START, TARGET)
    a.step(101.5, START, ZERO)
    assert a.reference_ == pytest.approx(REACH / 2)


def test_horizontal_only_and_nan_state() -> None:
    a = AdaptiveAssistance(AssistanceSettings(stiffness_init=100.0, horizontal_only=True))
    a.start_trial(0.0, START, TARGET)
    f = a.step(0.5, START, ZERO)
    assert f[2] == 0.0 and f[:2] @ (TARGET - START)[:2] > 0.0
    k = a.stiffness_
    out = np.full(3, 7.0)
    assert a.step(0.6, np.array([np.nan, 0.0, 0.0]), ZERO, out=out) is out
    np.testing.assert_array_equal(out, 0.0)
    assert a.stiffness_ == k


def test_moving_target_is_followed() -> None:
    a = AdaptiveAssistance(AssistanceSettings(completion_time=1.0))
    a.start_trial(0.0, START, TARGET)
    new_target = TARGET + np.array([0.1, 0.0, 0.0])
    for k in range(1, 1201):
        if k == 300:
            a.update_target(new_target)
        a.step(k * DT, START, ZERO)
    assert a.reference_ == pytest.approx(0.0, abs=1e-12)  # arrived at the moved target
    np.testing.assert_allclose(a.axis_, (new_target - START) / np.linalg.norm(new_target - START))


def test_assistance_validation() -> None:
    with pytest.raises(ValueError, match="n_trials"):
        AssistanceSettings(n_trials=0)
    with pytest.raises(ValueError, match="damping"):
        AssistanceSettings(damping=-1.0)
    with pytest.raises(ValueError, match="completion_time must lie"):
        AssistanceSettings(completion_time=20.0)
    a = AdaptiveAssistance()
    with pytest.raises(ValueError, match="outside a trial"):
        a.end_trial(True, 1.0)
    with pytest.raises(ValueError, match="shape"):
        a.start_trial(0.0, np.zeros(2), TARGET)
    a.start_trial(1.0, START, TARGET)
    with pytest.raises(ValueError, match="after the trial start"):
        a.end_trial(True, 0.5)


# --- modes --------------------------------------------------------------------------


def test_tunnel_straight() -> None:
    tunnel = Tunnel(np.linspace([0.0, 0.0, 0.0], [0.4, 0.0, 0.0], 5), radius=0.02)
    assert tunnel.degree_ == 3
    np.testing.assert_array_equal(tunnel.force([0.2, 0.015, 0.0], [0.0, 1.0, 0.0]), 0.0)
    f = tunnel.force([0.2, 0.05, 0.0], ZERO)
    np.testing.assert_allclose(f, [0.0, -500.0 * 0.03, 0.0], atol=1e-9)
    # outward velocity is damped, inward is not
    f_out = tunnel.force([0.2, 0.05, 0.0], [0.0, 0.1, 0.0])
    f_in = tunnel.force([0.2, 0.05, 0.0], [0.0, -0.1, 0.0])
    assert f_out[1] == pytest.approx(-500.0 * 0.03 - 20.0 * 0.1)
    np.testing.assert_allclose(f_in, f, atol=1e-12)


def test_tunnel_curved_pushes_toward_centre_line() -> None:
    angles = np.linspace(0.0, np.pi / 2, 6)
    pts = np.c_[0.2 * np.cos(angles), 0.2 * np.sin(angles), np.zeros(6)]
    tunnel = Tunnel(pts, radius=0.01)
    np.testing.assert_allclose(tunnel.spline_(np.linspace(0, 1, 6)), pts, atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(200):
        p = rng.uniform([-0.05, -0.05, -0.05], [0.3, 0.3, 0.05])
        c, _ = tunnel.closest_point(p)
        f = tunnel.force(p, ZERO)
        if tunnel.distance_ <= tunnel.radius:
            np.testing.assert_array_equal(f, 0.0)
        else:
            assert np.linalg.norm(f) > 0.0
            assert f @ (c - p) > 0.0
    # near the arc (radius 0.2 m) the centre line is the circle to within a millimetre
    f = tunnel.force([0.0, 0.0, 0.0] + 0.25 * np.array([np.cos(0.6), np.sin(0.6), 0.0]), ZERO)
    assert np.linalg.norm(f) == pytest.approx(500.0 * (0.05 - 0.01), abs=0.5)


def test_catching_force_grows_as_ball_approaches() -> None:
    catch = CatchingAssist(stiffness=300.0, damping=10.0)
    catch.start(catch_point=[0.2, 0.3, 0.2], ball_pos=[0.2, 1.3, 0.5])
    hand = np.array([0.1, 0.2, 0.15])
    norms = []
    for s in np.linspace(0.0, 1.0, 11):
        ball = np.array([0.2, 1.3, 0.5]) + s * (np.array([0.2, 0.3, 0.2]) - [0.2, 1.3, 0.5])
        f = catch.force(hand, ZERO, ball)
        norms.append(np.linalg.norm(f))
        if s > 0:
            assert f @ (catch.catch_point_ - hand) > 0.0
    assert norms[0] == 0.0
    assert np.all(np.diff(norms) > 0.0)
    assert norms[-1] == pytest.approx(300.0 * np.linalg.norm(catch.catch_point_ - hand))


# --- force limiter ------------------------------------------------------------------

finite_or_not = st.one_of(
    st.floats(min_value=-1e6, max_value=1e6),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300]),
)


vec = st.tuples(finite_or_not, finite_or_not, finite_or_not)


@settings(max_examples=150, deadline=None)
@given(steps=st.lists(st.tuples(vec, vec), min_size=1, max_size=60))
def test_limiter_never_exceeds_clamp_nor_rate(steps) -> None:
    s = LimiterSettings()
    lim = ForceLimiter(s)
    prev = np.zeros(3)
    for k, (f, p) in enumerate(steps):
        pos = np.array(p) * 1e-6 if k % 3 == 0 else np.zeros(3)  # tiny moves, some bad
        out = lim.step(k * DT, np.array(f), pos, ZERO)
        assert np.all(np.isfinite(out))
        assert np.linalg.norm(out) <= s.max_force * (1 + 1e-12)
        # the linear fade (<= 40 N / 50 ms) is slower than the rate limit too
        assert np.linalg.norm(out - prev) <= s.max_rate * DT * (1 + 1e-9) + 1e-12
        prev = out


def test_limiter_clamp_keeps_direction_and_rate_limits() -> None:
    lim = ForceLimiter(LimiterSettings(max_force=40.0, max_rate=2000.0))
    want = np.array([300.0, -400.0, 0.0])
    outs = [lim.step(k * DT, want, ZERO, ZERO).copy() for k in range(40)]
    steps = np.linalg.norm(np.diff(outs, axis=0), axis=1)
    assert np.all(steps <= 2.0 + 1e-12)
    assert lim.rate_limited_ is False and lim.clamped_
    np.testing.assert_allclose(outs[-1], 40.0 * want / np.linalg.norm(want))
    assert np.linalg.norm(outs[0]) == pytest.approx(2.0)  # first step: one period of rate


@pytest.mark.parametrize("fade", ["linear", "exponential"])
def test_limiter_fades_to_zero_within_50ms_of_staleness(fade: str) -> None:
    s = LimiterSettings(fade=fade, stale_timeout=0.01, fade_time=0.05)
    lim = ForceLimiter(s)
    want = np.array([0.0, 30.0, 0.0])
    k = 0
    for k in range(100):  # fresh samples: ramps up to 30 N
        lim.step(k * DT, want, ZERO, ZERO, sample_time=k * DT)
    assert lim.output_[1] == pytest.approx(30.0) and not lim.stale_
    last_sample = k * DT
    detected = None
    mags = []
    for j in range(1, 120):  # the sample stops updating
        t = last_sample + j * DT
        out = lim.step(t, want, ZERO, ZERO, sample_time=last_sample)
        if lim.stale_ and detected is None:
            detected = t
            assert lim.reason_ == "stale" and lim.fault_
        if detected is not None:
            mags.append((t - detected, float(np.linalg.norm(out))))
    assert detected == pytest.approx(last_sample + 0.011)
    assert all(b <= a for (_, a), (_, b) in itertools.pairwise(mags))
    assert all(m == 0.0 for dt, m in mags if dt >= 0.05 - 1e-12)
    assert any(m > 0.0 for dt, m in mags if dt < 0.05 - 1e-12)
    # fresh samples again: recovers after recover_samples and ramps at the rate limit
    t0 = last_sample + 0.2
    outs = [lim.step(t0 + i * DT, want, ZERO, ZERO, sample_time=t0 + i * DT) for i in range(30)]
    assert not lim.fault_ and lim.reason_ == ""
    assert float(np.linalg.norm(outs[3])) == 0.0
    assert float(np.linalg.norm(outs[-1])) > 0.0


def test_limiter_flags_invalid_jumps_and_nan() -> None:
    lim = ForceLimiter()
    want = np.array([10.0, 0.0, 0.0])
    pos = np.array([0.1, 0.2, 0.0])
    for k in range(20):
        lim.step(k * DT, want, pos, ZERO)
    assert not lim.fault_ and not lim.invalid_
    lim.step(20 * DT, want, pos + np.array([0.06, 0.0, 0.0]), ZERO)  # 6 cm in 1 ms
    assert lim.invalid_ and lim.fault_ and lim.reason_ == "jump"
    lim.step(21 * DT, want, pos, ZERO)  # back from the spike: also a jump
    assert lim.reason_ == "jump" and lim.n_faults_ == 1
    lim.step(22 * DT, want, pos + np.array([0.001, 0.0, 0.0]), ZERO)
    assert not lim.invalid_ and lim.fault_  # valid but not yet recovered
    for k in range(23, 30):
        lim.step(k * DT, want, pos, ZERO)
    assert not lim.fault_
    out = lim.step(30 * DT, want, np.array([np.nan, 0.0, 0.0]), ZERO)
    assert lim.reason_ == "nan" and lim.fault_ and np.all(np.isfinite(out))
    out = lim.step(31 * DT, np.array([np.inf, 0.0, 0.0]), pos, ZERO)
    assert np.all(np.isfinite(out)) and np.linalg.norm(out) <= 40.0
    with pytest.raises(ValueError, match="finite"):
        lim.step(math.nan, want, pos, ZERO)
    with pytest.raises(ValueError, match="max_force"):
        LimiterSettings(max_force=0.0)
