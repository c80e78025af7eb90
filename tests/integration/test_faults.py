"""Faults a lab lives with: a router that restarts. (The service kills are in test_cli.py,
the bridge's own restart in test_bridge.py.)"""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import time
from pathlib import Path

from common import messages as m
from common.bus import Bus
from common.config import ZenohSettings
from tests.relay import Relay
from tests.support import free_port, spawn

HOLD_S = 15.0  # wall seconds of partition: more than zenoh's 10 s lease


async def test_a_router_restart_is_ridden_out(prefix: str) -> None:
    """The lab's router is killed and started again on the same port: a service and a
    reader, both clients, reconnect by themselves and the data flows again (the service's
    health token comes back too); the recovery time is printed."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    def router() -> subprocess.Popen[str]:
        proc = spawn("-m", "services.cli", "router", "--listen", endpoint,
                     stderr=subprocess.PIPE, text=True)  # fmt: skip
        assert proc.stderr is not None and "listening" in proc.stderr.readline()
        return proc

    first = router()
    game = spawn("-m", "services.sim_game", "--connect", endpoint, "--prefix", prefix,
                 "--set", 'service.sim_game.mode="scripted"')  # fmt: skip
    second = None
    try:
        async with await Bus.open(ZenohSettings(connect=(endpoint,))) as bus:
            health = f"{prefix}/s1/health/sim_game"
            watch = bus.watch_alive(health)
            sub = bus.subscribe(f"{prefix}/s1/sim/subject", m.SubjectLatent)
            assert await watch.next(20) == (health, True)
            await sub.next(10)
            first.kill()
            first.wait(10)
            assert await watch.next(20) == (health, False)  # the router is gone
            restarted_ns = time.time_ns()
            t0 = time.monotonic()
            second = router()
            assert await watch.next(30) == (health, True)  # the service is back
            async with asyncio.timeout(30):  # and so is its data, sent after the restart
                while (await sub.next(30)).t_ns < restarted_ns:
                    pass
            print(f"\nrouter restart: data again {time.monotonic() - t0:.2f} s after the "
                  "new router started")  # fmt: skip
    finally:
        for proc in (game, first, second):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


async def test_a_partition_of_the_rl_host_is_held_over_and_ridden_out(
    prefix: str, tmp_path: Path
) -> None:
    """The RL agent joins the router through a relay (its own host's link); 15 s of
    partition (longer than zenoh's 10 s lease) while the station runs with controller rl:
    the periods that end meanwhile are held by the bridge's deadline, the agent reconnects
    by itself, and the next periods are decided by it again."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn("-m", "services.cli", "router", "--listen", endpoint,
                   stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert router.stderr is not None and "listening" in router.stderr.readline()
    relay = await Relay("127.0.0.1", int(endpoint.rsplit(":", 1)[1])).start()
    port = free_port()
    bridge = "service.scenario_bridge"
    sets = {
        "clock.scale": 6, "up.router": '""', "up.record": '""', "up.monitor": '""',
        "up.services": '["scenario_bridge", "acquisition", "state_estimator", "sim_game"]',
        f"{bridge}.port": port, f"{bridge}.controller": '"rl"', f"{bridge}.rest_s": 30,
        f"{bridge}.period_s": 36, f"{bridge}.n_periods": 4, f"{bridge}.answer_timeout_s": 6,
        f"{bridge}.deadline_s": 24, f"{bridge}.end_when_done": "true",
        f"{bridge}.wait_for": '["acquisition", "state_estimator", "rl_agent"]',
        "service.sim_game.url": json.dumps(f"ws://127.0.0.1:{port}"),
    }  # fmt: skip
    flags = [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]
    epoch = f"clock.epoch_ns={time.time_ns()}"  # the agent's clock is the station's
    agent = spawn("-m", "services.cli", "run", "rl_agent", "--connect", relay.endpoint,
                  "--prefix", prefix, "--set", "clock.scale=6", "--set", epoch)  # fmt: skip
    station = None
    try:
        async with await Bus.open(ZenohSettings(connect=(endpoint,))) as bus:
            watch = bus.watch_alive(f"{prefix}/s1/health/rl_agent")
            assert (await watch.next(30))[1] is True
            events = bus.subscribe(f"{prefix}/s1/game/events", m.GameEvent)
            station = spawn("-m", "services.cli", "up", "--prefix", prefix, "--connect",
                            endpoint, "--duration", "600", "--set", epoch, *flags)  # fmt: skip
            applied: list[m.DifficultyApplied] = []
            held_during: list[int] = []

            async def next_applied() -> m.DifficultyApplied:
                while not isinstance(ev := await events.next(60), m.DifficultyApplied):
                    pass
                applied.append(ev)
                return ev

            first = await next_applied()
            assert first.source == "rl" and not first.held, first
            relay.hold()
            t0 = time.monotonic()
            while time.monotonic() - t0 < HOLD_S:
                with contextlib.suppress(TimeoutError):
                    left = HOLD_S - (time.monotonic() - t0)
                    ev = await asyncio.wait_for(next_applied(), left)
                    if ev.held:
                        held_during.append(ev.period)
            relay.release()
            reconnect_t0 = time.monotonic()
            assert (await watch.next(30)) == (f"{prefix}/s1/health/rl_agent", False)
            assert (await watch.next(30)) == (f"{prefix}/s1/health/rl_agent", True)
            back_s = time.monotonic() - reconnect_t0
            after = await next_applied()
            while after.held:
                after = await next_applied()
        assert held_during, [(a.period, a.held) for a in applied]
        assert after.source == "rl" and after.period > max(held_during)
        print(f"\nRL host partition {HOLD_S:g} s: periods {held_during} held by the deadline, the "
              f"agent back {back_s:.1f} s after the link, period {after.period} decided by it")
    finally:
        for proc in (station, agent, router):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        await relay.close()
