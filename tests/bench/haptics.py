"""Haptics benchmark: controller step cost, 1 kHz control-loop jitter, parameter extraction.

Run with ``.venv/bin/python tests/bench/haptics.py [--quick] [--out FILE]``.
See ``tests/bench/README.md`` for how to read the figures.

Every case runs in a fresh *worker process* (spawned, killed by pid when it
overruns). Timed variants are interleaved within their worker (the order rotates
every repetition) and the medians reported, so that ratios are measured under the
same load. Nothing is asserted: the goal is printed as PASS/MISS lines and recorded
in the JSON.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import Worker as _Worker
from benchlib import machine, median, run_in_worker, table, write_json

RATE = 1000.0
PERIOD_US = 1e6 / RATE
CHUNK_N = 20  # ticks per LoopBlock, as the service (chunk_s = 0.02)
GOAL_P99_US = PERIOD_US
MODES = {  # label -> ControllerSettings.modes
    "adaptive": ("adaptive",),
    "adaptive+catching+tunnel": ("adaptive", "catching", "tunnel"),
}
LOADS = {  # label -> what runs beside the loop thread in the same process
    "idle": "nothing (the main thread sleeps)",
    "shell": "every 20 ms: drain() + to_sample_chunk + messages.encode",
    "shell+features": "shell, plus haptic_features on a 60 s window at 1 s, then every 5 s",
}
FEATURE_WINDOW_S, FEATURE_STEP_S = 60.0, 5.0
FEATURE_FIRST_S = 1.0  # the loop runs for seconds, not minutes: the first window early
SKIP_TICKS = 200  # start-up ticks left out of the lateness percentiles

# ---------------------------------------------------------------------------
# Worker processes
# ---------------------------------------------------------------------------


_MODULE = Path(__file__).stem  # what a spawned worker imports to find its op


def Worker(op: str, **kwargs: Any) -> _Worker:
    """A spawned process running this module's ``op`` (benchlib.Worker)."""
    return _Worker(_MODULE, op, daemon=True, **kwargs)


def in_worker(op: str, timeout: float, **kwargs: Any) -> dict[str, Any] | None:
    """Run this module's ``op`` in a fresh process; its ``result`` (None if it failed)."""
    return run_in_worker(_MODULE, op, timeout, daemon=True, **kwargs)


# ---------------------------------------------------------------------------
# Offline simulation (no threads): tick + context + controller + command
# ---------------------------------------------------------------------------


def simulate(n_ticks: int, modes: tuple[str, ...], seed: int = 1) -> dict[str, Any]:
    """A closed-loop run of the simulated robot, recorded tick by tick."""
    from services.haptics.controller import AssistanceController, ControllerSettings
    from services.haptics.devices.simulated import SimulatedRobot
    from services.haptics.loop import context_of

    dev = SimulatedRobot(rate=RATE, seed=seed).start(start_ns=0)
    ctl = AssistanceController(ControllerSettings(modes=modes))
    rows = np.empty((n_ticks, 10))
    forces = np.empty((n_ticks, 3))
    ctxs = []
    blocks: list[tuple[list[Any], Any]] = []  # per CHUNK_N ticks: (events, line at its end)
    events: list[Any] = []
    for k in range(n_ticks):
        row = dev.tick(k)
        ctx = context_of(dev)
        f = ctl.step(k / RATE, row, ctx)
        dev.command(f)
        rows[k], forces[k] = row, f
        ctxs.append(ctx)
        events.extend(dev.drain_events())
        if (k + 1) % CHUNK_N == 0:
            blocks.append((events, ctx.line))
            events = []
    return dict(
        rows=rows, forces=forces, ctxs=ctxs, blocks=blocks,
        movements=ctl.movements_, successes=ctl.successes_,
    )  # fmt: skip


# ---------------------------------------------------------------------------
# 1. Controller step cost against the minimum-jerk reference alone
# ---------------------------------------------------------------------------


def step_case(conn: Any, n_ticks: int, reps: int) -> None:
    from services.haptics.controller import AssistanceController, ControllerSettings
    from services.haptics.devices.simulated import SimulatedRobot
    from services.haptics.loop import context_of
    from services.haptics.minimum_jerk import MinimumJerkTracker

    traces = {label: simulate(n_ticks, modes) for label, modes in MODES.items()}
    pc = time.perf_counter_ns

    def reference() -> int:
        tr = MinimumJerkTracker()
        step = tr.step
        t0 = pc()
        for k in range(n_ticks):
            if k % 1000 == 0:  # a fresh 1 s course every second: never the cheap landing
                tr.reset(1.0)
            step(0.001, 0.3)
        return pc() - t0

    def controller(label: str) -> Any:
        tr = traces[label]
        rows, ctxs = list(tr["rows"]), tr["ctxs"]
        times = [k / RATE for k in range(n_ticks)]
        modes = MODES[label]

        def run() -> int:
            ctl = AssistanceController(ControllerSettings(modes=modes))
            step = ctl.step
            t0 = pc()
            for t, row, ctx in zip(times, rows, ctxs, strict=True):
                step(t, row, ctx)
            return pc() - t0

        return run

    def robot(with_context: bool) -> Any:
        forces = list(traces["adaptive"]["forces"])

        def run() -> int:
            dev = SimulatedRobot(rate=RATE, seed=1).start(start_ns=0)
            tick, command = dev.tick, dev.command
            t0 = pc()
            if with_context:
                for k, f in enumerate(forces):
                    tick(k)
                    context_of(dev)
                    command(f)
            else:
                for k, f in enumerate(forces):
                    tick(k)
                    command(f)
            return pc() - t0

        return run

    fns = {
        "reference": reference,
        **{f"controller {label}": controller(label) for label in MODES},
        "robot tick+command": robot(False),
        "robot tick+context_of+command": robot(True),
    }
    for fn in fns.values():  # warm-up
        fn()
    us: dict[str, list[float]] = {k: [] for k in fns}
    for rep in range(reps):
        order = list(fns)
        order = order[rep % len(order) :] + order[: rep % len(order)]
        for k in order:
            us[k].append(fns[k]() / 1e3 / n_ticks)
    # one pass timing every call of the controller (timer overhead ~0.1 µs included)
    per_call: dict[str, dict[str, float]] = {}
    for label, modes in MODES.items():
        tr = traces[label]
        ctl = AssistanceController(ControllerSettings(modes=modes))
        d = np.empty(n_ticks, dtype=np.int64)
        for k, (row, ctx) in enumerate(zip(list(tr["rows"]), tr["ctxs"], strict=True)):
            t0 = pc()
            ctl.step(k / RATE, row, ctx)
            d[k] = pc() - t0
        p50, p99 = np.percentile(d / 1e3, [50, 99])
        per_call[label] = dict(p50=float(p50), p99=float(p99), max=float(d.max() / 1e3))
    conn.send(
        {
            "result": dict(
                n_ticks=n_ticks,
                us=us,
                per_call_us=per_call,
                movements={k: [v["movements"], v["successes"]] for k, v in traces.items()},
            )
        }
    )


# ---------------------------------------------------------------------------
# 2. The control loop's period at 1 kHz, idle and beside a shell thread
# ---------------------------------------------------------------------------


def loop_case(conn: Any, load: str, duration_s: float) -> None:
    from common import messages as m
    from common.devices.base import DeviceChunk, to_sample_chunk
    from services.haptics.controller import AssistanceController
    from services.haptics.devices.simulated import SimulatedRobot
    from services.haptics.loop import ControlLoop
    from services.haptics.variables import haptic_features

    dev = SimulatedRobot()
    loop = ControlLoop(dev, AssistanceController(), chunk_n=CHUNK_N)
    info = dev.info
    stop = threading.Event()
    shell: dict[str, float] = dict(chunks=0, bytes=0, windows=0, cpu_s=0.0, window_s=0.0)

    def shell_thread() -> None:
        seq = 0
        keep = round(FEATURE_WINDOW_S * RATE)
        hist = np.empty((0, 10))
        blocks: list[np.ndarray] = []
        n = 0
        next_window = FEATURE_FIRST_S
        c0 = time.thread_time()
        while not stop.wait(0.02):
            for block in loop.drain():
                msg = to_sample_chunk(
                    DeviceChunk(block.t0_ns, block.first_sample, block.data), info
                )
                msg.seq, msg.t_ns = seq, time.time_ns()  # as Publisher.put stamps it
                shell["bytes"] += len(m.encode(msg))
                shell["chunks"] += 1
                seq += 1
                if load == "shell+features":
                    blocks.append(block.data.astype(np.float64))
                    n += len(block.data)
            if load == "shell+features" and n / RATE >= next_window:
                hist = np.concatenate([hist, *blocks])[-keep:]
                blocks = []
                # a full 60 s window from the start: the rows so far, repeated
                window = hist if len(hist) == keep else np.resize(hist, (keep, hist.shape[1]))
                w0 = time.perf_counter()
                haptic_features(window, RATE)
                shell["window_s"] += time.perf_counter() - w0
                shell["windows"] += 1
                next_window += FEATURE_STEP_S
        shell["cpu_s"] = time.thread_time() - c0

    th = threading.Thread(target=shell_thread, name="bench-shell", daemon=True)
    c0, w0 = time.process_time(), time.perf_counter()
    loop.start()
    if load != "idle":
        th.start()
    time.sleep(duration_s)
    ticks = loop.ticks
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    stop.set()
    if load != "idle":
        th.join(5)
    loop.stop()
    late = np.fromiter(loop._late_ns, dtype=np.int64)[SKIP_TICKS:] / 1e3  # µs
    p50, p90, p99, p999 = np.percentile(late, [50, 90, 99, 99.9])
    conn.send(
        {
            "result": dict(
                load=load,
                duration_s=wall,
                ticks=ticks,
                ticks_per_s=ticks / wall,
                cpu_share=cpu / wall,
                switch_interval_s=sys.getswitchinterval(),
                late_us=dict(
                    n=len(late),
                    p50=float(p50),
                    p90=float(p90),
                    p99=float(p99),
                    p999=float(p999),
                    max=float(late.max()),
                    over_period=int((late > PERIOD_US).sum()),
                ),
                timing=loop.timing(),
                errors=loop.errors,
                shell=dict(shell, cpu_share=shell["cpu_s"] / wall),
            )
        }
    )


# ---------------------------------------------------------------------------
# 3. Trial parameters and haptic features
# ---------------------------------------------------------------------------


def params_case(conn: Any, sim_s: float, reps: int) -> None:
    from services.haptics.parameters import TrialRecord, trial_parameters
    from services.haptics.trials import TrialAssembler
    from services.haptics.variables import haptic_features

    n_ticks = round(sim_s * RATE)
    run = simulate(n_ticks, MODES["adaptive"])
    # what the service feeds: float32 rows off the loop, back to float64
    rows = run["rows"].astype(np.float32).astype(np.float64)
    blocks = run["blocks"]

    def assemble() -> tuple[TrialAssembler, list[Any]]:
        asm = TrialAssembler(RATE, horizon_s=sim_s + 1.0)
        asm.new_period(0)
        done = []
        for b, (events, line) in enumerate(blocks):
            asm.feed(rows[b * CHUNK_N : (b + 1) * CHUNK_N], events, line)
            done.extend(asm.completed())
        return asm, done

    asm, done = assemble()
    records = []
    for tr in done:  # rebuilt as TrialAssembler._finish does (all rows are still held)
        i0 = math.floor(tr.t_spawn * RATE)
        i1 = math.ceil((tr.t_end + asm.tail_s) * RATE) + 1
        first, data = asm.rows.get(i0, i1)
        line = tr.line or ((math.nan,) * 3, (math.nan,) * 3)
        records.append(
            TrialRecord(
                t=(first + np.arange(len(data))) / RATE,
                data=data,
                t_spawn=tr.t_spawn,
                t_centre=tr.t_centre,
                t_catch=tr.t_catch,
                t_grasp=tr.t_grasp,
                t_release=tr.t_release,
                t_place=tr.t_place,
                caught=tr.caught,
                placed=tr.placed,
                ball_x=tr.ball_x,
                line_start=np.asarray(line[0], dtype=float),
                line_end=np.asarray(line[1], dtype=float),
                target=np.asarray(line[1], dtype=float),
            )
        )
    # the rebuilt records give the assembler's results (a check on the rebuild)
    same = all(
        tr.result is not None
        and np.array_equal(np.asarray(tr.result.values), np.asarray(trial_parameters(r).values),
                           equal_nan=True)
        for tr, r in zip(done, records, strict=True)
    )  # fmt: skip
    n_valid = [int(sum(trial_parameters(r).valid)) for r in records]
    window = rows[-round(FEATURE_WINDOW_S * RATE) :]
    fns = {
        "trial_parameters": lambda: [trial_parameters(r) for r in records],
        "haptic_features": lambda: haptic_features(window, RATE),
        "TrialAssembler end to end": assemble,
    }
    for fn in fns.values():
        fn()
    wall: dict[str, list[float]] = {k: [] for k in fns}
    for rep in range(reps):
        order = list(fns)
        order = order[rep % len(order) :] + order[: rep % len(order)]
        for k in order:
            t0 = time.perf_counter()
            fns[k]()
            wall[k].append(time.perf_counter() - t0)
    conn.send(
        {
            "result": dict(
                sim_s=sim_s,
                trials=len(records),
                errors=[tr.error for tr in done if tr.error],
                rebuilt_match=same,
                valid_parameters=n_valid,
                samples_per_trial=[len(r.t) for r in records],
                window_samples=len(window),
                wall_s=wall,
            )
        }
    )


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------


def fmt(x: float, digits: int = 3) -> str:
    if x != x:
        return "—"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default="bench-results/haptics.json", help="JSON results file")
    ap.add_argument("--quick", action="store_true", help="a short smoke run")
    args = ap.parse_args(argv)
    quick = args.quick
    step_ticks, step_reps = (5_000, 3) if quick else (10_000, 5)
    loop_s, loop_reps = (2.0, 1) if quick else (6.0, 3)
    sim_s, param_reps = (61.0, 2) if quick else (61.0, 5)
    started = time.monotonic()
    info = machine(("msgspec", "numpy", "scipy"))
    print(
        f"haptics benchmark ({'quick' if quick else 'full'}): {info['nproc']} CPUs, "
        f"Python {info['python']}, {info['versions']}",
        flush=True,
    )

    # 1. step cost
    step = in_worker("step_case", 300, n_ticks=step_ticks, reps=step_reps)
    print(f"  step cost done at {time.monotonic() - started:.0f} s", flush=True)

    # 2. loop jitter (conditions interleaved, each run in a fresh process)
    loop_runs: dict[str, list[dict[str, Any] | None]] = {k: [] for k in LOADS}
    for rep in range(loop_reps):
        labels = list(LOADS) if rep % 2 == 0 else list(LOADS)[::-1]
        for label in labels:
            loop_runs[label].append(
                in_worker("loop_case", loop_s + 60, load=label, duration_s=loop_s)
            )
        print(
            f"  loop repetition {rep + 1}/{loop_reps} done at {time.monotonic() - started:.0f} s",
            flush=True,
        )

    # 3. parameters
    params = in_worker("params_case", 300, sim_s=sim_s, reps=param_reps)
    print(f"  parameters done at {time.monotonic() - started:.0f} s", flush=True)

    # -- summaries
    goals: list[dict[str, Any]] = []
    step_summary: dict[str, Any] | None = None
    if step:
        med = {k: median(v) for k, v in step["us"].items()}
        ref = med["reference"]
        step_summary = dict(
            n_ticks=step["n_ticks"],
            us=med,
            times_reference={k: v / ref for k, v in med.items()},
            period_share={k: v / PERIOD_US for k, v in med.items()},
            per_call_us=step["per_call_us"],
            movements=step["movements"],
            runs=step["us"],
        )
    loop_summary: dict[str, Any] = {}
    for label, runs in loop_runs.items():
        good = [r for r in runs if r]
        keys = ("p50", "p90", "p99", "p999", "max", "over_period")
        late = {k: median([r["late_us"][k] for r in good]) for k in keys}
        loop_summary[label] = dict(
            load=LOADS[label],
            late_us=late,
            ticks_per_s=median([r["ticks_per_s"] for r in good]),
            cpu_share=median([r["cpu_share"] for r in good]),
            shell_cpu_share=median([r["shell"]["cpu_share"] for r in good]),
            runs=runs,
        )
        p99 = late["p99"]
        goals.append(
            dict(
                goal=f"control loop, {label}: p99 tick lateness ≤ {GOAL_P99_US:g} µs (1 period)",
                value=p99,
                target=GOAL_P99_US,
                unit="µs",
                met=bool(p99 == p99 and p99 <= GOAL_P99_US),
            )
        )
    param_summary: dict[str, Any] | None = None
    if params:
        w = {k: median(v) for k, v in params["wall_s"].items()}
        n_tr = params["trials"]
        param_summary = dict(
            sim_s=params["sim_s"],
            trials=n_tr,
            rebuilt_match=params["rebuilt_match"],
            errors=params["errors"],
            median_samples_per_trial=median([float(x) for x in params["samples_per_trial"]]),
            median_valid_parameters=median([float(x) for x in params["valid_parameters"]]),
            trials_per_s=n_tr / w["trial_parameters"] if n_tr else math.nan,
            ms_per_trial=w["trial_parameters"] / n_tr * 1e3 if n_tr else math.nan,
            windows_per_s=1.0 / w["haptic_features"],
            ms_per_window=w["haptic_features"] * 1e3,
            assembler_s=w["TrialAssembler end to end"],
            assembler_share=w["TrialAssembler end to end"] / params["sim_s"],
            runs=params,
        )

    # -- print
    print()
    if step_summary:
        s = step_summary
        print(
            f"Per-tick cost, µs per call: median of {step_reps} interleaved passes over "
            f"{s['n_ticks']} recorded ticks ({s['n_ticks'] / RATE:g} s at 1 kHz); "
            "× ref. = ÷ MinimumJerkTracker.step alone"
        )
        rows = []
        labels = {
            "reference": "MinimumJerkTracker.step (reference alone)",
            **{f"controller {k}": f"AssistanceController.step, {k}" for k in MODES},
            "robot tick+command": "SimulatedRobot.tick + command",
            "robot tick+context_of+command": "SimulatedRobot.tick + context_of + command",
        }
        for k, label in labels.items():
            pc = (
                s["per_call_us"].get(k.removeprefix("controller "), {})
                if k.startswith("controller")
                else {}
            )
            rows.append(
                [
                    label,
                    f"{s['us'][k]:.2f}",
                    f"{s['times_reference'][k]:.1f}×",
                    f"{s['period_share'][k] * 100:.2f} %",
                    fmt(pc.get("p99", math.nan), 4),
                    fmt(pc.get("max", math.nan), 4),
                ]
            )
        print(table(["per tick", "µs", "× ref.", "of 1 ms", "p99 µs (1 call)", "max µs"], rows))
        mv = ", ".join(f"{k} {a}/{b}" for k, (a, b) in s["movements"].items())
        print(f"movements started/reached in the recorded traces: {mv}")
        print()
    print(
        f"Control loop at 1 kHz (ControlLoop(SimulatedRobot(), AssistanceController(), "
        f"chunk_n={CHUNK_N}), {loop_s:g} s per run, median of {loop_reps}; lateness of the "
        f"tick start after its due time, µs, first {SKIP_TICKS} ticks left out)"
    )
    rows = []
    for label, s in loop_summary.items():
        late = s["late_us"]
        rows.append(
            [
                label,
                *(fmt(late[k], 4) for k in ("p50", "p90", "p99", "max")),
                f"{late['over_period']:.0f}",
                f"{s['ticks_per_s']:.1f}",
                f"{s['cpu_share'] * 100:.1f} %",
                f"{s['shell_cpu_share'] * 100:.1f} %",
                " ".join(fmt(r["late_us"]["p99"], 4) if r else "—" for r in s["runs"]),
            ]
        )
    print(
        table(
            [
                "beside the loop",
                *("p50", "p90", "p99", "max", "> 1 ms"),
                *("ticks/s", "CPU", "shell", "p99 of each run"),
            ],
            rows,
        )
    )
    for label, desc in LOADS.items():
        good = [r for r in loop_runs[label] if r]
        wins = sum(r["shell"]["windows"] for r in good)
        print(f"  {label}: {desc}" + (f" ({wins:.0f} window(s) in all)" if wins else ""))
    print(
        "  CPU = process CPU time ÷ wall time (share of one core), shell = the load thread's "
        f"own share; GIL switch interval {sys.getswitchinterval() * 1e3:g} ms"
    )
    print()
    if param_summary:
        p = param_summary
        print(
            f"Parameter extraction: {p['trials']} trials cut by TrialAssembler from "
            f"{p['sim_s']:g} s of a closed-loop SimulatedRobot run (median "
            f"{p['median_samples_per_trial']:.0f} samples each), median of {param_reps}"
        )
        rows = [
            [
                f"trial_parameters, {p['trials']} TrialRecords",
                f"{p['ms_per_trial']:.2f} ms/trial",
                f"{p['trials_per_s']:.0f} trials/s",
            ],
            [
                f"haptic_features, {FEATURE_WINDOW_S:g} s window at 1 kHz",
                f"{p['ms_per_window']:.1f} ms/window",
                f"{p['windows_per_s']:.1f} windows/s",
            ],
            [
                f"TrialAssembler end to end ({p['sim_s']:g} s, {CHUNK_N}-tick blocks)",
                f"{p['assembler_s'] * 1e3:.0f} ms",
                f"{p['assembler_share'] * 100:.2f} % of real time",
            ],
        ]
        print(table(["work", "cost", "rate"], rows))
        print(
            f"rebuilt records match the assembler's results: {p['rebuilt_match']}; "
            f"median valid parameters per trial {p['median_valid_parameters']:.0f} of 9; "
            f"errors: {p['errors'] or 'none'}"
        )
        print()
    for g in goals:
        v = g["value"]
        print(
            f"{'PASS' if g['met'] else 'MISS'}  {g['goal']}: "
            f"{'n/a' if v != v else f'{v:.0f} ' + g['unit']}"
        )
    failed = (
        (step is None)
        + sum(r is None for runs in loop_runs.values() for r in runs)
        + (params is None)
    )
    if failed:
        print(f"({failed} case(s) failed and were left out; see the messages above)")
    wall = time.monotonic() - started
    print(f"total {wall:.0f} s")

    doc = dict(
        benchmark="haptics",
        date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        mode="quick" if quick else "full",
        wall_s=round(wall, 1),
        machine=info,
        setup=dict(
            rate=RATE,
            step=dict(ticks=step_ticks, repetitions=step_reps),
            loop=dict(
                duration_s=loop_s,
                repetitions=loop_reps,
                chunk_n=CHUNK_N,
                skipped_first_ticks=SKIP_TICKS,
                loads=LOADS,
            ),
            parameters=dict(simulated_s=sim_s, repetitions=param_reps, window_s=FEATURE_WINDOW_S),
        ),
        step=step_summary,
        loop=loop_summary,
        parameters=param_summary,
        goals=goals,
        failed_cases=failed,
    )
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
