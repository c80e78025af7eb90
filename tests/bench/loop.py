"""Closed-loop benchmark: period end → difficulty applied in the game, per controller.

Run with ``.venv/bin/python tests/bench/loop.py [--quick] [--out FILE]``.
See ``tests/bench/README.md`` for how to read the figures.

Each controller gets its own set of fresh *worker processes* (spawned, killed by pid
when they overrun), zenoh peers on TCP 127.0.0.1: the ``ScenarioBridge`` service,
the controller's services (``StateEstimator`` for ada; ``StateEstimator`` with
``controller = "none"`` feeding ``RlAgent`` for rl; nothing for the protocol
baseline), and a *game* process that plays a short session over the bridge's
WebSocket, publishes the period's synthetic physio and haptic features the moment a
period ends, answers every question at once, and times ``end_period`` →
``set_difficulty`` (and, on the bus, ``PeriodEnd`` → ``DifficultyApplied``). Nothing
is asserted: the figures are printed and recorded in the JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import math
import os
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import (
    CaseFailed,
    free_port,
    machine,
    make_lab,
    run_in_worker,
    start_router,
    table,
    write_json,
)
from benchlib import Worker as _Worker

LEVELS = (1, 10)
REST_S = 0.2
ANSWER_TIMEOUT_S = 0.5
DEADLINE_S = 3.0
BALLS = 4  # per period
CONTROLLERS = ("protocol", "ada", "rl")
SERVICES = {
    "protocol": ("scenario_bridge",),
    "ada": ("scenario_bridge", "state_estimator"),
    "rl": ("scenario_bridge", "state_estimator", "rl_agent"),
}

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
# The station side: one service per process
# ---------------------------------------------------------------------------


def loop_config(
    prefix: str, listen: int, connect: list[int], sets: list[str], lab: str = "", role: str = ""
) -> Any:
    """A service's config: a peer on TCP 127.0.0.1, or with ``lab`` a client of the lab's
    router as the identity ``bed1.<role>`` (TLS, access control)."""
    from common.config import load

    if lab:
        own = [f'zenoh.config_file="{lab}/bed1/{role}.json5"', 'station="bed1"']
        return load(None, ['prefix="mimics"', *own, "up.stats_interval_s=60.0", *sets])
    base = [
        f'prefix="{prefix}"',
        'zenoh.mode="peer"',
        f'zenoh.listen=["tcp/127.0.0.1:{listen}"]',
        "zenoh.multicast=false",
        "up.stats_interval_s=60.0",
    ]
    if connect:
        eps = ", ".join(f'"tcp/127.0.0.1:{p}"' for p in connect)
        base.append(f"zenoh.connect=[{eps}]")
    return load(None, base + sets)


def service_sets(controller: str, n_periods: int, period_s: float) -> dict[str, list[str]]:
    """The ``--set`` overrides of each service for one controller's run."""
    b = "service.scenario_bridge"
    return {
        "scenario_bridge": [
            f"{b}.port=0", f'{b}.controller="{controller}"', f"{b}.rest_s={REST_S}",
            f"{b}.n_periods={n_periods}", f"{b}.period_s={period_s}",
            f"{b}.answer_timeout_s={ANSWER_TIMEOUT_S}", f"{b}.deadline_s={DEADLINE_S}",
            f"{b}.seed=1", f"{b}.start_level=5",
            # the session starts once the services of this run are alive
            f"{b}.wait_for={list(SERVICES[controller][1:])}".replace("'", '"'),
        ],
        "state_estimator": [
            f'service.state_estimator.controller="{"ada" if controller == "ada" else "none"}"',
            f"service.state_estimator.levels=[{LEVELS[0]}, {LEVELS[1]}]",
        ],
        "rl_agent": [
            # decision_s/decisions (the time input) stay at their defaults: decision_s must
            # be at least one ball period of the training environment (~1.6 s at level 1)
            "service.rl_agent.seed=1",
            f"service.rl_agent.levels=[{LEVELS[0]}, {LEVELS[1]}]",
        ],
    }  # fmt: skip


def _stop_on_message(conn: Any, loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> None:
    """A thread: set ``stop`` when the parent sends anything (or the pipe closes)."""
    with contextlib.suppress(EOFError, OSError):
        conn.recv()
    with contextlib.suppress(RuntimeError):
        loop.call_soon_threadsafe(stop.set)


def service_server(
    conn: Any,
    service: str,
    prefix: str,
    port: int,
    connect: list[int],
    sets: list[str],
    lab: str = "",
) -> None:
    from common.service import run_service

    if service == "scenario_bridge":
        from services.scenario_bridge.service import ScenarioBridge as cls
    elif service == "state_estimator":
        from services.state_estimator.service import StateEstimator as cls  # type: ignore[assignment]
    else:
        from services.rl_agent.service import RlAgent as cls  # type: ignore[assignment]
    config = loop_config(prefix, port, connect, sets, lab, service)

    async def main() -> int:
        stop = asyncio.Event()
        threading.Thread(
            target=_stop_on_message, args=(conn, asyncio.get_running_loop(), stop), daemon=True
        ).start()
        return await run_service(cls, config, stop=stop, install_signals=False)

    code = asyncio.run(main())
    with contextlib.suppress(OSError):
        conn.send({"result": dict(exit_code=code)})


# ---------------------------------------------------------------------------
# The game: WebSocket to the bridge, synthetic features on the bus
# ---------------------------------------------------------------------------

#: a plausible rest baseline; the period's window is this with a few % of noise
PHYSIO_REST = {
    "mean_hr_bpm": 75.0, "nn_min_ms": 700.0, "nn_max_ms": 920.0, "nn_range_ms": 220.0,
    "sdnn_ms": 50.0, "rmssd_ms": 38.0, "pnn50_pct": 18.0, "hf_ms2": 480.0, "lf_ms2": 820.0,
    "lf_hf": 1.7, "scl_mean_us": 5.0, "scl_end_us": 5.1, "scl_change_us": 0.1,
    "scr_rate_per_min": 3.0, "scr_amp_mean_us": 0.3, "scr_amp_sd_us": 0.1,
    "resp_rate_mean_bpm": 15.0, "resp_rate_sd_bpm": 2.0, "temp_mean_c": 33.0,
    "temp_end_c": 33.1,
}  # fmt: skip
HAPTIC_BASE = {
    "force_mean_n": 5.0, "velocity_mean_ms": 0.12, "accel_mean_ms2": 0.6, "work_total_j": 12.0,
    "pos_mean_freq_hz": 0.8, "vel_mean_freq_hz": 1.2, "acc_mean_freq_hz": 2.0,
    "force_mean_freq_hz": 1.5,
}  # fmt: skip


def percentiles_ms(values_ns: list[int]) -> dict[str, float]:
    v = np.asarray(values_ns, dtype=float) / 1e6
    if len(v) == 0:
        return dict(n=0, p50=math.nan, p90=math.nan, p99=math.nan, max=math.nan)
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return dict(n=len(v), p50=float(p50), p90=float(p90), p99=float(p99), max=float(v.max()))


def game_client(
    conn: Any,
    controller: str,
    prefix: str,
    port: int,
    connect: list[int],
    services: list[str],
    n_periods: int,
    period_s: float,
    lab: str = "",
) -> None:
    from websockets.asyncio.client import connect as ws_connect

    from common import game_protocol as p
    from common import messages as m
    from common.bus import Bus
    from common.features import HAPTIC_NAMES, PHYSIO_NAMES

    config = loop_config(prefix, port, connect, [], lab, "acquisition")
    k = config.keys()
    rng = np.random.default_rng(11)
    pc = time.perf_counter_ns
    features = controller != "protocol"

    def fv(family: str, window: str, period: int, names: Any, vals: dict[str, float],
           noise: float) -> m.FeatureVector:  # fmt: skip
        now = time.time_ns()
        values = [float(vals[n] * (1.0 + noise * rng.standard_normal())) for n in names]
        return m.FeatureVector(
            family=family, window=window, t_start_ns=now - round(period_s * 1e9), t_end_ns=now,
            names=list(names), values=values, valid=[True] * len(values), period=period,
        )  # fmt: skip

    async def main() -> dict[str, Any]:
        async with contextlib.AsyncExitStack() as stack:

            async def join(role: str) -> Bus:
                settings = loop_config(prefix, port, connect, [], lab, role).zenoh
                return await stack.enter_async_context(await Bus.open(settings))

            # in a lab, what the game process does is three identities' work: the
            # acquisition's and the haptics' features, and the operator's control queries
            bus = await join("acquisition")
            hap_bus, op_bus = (await join("haptics"), await join("operator")) if lab else (bus, bus)
            for name in services:  # every service of this run is up
                watch = bus.watch_alive(k.health(name))
                while True:
                    _, alive = await watch.next(60)
                    if alive:
                        break
            events = bus.subscribe(k.game_events(), m.GameEvent, maxlen=4096)
            physio = bus.publisher(k.features("physio"), m.FeatureVector, congestion="block")
            haptic = hap_bus.publisher(k.features("haptic"), m.FeatureVector, congestion="block")
            if features:
                for pub in (physio, haptic):
                    if not await pub.wait_matched(10):
                        raise RuntimeError("the estimator does not subscribe to the features")

            async def control(name: str) -> dict[str, str]:
                with contextlib.suppress(Exception):
                    r = await op_bus.query(k.control(name), m.ControlReply, timeout=3,
                                           payload=m.ControlRequest(set={}))  # fmt: skip
                    return dict(r[0].message.settings)
                return {}

            ws_port = int((await control("scenario_bridge"))["port"])
            # bus side: arrivals in this process, and the bridge's own stamps
            pe_pc: dict[int, int] = {}
            pe_stamp: dict[int, int] = {}
            da_pc: dict[int, int] = {}
            da_stamp: dict[int, int] = {}
            applied: dict[int, dict[str, Any]] = {}
            extra_applied = [0]

            async def consume() -> None:
                async for ev in events:
                    now = pc()
                    if isinstance(ev, m.PeriodEnd) and ev.kind == "task":
                        pe_pc[ev.period], pe_stamp[ev.period] = now, ev.t_ns
                    elif isinstance(ev, m.DifficultyApplied):
                        if ev.period in da_pc:
                            extra_applied[0] += 1
                            continue
                        da_pc[ev.period], da_stamp[ev.period] = now, ev.t_ns
                        applied[ev.period] = dict(
                            level=ev.level, previous=ev.previous, source=ev.source,
                            held=ev.held, reason=ev.reason,
                        )  # fmt: skip

            consumer = asyncio.create_task(consume())
            # game side
            end_pc: dict[int, int] = {}
            answer_pc: dict[int, int] = {}
            set_pc: dict[int, int] = {}
            set_sources: dict[int, str] = {}
            late_sets = [0]  # a set_difficulty with no period awaiting one
            awaiting: list[int | None] = [None]
            ball = [0]
            ball_task: asyncio.Task[None] | None = None
            t0 = time.monotonic()
            async with ws_connect(f"ws://127.0.0.1:{ws_port}") as ws:

                async def play(level: int) -> None:
                    gap = period_s * 0.6 / BALLS
                    for _ in range(BALLS):
                        await asyncio.sleep(gap)
                        ball[0] += 1
                        b = ball[0]

                        def t() -> float:
                            return time.monotonic() - t0

                        x = float(rng.uniform(-0.2, 0.2))
                        frames: list[Any] = [
                            p.BallSpawned(ball=b, t=t(), x=x, speed=0.3, level=level)
                        ]
                        if rng.random() < 0.75:
                            frames.append(p.BallCaught(ball=b, t=t(), reaction_time_s=0.4))
                            frames.append(p.BallPlaced(ball=b, t=t(),
                                                       success=bool(rng.random() < 0.8),
                                                       error_m=0.01))  # fmt: skip
                        else:
                            frames.append(p.BallMissed(ball=b, t=t()))
                        for f in frames:
                            await ws.send(p.encode(f))

                await ws.send(p.encode(p.Hello(game="bench", protocol=1, levels=LEVELS)))
                async for data in ws:
                    now = pc()
                    frame = p.decode_bridge(data)
                    if isinstance(frame, p.EndPeriod):
                        if ball_task is not None:
                            ball_task.cancel()
                        if frame.period > 0:  # a task period
                            end_pc[frame.period] = now
                            awaiting[0] = frame.period
                            if features:  # what acquisition and haptics would publish now
                                physio.put(fv("physio", "rest", frame.period, PHYSIO_NAMES,
                                              PHYSIO_REST, 0.0))  # fmt: skip
                                physio.put(fv("physio", "period", frame.period, PHYSIO_NAMES,
                                              PHYSIO_REST, 0.05))  # fmt: skip
                                haptic.put(fv("haptic", "period", frame.period, HAPTIC_NAMES,
                                              HAPTIC_BASE, 0.1))  # fmt: skip
                    elif isinstance(frame, p.AskPreference):
                        answer = str(rng.choice(["harder", "easier", "same"]))
                        await ws.send(p.encode(p.Answer(period=frame.period, answer=answer)))  # type: ignore[arg-type]
                        answer_pc[frame.period] = pc()
                    elif isinstance(frame, p.SetDifficulty):
                        per = awaiting[0]
                        if per is not None and per not in set_pc:
                            set_pc[per], set_sources[per] = now, frame.source
                        else:
                            late_sets[0] += 1
                    elif isinstance(frame, p.StartPeriod):
                        if frame.kind == "task":
                            ball_task = asyncio.create_task(play(frame.level))
                    elif isinstance(frame, p.EndSession):
                        break
            await asyncio.sleep(0.5)  # the last events
            consumer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await consumer
            stats = {name: await control(name) for name in services}
            periods = list(range(1, n_periods + 1))

            def diffs(end: dict[int, int], start: dict[int, int]) -> list[int]:
                return [end[q] - start[q] for q in periods if q in end and q in start]

            return dict(
                periods=n_periods,
                ws_ns=diffs(set_pc, end_pc),
                ws_answer_ns=diffs(set_pc, answer_pc),
                bus_ns=diffs(da_pc, pe_pc),
                stamp_ns=diffs(da_stamp, pe_stamp),
                ended=len(end_pc),
                set_difficulty=len(set_pc),
                late_sets=late_sets[0],
                applied=len(applied),
                held=sum(a["held"] for a in applied.values()),
                sources=sorted({a["source"] for a in applied.values()}),
                extra_applied=extra_applied[0],
                stats=stats,
            )

    conn.send({"result": asyncio.run(main())})


def loop_case(
    controller: str, n_periods: int, period_s: float, lab: str = ""
) -> dict[str, Any] | None:
    prefix = "mimics" if lab else f"bench-loop-{uuid.uuid4().hex[:8]}"
    names = SERVICES[controller]
    sets = service_sets(controller, n_periods, period_s)
    ports = [free_port() for _ in range(len(names) + 1)]
    servers: list[Worker] = []
    game: Worker | None = None
    try:
        for i, name in enumerate(names):  # a full mesh: each peer connects to the earlier ones
            servers.append(Worker("service_server", service=name, prefix=prefix, port=ports[i],
                                  connect=ports[:i], sets=sets[name], lab=lab))  # fmt: skip
        game = Worker("game_client", controller=controller, prefix=prefix, port=ports[-1],
                      connect=ports[:-1], services=list(names), n_periods=n_periods,
                      period_s=period_s, lab=lab)  # fmt: skip
        budget = 60 + REST_S + n_periods * (period_s + ANSWER_TIMEOUT_S) * 1.5
        res = game.expect("result", budget)
        res["exit_codes"] = {}
        for name, srv in zip(names, servers, strict=True):
            srv.send(stop=True)
            res["exit_codes"][name] = srv.expect("result", 15)["exit_code"]
        return res  # type: ignore[no-any-return]
    except CaseFailed as exc:
        print(f"  ! loop {controller}: {str(exc).strip().splitlines()[-1]}",
              file=sys.stderr, flush=True)  # fmt: skip
        for w in [*servers, *([game] if game else [])]:
            w.kill()
        return None
    finally:
        for srv in servers:
            srv.send(stop=True)
            srv.stop()
        if game is not None:
            game.stop()


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------


def fmt(x: float, digits: int = 3) -> str:
    if x != x:
        return "—"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"


LABELS = {
    "protocol": "protocol (answer → set_difficulty, baseline)",
    "ada": "ada (features → StateEstimator → command)",
    "rl": "rl (features → StateEstimator → compact → RlAgent)",
}


def summarise(runs: dict[str, dict[str, Any] | None]) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    for controller, r in runs.items():
        if r is None:
            summary[controller] = None
            continue
        summary[controller] = dict(
            ws_ms=percentiles_ms(r["ws_ns"]),
            ws_from_answer_ms=percentiles_ms(r["ws_answer_ns"]),
            bus_ms=percentiles_ms(r["bus_ns"]),
            bus_stamp_ms=percentiles_ms(r["stamp_ns"]),
            **{k: v for k, v in r.items() if not k.endswith("_ns")},
        )
    return summary


TRANSPORTS = {
    "tcp": "zenoh peers on TCP 127.0.0.1 (full mesh), multicast off",
    "tls": "clients of a lab router (`mimics lab init`: TLS, client certificates, access "
    "control), each process as its own identity, on 127.0.0.1",
}


def report(summary: dict[str, Any], transport: str, n_periods: int, period_s: float) -> None:
    print()
    print(
        f"Period end → difficulty applied, ms, {transport}: one session per controller, "
        f"{n_periods} task periods of {period_s:g} s (rest {REST_S:g} s, answer timeout "
        f"{ANSWER_TIMEOUT_S:g} s, deadline {DEADLINE_S:g} s); every service in its own "
        f"process, {TRANSPORTS[transport]}; the game answers each question at once"
    )
    rows = []
    for controller in CONTROLLERS:
        s = summary[controller]
        if s is None:
            rows.append([LABELS[controller], *["failed"] * 7])
            continue
        w = s["ws_ms"]
        rows.append(
            [
                LABELS[controller],
                *(fmt(w[q]) for q in ("p50", "p90", "p99", "max")),
                f"{s['set_difficulty']}/{s['ended']}",
                str(s["held"]),
                str(s["late_sets"]),
            ]
        )
    print("game side (WebSocket): end_period received → set_difficulty received")
    print(table(["controller", "p50", "p90", "p99", "max", "decisions", "held", "late"], rows))
    rows = []
    for controller in CONTROLLERS:
        s = summary[controller]
        if s is None:
            rows.append([LABELS[controller], *["failed"] * 6])
            continue
        b, st = s["bus_ms"], s["bus_stamp_ms"]
        rows.append(
            [
                LABELS[controller],
                *(fmt(b[q]) for q in ("p50", "p90", "p99", "max")),
                fmt(st["p50"]),
                f"{s['applied']}/{s['periods']}",
            ]
        )
    print()
    print("bus side (game/events): PeriodEnd received → DifficultyApplied received")
    print(table(["controller", "p50", "p90", "p99", "max", "stamps p50", "applied"], rows))
    base = summary["protocol"]
    if base is not None:
        a = base["ws_from_answer_ms"]
        print(
            f"  protocol, answer sent → set_difficulty: p50 {fmt(a['p50'])}, "
            f"p99 {fmt(a['p99'])} ms; stamps = DifficultyApplied.t_ns − PeriodEnd.t_ns "
            "(both stamped in the bridge)"
        )
        for controller in ("ada", "rl"):
            s = summary[controller]
            if s is not None:
                print(
                    f"  {controller} adds {fmt(s['ws_ms']['p50'] - base['ws_ms']['p50'])} ms "
                    "at p50 over the protocol baseline (game side)"
                )
    for controller in CONTROLLERS:
        s = summary[controller]
        if s is None:
            continue
        st = s["stats"]
        parts = [f"bridge decisions {st.get('scenario_bridge', {}).get('decisions')}, "
                 f"ignored {st.get('scenario_bridge', {}).get('ignored')}"]  # fmt: skip
        if "state_estimator" in st:
            e = st["state_estimator"]
            parts.append(
                f"estimator classified {e.get('classified')}, unknown {e.get('unknown')}, "
                f"learned {e.get('learned')}"
            )
        if "rl_agent" in st:
            r = st["rl_agent"]
            parts.append(f"rl decisions {r.get('decisions')}, rejected {r.get('rejected')}")
        codes = ",".join(str(c) for c in s["exit_codes"].values())
        print(f"  {controller}: " + "; ".join(parts) + f"; exit codes {codes}")


def main(argv: list[str] | None = None) -> int:
    import shutil
    import tempfile

    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default="bench-results/loop.json", help="JSON results file")
    ap.add_argument("--quick", action="store_true", help="a short smoke run")
    ap.add_argument("--transport", choices=("tcp", "tls", "both"), default="both",
                    help="TCP peers, a lab's TLS router with access control, or both")  # fmt: skip
    args = ap.parse_args(argv)
    quick = args.quick
    n_periods, period_s = (8, 1.0) if quick else (40, 1.0)
    transports = ("tcp", "tls") if args.transport == "both" else (args.transport,)
    if "tls" in transports and shutil.which("openssl") is None:
        print("  ! no openssl: the TLS cases are left out", file=sys.stderr)
        transports = tuple(t for t in transports if t != "tls")
    started = time.monotonic()
    info = machine(("eclipse-zenoh", "msgspec", "numpy", "websockets"))
    print(
        f"loop benchmark ({'quick' if quick else 'full'}): {info['nproc']} CPUs, "
        f"Python {info['python']}, {info['versions']}",
        flush=True,
    )
    summaries: dict[str, dict[str, Any]] = {}
    for transport in transports:
        runs: dict[str, dict[str, Any] | None] = {}
        with tempfile.TemporaryDirectory(prefix="mimics-loop-") as tmp:
            lab, router = "", None
            if transport == "tls":
                port = free_port()
                lab = str(make_lab(Path(tmp), port))
                router = start_router("--zenoh-config", f"{lab}/router/router.json5")
            try:
                for controller in CONTROLLERS:
                    runs[controller] = loop_case(controller, n_periods, period_s, lab)
                    print(f"  {transport} {controller} done at "
                          f"{time.monotonic() - started:.0f} s", flush=True)  # fmt: skip
            finally:
                if router is not None:
                    router.terminate()
                    router.wait(10)
        summaries[transport] = summarise(runs)
    for transport, summary in summaries.items():
        report(summary, transport, n_periods, period_s)
    if len(summaries) == 2:
        rows = []
        for controller in CONTROLLERS:
            tcp, tls = summaries["tcp"][controller], summaries["tls"][controller]
            if tcp is None or tls is None:
                rows.append([controller, *["failed"] * 4])
                continue
            rows.append([controller, *(fmt(x[side][q]) for side in ("ws_ms", "bus_ms")
                                       for x in (tcp, tls) for q in ("p50",))])  # fmt: skip
        print()
        print("TCP against the lab's TLS router with access control, p50 ms (same run)")
        print(table(["controller", "game TCP", "game TLS", "bus TCP", "bus TLS"], rows))
    failed = sum(s is None for summary in summaries.values() for s in summary.values())
    if failed:
        print(f"({failed} case(s) failed and were left out; see the messages above)")
    wall = time.monotonic() - started
    print(f"total {wall:.0f} s")

    doc = dict(
        benchmark="loop",
        date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        mode="quick" if quick else "full",
        wall_s=round(wall, 1),
        machine=info,
        loadavg_at_end=[round(x, 2) for x in os.getloadavg()],
        setup=dict(
            n_periods=n_periods,
            period_s=period_s,
            rest_s=REST_S,
            answer_timeout_s=ANSWER_TIMEOUT_S,
            deadline_s=DEADLINE_S,
            balls_per_period=BALLS,
            levels=list(LEVELS),
            services={c: list(v) for c, v in SERVICES.items()},
            transports={t: f"{TRANSPORTS[t]}; the game on the bridge's WebSocket"
                        for t in summaries},
        ),
        loop=summaries,
        failed_cases=failed,
    )
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
