"""Minimum-jerk course: the open-loop formula and its feedback (re-planning) form."""

from __future__ import annotations

import numpy as np
import pytest

from services.haptics.minimum_jerk import (
    MinimumJerkTracker,
    minimum_jerk,
    minimum_jerk_acceleration,
    minimum_jerk_distance,
    minimum_jerk_velocity,
)

X0, T0, TF, DT = 0.3, 0.5, 1.5, 1e-3


def run(tracker: MinimumJerkTracker, target, n: int) -> np.ndarray:
    return np.array([tracker.step(DT, target(k)) for k in range(n)])


def test_end_conditions() -> None:
    x, v, a = minimum_jerk(np.array([T0, TF]), X0, T0, TF)
    np.testing.assert_allclose(x, [X0, 0.0], atol=1e-15)
    np.testing.assert_allclose(v, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(a, [0.0, 0.0], atol=1e-15)
    # held outside the course
    x, v, a = minimum_jerk(np.array([T0 - 1.0, TF + 1.0]), X0, T0, TF)
    np.testing.assert_array_equal(x, [X0, 0.0])
    np.testing.assert_array_equal(v, [0.0, 0.0])
    np.testing.assert_array_equal(a, [0.0, 0.0])


def test_against_formula_and_derivatives() -> None:
    t = np.linspace(T0, TF, 2001)
    tau = (t - T0) / (TF - T0)
    x = minimum_jerk_distance(t, X0, T0, TF)
    np.testing.assert_allclose(x, X0 * (1 - 6 * tau**5 + 15 * tau**4 - 10 * tau**3), atol=1e-15)
    v = minimum_jerk_velocity(t, X0, T0, TF)
    a = minimum_jerk_acceleration(t, X0, T0, TF)
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(x, h)[1:-1], v[1:-1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(v, h)[1:-1], a[1:-1], atol=1e-3)
    # the peak speed of a minimum-jerk reach is 1.875 x0 / T at mid-course
    assert np.min(v) == pytest.approx(-1.875 * X0 / (TF - T0), rel=1e-6)
    assert float(minimum_jerk_distance(0.5 * (T0 + TF), X0, T0, TF)) == pytest.approx(X0 / 2)


def test_rejects_empty_course() -> None:
    with pytest.raises(ValueError, match="tf must be after t0"):
        minimum_jerk_distance(0.0, X0, 1.0, 1.0)


def test_feedback_reproduces_open_loop() -> None:
    n = round((TF - T0) / DT)
    t = T0 + DT * np.arange(1, n + 1)
    ref = X0 - minimum_jerk_distance(t, X0, T0, TF)
    ref_v = -minimum_jerk_velocity(t, X0, T0, TF)
    tracker = MinimumJerkTracker().reset(TF - T0)
    q = run(tracker, lambda k: X0, n)
    assert np.max(np.abs(q[:, 0] - ref)) / X0 < 1e-12  # measured ~1e-13
    assert np.max(np.abs(q[:, 1] - ref_v)) / X0 < 1e-9
    # the constant-jerk integration is a first-order approximation, still within 1e-3
    zoh = run(MinimumJerkTracker(method="zoh").reset(TF - T0), lambda k: X0, n)
    assert np.max(np.abs(zoh[:, 0] - ref)) / X0 < 1e-3
    assert tracker.finished and tracker.position_ == X0 and tracker.velocity_ == 0.0


def test_other_gains_are_not_minimum_jerk() -> None:
    n = round((TF - T0) / DT)
    t = T0 + DT * np.arange(1, n + 1)
    ref = X0 - minimum_jerk_distance(t, X0, T0, TF)
    bad = MinimumJerkTracker(gains=(1.0, 1.0, 1.0)).reset(TF - T0)
    q = run(bad, lambda k: X0, n)
    err = np.max(np.abs(q[:, 0] - ref)) / X0
    assert err == pytest.approx(0.77, abs=0.01)
    assert sorted(e.real for e in bad.exponents_) == pytest.approx(
        [(3 - 5**0.5) / 2, 1.0, (3 + 5**0.5) / 2]
    )
    good = MinimumJerkTracker()
    assert sorted(e.real for e in good.exponents_) == [3.0, 4.0, 5.0]


def test_replans_to_moving_target() -> None:
    n = round((TF - T0) / DT)
    tracker = MinimumJerkTracker().reset(TF - T0)

    def target(k: int) -> float:  # drifts away by 5 cm over the course
        return X0 + 0.05 * np.sin(0.5 * np.pi * min(k * DT / (TF - T0), 1.0))

    q = run(tracker, target, n)
    assert tracker.finished
    assert q[-1, 0] == pytest.approx(target(n - 1), abs=1e-12)
    assert q[-1, 1] == 0.0 and q[-1, 2] == 0.0
    # it decelerates into the target instead of slamming onto it: one step before the
    # end it is down from the ~0.45 m/s peak to about the target's own drift speed
    assert abs(q[-2, 1]) < 0.01 * np.max(np.abs(q[:, 1]))
    assert abs(q[-2, 0] - target(n - 2)) < 1e-6
    assert np.all(np.abs(np.diff(q[:, 1])) < 0.01)
    # it went further than the fixed-target course
    assert q[-1, 0] > X0 + 0.04
    # after the end it holds the target
    assert tracker.step(DT, X0 + 0.1) == (X0 + 0.1, 0.0, 0.0)


def test_off_grid_completion_time_lands() -> None:
    tracker = MinimumJerkTracker().reset(0.0105)
    for _ in range(11):
        tracker.step(DT, X0)
    assert tracker.finished and tracker.position_ == X0 and tracker.velocity_ == 0.0


def test_validation() -> None:
    with pytest.raises(ValueError, match="method"):
        MinimumJerkTracker(method="rk4")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="repeated"):
        MinimumJerkTracker(gains=(8.0, 7.0, 3.0))  # (m - 2)^3: a triple exponent
    MinimumJerkTracker(gains=(8.0, 7.0, 3.0), method="zoh")
    with pytest.raises(ValueError, match="completion_time"):
        MinimumJerkTracker().reset(0.0)
    with pytest.raises(ValueError, match="dt"):
        MinimumJerkTracker().step(-1e-3, X0)
