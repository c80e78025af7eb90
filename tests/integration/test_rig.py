"""The lab on several hosts: network namespaces for the router, a station, a remote RL host
and a monitor host, joined by a switch (``tests/netns.py``), every process with its own
identity from ``mimics lab init``, over TLS with per-identity access control.

One session with controller ``rl``, the agent on its own host: it decides the periods; the
monitor host sees the station; forgeries from the RL host (game events) and from another
station's operator (a difficulty command) never reach the station; the RL host's link is
cut for 15 s (longer than zenoh's 10 s lease): the period ending meanwhile is held by the
bridge's deadline, the agent comes back by itself and decides again.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common import messages as m
from common.recording import read_records
from tests.netns import Rig, available
from tests.support import python_env

WHY = available()
pytestmark = pytest.mark.skipif(bool(WHY), reason=WHY or "")
CUT_S = 15.0


def _lines(proc: subprocess.Popen[str]) -> asyncio.Queue[str]:
    """The process's stdout lines, as they come, on a queue the test can wait on."""
    queue: asyncio.Queue[str] = asyncio.Queue()
    loop = asyncio.get_running_loop()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            loop.call_soon_threadsafe(queue.put_nowait, line)

    loop.run_in_executor(None, pump)
    return queue


async def test_a_session_across_four_hosts_with_forgeries_and_a_partition(
    tmp_path: Path,
) -> None:
    py = sys.executable
    with Rig(["router", "station", "rl", "monitor"]) as rig:
        router_ip = rig.address("router")
        lab = tmp_path / "lab"
        made = subprocess.run(
            [py, "-m", "services.cli", "lab", "init", str(lab), "--stations", "bed1,bed2",
             "--router-host", router_ip, "--port", "7447"],
            capture_output=True, text=True, env=python_env(), timeout=120)  # fmt: skip
        assert made.returncode == 0, made.stderr
        router = rig.run("router", [py, "-m", "services.cli", "router", "--zenoh-config",
                                    str(lab / "router" / "router.json5")],
                         stderr=subprocess.PIPE, text=True)  # fmt: skip
        assert router.stderr is not None and "listening" in router.stderr.readline()
        epoch = f"clock.epoch_ns={time.time_ns()}"  # one station clock on every host
        agent = rig.run("rl", [py, "-m", "services.cli", "run", "rl_agent", "--station", "bed1",
                               "--set", f'zenoh.config_file="{lab}/bed1/rl_agent.json5"',
                               "--set", "clock.scale=6", "--set", epoch],
                        stderr=subprocess.DEVNULL)  # fmt: skip
        mcap = tmp_path / "bed1.mcap"
        b = "service.scenario_bridge"
        sets = {
            "clock.scale": 6, "up.router": '""', "up.identities": json.dumps(str(lab / "bed1")),
            "up.record": json.dumps(str(mcap)), "up.monitor": '""',
            "up.services": '["scenario_bridge", "acquisition", "state_estimator", "sim_game"]',
            f"{b}.controller": '"rl"', f"{b}.rest_s": 30, f"{b}.period_s": 36,
            f"{b}.n_periods": 4, f"{b}.answer_timeout_s": 6, f"{b}.deadline_s": 24,
            f"{b}.end_when_done": "true",
            f"{b}.wait_for": '["acquisition", "state_estimator", "rl_agent"]',
        }  # fmt: skip
        flags = [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]
        watcher = rig.run("monitor", [py, "-m", "tests.rig_client",
                                      str(lab / "admin" / "admin.json5"), "watch",
                                      "mimics/bed1/game/events"],
                          stdout=subprocess.PIPE, text=True)  # fmt: skip
        events = _lines(watcher)
        station = rig.run("station", [py, "-m", "services.cli", "up", "--station", "bed1",
                                      "--duration", "600", "--set", epoch, *flags],
                          stderr=subprocess.PIPE, text=True)  # fmt: skip
        forgers = [
            rig.run("rl", [py, "-m", "tests.rig_client", str(lab / "bed1" / "rl_agent.json5"),
                           "forge", "mimics/bed1/game/events"], stdout=subprocess.DEVNULL),
            rig.run("monitor", [py, "-m", "tests.rig_client",
                                str(lab / "bed2" / "operator.json5"), "forge",
                                "mimics/bed1/command/difficulty"], stdout=subprocess.DEVNULL),
        ]  # fmt: skip

        async def applied() -> dict[str, object]:
            while True:
                ev = json.loads(await asyncio.wait_for(events.get(), 90))
                if ev["type"] == "DifficultyApplied":
                    return ev

        first = await applied()
        assert first["source"] == "rl" and not first["held"], first
        status = subprocess.run(
            ["ip", "netns", "exec", rig.ns("monitor"), py, "-m", "services.cli", "status",
             "--all", "--timeout", "3", "--set", f'zenoh.config_file="{lab}/admin/admin.json5"'],
            capture_output=True, text=True, env=python_env(), timeout=60)  # fmt: skip
        for service in ("scenario_bridge", "state_estimator", "rl_agent", "recorder"):
            assert f"bed1/{service}" in status.stdout, status.stdout + status.stderr
        rig.cut("rl")
        t0, held = time.monotonic(), []
        while time.monotonic() - t0 < CUT_S:
            try:
                left = CUT_S - (time.monotonic() - t0)
                ev = await asyncio.wait_for(applied(), left)
            except TimeoutError:
                break
            if ev["held"]:
                held.append(ev["period"])
        rig.mend("rl")
        after = await applied()
        while after["held"]:
            after = await applied()
        code = await asyncio.to_thread(station.wait, 120)
        assert code == 0, station.stderr.read() if station.stderr else ""
        for f in forgers:
            f.kill()
        assert agent.poll() is None  # the agent lived through the partition
    assert held, "no period ended during the partition"
    assert after["source"] == "rl" and after["period"] > max(held)  # type: ignore[operator]
    records, _ = read_records(mcap)
    decoded = [m.decode(r.payload) for r in records if r.key.endswith(("/game/events",
                                                                       "/command/difficulty"))]
    assert not any(isinstance(x, m.PeriodEnd) and x.period == 99 for x in decoded)
    assert not any(isinstance(x, m.DifficultyCommand) and x.reason == "forged" for x in decoded)
    print(f"\nrig: periods {held} held during the {CUT_S:g} s cut of the RL host, period "
          f"{after['period']} decided by rl after it; no forgery recorded")
