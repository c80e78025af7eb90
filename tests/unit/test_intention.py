"""Movement intention: the Kalman filter against references, the target posterior, how
early it picks the basket on the virtual arm, and the assistance that follows it.

Seeds are fixed; the figures in the docstrings are what these seeds give.
"""

from __future__ import annotations

import math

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


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        IntentionSettings(threshold=0.0)
    with pytest.raises(ValueError):
        IntentionSettings(jerk_psd=-1.0)
    with pytest.raises(ValueError):
        IntentionFilter().set_targets([(0.0, math.nan, 0.0)])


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
    the filter decides (~0.59 s), the assistance pushes toward the scripted (left)
    basket; from 30 ms after it has decided on the right one (the limiter's rate limit
    turning the force), toward the right one, and the hand gets there (1.0 s).
    ``follow_intention=False``, as before: toward the scripted basket throughout, up to
    ~39 N, and the hand never reaches the basket the subject is making for."""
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
        assert mv.reached == -1 and mv.intent_correct is None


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
