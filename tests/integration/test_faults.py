"""Faults a lab lives with: a router that restarts. (The service kills are in test_cli.py,
the bridge's own restart in test_bridge.py, a partition of the RL host in test_rig.py.)"""

from __future__ import annotations

import asyncio
import subprocess
import time

from common import messages as m
from common.bus import Bus
from common.config import ZenohSettings
from tests.support import free_port, spawn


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
