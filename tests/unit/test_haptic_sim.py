"""The simulated upper-limb set-up: ball task, virtual arm, simulated and replayed robots."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import find_peaks, welch

from common.ball_game import TaskGeometry, ball_speed, lateral_half_range
from common.keys import Keys
from common.messages import NDArray, SampleChunk, encode
from services.acquisition.devices.simulated import scripted_latent
from services.haptics.arm import ArmSettings, SubjectState, VirtualArm, minimum_jerk
from services.haptics.channels import IDX, N_CHANNELS, POS
from services.haptics.devices.base import HapticDevice
from services.haptics.devices.replay import ReplayRobot
from services.haptics.devices.simulated import SimulatedRobot
from services.haptics.task import BallTask
from services.recorder.mcap_writer import McapRecorder

DT = 1e-3
HOME = TaskGeometry().home
TARGET = (0.10, 0.20, 0.03)  # a typical catch point: 0.19 m forward, right and down


def _arm(impairment: float, seed: int = 0, **subject: float) -> VirtualArm:
    return VirtualArm(
        subject=SubjectState(impairment=impairment, **subject),
        rng=np.random.default_rng(seed),
        position=HOME,
    )


def _run(
    arm: VirtualArm,
    seconds: float,
    target: tuple[float, float, float] = TARGET,
    *,
    assist_n: float = 0.0,
    holding: bool = False,
    load_kg: float = 0.0,
) -> dict[str, np.ndarray]:
    """Step ``arm``; true position/velocity and the measured channels, per step."""
    n = round(seconds / DT)
    pos, vel, meas = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, N_CHANNELS))
    tgt = np.array(target)
    for i in range(n):
        f = (0.0, 0.0, 0.0)
        if assist_n:
            e = tgt - arm.position
            f = tuple(assist_n * e / max(np.linalg.norm(e), 0.01))  # a spring saturating at 1 cm
        arm.step(DT, target, f, holding=holding, load_kg=load_kg)
        pos[i], vel[i] = arm.position, arm.velocity
        arm.measure(meas[i])
    return {"pos": pos, "vel": vel, "meas": meas}


def _arrival(pos: np.ndarray, target: tuple[float, float, float], tol: float = 0.02) -> float:
    d = np.linalg.norm(pos - np.array(target), axis=1)
    inside = np.flatnonzero(d <= tol)
    return (inside[0] + 1) * DT if inside.size else math.inf


def _max_deviation(pos: np.ndarray, start: tuple[float, ...], end: tuple[float, ...]) -> float:
    a, b = np.array(start), np.array(end)
    u = (b - a) / np.linalg.norm(b - a)
    rel = pos - a
    return float(np.linalg.norm(rel - np.outer(rel @ u, u), axis=1).max())


# -- the task -----------------------------------------------------------------------


class _ScriptedHand:
    """Sits on the catch point, grips 0.1 s after the catch, jumps to the basket, lets go."""

    def __init__(self, task: BallTask) -> None:
        self.task = task
        self.pos = HOME
        self.grasp = 0.0
        self.t_catch: float | None = None
        self.t_grasp: float | None = None

    def __call__(self, t: float) -> list:
        tr, g = self.task.trial, self.task.geometry
        if self.task.phase in ("rolling", "caught") and tr is not None:
            self.pos = tr.catch_point(g)
            if self.task.phase == "caught":
                self.t_catch = self.t_catch or t
                self.grasp = 5.0 if t >= self.t_catch + 0.1 else 0.0
        elif self.task.phase == "carrying" and tr is not None:
            self.t_grasp = self.t_grasp or t
            self.pos = tr.basket
            self.grasp = 5.0 if t < self.t_grasp + 0.5 else 0.0
        else:
            self.pos, self.grasp, self.t_catch, self.t_grasp = HOME, 0.0, None, None
        return self.task.step(t, self.pos, self.grasp)


def test_task_event_order_and_timing_on_a_scripted_hand() -> None:
    g = TaskGeometry()
    task = BallTask(g, level=5.0, seed=1)
    hand = _ScriptedHand(task)
    events = [e for k in range(1, 8001) for e in hand(k * DT)]
    kinds = [e.kind for e in events]
    per_trial = ["spawn", "centre", "catch", "grasp", "release", "place"]
    assert kinds[:12] == per_trial * 2
    spawn, centre, catch, grasp, release, place = events[:6]
    v = ball_speed(5.0)
    assert spawn.t == pytest.approx(g.first_spawn_s)
    assert centre.t == pytest.approx(spawn.t + (g.y_far - g.y_centre) / v)
    # the hand waits on the catch point: caught once the ball is catch_radius away
    assert catch.t == pytest.approx(spawn.t + (g.y_far - g.y_catch - g.catch_radius) / v, abs=DT)
    assert grasp.t == pytest.approx(catch.t + 0.1, abs=2.5 * DT)  # the hand sees a tick late
    assert release.t == pytest.approx(grasp.t + 0.5, abs=2.5 * DT)
    assert place.success is True and place.error_m == pytest.approx(0.0)
    assert events[6].t == pytest.approx(release.t + g.iti_s, abs=DT)
    assert abs(spawn.position[0]) <= lateral_half_range(5.0)
    assert len({e.trial for e in events[:6]}) == 1 and events[6].trial == 1


def test_task_miss_targets_reference_line_and_difficulty() -> None:
    g = TaskGeometry()
    task = BallTask(g, level=10.0, seed=2)
    assert task.target == g.home and task.reference_line is None
    events = []
    for k in range(1, 3001):
        events += task.step(k * DT, g.home, 0.0)  # the hand never leaves home
        if task.phase == "rolling":
            tr = task.trial
            assert tr is not None and task.target == tr.catch_point(g)
    kinds = [e.kind for e in events]
    assert kinds[:3] == ["spawn", "centre", "miss"]
    spawn, miss = events[0], events[2]
    assert miss.t == pytest.approx(spawn.t + (g.y_far - g.y_catch + g.catch_radius) / 0.60)
    assert miss.detail == "not caught"
    # the transport's reference line while carrying
    task = BallTask(g, level=1.0, seed=3)
    hand = _ScriptedHand(task)
    for k in range(1, 4000):
        hand(k * DT)
        if task.phase == "carrying":
            tr = task.trial
            assert tr is not None
            assert task.reference_line == (tr.catch_point(g), tr.basket)
            assert task.target == tr.basket and tr.basket[2] > 0.1  # the basket is lifted
            break
    else:
        pytest.fail("never carried")
    assert ball_speed(1) == pytest.approx(0.15) and ball_speed(10) == pytest.approx(0.60)
    assert lateral_half_range(1) < lateral_half_range(10) == pytest.approx(0.20)
    with pytest.raises(ValueError, match="y_far > y_centre"):
        TaskGeometry(y_centre=0.7)
    with pytest.raises(ValueError, match="level"):
        BallTask(level=math.nan)


# -- the arm ------------------------------------------------------------------------


def test_healthy_reach_is_on_time_with_a_bell_shaped_speed_profile() -> None:
    arm = _arm(0.0)
    r = _run(arm, 1.5)
    t0, t1 = arm.plan
    speed = np.linalg.norm(r["vel"], axis=1)
    peaks, _ = find_peaks(speed, prominence=0.1 * speed.max())
    assert len(peaks) == 1  # one speed peak ...
    assert t0 < (peaks[0] + 1) * DT < t1  # ... inside the planned reach
    assert speed[-1] < 0.01  # at rest at the end
    assert _arrival(r["pos"], TARGET, tol=0.01) <= t1 + 0.05
    assert _arrival(r["pos"], TARGET) < 0.7  # a 0.19 m reach in ~0.55 s with reaction time
    assert np.linalg.norm(r["pos"][-1] - TARGET) < 0.005


def test_impairment_slows_deviates_and_adds_4_6_hz_tremor() -> None:
    results = {}
    for imp in (0.0, 0.8):
        times, devs, tremor = [], [], []
        for seed in range(4):
            arm = _arm(imp, seed)
            r = _run(arm, 4.0)
            times.append(_arrival(r["pos"], TARGET))
            devs.append(_max_deviation(r["pos"], HOME, TARGET))
            hold = r["meas"][2000:, IDX["fx"]]  # at rest on the target
            f, p = welch(hold - hold.mean(), fs=1 / DT, nperseg=1024)
            tremor.append(p[(f >= 4) & (f <= 6)].sum() / p[(f >= 15) & (f <= 30)].mean())
        results[imp] = (np.mean(times), np.mean(devs), np.mean(tremor))
    (t_h, dev_h, tr_h), (t_i, dev_i, tr_i) = results[0.0], results[0.8]
    assert t_i > 1.8 * t_h
    assert dev_i > 3 * dev_h
    assert tr_i > 10 * tr_h


def test_grasp_rises_within_the_stated_range_and_weakens_with_impairment() -> None:
    s10 = brentq(lambda s: minimum_jerk(s)[0] - 0.1, 0, 0.5)
    s90 = brentq(lambda s: minimum_jerk(s)[0] - 0.9, 0.5, 1)
    plateaus = {}
    for imp in (0.0, 0.7):
        arm = _arm(imp)
        g = _run(arm, 1.5, HOME, holding=True)["meas"][:, IDX["grasp"]]
        plateau = float(np.median(g[-500:]))
        t10 = np.argmax(g >= 0.1 * plateau) * DT
        t90 = np.argmax(g >= 0.9 * plateau) * DT
        rise = (t90 - t10) / (s90 - s10)  # the profile's onset-to-plateau duration
        lo, hi = ArmSettings().grip_rise_s
        assert lo - 0.02 <= rise <= hi + 0.02
        assert rise == pytest.approx(lo + (hi - lo) * imp, abs=0.03)
        plateaus[imp] = plateau
        # the release falls back to zero
        g_off = _run(arm, 0.5, HOME, holding=False)["meas"][:, IDX["grasp"]]
        assert g_off[-1] < 0.2
    assert plateaus[0.7] < 0.7 * plateaus[0.0]
    assert plateaus[0.0] > 8.0  # well above the task's grasp threshold ...
    assert plateaus[0.7] > 2 * TaskGeometry().grasp_threshold_n  # ... for the impaired too


def test_load_force_while_carrying_is_the_ball_weight() -> None:
    m = TaskGeometry().ball_mass_kg
    arm = _arm(0.0)
    fz = _run(arm, 2.0, HOME, holding=True, load_kg=m)["meas"][1000:, IDX["fz"]]
    assert fz.mean() == pytest.approx(m * 9.81, rel=0.05)
    # lifting it: the inertial part adds while accelerating up, subtracts while braking
    arm = _arm(0.0)
    r = _run(arm, 1.0, (HOME[0], HOME[1], HOME[2] + 0.15), holding=True, load_kg=m)
    fz = r["meas"][:, IDX["fz"]]
    az = np.gradient(r["vel"][:, 2], DT)
    up, brake = az > 1.0, az < -1.0
    assert fz[up].mean() > m * 9.81 > fz[brake].mean()


# -- the simulated robot ------------------------------------------------------------


def _play(impairment: float, seed: int, seconds: float = 20.0) -> list:
    robot = SimulatedRobot(seed=seed, subject=SubjectState(impairment=impairment))
    events = []
    with robot.start(start_ns=0):
        for k in range(1, round(seconds * robot.info.rate) + 1):
            robot.tick(k)
            events += robot.drain_events()
    return events


def test_simulated_robot_plays_trials_healthy_catch_more_than_impaired() -> None:
    robot = SimulatedRobot()
    assert isinstance(robot, HapticDevice)
    assert robot.info.kind == "haptic" and robot.info.rate == 1000.0
    assert robot.info.channels[POS] == ("x", "y", "z")
    healthy, impaired = _play(0.0, 0), _play(0.85, 0)
    n_catch = {k: sum(e.kind == "catch" for e in ev) for k, ev in (("h", healthy), ("i", impaired))}
    n_miss = {k: sum(e.kind == "miss" for e in ev) for k, ev in (("h", healthy), ("i", impaired))}
    assert n_catch["h"] >= 5 and n_miss["h"] == 0
    assert n_catch["i"] < n_catch["h"] and n_miss["i"] >= 2
    places = [e for e in healthy if e.kind == "place"]
    assert places and all(e.success for e in places)
    order = {"spawn": 0, "centre": 1, "catch": 2, "grasp": 3, "release": 4, "place": 5}
    for trial in {e.trial for e in healthy}:
        ranks = [order[e.kind] for e in healthy if e.trial == trial]
        assert ranks == sorted(ranks)
    times = [e.t for e in healthy]
    assert times == sorted(times)


def test_assistance_toward_the_target_makes_an_impaired_arm_arrive_sooner() -> None:
    def arrival(assist_n: float) -> float:
        robot = SimulatedRobot(seed=4, subject=SubjectState(impairment=0.8))
        robot.start(start_ns=0)
        robot.set_target(TARGET)  # the game drives the hand
        for k in range(1, 4001):
            s = robot.tick(k)
            if np.linalg.norm(s[POS] - TARGET) < 0.02:
                return k / robot.info.rate
            e = np.array(TARGET) - s[POS]
            robot.command(assist_n * e / max(np.linalg.norm(e), 0.01))
        assert robot.drain_events() == []  # the scripted task is off
        return math.inf

    alone, helped = arrival(0.0), arrival(15.0)
    assert helped < 0.8 * alone < math.inf


def test_latent_state_drives_the_subject_and_bad_input_is_rejected() -> None:
    robot = SimulatedRobot(subject=SubjectState(impairment=0.1))
    latent = msgspec.structs.replace(scripted_latent(0.0), impairment=0.9, fatigue=0.5)
    robot.set_latent(latent)
    assert robot.subject.impairment == 0.9 and robot.subject.fatigue == 0.5
    robot.set_latent(None)
    assert robot.subject.impairment == 0.1
    with pytest.raises(RuntimeError, match="not running"):
        robot.tick(0)
    robot.start(start_ns=0)
    robot.tick(5)
    with pytest.raises(ValueError, match="before the last tick"):
        robot.tick(4)
    with pytest.raises(ValueError, match="3 finite"):
        robot.command([0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match="3 finite"):
        robot.command([1.0, 2.0])
    with pytest.raises(ValueError, match="unknown artefact"):
        robot.inject("spike")  # type: ignore[arg-type]
    robot.command([1000.0, 0.0, 0.0])
    assert robot.assistance == (60.0, 0.0, 0.0)  # the safety limit
    with pytest.raises(ValueError, match="impairment"):
        SubjectState(impairment=math.nan)


def test_artefacts_appear_on_the_stream_only() -> None:
    def run(kind: str | None) -> np.ndarray:
        robot = SimulatedRobot(seed=7)
        robot.start(start_ns=0)
        out = [robot.tick(k) for k in range(0, 1500)]
        if kind is not None:
            robot.inject(kind, 0.05, magnitude_m=0.03)  # type: ignore[arg-type]
        out += [robot.tick(k) for k in range(1500, 1700)]
        return np.array(out)

    clean = run(None)
    a, b = slice(1500, 1550), slice(1550, None)  # the 50 affected ticks, then after
    nan = run("nan")
    assert np.isnan(nan[a, POS]).all() and np.isfinite(nan[a, 3:]).all()
    np.testing.assert_array_equal(nan[a, 3:], clean[a, 3:])
    np.testing.assert_array_equal(nan[b], clean[b])  # the physics went on
    jump = run("jump")
    np.testing.assert_allclose(jump[a, 0] - clean[a, 0], 0.03)
    np.testing.assert_array_equal(jump[a, 1:], clean[a, 1:])
    np.testing.assert_array_equal(jump[b], clean[b])
    frozen = run("frozen")
    assert (frozen[a] == clean[1499]).all()  # the last good sample, repeated
    np.testing.assert_array_equal(frozen[b], clean[b])
    np.testing.assert_array_equal(frozen[:1500], clean[:1500])


# -- the replayed robot -------------------------------------------------------------


def test_replay_returns_exactly_the_array_it_was_given(tmp_path: Path) -> None:
    data = np.random.default_rng(0).normal(size=(300, N_CHANNELS))
    robot = ReplayRobot.from_array(data, 1000.0)
    assert isinstance(robot, HapticDevice) and robot.info.source == "replay"
    with robot.start(start_ns=0):
        got = []
        for k in range(300):
            assert not robot.ended
            got.append(robot.tick(k))
            robot.command([5.0, 0.0, 0.0])  # ignored
        assert robot.ended
        assert np.isnan(robot.tick(300)).all()
    np.testing.assert_array_equal(np.array(got), data)
    with pytest.raises(ValueError, match="n_samples"):
        ReplayRobot.from_array(np.zeros((10, 3)), 1000.0)

    # from a recording: the raw/haptic SampleChunks of an MCAP file
    rec = data.astype(np.float32)
    key = Keys("mimics", "s1").raw("haptic")
    path = tmp_path / "haptic.mcap"
    with McapRecorder(path, chunk_size=512) as writer:
        for seq, first in enumerate(range(0, 300, 20)):
            msg = SampleChunk(
                seq=seq,
                t_ns=first * 1_000_000,
                device="haptic",
                t0_ns=first * 1_000_000,
                rate=1000.0,
                first_sample=first,
                data=NDArray.from_numpy(rec[first : first + 20]),
            )
            writer.write(key, encode(msg), msg.t_ns)
    replay = ReplayRobot.from_mcap(path)
    assert replay.n_samples == 300 and replay.info.rate == 1000.0
    replay.start(start_ns=0)
    np.testing.assert_array_equal(np.array([replay.tick(k) for k in range(300)]), rec)
    assert replay.ended


def test_a_game_can_drive_the_hand_and_hand_back_to_the_scripted_task() -> None:
    robot = SimulatedRobot(seed=5)
    robot.start(start_ns=0)
    basket = TaskGeometry().baskets[1]
    robot.set_target(basket, holding=True)  # the game says: the ball is in the hand
    grasp = np.array([robot.tick(k)[IDX["grasp"]] for k in range(1, 3001)])
    assert grasp.max() > 8.0  # the hand closed ...
    assert grasp[-1] < 0.5  # ... and opened again once at the target
    assert np.linalg.norm(robot.tick(3001)[POS] - basket) < 0.02
    assert robot.drain_events() == []
    robot.set_target(None)  # back to the scripted task: a fresh trial after the pause
    events = []
    for k in range(3002, 6001):
        robot.tick(k)
        events += robot.drain_events()
    assert events[0].kind == "spawn"
    assert events[0].t == pytest.approx(3.001 + TaskGeometry().iti_s, abs=2 * DT)
    assert "catch" in [e.kind for e in events]


def test_a_game_throws_the_balls_once_it_speaks():
    """BallTask.throw: the game's ball (its number, x, speed) replaces scripted spawns."""
    from services.haptics.task import BallTask

    task = BallTask(seed=0)
    hand = (0.0, 0.05, 0.05)
    assert [e.kind for e in task.step(1.0, hand, 0.0)] == ["spawn"]  # scripted, at 1 s
    task.throw(1.5, ball=41, x=0.1, speed=0.3)
    ev = task.step(1.501, hand, 0.0)  # the scripted trial is dropped, the game's begins
    assert [(e.kind, e.trial, e.position[0]) for e in ev] == [("spawn", 41, 0.1)]
    assert task.trial is not None and task.trial.speed == 0.3 and task.follows_game
    t, kinds = 1.501, []
    while t < 20.0:  # misses its ball (the hand stays home), then no scripted spawn comes
        t += 0.01
        kinds += [e.kind for e in task.step(t, hand, 0.0)]
    assert kinds.count("spawn") == 0 and kinds.count("miss") == 1
    task.throw(20.0, x=5.0)  # off the table: clipped to the widest scripted range
    assert abs(task.step(20.01, hand, 0.0)[0].position[0]) <= 0.2 + 1e-12
