"""RL agent benchmark: act + learn cost per step, Mountain Car steps/s, state → command round trip.

Run with ``.venv/bin/python tests/bench/rl.py [--quick] [--out FILE]``.
See ``tests/bench/README.md`` for how to read the figures.

Every case runs in a fresh *worker process* (spawned, killed by pid when it
overruns). Timed variants are interleaved within their worker (the order rotates
every repetition) and the medians reported, with a baseline measured in the same
worker (the tile coder alone; for the round trip, an echo peer with no agent).
Nothing is asserted: the published Mountain Car check is printed as a PASS/MISS
line and recorded in the JSON.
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
    median,
    run_in_worker,
    table,
    write_json,
)
from benchlib import Worker as _Worker

MC_LAM, MC_ALPHA = 0.9, 1.0
MC_CHECK = (165.0, 215.0)  # mean steps/episode over the first 50 episodes, λ = 0.9, α·8 = 1
RT_RATE_HZ = 20.0
RT_WARMUP = 10  # periods sent (and answered) before the timed ones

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
# 1. act + learn cost per step, against the tile coder alone
# ---------------------------------------------------------------------------


def mc_trajectory(n_steps: int, seed: int = 0) -> list[tuple[tuple[float, float], bool]]:
    """Observations and episode ends of a learning Mountain Car agent (the book's run)."""
    from services.rl_agent.mountain_car import MountainCar, mountain_car_agent

    agent = mountain_car_agent(MC_LAM, MC_ALPHA, seed)
    env = MountainCar([seed, 1])
    out: list[tuple[tuple[float, float], bool]] = []
    while len(out) < n_steps:
        obs = env.reset()
        out.append((obs, False))  # an episode's start: done=False marks nothing here
        action: int | None = agent.start(obs)
        while len(out) < n_steps:
            obs, reward, done = env.step(action)  # type: ignore[arg-type]
            out.append((obs, done))
            action = agent.step(reward, obs, done)
            if done:
                break
    return out


def episodes_of(traj: list[tuple[Any, bool]]) -> list[list[Any]]:
    """Split a trajectory into episodes: [start obs, obs…] (the last one ends with done)."""
    eps: list[list[Any]] = []
    cur: list[Any] = []
    for obs, done in traj:
        cur.append(obs)
        if done:
            eps.append(cur)
            cur = []
    if cur:
        eps.append(cur)
    return eps


def step_case(conn: Any, n_steps: int, reps: int) -> None:
    from services.rl_agent.agent import AgentSettings, LambdaAgent
    from services.rl_agent.mountain_car import mountain_car_agent
    from services.rl_agent.policies import make_difficulty_agent
    from services.rl_agent.tiles import TabularStates

    rng = np.random.default_rng(5)
    pc = time.perf_counter_ns

    # tabular: a random walk on a 10 × 10 grid, episodes of 100 steps, reward −1
    n_tab = 100
    walk = np.cumsum(rng.integers(-1, 2, size=n_steps)) % n_tab
    tab_eps = [[int(s) for s in walk[i : i + 100]] for i in range(0, n_steps, 100)]
    # Mountain Car: the observations a learning agent visits, its episode ends
    mc_eps = episodes_of(mc_trajectory(n_steps))
    # difficulty agent: float32 observations as the service builds them, sessions of 20
    perf = rng.uniform(0.2, 1.0, n_steps)
    scl = np.clip(rng.normal(0.0, 1.5, n_steps), -4.0, 4.0)
    level = rng.integers(0, 10, n_steps) / 9.0
    t = (np.arange(n_steps) % 20) / 19.0
    answer = rng.integers(0, 3, n_steps) / 2.0  # easier / same / harder
    dobs = list(np.stack([perf, scl, level, t, answer], axis=1).astype(np.float32))
    diff_eps = [dobs[i : i + 20] for i in range(0, n_steps, 20)]
    rewards = (-rng.uniform(0.0, 2.0, n_steps)).tolist()

    def tab_agent() -> LambdaAgent:
        return LambdaAgent(3, TabularStates(n_tab), AgentSettings(epsilon=0.1), seed=1)

    makers = {
        "tabular": (tab_agent, tab_eps),
        "mountain car": (lambda: mountain_car_agent(MC_LAM, MC_ALPHA, 1), mc_eps),
        "difficulty": (lambda: make_difficulty_agent(1, task="preference"), diff_eps),
    }

    def learn(label: str) -> Any:
        make, eps = makers[label]
        n = sum(len(e) for e in eps)

        def run() -> tuple[int, int]:
            agent = make()  # untimed: a fresh table every pass
            start, step = agent.start, agent.step
            k = 0
            t0 = pc()
            for ep in eps:
                start(ep[0])
                last = len(ep) - 1
                for j in range(1, len(ep)):
                    step(rewards[k], ep[j], j == last)
                    k += 1
            return pc() - t0, n

        return run

    # acting agents: learnt on their trajectory once (non-zero weights, as in use)
    actors: dict[str, tuple[Any, list[Any]]] = {}
    for label, (make, eps) in makers.items():
        agent = make()
        k = 0
        for ep in eps:
            agent.start(ep[0])
            for j in range(1, len(ep)):
                agent.step(rewards[k], ep[j], j == len(ep) - 1)
                k += 1
        actors[label] = (agent, [o for ep in eps for o in ep])

    def act(label: str) -> Any:
        agent, obs = actors[label]

        def run() -> tuple[int, int]:
            a = agent.act
            t0 = pc()
            for o in obs:
                a(o)
            return pc() - t0, len(obs)

        return run

    def coder(label: str, method: str) -> Any:
        agent, obs = actors[label]
        fn = getattr(agent.features, method)

        def run() -> tuple[int, int]:
            t0 = pc()
            for o in obs:
                fn(o)
            return pc() - t0, len(obs)

        return run

    fns = {
        "coder mountain car active": coder("mountain car", "active"),
        "coder mountain car active_list": coder("mountain car", "active_list"),
        "coder difficulty active": coder("difficulty", "active"),
        "coder tabular active": coder("tabular", "active"),
        **{f"act {k}": act(k) for k in makers},
        **{f"step {k}": learn(k) for k in makers},
    }
    for fn in fns.values():  # warm-up
        fn()
    us: dict[str, list[float]] = {k: [] for k in fns}
    counts: dict[str, int] = {}
    for rep in range(reps):
        order = list(fns)
        order = order[rep % len(order) :] + order[: rep % len(order)]
        for k in order:
            ns, n = fns[k]()
            us[k].append(ns / 1e3 / n)
            counts[k] = n
    mc_agent = actors["mountain car"][0]
    conn.send(
        {
            "result": dict(
                us=us,
                calls=counts,
                episodes={k: len(v[1]) for k, v in makers.items()},
                features={
                    k: dict(n_features=a.features.n_features, n_active=a.features.n_active)
                    for k, (a, _) in actors.items()
                },
                mc_support=[len(s) for s in mc_agent._support],
            )
        }
    )


# ---------------------------------------------------------------------------
# 2. Mountain Car, the book's run: steps/s and the published check
# ---------------------------------------------------------------------------


def mc_case(conn: Any, seeds: list[int], episodes: int) -> None:
    from services.rl_agent.mountain_car import mountain_car_run

    mountain_car_run(MC_LAM, MC_ALPHA, 2, 99)  # warm-up (imports, first calls)
    runs = []
    for seed in seeds:
        c0, t0 = time.process_time(), time.perf_counter()
        lengths = mountain_car_run(MC_LAM, MC_ALPHA, episodes, seed)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        runs.append(
            dict(
                seed=seed,
                steps=sum(lengths),
                mean_steps=float(np.mean(lengths)),
                wall_s=wall,
                cpu_s=cpu,
                steps_per_s=sum(lengths) / wall,
                lengths=lengths,
            )
        )
    conn.send({"result": dict(episodes=episodes, runs=runs)})


# ---------------------------------------------------------------------------
# 3. state/compact → DifficultyCommand round trip over zenoh, two processes
# ---------------------------------------------------------------------------


def rt_config(prefix: str, listen_port: int, connect_port: int | None) -> Any:
    from common.config import load

    sets = [
        f'prefix="{prefix}"',
        'zenoh.mode="peer"',
        f'zenoh.listen=["tcp/127.0.0.1:{listen_port}"]',
        "zenoh.multicast=false",
        "up.stats_interval_s=60.0",
        "service.rl_agent.seed=1",
        # no game here to answer: the answer-free task, so a state is decided on arrival
        'service.rl_agent.task="performance"',
    ]
    if connect_port:
        sets.append(f'zenoh.connect=["tcp/127.0.0.1:{connect_port}"]')
    return load(None, sets)


def _stop_on_message(conn: Any, loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> None:
    """A thread: set ``stop`` when the parent sends anything (or the pipe closes)."""
    with contextlib.suppress(EOFError, OSError):
        conn.recv()
    with contextlib.suppress(RuntimeError):
        loop.call_soon_threadsafe(stop.set)


def rt_server(conn: Any, kind: str, prefix: str, port: int) -> None:
    """The answering peer: the RlAgent service itself, or an echo with no agent."""
    from common import messages as m
    from common.bus import Bus
    from common.service import run_service
    from services.rl_agent.service import RlAgent

    config = rt_config(prefix, port, None)

    async def echo(stop: asyncio.Event) -> int:
        k = config.keys()
        async with await Bus.open(config.zenoh) as bus:
            sub = bus.subscribe(k.state_compact(), m.CompactState, delivery="fifo")
            pub = bus.publisher(k.command_difficulty(), m.DifficultyCommand, congestion="block")
            bus.token(k.health("rl_agent"))

            async def serve() -> None:
                async for cs in sub:
                    pub.put(m.DifficultyCommand(source="rl", level=5, period=cs.period,
                                                reason="echo"))  # fmt: skip

            task = asyncio.create_task(serve())
            await stop.wait()
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        return 0

    async def main() -> int:
        stop = asyncio.Event()
        threading.Thread(
            target=_stop_on_message, args=(conn, asyncio.get_running_loop(), stop), daemon=True
        ).start()
        if kind == "echo":
            return await echo(stop)
        return await run_service(RlAgent, config, stop=stop, install_signals=False)

    code = asyncio.run(main())
    with contextlib.suppress(OSError):
        conn.send({"result": dict(exit_code=code)})


def rt_client(conn: Any, kind: str, prefix: str, port: int, peer: int, n: int) -> None:
    from common import messages as m
    from common.bus import Bus
    from services.state_estimator.service import COMPACT_NAMES

    config = rt_config(prefix, port, peer)
    k = config.keys()
    rng = np.random.default_rng(7)

    def compact(period: int, level: int) -> m.CompactState:
        row = {
            "decision": 0.5, "state": 1.0, "difficulty": float(level),
            "caught_pct": 0.0, "caught_placed_pct": float(rng.uniform(20.0, 95.0)),
            "d_mean_hr_bpm": 2.0, "d_scl_mean_us": float(rng.normal(0.0, 1.0)),
        }  # fmt: skip
        row["caught_pct"] = row["caught_placed_pct"]
        return m.CompactState(period=period, names=list(COMPACT_NAMES),
                              values=[row[name] for name in COMPACT_NAMES])  # fmt: skip

    async def main() -> dict[str, Any]:
        async with await Bus.open(config.zenoh) as bus:
            watch = bus.watch_alive(k.health("rl_agent"))
            commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand, maxlen=4096)
            while True:  # the answering peer is up
                _, alive = await watch.next(30)
                if alive:
                    break
            states = bus.publisher(k.state_compact(), m.CompactState, congestion="block")
            if not await states.wait_matched(10):
                raise RuntimeError("no subscriber to state/compact")
            sent_pc: dict[int, int] = {}
            sent_wall: dict[int, int] = {}
            recv_pc: dict[int, int] = {}
            recv_wall: dict[int, int] = {}
            cmd_wall: dict[int, int] = {}
            levels = [5]
            got_one = asyncio.Event()

            async def consume() -> None:
                async for cmd in commands:
                    now_pc, now_wall = time.perf_counter_ns(), time.time_ns()
                    if cmd.period in sent_pc and cmd.period not in recv_pc:
                        recv_pc[cmd.period], recv_wall[cmd.period] = now_pc, now_wall
                        cmd_wall[cmd.period] = cmd.t_ns
                        levels[0] = cmd.level
                        got_one.set()

            task = asyncio.create_task(consume())
            # warm-up: one at a time until answered (the route settles, the agent starts)
            for period in range(1, RT_WARMUP + 1):
                got_one.clear()
                msg = compact(period, levels[0])
                sent_pc[period] = time.perf_counter_ns()
                states.put(msg)
                sent_wall[period] = msg.t_ns
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(got_one.wait(), 2.0)
            # timed: n states at RT_RATE_HZ, on a fixed schedule
            first = RT_WARMUP + 1
            t_next = time.perf_counter()
            for period in range(first, first + n):
                delay = t_next - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                msg = compact(period, levels[0])
                sent_pc[period] = time.perf_counter_ns()
                states.put(msg)
                sent_wall[period] = msg.t_ns
                t_next += 1.0 / RT_RATE_HZ
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline and any(
                p not in recv_pc for p in range(first, first + n)
            ):
                await asyncio.sleep(0.05)
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            stats: dict[str, str] = {}
            if kind == "rl":
                with contextlib.suppress(Exception):
                    replies = await bus.query(
                        k.control("rl_agent"), m.ControlReply, timeout=3,
                        payload=m.ControlRequest(set={}),
                    )  # fmt: skip
                    stats = dict(replies[0].message.settings)
            timed = range(first, first + n)
            return dict(
                sent=n,
                received=sum(p in recv_pc for p in timed),
                warmup_received=sum(p in recv_pc for p in range(1, first)),
                rtt_ns=[recv_pc[p] - sent_pc[p] for p in timed if p in recv_pc],
                out_ns=[cmd_wall[p] - sent_wall[p] for p in timed if p in recv_pc],
                back_ns=[recv_wall[p] - cmd_wall[p] for p in timed if p in recv_pc],
                service=stats,
            )

    conn.send({"result": asyncio.run(main())})


def rt_case(kind: str, n: int) -> dict[str, Any] | None:
    prefix = f"bench-rl-{uuid.uuid4().hex[:8]}"
    srv_port, cli_port = free_port(), free_port()
    srv = Worker("rt_server", kind=kind, prefix=prefix, port=srv_port)
    cli: Worker | None = None
    try:
        cli = Worker("rt_client", kind=kind, prefix=prefix, port=cli_port, peer=srv_port, n=n)
        res = cli.expect("result", 60 + n / RT_RATE_HZ)
        srv.send(stop=True)
        res["server"] = srv.expect("result", 15)
        return res  # type: ignore[no-any-return]
    except CaseFailed as exc:
        print(f"  ! round trip {kind}: {str(exc).strip().splitlines()[-1]}",
              file=sys.stderr, flush=True)  # fmt: skip
        srv.kill()
        if cli is not None:
            cli.kill()
        return None
    finally:
        srv.send(stop=True)
        srv.stop()
        if cli is not None:
            cli.stop()


def percentiles_us(values_ns: list[int]) -> dict[str, float]:
    v = np.asarray(values_ns, dtype=float) / 1e3
    if len(v) == 0:
        return dict(n=0, p50=math.nan, p90=math.nan, p99=math.nan, max=math.nan)
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return dict(n=len(v), p50=float(p50), p90=float(p90), p99=float(p99), max=float(v.max()))


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------


def fmt(x: float, digits: int = 4) -> str:
    if x != x:
        return "—"
    return f"{x:.{digits}g}" if abs(x) < 1e5 else f"{x:.0f}"


STEP_LABELS = {
    "coder mountain car active": "TileCoder.active, Mountain Car 2-D, 8 tilings (baseline)",
    "coder mountain car active_list": "TileCoder.active_list, Mountain Car (what the agent calls)",
    "coder difficulty active": "TileCoder.active, difficulty 5-D, 8 tilings",
    "coder tabular active": "TabularStates.active, 100 states",
    "act tabular": "LambdaAgent.act, tabular",
    "act mountain car": "LambdaAgent.act, Mountain Car",
    "act difficulty": "LambdaAgent.act, difficulty agent",
    "step tabular": "LambdaAgent.step (act + learn), tabular",
    "step mountain car": "LambdaAgent.step (act + learn), Mountain Car",
    "step difficulty": "LambdaAgent.step (act + learn), difficulty agent",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default="bench-results/rl.json", help="JSON results file")
    ap.add_argument("--quick", action="store_true", help="a short smoke run")
    args = ap.parse_args(argv)
    quick = args.quick
    step_n, step_reps = (4_000, 3) if quick else (10_000, 5)
    mc_seeds, mc_episodes = (list(range(3)), 50) if quick else (list(range(10)), 50)
    rt_n, rt_reps = (60, 1) if quick else (300, 2)
    started = time.monotonic()
    info = machine(("eclipse-zenoh", "msgspec", "numpy"))
    print(
        f"rl benchmark ({'quick' if quick else 'full'}): {info['nproc']} CPUs, "
        f"Python {info['python']}, {info['versions']}",
        flush=True,
    )

    step = in_worker("step_case", 300, n_steps=step_n, reps=step_reps)
    print(f"  step cost done at {time.monotonic() - started:.0f} s", flush=True)
    mc = in_worker("mc_case", 300, seeds=mc_seeds, episodes=mc_episodes)
    print(f"  mountain car done at {time.monotonic() - started:.0f} s", flush=True)
    rt_runs: dict[str, list[dict[str, Any] | None]] = {"echo": [], "rl": []}
    for rep in range(rt_reps):
        for kind in ("echo", "rl") if rep % 2 == 0 else ("rl", "echo"):
            rt_runs[kind].append(rt_case(kind, rt_n))
        print(
            f"  round trip repetition {rep + 1}/{rt_reps} done at "
            f"{time.monotonic() - started:.0f} s",
            flush=True,
        )

    # -- summaries
    goals: list[dict[str, Any]] = []
    step_summary: dict[str, Any] | None = None
    if step:
        med = {k: median(v) for k, v in step["us"].items()}
        ref = med["coder mountain car active"]
        step_summary = dict(
            us=med,
            times_coder={k: v / ref for k, v in med.items()},
            calls=step["calls"],
            episodes=step["episodes"],
            features=step["features"],
            mc_support_at_end=step["mc_support"],
            runs=step["us"],
        )
    mc_summary: dict[str, Any] | None = None
    if mc:
        runs = mc["runs"]
        means = [r["mean_steps"] for r in runs]
        total = sum(r["steps"] for r in runs)
        wall = sum(r["wall_s"] for r in runs)
        mean = float(np.mean(means))
        sd = float(np.std(means, ddof=1)) if len(means) > 1 else 0.0
        mc_summary = dict(
            lam=MC_LAM,
            alpha_times_tilings=MC_ALPHA,
            episodes=mc["episodes"],
            seeds=[r["seed"] for r in runs],
            mean_steps=mean,
            sd_steps=sd,
            total_steps=total,
            wall_s=wall,
            steps_per_s=total / wall,
            median_steps_per_s=median([r["steps_per_s"] for r in runs]),
            us_per_step=wall / total * 1e6,
            runs=runs,
        )
        lo, hi = MC_CHECK
        goals.append(
            dict(
                goal=(
                    f"Mountain Car, Sarsa(λ={MC_LAM:g}), α·8 = {MC_ALPHA:g}: mean steps/episode "
                    f"over the first {mc['episodes']} episodes in {lo:g}–{hi:g} "
                    f"(published 179 ± 4, seeds 0–9)"
                ),
                value=mean,
                target=[lo, hi],
                unit="steps",
                met=bool(lo <= mean <= hi),
            )
        )
    rt_summary: dict[str, Any] = {}
    for kind, runs_ in rt_runs.items():
        good = [r for r in runs_ if r]
        rt_summary[kind] = dict(
            rtt_us=percentiles_us([x for r in good for x in r["rtt_ns"]]),
            out_us=percentiles_us([x for r in good for x in r["out_ns"]]),
            back_us=percentiles_us([x for r in good for x in r["back_ns"]]),
            sent=sum(r["sent"] for r in good),
            received=sum(r["received"] for r in good),
            runs=[
                None
                if r is None
                else dict(
                    rtt_us=percentiles_us(r["rtt_ns"]),
                    sent=r["sent"],
                    received=r["received"],
                    warmup_received=r["warmup_received"],
                    service=r["service"],
                    server_exit_code=r["server"]["exit_code"],
                )
                for r in runs_
            ],
        )

    # -- print
    print()
    if step_summary:
        s = step_summary
        n_mc = s["calls"]["step mountain car"]
        print(
            f"Per-step cost, µs per call: median of {step_reps} interleaved passes over "
            f"{s['calls']['act mountain car']} observations (step: {n_mc} transitions in "
            f"{s['episodes']['mountain car']} Mountain Car episodes, {s['episodes']['tabular']} "
            f"tabular of 100, {s['episodes']['difficulty']} difficulty sessions of 20; "
            "start() included); × coder = ÷ TileCoder.active, Mountain Car"
        )
        rows = [
            [
                label,
                f"{s['us'][k]:.2f}",
                f"{s['times_coder'][k]:.1f}×",
                f"{1e6 / s['us'][k]:,.0f}",
            ]
            for k, label in STEP_LABELS.items()
        ]
        print(table(["per call", "µs", "× coder", "calls/s"], rows))
        f = s["features"]
        print(
            "features (n_features / active): "
            + ", ".join(f"{k} {v['n_features']}/{v['n_active']}" for k, v in f.items())
        )
        print()
    if mc_summary:
        s = mc_summary
        print(
            f"Mountain Car: mountain_car_run({MC_LAM:g}, {MC_ALPHA:g}, {s['episodes']}, seed), "
            "one run per seed (agent + dynamics, episodes cut at 10 000 steps)"
        )
        rows = [
            [
                str(r["seed"]),
                f"{r['mean_steps']:.1f}",
                str(r["steps"]),
                f"{r['wall_s']:.2f}",
                f"{r['steps_per_s']:,.0f}",
            ]
            for r in s["runs"]
        ]
        rows.append(
            [
                "all",
                f"{s['mean_steps']:.1f} ± {s['sd_steps']:.1f}",
                str(s["total_steps"]),
                f"{s['wall_s']:.2f}",
                f"{s['steps_per_s']:,.0f}",
            ]
        )
        print(table(["seed", "steps/episode", "steps", "wall s", "steps/s"], rows))
        print(f"  {s['us_per_step']:.1f} µs per environment step, everything included")
        print()
    print(
        f"Round trip state/compact → DifficultyCommand (same period), µs: two processes, "
        f"zenoh peers on TCP 127.0.0.1, multicast off; {rt_n} states at {RT_RATE_HZ:g} Hz "
        f"after {RT_WARMUP} warm-up ones, {rt_reps} run(s) pooled; echo = a peer answering "
        "with no agent (the baseline)"
    )
    rows = []
    for kind, label in (("echo", "echo (bus only)"), ("rl", "RlAgent service")):
        s = rt_summary[kind]
        r = s["rtt_us"]
        rows.append(
            [
                label,
                *(fmt(r[q]) for q in ("p50", "p90", "p99", "max")),
                fmt(s["out_us"]["p50"]),
                fmt(s["back_us"]["p50"]),
                f"{s['received']}/{s['sent']}",
            ]
        )
    print(
        table(
            ["answering peer", "p50", "p90", "p99", "max", "out p50", "back p50", "received"],
            rows,
        )
    )
    echo_p50, rl_p50 = rt_summary["echo"]["rtt_us"]["p50"], rt_summary["rl"]["rtt_us"]["p50"]
    print(
        f"  the agent adds {fmt(rl_p50 - echo_p50)} µs at p50 over the echo; out = command "
        "stamp − state stamp (wall clocks, includes the decision), back = arrival − command stamp"
    )
    for r in rt_summary["rl"]["runs"]:
        if r and r["service"]:
            sv = r["service"]
            print(
                f"  service said: decisions {sv.get('decisions')}, rejected {sv.get('rejected')}, "
                f"episodes {sv.get('episodes')}, updates {sv.get('updates')}, "
                f"exit code {r['server_exit_code']}"
            )
    print()
    for g in goals:
        v = g["value"]
        print(
            f"{'PASS' if g['met'] else 'MISS'}  {g['goal']}: "
            f"{'n/a' if v != v else f'{v:.1f} ' + g['unit']}"
        )
    failed = (step is None) + (mc is None) + sum(r is None for rs in rt_runs.values() for r in rs)
    if failed:
        print(f"({failed} case(s) failed and were left out; see the messages above)")
    wall = time.monotonic() - started
    print(f"total {wall:.0f} s")

    doc = dict(
        benchmark="rl",
        date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        mode="quick" if quick else "full",
        wall_s=round(wall, 1),
        machine=info,
        loadavg_at_end=[round(x, 2) for x in os.getloadavg()],
        setup=dict(
            step=dict(steps=step_n, repetitions=step_reps),
            mountain_car=dict(
                lam=MC_LAM, alpha_times_tilings=MC_ALPHA, seeds=mc_seeds, episodes=mc_episodes
            ),
            round_trip=dict(
                states=rt_n,
                rate_hz=RT_RATE_HZ,
                warmup=RT_WARMUP,
                repetitions=rt_reps,
                transport="two processes, peer to peer, TCP 127.0.0.1, multicast off",
            ),
        ),
        step=step_summary,
        mountain_car=mc_summary,
        round_trip=rt_summary,
        goals=goals,
        failed_cases=failed,
    )
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
