"""Movement intention: the Kalman filter against references, the target posterior, how
early it picks the basket on the virtual arm, and the assistance that follows it.

Seeds are fixed; the figures in the docstrings are what these seeds give.
"""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np
import pytest
import scipy.linalg

from common import messages as m
from common.ball_game import TaskGeometry
from services.haptics.arm import SubjectState, VirtualArm
from services.haptics.controller import AssistanceController, ControllerSettings, TaskContext
from services.haptics.intention import IntentionFilter, IntentionSettings
from tests.bench.intention import run_group, summarise

G = 9.81
RATE = 1000.0
BASKETS = TaskGeometry().baskets


def _one_axis(s: IntentionSettings, dt: float, load: float) -> tuple[np.ndarray, ...]:
    """A, Q, H, R of one axis, written out from the module docstring."""
    q = s.jerk_psd
    a = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    qm = q * np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    h = np.array([[1.0, 0.0, 0.0], [0.0, s.damping, s.mass_kg + load]])
    r = np.diag([s.position_sd_m**2, s.force_sd_n**2])
    return a, qm, h, r


def _sensor_run(
    seconds: float = 0.7, seed: int = 4, irregular: bool = True
) -> list[tuple[float, list, list, list]]:
    """An impaired transport with a known assistance force, sampled at 1 kHz; irregular:
    with gaps (a dropped sample, a 2 ms tick), NaN positions for 30 ms and a NaN force."""
    rng = np.random.default_rng(seed)
    arm = VirtualArm(subject=SubjectState(impairment=0.5), rng=rng, position=(0.05, 0.2, 0.03))
    row = np.zeros(10)
    out = []
    t = 0.0
    for i in range(round(seconds * RATE)):
        assist = [float(v) for v in rng.normal(0.0, 2.0, 3)]
        dt = 0.002 if irregular and i % 97 == 0 else 0.001
        arm.step(dt, BASKETS[1], assist, holding=True, load_kg=0.2)
        t = (i + 1) / RATE if not irregular else t + dt
        if irregular and i % 211 == 5:
            continue  # a sample that never arrived
        arm.measure(row)
        pos, force = row[0:3].tolist(), row[6:9].tolist()
        if irregular and 300 <= i < 330:
            pos = [math.nan] * 3
        if irregular and i == 450:
            force = [math.nan] * 3
        out.append((t, pos, force, assist))
    return out


@pytest.mark.parametrize("irregular", [True, False])
def test_kalman_matches_filterpy_on_the_same_samples(irregular: bool) -> None:
    """Every state, every sample, equals filterpy's KalmanFilter (9 states, the joint
    6-measurement update in Joseph form) to 1e-9 relative: with gaps, NaNs and uneven
    steps, and at a regular 1 kHz, where the filter switches to its steady-state gains."""
    kalman = pytest.importorskip("filterpy.kalman")
    s = IntentionSettings()
    load = 0.2
    samples = _sensor_run(irregular=irregular)
    steady = 0
    mine = IntentionFilter(s)
    ref = kalman.KalmanFilter(dim_x=9, dim_z=6)
    eye3 = np.eye(3)
    t_prev = None
    worst = 0.0
    for t, pos, force, assist in samples:
        mine.update(t, pos, force, assist=assist, load_kg=load)
        steady += mine._steady is not None
        got = np.array([mine.position_, mine.velocity_, mine.acceleration_]).T.ravel()
        if t_prev is None:  # both start at the first position, at rest
            ref.x = np.array([[pos[0], 0, 0, pos[1], 0, 0, pos[2], 0, 0]], dtype=float).T
            p0 = np.diag([s.position_sd_m**2, s.velocity_sd0**2, s.acceleration_sd0**2])
            ref.P = np.kron(eye3, p0)
        else:
            a, qm, h, r = _one_axis(s, t - t_prev, load)
            ref.predict(F=np.kron(eye3, a), Q=np.kron(eye3, qm))
            zf = [force[0] + assist[0], force[1] + assist[1], force[2] + assist[2] - load * G]
            rows, z = [], []
            if all(math.isfinite(v) for v in pos):
                rows += [np.kron(eye3[j], h[0]) for j in range(3)]
                z += pos
            if all(math.isfinite(v) for v in zf):
                rows += [np.kron(eye3[j], h[1]) for j in range(3)]
                z += zf
            n_pos = 3 if all(math.isfinite(v) for v in pos) else 0
            rr = np.diag([r[0, 0]] * n_pos + [r[1, 1]] * (len(z) - n_pos))
            ref.update(np.array(z, dtype=float).reshape(-1, 1), R=rr, H=np.array(rows))
        t_prev = t
        want = ref.x.ravel()
        scale = np.maximum(np.abs(want), np.array([1e-3, 1e-2, 1e-1] * 3))
        worst = max(worst, float(np.max(np.abs(got - want) / scale)))
        np.testing.assert_allclose(np.array(mine.covariance_), ref.P[0:3, 0:3], rtol=1e-8)
    assert worst < 1e-9, worst
    assert (steady > 300) is not irregular  # the steady-state path was taken (or not)
    assert np.ptp([p for _, p, _, _ in samples if math.isfinite(p[0])], axis=0)[0] > 0.03  # moved


def test_covariance_converges_to_the_riccati_solution() -> None:
    """At a fixed 1 kHz the posterior covariance is the one of the steady-state gain:
    scipy's discrete algebraic Riccati solution, to 1e-9 relative."""
    s = IntentionSettings()
    f = IntentionFilter(s)
    for i in range(5000):
        f.update(i / RATE, (0.0, 0.2, 0.03), (0.1, 0.0, 0.0), load_kg=0.0)
    a, qm, h, r = _one_axis(s, 1.0 / RATE, 0.0)
    prior = scipy.linalg.solve_discrete_are(a.T, h.T, qm, r)
    post = prior - prior @ h.T @ np.linalg.solve(h @ prior @ h.T + r, h @ prior)
    np.testing.assert_allclose(np.array(f.covariance_), post, rtol=1e-9, atol=1e-20)


def test_a_still_hand_keeps_the_prior_and_a_push_shows_before_the_motion() -> None:
    """At rest nothing is decided (the posterior stays near uniform); a step of force
    toward a basket shows in the filtered acceleration within 5 ms, before the hand
    has moved a millimetre."""
    f = IntentionFilter()
    f.set_targets(BASKETS)
    rng = np.random.default_rng(0)
    for i in range(1000):
        pos = np.array([0.0, 0.2, 0.03]) + rng.normal(0.0, 2e-5, 3)
        it = f.update(i / RATE, pos, rng.normal(0.0, 0.1, 3))
    assert not it.decided
    assert max(abs(p - 1 / 3) for p in it.probabilities) < 0.02
    for i in range(1000, 1005):  # 5 N toward the right basket, the hand not yet moved
        it = f.update(i / RATE, (0.0, 0.2, 0.03), (5.0, 0.0, 0.0))
    assert f.acceleration_[0] > 0.5  # m/s²: 5 N on 3 kg is 1.7
    assert it.direction[0] > 0.9


def test_a_movement_toward_no_candidate_decides_nothing() -> None:
    """Straight ahead (+y) from between the baskets: "none of them" wins, nothing is
    decided; the same movement toward the right basket decides it."""
    for heading, decided in (((0.0, 1.0, 0.0), False), ((1.0, 0.0, 0.0), True)):
        f = IntentionFilter()
        f.set_targets(BASKETS)
        p = np.array([0.0, 0.1, 0.15])
        v = 0.3 * np.array(heading)
        for i in range(300):
            p = p + v / RATE
            it = f.update(i / RATE, p, 4.0 * v)  # constant velocity: F = B v
        assert it.decided is decided
        if decided:
            assert it.target == 1 and it.probability > 0.99
        else:
            assert it.probability < 0.2


def test_a_push_against_the_assistance_shows_though_the_hand_stays() -> None:
    """The hand pushes 8 N toward the right basket while the robot pushes it 8 N toward
    the left one: the hand does not move, and the evidence, scored on what the patient
    drives (the assistance's acceleration taken out), decides the right basket within
    0.2 s. Scored on the net motion (before) a stalled hand showed nothing, so an
    assistance that had turned to a basket was never overturned by the patient."""
    f = IntentionFilter()
    f.set_targets(BASKETS)
    rng = np.random.default_rng(1)
    p = np.array([0.0, 0.10, 0.15])
    it = None
    for i in range(200):
        force = np.array([8.0, 0.0, 0.2 * G]) + rng.normal(0.0, 0.1, 3)  # holding the ball
        it = f.update(i / RATE, p + rng.normal(0.0, 2e-5, 3), force,
                      assist=(-8.0, 0.0, 0.0), load_kg=0.2)  # fmt: skip
    assert it is not None and it.decided and it.target == 1, it
    assert abs(f.velocity_[0]) < 0.01 and abs(f.acceleration_[0]) < 0.2  # the hand is still
    assert it.direction[0] > 0.9  # the patient's direction, not the net motion's (none)


def test_an_outage_after_a_short_push_decides_nothing() -> None:
    """A 60 ms push toward the left basket (not decided), then neither position nor force
    for 0.45 s: the state is extrapolated, but no evidence comes from it, so nothing is
    decided and the probability only fades. Past ``max_gap_s`` (0.5 s) since the last
    measurement the filter starts again at the next sample: state and evidence. (Before,
    the extrapolated motion alone decided the left basket within 0.1 s.)"""
    f = IntentionFilter()
    f.set_targets(BASKETS)
    p = [0.0, 0.1, 0.15]
    v = 0.0
    for i in range(60):
        v += -1.0 / RATE  # -1 m/s² toward the left basket
        p[0] += v / RATE
        it = f.update(i / RATE, p, (-3.0 + 4.0 * v, 0.0, 0.0))
    p_before = it.probability
    assert it.target == 0 and not it.decided and p_before > 0.5
    nan = [math.nan] * 3
    for i in range(60, 510):
        it = f.update(i / RATE, nan, nan)
        assert not it.decided and it.probability <= p_before
    assert f.velocity_[0] < -0.4  # extrapolated all along
    for i in range(510, 560):  # still nothing at 0.5 s and after
        it = f.update(i / RATE, nan, nan)
    it = f.update(0.6, (0.0, 0.1, 0.15), (0.0, 0.0, 0.0))  # 0.54 s since the last one
    assert f.position_ == (0.0, 0.1, 0.15) and f.velocity_ == (0.0, 0.0, 0.0)
    assert it.probabilities == pytest.approx((1 / 3, 1 / 3))


def test_the_span_bounds_what_a_change_of_mind_must_make_up() -> None:
    """After 1 s heading left, the hand turns right: with the span (``C = 8``) the right
    basket is decided within 0.15 s of the turn; unbounded (the filter before), the
    evidence of the long first choice keeps it undecided for over 0.4 s."""

    def turn(span: float) -> float:
        f = IntentionFilter(IntentionSettings(evidence_span=span))
        f.set_targets(BASKETS)
        p = np.array([0.0, 0.1, 0.15])
        for i in range(2000):
            heading = -1.0 if i < 1000 else 1.0
            v = np.array([0.15 * heading, 0.0, 0.0])
            p = p + v / RATE
            it = f.update(i / RATE, p, 4.0 * v)
            if i >= 1000 and it.decided and it.target == 1:
                return (i - 1000) / RATE
        return math.inf

    assert turn(8.0) < 0.15
    assert turn(math.inf) > 0.4


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        IntentionSettings(threshold=0.0)
    with pytest.raises(ValueError):
        IntentionSettings(jerk_psd=-1.0)
    with pytest.raises(ValueError):
        IntentionFilter().set_targets([(0.0, math.nan, 0.0)])
    with pytest.raises(ValueError):
        IntentionSettings(evidence_span=0.0)
    with pytest.raises(ValueError):
        ControllerSettings(intention_release=0.9)  # not below the filter's threshold


def test_the_filter_models_the_robot_it_is_built_for() -> None:
    """The defaults are the simulated robot's (``ArmSettings``), and the service builds
    the filter from the device's own arm and the task's place radius."""
    from services.haptics.arm import ArmSettings
    from services.haptics.devices.simulated import SimulatedRobot
    from services.haptics.service import _for_robot

    arm = ArmSettings()
    s = IntentionSettings()
    assert (s.mass_kg, s.damping) == (arm.robot_mass_kg, arm.robot_damping)
    assert ControllerSettings().place_radius_m == TaskGeometry().basket_radius
    dev = SimulatedRobot(rate=RATE, settings=ArmSettings(robot_mass_kg=5.0, robot_damping=7.0))
    built = _for_robot(ControllerSettings(), dev)
    assert built.intention is not None
    assert (built.intention.mass_kg, built.intention.damping) == (5.0, 7.0)
    assert built.place_radius_m == dev.task.geometry.basket_radius


# -- on the virtual arm: how early, how right (the bench's harness, fewer reaches) ------


@pytest.mark.parametrize(
    ("group", "subjects", "reaches", "floor_ms", "share"),
    [
        ("healthy", 4, 5, 300.0, 0.95),
        ("chronic", 3, 5, 400.0, 0.9),
        ("severe", 2, 3, 600.0, 0.9),
    ],
)
def test_the_basket_is_picked_well_before_the_hand_arrives(
    group: str, subjects: int, reaches: int, floor_ms: float, share: float
) -> None:
    """The game's transport on the virtual arm (tests/bench/intention.py, seed 0; these
    reaches are the first of the bench's): never a wrong basket, right at arrival every
    time, and settled on it at least ``floor_ms`` before arrival in ``share`` of the
    reaches. The bench's 200 reaches a group: median lead 480 ms healthy (shortest
    352), 773 ms chronic (378; 99.5 % >= 400 ms), 1329 ms severe (658)."""
    s = summarise(run_group(group, "baskets", subjects=subjects, reaches=reaches, seed=0), floor_ms)
    assert s["arrived"] == s["reaches"] == subjects * reaches
    assert s["right_at_arrival"] == 1.0 and s["ever_wrong"] == 0.0
    assert s["share_lead_at_least"] >= share, s


# -- the assistance follows the intention -----------------------------------------------


def _transport_to_the_other_basket(follow: bool, impairment: float = 0.5, seconds: float = 3.0):
    """The task says the left basket; the subject carries the ball to the right one."""
    rng = np.random.default_rng(3)
    g = TaskGeometry()
    start = (0.05, g.y_catch, g.ball_radius)
    arm = VirtualArm(subject=SubjectState(impairment=impairment), rng=rng, position=start)
    ctl = AssistanceController(ControllerSettings(follow_intention=follow))
    scripted, intended = BASKETS
    ctx = TaskContext(
        target=scripted, phase="carrying", line=(start, scripted), candidates=BASKETS,
        load_kg=g.ball_mass_kg,
    )  # fmt: skip
    row = np.zeros(10)
    force = np.zeros(3)
    log = []
    for k in range(round(seconds * RATE)):
        arm.step(1.0 / RATE, intended, force, holding=True, load_kg=g.ball_mass_kg)
        arm.measure(row)
        force = ctl.step((k + 1) / RATE, row, ctx).copy()
        it = ctl.intent_
        log.append((force, row[0:3].copy(), it.decided and it.target == 1))
    ctl.step(seconds + 1.0 / RATE, row, TaskContext(target=g.home, phase="wait"))  # ends it
    return log, ctl


def _cos(f: np.ndarray, p: np.ndarray, goal: tuple[float, float, float]) -> float:
    u = np.asarray(goal) - p
    return float(f @ u / (np.linalg.norm(f) * np.linalg.norm(u)))


@pytest.mark.parametrize("follow", [True, False])
def test_assistance_aims_at_the_intended_basket_once_decided(follow: bool) -> None:
    """The task says the left basket, the subject (impairment 0.5) heads right. Before
    the filter decides (~0.52 s), the assistance pushes toward the scripted (left)
    basket; from 30 ms after it has decided on the right one (the limiter's rate limit
    turning the force), toward the right one, and the hand gets there (1.0 s).
    ``follow_intention=False``, as before: toward the scripted basket throughout, up to
    ~39 N, and the hand never reaches the basket the subject is making for (it is dragged
    to within the place radius of the scripted one)."""
    log, ctl = _transport_to_the_other_basket(follow)
    scripted, intended = BASKETS
    k_dec = next(k for k, (_, _, d) in enumerate(log) if d)
    before = [(f, p) for f, p, _ in log[:k_dec] if np.linalg.norm(f) > 0.1]
    after = [(f, p) for f, p, _ in log[k_dec + 30 :] if np.linalg.norm(f) > 0.1]
    assert len(before) > 100 and len(after) > 20
    assert all(_cos(f, p, scripted) > 0.99 for f, p in before)
    assert all(_cos(f, p, intended if follow else scripted) > 0.99 for f, p in after)
    (mv,) = [mv for mv in ctl.movement_log_ if mv.kind == "transport"]
    assert mv.scripted == 0 and mv.followed is follow and mv.success is follow
    if follow:
        assert (mv.reached, mv.intent_target, mv.intent_correct) == (1, 1, True)
        assert mv.intent_lead_s > 0.3
    else:
        assert max(np.linalg.norm(f) for f, _ in after) > 20.0
        # dragged to within the place radius of the scripted basket, not to the intended
        assert mv.reached == 0 and mv.intent_target == 1 and mv.intent_correct is False


def _change_of_mind(
    follow: bool,
    scripted: int,
    first: int,
    final: int,
    *,
    impairment: float = 0.3,
    t_switch: float = 0.6,
    seconds: float = 8.0,
    stiffness: float = 0.0,
) -> tuple[list[tuple[float, np.ndarray, np.ndarray, float, int]], AssistanceController]:
    """The task says ``scripted``; the subject heads for ``first``, then from
    ``t_switch`` (its reaction time later) for ``final``; the transport's stiffness
    starts at ``stiffness`` (carried over from earlier trials). Until the transport
    ends, or the task's 8 s carry timeout: (t, force, position, stiffness, decided)."""
    rng = np.random.default_rng(3)
    g = TaskGeometry()
    start = (0.0, g.y_catch, g.ball_radius)
    arm = VirtualArm(subject=SubjectState(impairment=impairment), rng=rng, position=start)
    ctl = AssistanceController(ControllerSettings(follow_intention=follow))
    ctl.adaptives_["transport"].stiffness_ = stiffness
    ctx = TaskContext(
        target=BASKETS[scripted], phase="carrying", line=(start, BASKETS[scripted]),
        candidates=BASKETS, load_kg=g.ball_mass_kg,
    )  # fmt: skip
    row = np.zeros(10)
    force = np.zeros(3)
    log = []
    for k in range(round(seconds * RATE)):
        goal = BASKETS[first] if k < t_switch * RATE else BASKETS[final]
        arm.step(1.0 / RATE, goal, force, holding=True, load_kg=g.ball_mass_kg)
        arm.measure(row)
        t = (k + 1) / RATE
        force = ctl.step(t, row, ctx).copy()
        it = ctl.intent_
        log.append((t, force, row[0:3].copy(), ctl.adaptive.stiffness_,
                    it.target if it.decided else -1))  # fmt: skip
        if ctl.movement_log_:
            break
    return log, ctl


@pytest.mark.parametrize(
    ("scripted", "first", "final"),
    [(1, 0, 1), (0, 0, 1), (0, 1, 0), (1, 1, 0)],
    ids=[
        "right: left-then-right",
        "left: left-then-right",
        "left: right-then-left",
        "right: right-then-left",
    ],
)
def test_a_change_of_mind_after_a_decision_is_followed(
    scripted: int, first: int, final: int
) -> None:
    """A subject (impairment 0.3) heads for one basket 0.6 s, long enough for the filter
    to decide it (~0.39 s), then for the other. The assistance follows it there: it
    arrives within 0.2 s of the same subject going there with the assistance aimed at
    that basket from the start (``follow_intention=False``, the scripted basket the
    final one: 1.9 s), the force ends pointing at the final basket, and from 50 ms after
    the filter has decided the final basket it never pushes away from it by more than
    1 N (the limiter's rate limit turning the force). The stiffness grown against the
    abandoned aim is dropped at each turn (two turns at most: to the first basket and
    back, no chatter). Before: scored on the net motion, the assistance's own push kept
    confirming the first basket, and the aim was never put back: 25 N against the
    subject's 25 N until the carry timeout, the stiffness wound up to 450 N/m."""
    log, ctl = _change_of_mind(True, scripted, first, final)
    ref, _ = _change_of_mind(False, final, first, final)
    t_ref = ref[-1][0]
    assert t_ref < 2.5
    (mv,) = ctl.movement_log_
    assert mv.success and mv.reached == final and mv.intent_target == final
    assert mv.intent_correct is True and 1 <= mv.turns <= 2
    t_end = log[-1][0]
    assert t_end <= t_ref + 0.2, (t_end, t_ref)
    goal = np.asarray(BASKETS[final])
    t_dec = next(t for t, *_, d in log if t > 0.6 and d == final)
    assert t_dec < 1.2  # the subject turns at 0.84 s (0.6 s + its reaction time)
    against = [-f @ (goal - p) / np.linalg.norm(goal - p) for t, f, p, _, _ in log
               if t > t_dec + 0.05]  # fmt: skip
    assert max(against) < 1.0
    last = [(f, p) for _, f, p, _, _ in log[-100:] if np.linalg.norm(f) > 0.1]
    assert len(last) > 20 and all(_cos(f, p, BASKETS[final]) > 0.95 for f, p in last)
    assert max(k for _, _, _, k, _ in log) < 50.0  # no wind-up: against the 450 before


def test_a_turn_drops_the_stiffness_grown_against_the_abandoned_aim() -> None:
    """A severe subject (impairment 0.8, bowed paths) heads for the scripted basket, the
    filter decides it, then turns to the other. Its new heading starts far off (the bow)
    and the filter decides nothing for ~0.6 s: without a decision the assistance aims at
    the scripted basket, the hand lags it and the stiffness grows (60 N/m carried over
    from earlier trials, past 100 N/m). When the filter decides the other basket, the
    assistance turns to it and the stiffness is back at the 60 N/m it started with; the
    hand gets there."""
    log, ctl = _change_of_mind(True, 0, 0, 1, impairment=0.8, t_switch=1.2, stiffness=60.0)
    i_dec = next(i for i, (t, *_, d) in enumerate(log) if t > 1.2 and d == 1)
    assert max(k for _, _, _, k, _ in log[:i_dec]) > 100.0
    assert log[i_dec][3] <= 60.0 + 1e-9
    (mv,) = ctl.movement_log_
    assert mv.success and mv.reached == 1 and mv.turns == 1
    last = [(f, p) for _, f, p, _, _ in log[-100:] if np.linalg.norm(f) > 0.1]
    assert len(last) > 20 and all(_cos(f, p, BASKETS[1]) > 0.95 for f, p in last)


def test_a_reference_started_on_the_way_starts_at_the_hands_speed() -> None:
    """``start_trial(..., hand_vel)``: the reference starts at the hand's speed toward the
    target, so a hand going on at that speed neither lags nor leads it at first (a
    reference from rest falls behind the same hand at once); ``cap_stiffness`` only
    lowers the stiffness."""
    from services.haptics.assistance import AdaptiveAssistance

    a = AdaptiveAssistance()
    start, target = np.array([0.0, 0.2, 0.15]), np.array([0.3, 0.2, 0.15])
    v = np.array([0.1, 0.0, 0.0])
    a.start_trial(0.0, start, target, hand_vel=v)
    for k in range(1, 21):
        a.step(k / RATE, start + v * k / RATE, v)
    assert abs(a.lag_) < 1e-4
    b = AdaptiveAssistance()
    b.start_trial(0.0, start, target)
    for k in range(1, 21):
        b.step(k / RATE, start + v * k / RATE, v)
    assert b.lag_ < -1e-3  # ahead of a reference from rest
    a.stiffness_ = 80.0
    a.cap_stiffness(100.0)
    assert a.stiffness_ == 80.0
    a.cap_stiffness(30.0)
    assert a.stiffness_ == 30.0
    with pytest.raises(ValueError):
        a.cap_stiffness(math.nan)


def test_assistance_not_following_a_change_of_mind_fights_it() -> None:
    """The same subject, scripted basket its first choice, ``follow_intention=False``:
    the assistance holds the scripted basket against the subject, 40 N (the clamp) and a
    stiffness of ~450 N/m, and the transport ends at the task's carry timeout. (What
    following avoids, and what it did before whenever the decision had been right.)"""
    log, ctl = _change_of_mind(False, 0, 0, 1)
    assert not ctl.movement_log_ and log[-1][0] == 8.0
    assert max(np.linalg.norm(f) for _, f, _, _, _ in log) > 39.0
    assert log[-1][3] > 400.0


def test_a_place_off_the_reach_radius_still_matches_the_transport() -> None:
    """The subject lets the ball go 4 cm from the basket (counted placed by the task, at
    6 cm; not reached by the controller's 2 cm): the target changes there, and the
    transport counts that basket as reached, with the decision and its lead, so the
    trial gets its intention fields (before: reached -1, correct None, lead NaN)."""
    rng = np.random.default_rng(5)
    g = TaskGeometry()
    start = (0.05, g.y_catch, g.ball_radius)
    arm = VirtualArm(subject=SubjectState(impairment=0.2), rng=rng, position=start)
    ctl = AssistanceController(ControllerSettings(modes=()))
    basket = BASKETS[1]
    carry = TaskContext(target=basket, phase="carrying", line=(start, basket),
                        candidates=BASKETS, load_kg=g.ball_mass_kg)  # fmt: skip
    short = (basket[0] - 0.04, basket[1], basket[2])
    row = np.zeros(10)
    k = 0
    t_arrived = math.inf
    while k < 4000 and k / RATE < t_arrived + 0.1:
        arm.step(1.0 / RATE, short, holding=True, load_kg=g.ball_mass_kg)
        arm.measure(row)
        k += 1
        ctl.step(k / RATE, row, carry)
        if arm.arrived and math.isinf(t_arrived):
            t_arrived = k / RATE
    assert not ctl.movement_log_  # not within the reach radius
    d = math.dist(row[0:3].tolist(), basket)
    assert 0.02 < d < g.basket_radius
    ctl.step((k + 1) / RATE, row, TaskContext(target=g.home, phase="wait"))  # the place
    (mv,) = ctl.movement_log_
    assert mv.kind == "transport" and not mv.success  # the success stays the reach radius
    assert (mv.reached, mv.intent_target, mv.intent_correct) == (1, 1, True)
    assert mv.intent_lead_s > 0.3 and mv.intent_probability > 0.9


def test_the_controller_goes_on_from_the_force_actually_sent() -> None:
    """After :meth:`AssistanceController.commanded` (a zero sent instead of the force
    returned), the filter takes the zero as the assistance over the next sample and the
    limiter ramps back from zero at its rate limit (2 N a tick), instead of going on
    from a force never applied (and jumping back to it at once)."""
    ctl = AssistanceController(ControllerSettings(modes=("catching",)))
    assert ctl.intention is not None
    seen: list[list[float]] = []
    update = ctl.intention.update

    def spy(t, position, force, *, assist=(0.0, 0.0, 0.0), load_kg=0.0):  # type: ignore[no-untyped-def]
        seen.append([float(v) for v in assist])
        return update(t, position, force, assist=assist, load_kg=load_kg)

    ctl.intention.update = spy  # type: ignore[method-assign]
    catch = (0.1, 0.2, 0.03)
    rng = np.random.default_rng(0)

    def row() -> np.ndarray:  # the hand at rest 10 cm from the catch point, sensor noise
        r = np.zeros(10)
        r[0:3] = (0.0, 0.2, 0.03)
        r[0:9] += rng.normal(0.0, 1e-5, 9)
        return r

    far, near = (0.1, 0.6, 0.03), (0.1, 0.21, 0.03)
    ctl.step(0.0, row(), TaskContext(target=catch, ball=far, phase="rolling"))
    for k in range(1, 40):  # the ball arrives: the catching force grows to ~30 N
        f = ctl.step(k / RATE, row(), TaskContext(target=catch, ball=near, phase="rolling"))
    assert np.linalg.norm(f) > 25.0 and np.linalg.norm(seen[-1]) > 25.0
    ctl.commanded(np.zeros(3))  # the shell sent a zero instead
    f = ctl.step(40 / RATE, row(), TaskContext(target=catch, ball=near, phase="rolling"))
    assert seen[-1] == [0.0, 0.0, 0.0]
    assert np.linalg.norm(f) <= 2.0 + 1e-9  # ramps from the zero sent
    f = ctl.step(41 / RATE, row(), TaskContext(target=catch, ball=near, phase="rolling"))
    assert np.linalg.norm(seen[-1]) <= 2.0 + 1e-9 and np.linalg.norm(f) <= 4.0 + 1e-9


def test_a_failed_tick_is_answered_with_zero_and_the_controller_told() -> None:
    """The control loop: a tick that throws is answered with a zero force, counted, and
    the controller is told the zero it sent (:meth:`AssistanceController.commanded`)."""
    from services.haptics.devices.simulated import SimulatedRobot
    from services.haptics.loop import ControlLoop

    class Flaky(SimulatedRobot):
        def tick(self, k: int) -> np.ndarray:
            if k == 30:
                raise RuntimeError("a bad tick")
            return super().tick(k)

    class Told(AssistanceController):
        def __init__(self) -> None:
            super().__init__()
            self.steps = 0
            self.told: list[tuple[int, list[float]]] = []

        def step(self, t: float, row: np.ndarray, ctx: TaskContext) -> np.ndarray:
            self.steps += 1
            return super().step(t, row, ctx)

        def commanded(self, force: np.ndarray) -> None:
            self.told.append((self.steps, [float(v) for v in force]))
            super().commanded(force)

    dev = Flaky(rate=RATE, seed=2)
    ctl = Told()
    loop = ControlLoop(dev, ctl, chunk_n=20)
    loop.start()
    deadline = time.monotonic() + 5.0
    while loop.ticks < 60 and time.monotonic() < deadline:
        time.sleep(0.005)
    loop.stop()
    assert loop.errors == 1
    assert ctl.told == [(30, [0.0, 0.0, 0.0])]  # after the 30 good ticks 0..29


def test_trial_intention_fields_decode_from_old_recordings() -> None:
    """A TrialParameters / AssistanceState payload written before the intention fields
    decodes with the defaults; a new payload still decodes for an old reader."""

    class OldTrial(msgspec.Struct, array_like=True, kw_only=True, tag="TrialParameters"):
        seq: int = 0
        t_ns: int = 0
        trial: int
        period: int
        t_start_ns: int
        t_end_ns: int
        success: bool
        names: list[str]
        values: list[float]

    old = msgspec.msgpack.encode(
        OldTrial(trial=3, period=1, t_start_ns=1, t_end_ns=2, success=True, names=[], values=[])
    )
    tp = m.decode(old, m.TrialParameters)
    assert tp.intent_target == -1 and math.isnan(tp.intent_lead_ms) and tp.intent_correct is None
    new = m.TrialParameters(
        trial=3, period=1, t_start_ns=1, t_end_ns=2, success=True, names=[], values=[],
        intent_target=1, intent_probability=0.97, intent_lead_ms=420.0, intent_reached=1,
        intent_correct=True,
    )  # fmt: skip
    assert m.decode(m.encode(new)) == new
    assert msgspec.msgpack.decode(m.encode(new), type=OldTrial).trial == 3
    st = m.AssistanceState(stiffness=1.0, completion_time=2.0, force=0.0, force_max=40.0)
    assert st.intent_target == -1 and math.isnan(st.intent_probability)


def test_the_filter_is_pure() -> None:
    """The intention core imports the standard library only (it runs in the 1 kHz
    control thread, and filterpy is a test-only reference)."""
    import ast
    import inspect

    import services.haptics.intention as mod

    tree = ast.parse(inspect.getsource(mod))
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert {x.split(".")[0] for x in names} <= {"__future__", "math", "collections", "dataclasses",
                                                "typing"}  # fmt: skip
