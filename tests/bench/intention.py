"""Movement intention on the virtual arm: how early the filter picks the target, and its cost.

Run with ``.venv/bin/python tests/bench/intention.py [--quick] [--out FILE]``.
See ``tests/bench/README.md`` for how to read the figures.

1. **Lead time and accuracy.** Simulated subjects (impairment drawn from the healthy
   and chronic-stroke presets of ``common/sim/populations.py``, and a severe group at
   impairment 0.8) reach from rest to one of a set of candidate targets on the virtual
   arm (``services/haptics/arm.py``, 1 kHz, unassisted); an
   :class:`~services.haptics.intention.IntentionFilter` reads the robot's sensors
   (position and hand force, as the controller does). Layouts: ``baskets``, the
   game's transport (from a catch point at level 5, carrying the ball, to one of the
   two baskets drawn at random), and ``fan5``, five targets 30° apart at 0.25 m (a
   harder choice than the game's, to show where the filter's limits are).
   Per reach: **lead** = arrival (the hand within 2 cm of its target, the
   controller's reach radius) − the start of the last unbroken stretch during which
   the filter had decided on that target; **right at arrival** = decided on it when
   the hand arrived; **first right** = its first decision was that target.
2. **A change of mind, assisted.** The same groups carry the ball on the virtual arm in
   closed loop with the :class:`~services.haptics.controller.AssistanceController`
   (adaptive assistance, 1 kHz): each subject heads for one basket and, once its hand
   has covered 40 % of the way, turns to the other (its reaction time later the arm
   re-plans). Half the time the scripted basket is the first, half the final one.
   Four runs of every transport: following the intention (the default), not following
   (``follow_intention=False``), not following with the scripted basket the final one
   (the assistance aimed from the start at where the subject ends up), and unassisted
   (no mode on: the subject's own pace). Per run: **arrival** at the final basket
   (within 2 cm, ms after the turn; none before the task's 8 s carry timeout is not
   arrived), when the filter **decided** the final basket (ms after the turn), the
   **impulse against** the subject (``∫ max(0, −F·u) dt`` after the re-plan, ``u``
   toward the final basket, N s), the peak force against it and the peak stiffness.
3. **Cost of one online step**, interleaved in this process (the order rotates
   every pass), medians of the passes: ``IntentionFilter.update`` against a bare
   numpy Kalman step of the same model (9 states, 6 measurements, the textbook
   matrix equations) and against ``AssistanceController.step`` with and without the
   filter, fed a recorded closed-loop run of the simulated robot.

Nothing is asserted: the figures are printed and written as JSON. The unit test
``tests/unit/test_intention.py`` runs :func:`run_group` on a few reaches and asserts
a floor below these figures.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from common.ball_game import TaskGeometry, lateral_half_range  # noqa: E402
from common.sim.populations import get_population  # noqa: E402
from services.haptics.arm import SubjectState, VirtualArm  # noqa: E402
from services.haptics.intention import IntentionFilter, IntentionSettings  # noqa: E402

RATE = 1000.0
RADIUS_M = 0.02  # ControllerSettings.reach_radius_m
ONSET_M_S = 0.03  # ControllerSettings.onset_speed
SETTLE_S = 0.2  # the hand rests at the start, the filter running, before the target shows
TIMEOUT_S = 12.0
GROUPS: dict[str, str | float] = {  # name -> population preset, or a fixed impairment
    "healthy": "healthy",
    "chronic": "chronic_stroke",
    "severe": 0.8,
}
LAYOUTS = ("baskets", "fan5")

Vec3 = tuple[float, float, float]


def layout(name: str, rng: np.random.Generator) -> tuple[Vec3, tuple[Vec3, ...], float]:
    """A start, the candidates and the carried load of one reach of ``name``."""
    g = TaskGeometry()
    if name == "baskets":
        half = lateral_half_range(5.0)
        start = (float(rng.uniform(-half, half)), g.y_catch, g.ball_radius)
        return start, g.baskets, g.ball_mass_kg
    if name == "fan5":
        start = (0.0, 0.10, 0.05)
        angles = np.radians([30.0, 60.0, 90.0, 120.0, 150.0])
        fan = tuple((0.25 * math.cos(a), 0.10 + 0.25 * math.sin(a), 0.05) for a in angles)
        return start, fan, 0.0
    raise ValueError(f"unknown layout {name!r}; one of {LAYOUTS}")


def reach(
    subject: SubjectState,
    rng: np.random.Generator,
    start: Vec3,
    targets: Sequence[Vec3],
    goal: int,
    *,
    load_kg: float = 0.0,
    settings: IntentionSettings | None = None,
    record: list[tuple[float, list[float], list[float]]] | None = None,
) -> dict[str, Any]:
    """One unassisted reach from rest at ``start`` to ``targets[goal]``; times in ms
    from when the target shows (after :data:`SETTLE_S` at rest)."""
    arm = VirtualArm(subject=subject, rng=rng, position=start)
    filt = IntentionFilter(settings)
    dt_s = 1.0 / RATE
    row = np.zeros(10)
    n_settle = round(SETTLE_S * RATE)
    g = targets[goal]
    onset = arrive = math.nan
    run_t0 = math.nan  # start of the current stretch decided on the goal
    first: int | None = None
    wrong = False
    it = None
    for i in range(round((SETTLE_S + TIMEOUT_S) * RATE)):
        shown = i >= n_settle
        if i == n_settle:
            filt.set_targets(targets)
        arm.step(dt_s, g if shown else start, holding=load_kg > 0, load_kg=load_kg)
        arm.measure(row)
        t = (i + 1) * dt_s
        vals = row.tolist()
        it = filt.update(t, vals[0:3], vals[6:9], load_kg=load_kg)
        if record is not None:
            record.append((t, vals[0:3], vals[6:9]))
        if not shown:
            continue
        ms = (t - SETTLE_S) * 1e3
        if math.isnan(onset) and math.hypot(*vals[3:6]) > ONSET_M_S:
            onset = ms
        if it.decided:
            first = it.target if first is None else first
            wrong |= it.target != goal
        on_goal = it.decided and it.target == goal
        if not on_goal:
            run_t0 = math.nan
        elif math.isnan(run_t0):
            run_t0 = ms
        if math.dist(vals[0:3], g) < RADIUS_M:
            arrive = ms
            break
    right = not math.isnan(arrive) and not math.isnan(run_t0)
    return dict(
        impairment=subject.impairment,
        goal=goal,
        arrived=not math.isnan(arrive),
        onset_ms=onset,
        arrive_ms=arrive,
        decided_ms=run_t0 if right else math.nan,
        lead_ms=arrive - run_t0 if right else math.nan,
        right=right,
        first_right=None if first is None else first == goal,
        ever_wrong=wrong,
        probability=float(it.probability) if it is not None else math.nan,
    )


def impairments(group: str, n: int, rng: np.random.Generator) -> list[float]:
    spec = GROUPS[group]
    if isinstance(spec, float):
        return [spec] * n
    d = get_population(spec).dists["impairment"]
    return [float(np.clip(rng.normal(d.mean, d.sd), d.lo, d.hi)) for _ in range(n)]


def run_group(
    group: str,
    layout_name: str,
    *,
    subjects: int,
    reaches: int,
    seed: int = 0,
    settings: IntentionSettings | None = None,
) -> list[dict[str, Any]]:
    """``subjects`` subjects of ``group``, ``reaches`` reaches each (seeded)."""
    gi = list(GROUPS).index(group)
    li = LAYOUTS.index(layout_name)
    rng = np.random.default_rng([seed, gi, li])
    out = []
    for si, imp in enumerate(impairments(group, subjects, rng)):
        subject = SubjectState(impairment=imp)
        for r in range(reaches):
            rr = np.random.default_rng([seed, gi, li, si, r])
            start, targets, load = layout(layout_name, rr)
            goal = int(rr.integers(len(targets)))
            res = reach(subject, rr, start, targets, goal, load_kg=load, settings=settings)
            res["subject"] = si
            out.append(res)
    return out


def summarise(results: list[dict[str, Any]], floor_ms: float = 200.0) -> dict[str, Any]:
    """Lead time (median, IQR) over the reaches that arrived, and the shares."""
    arrived = [r for r in results if r["arrived"]]
    lead = np.array([r["lead_ms"] for r in arrived], dtype=float)
    mt = np.array([r["arrive_ms"] - r["onset_ms"] for r in arrived], dtype=float)
    after = np.array([r["decided_ms"] - r["onset_ms"] for r in arrived], dtype=float)
    firsts = [r["first_right"] for r in arrived if r["first_right"] is not None]
    n = len(arrived)

    def pct(a: np.ndarray, q: float) -> float:
        a = a[np.isfinite(a)]
        return float(np.percentile(a, q)) if len(a) else math.nan

    return dict(
        reaches=len(results),
        arrived=n,
        lead_ms_median=pct(lead, 50),
        lead_ms_q25=pct(lead, 25),
        lead_ms_q75=pct(lead, 75),
        movement_ms_median=pct(mt, 50),
        decided_after_onset_ms_median=pct(after, 50),
        right_at_arrival=float(np.mean([r["right"] for r in arrived])) if n else math.nan,
        first_right=float(np.mean(firsts)) if firsts else math.nan,
        ever_wrong=float(np.mean([r["ever_wrong"] for r in arrived])) if n else math.nan,
        lead_at_least=floor_ms,
        share_lead_at_least=float(np.mean(np.nan_to_num(lead, nan=-1.0) >= floor_ms))
        if n
        else math.nan,
        impairment_mean=float(np.mean([r["impairment"] for r in results])),
    )


# ---------------------------------------------------------------------------
# A change of mind, assisted
# ---------------------------------------------------------------------------

TURN_AT = 0.4  # of the way to the first basket covered when the subject turns
CARRY_TIMEOUT_S = 8.0  # TaskGeometry.carry_timeout_s


def change_of_mind(
    subject: SubjectState,
    seed: int,
    *,
    scripted: int,
    first: int,
    follow: bool,
    assisted: bool = True,
) -> dict[str, Any]:
    """One assisted transport from a catch point: the subject heads for basket
    ``first``, turns to the other at :data:`TURN_AT` of the way; the task says
    ``scripted``. Times in ms from the turn."""
    from services.haptics.controller import AssistanceController, ControllerSettings, TaskContext

    rng = np.random.default_rng(seed)
    start, baskets, load = layout("baskets", rng)
    final = 1 - first
    arm = VirtualArm(subject=subject, rng=rng, position=start)
    modes = ("adaptive",) if assisted else ()
    ctl = AssistanceController(ControllerSettings(modes=modes, follow_intention=follow))
    ctx = TaskContext(
        target=baskets[scripted], phase="carrying", line=(start, baskets[scripted]),
        candidates=baskets, load_kg=load,
    )  # fmt: skip
    row = np.zeros(10)
    force = np.zeros(3)
    goal = np.asarray(baskets[final])
    d_first = math.dist(start, baskets[first])
    t_turn = math.nan
    replan = math.inf
    arrive = decided = math.nan
    impulse = against = k_max = 0.0
    dt_s = 1.0 / RATE
    for i in range(round(CARRY_TIMEOUT_S * RATE)):
        t = (i + 1) * dt_s
        if math.isnan(t_turn) and math.dist(arm.position, start) >= TURN_AT * d_first:
            t_turn = t
            replan = t + arm.settings.reaction_s + 0.2 * subject.impairment
        aim = baskets[final] if not math.isnan(t_turn) else baskets[first]
        arm.step(dt_s, aim, force, holding=True, load_kg=load)
        arm.measure(row)
        force = ctl.step(t, row, ctx).copy()
        k_max = max(k_max, float(ctl.adaptive.stiffness_))
        it = ctl.intent_
        if math.isnan(decided) and t > t_turn and it.decided and it.target == final:
            decided = t
        if t >= replan:
            u = goal - row[0:3]
            push = -float(force @ u) / float(np.linalg.norm(u))
            if push > 0:
                impulse += push * dt_s
                against = max(against, push)
        if math.dist(row[0:3].tolist(), baskets[final]) < RADIUS_M:
            arrive = t
            break
    return dict(
        impairment=subject.impairment,
        scripted_first=scripted == first,
        arrived=not math.isnan(arrive),
        arrive_ms=(arrive - t_turn) * 1e3,
        decided_ms=(decided - t_turn) * 1e3,
        impulse_against_ns=impulse,
        force_against_max_n=against,
        stiffness_max=k_max,
    )


def run_change_of_mind(group: str, *, subjects: int, seed: int = 0) -> dict[str, Any]:
    """Every subject of ``group`` twice (scripted basket first, scripted basket final),
    under the four assistances; the per-run results and their medians."""
    gi = list(GROUPS).index(group)
    rng = np.random.default_rng([seed, gi, 99])
    names = ("follow", "no follow", "no follow, scripted final", "unassisted")
    runs: dict[str, list[dict[str, Any]]] = {n: [] for n in names}
    for si, imp in enumerate(impairments(group, subjects, rng)):
        subject = SubjectState(impairment=imp)
        for variant in range(2):
            rr = np.random.default_rng([seed, gi, 99, si, variant])
            first = int(rr.integers(2))
            s_seed = int(rr.integers(2**31))
            scripted = first if variant == 0 else 1 - first
            cases = ((scripted, True, True), (scripted, False, True), (1 - first, False, True),
                     (scripted, True, False))  # fmt: skip
            for name, (sc, follow, assisted) in zip(names, cases, strict=True):
                runs[name].append(change_of_mind(
                    subject, s_seed, scripted=sc, first=first, follow=follow, assisted=assisted
                ))  # fmt: skip
    summary = {}
    for name, res in runs.items():
        arrived = [r for r in res if r["arrived"]]

        def med(key: str, rs: list[dict[str, Any]] = res) -> float:
            return float(np.median([r[key] for r in rs])) if rs else math.nan

        summary[name] = dict(
            runs=len(res),
            arrived=len(arrived),
            arrive_ms_median=med("arrive_ms", arrived),
            decided_ms_median=med("decided_ms", [r for r in res if math.isfinite(r["decided_ms"])]),
            impulse_against_ns_median=med("impulse_against_ns"),
            force_against_max_n_median=med("force_against_max_n"),
            stiffness_max_median=med("stiffness_max"),
        )
    return dict(summary=summary, runs=runs)


# ---------------------------------------------------------------------------
# Cost of one step
# ---------------------------------------------------------------------------


class NumpyKalman:
    """The same model as :class:`IntentionFilter`'s Kalman part, as the textbook writes
    it: 9 states (p, v, a per axis), 6 measurements, dense numpy matrices."""

    def __init__(self, s: IntentionSettings, load_kg: float, dt_s: float) -> None:
        d, q = dt_s, s.jerk_psd
        a1 = np.array([[1, d, d * d / 2], [0, 1, d], [0, 0, 1]])
        q1 = q * np.array(
            [[d**5 / 20, d**4 / 8, d**3 / 6], [d**4 / 8, d**3 / 3, d**2 / 2],
             [d**3 / 6, d**2 / 2, d]]
        )  # fmt: skip
        eye3 = np.eye(3)
        self.F = np.kron(eye3, a1)
        self.Q = np.kron(eye3, q1)
        h = np.zeros((6, 9))
        for j in range(3):
            h[j, 3 * j] = 1.0
            h[3 + j, 3 * j + 1] = s.damping
            h[3 + j, 3 * j + 2] = s.mass_kg + load_kg
        self.H = h
        self.R = np.diag([s.position_sd_m**2] * 3 + [s.force_sd_n**2] * 3)
        self.x = np.zeros(9)
        self.P = np.kron(eye3, np.diag([s.position_sd_m**2, s.velocity_sd0**2,
                                        s.acceleration_sd0**2]))  # fmt: skip
        self.I = np.eye(9)
        self.load = load_kg

    def step(self, z: np.ndarray) -> np.ndarray:
        x = self.F @ self.x
        P = self.F @ self.P @ self.F.T + self.Q
        y = z - self.H @ x
        PHt = P @ self.H.T
        S = self.H @ PHt + self.R
        K = PHt @ np.linalg.inv(S)
        self.x = x + K @ y
        self.P = (self.I - K @ self.H) @ P
        return self.x


def record_closed_loop(seconds: float, seed: int = 1) -> list[tuple[float, Any, Any]]:
    """``(t, row, TaskContext)`` of a closed-loop run of the simulated robot (default
    controller), for replaying into fresh controllers."""
    from services.haptics.controller import AssistanceController
    from services.haptics.devices.simulated import SimulatedRobot
    from services.haptics.loop import context_of

    dev = SimulatedRobot(rate=RATE, seed=seed).start(start_ns=0)
    ctl = AssistanceController()
    out = []
    for k in range(round(seconds * RATE)):
        row = dev.tick(k)
        ctx = context_of(dev)
        dev.command(ctl.step(k / RATE, row, ctx))
        out.append((k / RATE, row, ctx))
    return out


def step_costs(passes: int, seconds: float) -> dict[str, Any]:
    from services.haptics.controller import AssistanceController, ControllerSettings

    g = TaskGeometry()
    rec: list[tuple[float, list[float], list[float]]] = []
    rng = np.random.default_rng(7)
    for goal in (0, 1, 0, 1):
        start, targets, load = layout("baskets", rng)
        reach(SubjectState(0.4), rng, start, targets, goal, load_kg=load, record=rec)
    n_rec = len(rec)
    zs = [np.array([*p, *(f[j] - (load * 9.81 if j == 2 else 0.0) for j in range(3))])
          for _, p, f in rec]  # fmt: skip
    loop = record_closed_loop(seconds)
    pc = time.perf_counter_ns

    def filt() -> float:
        f = IntentionFilter()
        f.set_targets(g.baskets)
        up = f.update
        t0 = pc()
        for t, p, fo in rec:
            up(t, p, fo, load_kg=load)
        return (pc() - t0) / n_rec / 1e3

    def numpy_kf() -> float:
        kf = NumpyKalman(IntentionSettings(), load, 1.0 / RATE)
        st = kf.step
        t0 = pc()
        for z in zs:
            st(z)
        return (pc() - t0) / n_rec / 1e3

    def controller(settings: ControllerSettings) -> float:
        ctl = AssistanceController(settings)
        st = ctl.step
        t0 = pc()
        for t, row, ctx in loop:
            st(t, row, ctx)
        return (pc() - t0) / len(loop) / 1e3

    cases = {
        "IntentionFilter.update (2 baskets)": filt,
        "numpy Kalman step, same model (baseline)": numpy_kf,
        "AssistanceController.step, no filter": lambda: controller(
            ControllerSettings(intention=None)
        ),
        "AssistanceController.step, with the filter (default)": lambda: controller(
            ControllerSettings()
        ),
    }
    names = list(cases)
    runs: dict[str, list[float]] = {n: [] for n in names}
    for p in range(passes):
        order = names[p % len(names) :] + names[: p % len(names)]
        for n in order:
            runs[n].append(cases[n]())
    return dict(
        ticks_filter=n_rec,
        ticks_controller=len(loop),
        us={n: float(np.median(v)) for n, v in runs.items()},
        runs=runs,
    )


def main() -> None:
    from tests.bench.benchlib import machine, table, write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 subjects x 4 reaches, 3 passes")
    ap.add_argument("--out", default="", help="write the figures as JSON here")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    subjects, reaches = (5, 4) if args.quick else (20, 10)
    passes, seconds = (3, 10.0) if args.quick else (7, 30.0)
    t_start = time.monotonic()
    doc: dict[str, Any] = dict(
        date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        mode="quick" if args.quick else "full",
        machine=machine(("numpy",)),
        setup=dict(
            rate=RATE,
            radius_m=RADIUS_M,
            subjects=subjects,
            reaches=reaches,
            seed=args.seed,
            settings=repr(IntentionSettings()),
        ),
        lead={},
    )
    rows = []
    for lay in LAYOUTS:
        for group in GROUPS:
            t0 = time.monotonic()
            res = run_group(group, lay, subjects=subjects, reaches=reaches, seed=args.seed)
            s = summarise(res)
            doc["lead"][f"{lay}/{group}"] = dict(summary=s, reaches=res)
            rows.append([
                lay, group, f"{s['impairment_mean']:.2f}", f"{s['arrived']}/{s['reaches']}",
                f"{s['movement_ms_median']:.0f}",
                f"{s['lead_ms_median']:.0f} ({s['lead_ms_q25']:.0f}–{s['lead_ms_q75']:.0f})",
                f"{s['decided_after_onset_ms_median']:.0f}",
                f"{100 * s['share_lead_at_least']:.0f} %",
                f"{100 * s['right_at_arrival']:.1f} %", f"{100 * s['first_right']:.1f} %",
                f"{100 * s['ever_wrong']:.1f} %",
            ])  # fmt: skip
            print(f"  {lay}/{group}: {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    print()
    print("Lead time: how long before the hand reaches its target the filter has settled on it")
    print(table(
        ["layout", "group", "impair.", "arrived", "movement ms", "lead ms median (IQR)",
         "decided after onset ms", "lead >= 200 ms", "right at arrival", "first right",
         "ever wrong"], rows, left=2,
    ))  # fmt: skip
    rows = []
    doc["change_of_mind"] = {}
    for group in GROUPS:
        t0 = time.monotonic()
        com = run_change_of_mind(group, subjects=subjects, seed=args.seed)
        doc["change_of_mind"][group] = com
        for name, s in com["summary"].items():
            rows.append([
                group, name, f"{s['arrived']}/{s['runs']}", f"{s['arrive_ms_median']:.0f}",
                f"{s['decided_ms_median']:.0f}",
                f"{s['impulse_against_ns_median']:.2f}", f"{s['force_against_max_n_median']:.1f}",
                f"{s['stiffness_max_median']:.0f}",
            ])  # fmt: skip
        print(f"  change of mind/{group}: {time.monotonic() - t0:.1f} s", file=sys.stderr,
              flush=True)  # fmt: skip
    print()
    print("A change of mind, assisted: arrival at the final basket after the turn, and the "
          "assistance against the subject (medians)")  # fmt: skip
    print(table(
        ["group", "assistance", "arrived", "arrival ms", "decided ms", "impulse against N s",
         "peak against N", "peak stiffness N/m"], rows, left=2,
    ))  # fmt: skip
    costs = step_costs(passes, seconds)
    doc["step"] = costs
    ref = costs["us"]["numpy Kalman step, same model (baseline)"]
    print()
    print(f"One online step (µs, median of {passes} passes; {costs['ticks_filter']} filter "
          f"samples, {costs['ticks_controller']} controller ticks)")  # fmt: skip
    print(table(["case", "µs", "× numpy KF", "of 1 ms"], [
        [n, f"{v:.1f}", f"{v / ref:.2f}", f"{v / 10:.1f} %"] for n, v in costs["us"].items()
    ]))  # fmt: skip
    doc["wall_s"] = time.monotonic() - t_start
    print(f"\n{doc['wall_s']:.0f} s")
    if args.out:
        write_json(args.out, doc)


if __name__ == "__main__":
    main()
