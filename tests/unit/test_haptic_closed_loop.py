"""The assistance in the closed simulated loop: virtual arm + robot + controller + limiter.

No threads: each tick the robot is stepped, the controller asked, the force commanded,
as the control loop does. Seeds are fixed; the figures in the comments are what these
seeds give.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.haptics.arm import SubjectState
from services.haptics.controller import AssistanceController, ControllerSettings
from services.haptics.devices.simulated import SimulatedRobot
from services.haptics.loop import context_of
from services.haptics.safety import LimiterSettings

RATE = 1000


def run(
    impairment: float,
    *,
    assist: bool = True,
    seconds: float = 30.0,
    seed: int = 2,
    settings: ControllerSettings | None = None,
    recover_at_s: float | None = None,
    inject: tuple[float, str] | None = None,
) -> tuple[np.ndarray, np.ndarray, AssistanceController]:
    """Forces (N, per tick), the largest stiffness per tick, and the controller."""
    dev = SimulatedRobot(seed=seed, subject=SubjectState(impairment=impairment))
    dev.start(start_ns=0)
    ctl = AssistanceController(settings)
    if not assist:
        ctl.set_mode("adaptive", False)
    n = round(seconds * RATE)
    force, stiff = np.zeros((n, 3)), np.zeros(n)
    for k in range(n):
        if recover_at_s is not None and k == round(recover_at_s * RATE):
            dev.arm.set_subject(SubjectState(impairment=0.0))
        if inject is not None and k == round(inject[0] * RATE):
            dev.inject(inject[1], duration_s=0.2)  # type: ignore[arg-type]
        row = dev.tick(k)
        f = ctl.step(k / RATE, row, context_of(dev))
        dev.command(f)
        force[k] = f
        stiff[k] = max(a.stiffness_ for a in ctl.adaptives_.values())
    return force, stiff, ctl


@pytest.fixture(scope="module")
def strong():
    return run(0.0)


@pytest.fixture(scope="module")
def weak():
    return run(0.8)


@pytest.fixture(scope="module")
def weak_alone():
    return run(0.8, assist=False)


def _transports(ctl: AssistanceController, after_s: float = 8.0) -> list:
    return [m for m in ctl.movement_log_ if m.kind == "transport" and m.t_start > after_s]


def test_strong_subject_gets_almost_no_assistance(strong, weak):  # type: ignore[no-untyped-def]
    """Mean assistance: strong ~0.35 N, weak ~2.6 N."""
    f_strong = np.linalg.norm(strong[0], axis=1).mean()
    f_weak = np.linalg.norm(weak[0], axis=1).mean()
    assert f_strong < 0.6
    assert f_weak > 4 * f_strong
    assert all(m.success for m in strong[2].movement_log_ if m.t_start > 8.0)


def test_weak_subject_assisted_reaches_the_basket_by_tf(weak, weak_alone):  # type: ignore[no-untyped-def]
    """Assisted, every transport of the weak subject arrives within its completion time;
    alone, the same subject is slower and mostly late."""
    moves = _transports(weak[2])
    assert len(moves) >= 3 and all(m.success for m in moves)
    assert all(m.duration <= m.completion_time for m in moves)
    alone = [m for m in _transports(weak_alone[2]) if m.success]
    assert alone, "unassisted, the weak subject still places balls, slowly"
    assert np.mean([m.duration for m in alone]) > 1.15 * np.mean([m.duration for m in moves])
    assert np.mean([m.duration > m.completion_time for m in alone]) >= 0.5


def test_stiffness_decays_when_the_subject_recovers():
    """Impaired for 30 s (stiffness builds up), then unimpaired: it fades (~198 -> ~46 N/m)."""
    _, stiff, _ = run(0.85, seconds=60.0, recover_at_s=30.0)
    at_switch = stiff[30 * RATE - 1]
    assert at_switch > 50.0
    assert stiff[-1] < 0.4 * at_switch


def test_force_never_exceeds_the_clamp():
    """A 5 N clamp holds for a weak subject who would get more."""
    s = ControllerSettings(limiter=LimiterSettings(max_force=5.0))
    force, _, _ = run(0.9, seconds=15.0, settings=s)
    mag = np.linalg.norm(force, axis=1)
    assert mag.max() <= 5.0 + 1e-9
    assert mag.max() > 4.0  # the clamp was reached, not just respected


@pytest.mark.parametrize("kind", ["frozen", "nan"])
def test_bad_robot_stream_fades_the_force_to_zero_within_50_ms(kind):  # type: ignore[no-untyped-def]
    """A frozen or NaN stream: the force is exactly 0 by 50 ms after detection."""
    t_bad = 12.0
    force, _, ctl = run(0.85, seconds=t_bad + 0.3, inject=(t_bad, kind))
    k0 = round(t_bad * RATE)
    mag = np.linalg.norm(force, axis=1)
    assert mag[k0 - 200 : k0].max() > 0.5  # the weak subject was being assisted
    # detection: at once for NaN/jump, after the 10 ms stale timeout for a frozen stream
    detect = 11 if kind == "frozen" else 1
    assert np.all(mag[k0 + detect + 50 : k0 + 200] == 0.0)
    assert np.all(np.isfinite(force))
    assert ctl.limiter.n_faults_ >= 1


def test_position_jump_cuts_the_force_at_once():
    """A 5 cm jump in one tick is a fault: the force starts fading that very tick. The
    stream goes on smoothly from the new place (a re-homed robot), so after 5 good samples
    the force ramps back at the rate limit instead of staying off."""
    t_bad = 12.0
    force, _, ctl = run(0.85, seconds=t_bad + 0.3, inject=(t_bad, "jump"))
    k0 = round(t_bad * RATE)
    mag = np.linalg.norm(force, axis=1)
    assert mag[k0 - 1] > 0.5
    assert np.all(np.diff(mag[k0 : k0 + 5]) < 0)  # fading while the fault lasts
    assert ctl.limiter.n_faults_ >= 1
    assert mag[k0 + 100 : k0 + 200].max() > 0  # back after the recovery samples
