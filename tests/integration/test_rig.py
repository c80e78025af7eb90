"""The lab on several hosts, attacked and broken: network namespaces for the router, a
station, a remote RL host and a monitor host, joined by a switch (``tests/netns.py``),
every process with its own identity from ``mimics lab init``, over TLS with per-identity
access control, started with the commands and the station file of ``docs/lab.md``.

One session with controller ``rl``, the agent under its own ``mimics up`` on its host:

- forgeries all along: game events from the RL host's identity, difficulty commands from
  another station's operator; subscriptions outside an identity's station;
- the RL host cut off for 30 s (longer than zenoh's 10 s lease): the periods ending
  meanwhile are held by the bridge's deadline; the agent comes back by itself and decides.
  While it is cut off (faults overlap, and the suite's time is everyone's):
  - a flood from an authorised but hostile client (bed1's game identity, on the monitor host);
  - every service of the station SIGKILLed in turn: each is back by ``up``'s supervision
    (its health token, seen from the monitor host) and the loop goes on;
- then the remote agent SIGKILLed, and the router SIGKILLed and started again.

What each fault cost is measured from the station's recording (messages lost per key
class in the fault's window) and printed (``pytest -s``); the assertions are the
properties that must hold on any machine.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from common import messages as m
from common.recording import read_records
from tests.netns import Rig, available
from tests.support import REPO, python_env

WHY = available()
pytestmark = pytest.mark.skipif(bool(WHY), reason=WHY or "")
CUT_S = 30.0
SCALE = 6  # the station's clock: a 36 s period lasts 6 s
STATION = ("acquisition", "haptics", "state_estimator", "sim_game", "scenario_bridge",
           "recorder")  # fmt: skip
#: where a lost message counts (the first two path parts of its key, below the station)
CLASSES = ("raw", "features", "haptics", "state", "command", "game", "sim")


def _lines(proc: subprocess.Popen[str]) -> asyncio.Queue[dict[str, Any]]:
    """The process's stdout JSON lines, as they come, on a queue the test can wait on."""
    queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
    loop = asyncio.get_running_loop()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("{"):
                loop.call_soon_threadsafe(queue.put_nowait, json.loads(line))

    loop.run_in_executor(None, pump)
    return queue


def _doc_block(lang: str) -> str:
    """The first ``lang`` code block of docs/lab.md (the commands the rig runs are its own)."""
    text = (REPO / "docs" / "lab.md").read_text()
    return text.split(f"```{lang}\n", 1)[1].split("```", 1)[0]


def _services(root_pid: int) -> dict[str, int]:
    """The pids of the services below a `mimics up`, by name (the rig shares one pid space)."""
    found: dict[str, int] = {}
    todo = [root_pid]
    while todo:
        pid = todo.pop()
        try:
            kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        todo += [int(k) for k in kids]
        args = [a.decode() for a in argv]
        if "services.cli" in args and ("run" in args or "record" in args):
            i = args.index("run") if "run" in args else args.index("record")
            found["recorder" if args[i] == "record" else args[i + 1]] = pid
    return found


def _gaps(
    records: list[Any], windows: list[tuple[str, int, int]], epoch_ns: int, scale: float
) -> dict[str, dict[str, int]]:
    """Messages lost per fault window and key class: the seqs missing between two records
    of a key, a hole counted whole in the window of its middle (the send times of its two
    ends, the publishers' station clock back on the wall clock of the windows).

    ``command/difficulty`` has two publishers (the estimator and the agent), whose seqs
    interleave (a recording keeps no publisher id): it is left out. A seq lower than the
    last is a publisher that was restarted, not loss.
    """
    out: dict[str, dict[str, int]] = {name: defaultdict(int) for name, _, _ in windows}
    last: dict[str, tuple[int, float]] = {}
    for r in sorted(records, key=lambda r: r.log_time_ns):
        rel = r.key.split("/", 2)[2]
        if rel == "command/difficulty":
            continue
        sent = epoch_ns + (r.publish_time_ns - epoch_ns) / scale
        prev = last.get(rel)
        last[rel] = (r.sequence, sent)
        if prev is None or r.sequence <= prev[0] + 1:
            continue
        middle = (prev[1] + sent) / 2
        for name, t0, t1 in windows:
            if t0 <= middle < t1:
                out[name][rel.split("/")[0]] += r.sequence - prev[0] - 1
    return out


# 60-80 s alone; a 2-core machine loaded by other work (benchmarks, a second suite) has
# taken it past the suite's 120 s default, with nothing stuck
@pytest.mark.timeout(240)
async def test_a_lab_on_four_hosts_rides_out_forgeries_kills_a_router_restart_a_flood_and_a_partition(  # noqa: E501
    tmp_path: Path,
) -> None:
    py = sys.executable
    cli = [py, "-m", "services.cli"]
    with Rig(["router", "station", "rl", "monitor"]) as rig:
        lab = tmp_path / "lab"
        made = subprocess.run(
            [*cli, "lab", "init", str(lab), "--stations", "bed1,bed2",
             "--router-host", rig.address("router"), "--port", "7447"],
            capture_output=True, text=True, env=python_env(), timeout=120)  # fmt: skip
        assert made.returncode == 0, made.stderr

        def log(name: str) -> Any:
            # a file, not a pipe: a pipe nobody reads fills, and the process (and every
            # child writing to it) then blocks on its next log line
            return (tmp_path / f"{name}.log").open("a")

        async def start_router() -> subprocess.Popen[str]:
            mark = (tmp_path / "router.log").stat().st_size if routers else 0
            proc = rig.run("router", [*cli, "router", "--zenoh-config",
                                      str(lab / "router" / "router.json5")],
                           stderr=log("router"), text=True)  # fmt: skip
            routers.append(proc)
            for _ in range(300):
                if "listening" in (tmp_path / "router.log").read_text()[mark:]:
                    return proc
                assert proc.poll() is None, (tmp_path / "router.log").read_text()
                await asyncio.sleep(0.05)
            pytest.fail("the router did not start")

        def client(who: str, *args: str, nice: int = 0, **popen: Any) -> subprocess.Popen[str]:
            return rig.run("monitor", ["nice", "-n", str(nice), py, "-m", "tests.rig_client",
                                       str(lab / f"{who}.json5"), *args],
                           text=True, **popen)  # fmt: skip

        routers: list[subprocess.Popen[str]] = []
        router = await start_router()
        # the station file of docs/lab.md, with the lab where this test made it
        toml = _doc_block("toml").replace("/etc/mimics/lab", str(lab))
        (station_file := tmp_path / "station-bed1.toml").write_text(toml)
        epoch = time.time_ns()
        common = ["--config", str(station_file), "--set", f"clock.epoch_ns={epoch}",
                  "--set", f"clock.scale={SCALE}", "--set", 'up.monitor=""']  # fmt: skip
        # section 4's command
        agent_up = rig.run("rl", [*cli, "up", *common, "--set", 'up.services=["rl_agent"]',
                                  "--set", 'up.record=""'], stderr=log("rl"),
                           text=True)  # fmt: skip
        mcap = tmp_path / "bed1.mcap"
        b = "service.scenario_bridge"
        sets = {
            "up.record": json.dumps(str(mcap)),
            f"{b}.controller": '"rl"', f"{b}.rest_s": 18, f"{b}.period_s": 36,
            f"{b}.n_periods": 30, f"{b}.answer_timeout_s": 6, f"{b}.deadline_s": 24,
            f"{b}.state_file": json.dumps(str(tmp_path / "bridge.json")),
            f"{b}.wait_for": '["acquisition", "state_estimator", "rl_agent"]',
        }  # fmt: skip
        station = rig.run("station", [*cli, "up", *common, "--duration", "900",
                                      *[x for k, v in sets.items() for x in ("--set", f"{k}={v}")]],
                          stderr=log("station"), text=True)  # fmt: skip
        events = _lines(client("admin/admin", "watch", "mimics/bed1/game/events",
                               stdout=subprocess.PIPE))  # fmt: skip
        tokens = _lines(client("admin/admin", "alive", "mimics/bed1/health/*",
                               stdout=subprocess.PIPE))  # fmt: skip
        forgers = [
            rig.run("rl", [py, "-m", "tests.rig_client", str(lab / "bed1" / "rl_agent.json5"),
                           "forge", "mimics/bed1/game/events"], stdout=subprocess.DEVNULL),
            client("bed2/operator", "forge", "mimics/bed1/command/difficulty",
                   stdout=subprocess.DEVNULL),
        ]  # fmt: skip
        applied: list[dict[str, Any]] = []

        async def next_applied(timeout: float = 90) -> dict[str, Any]:
            while True:
                ev = await asyncio.wait_for(events.get(), timeout)
                if ev["type"] == "DifficultyApplied":
                    applied.append(ev)
                    return ev

        async def back(name: str, after_ns: int) -> float:
            """Seconds from ``after_ns`` until ``name``'s health token is up again."""
            while True:
                t = await asyncio.wait_for(tokens.get(), 60)
                if t["key"].endswith(f"/health/{name}") and t["alive"] and t["wall_ns"] > after_ns:
                    return (t["wall_ns"] - after_ns) / 1e9

        first = await next_applied()
        assert first["source"] == "rl" and not first["held"], first
        # bed1's operator on its station (a control), bed2's on bed1's and on every station's
        spies = {(who, key): client(who, "subscribe", key, "3", stdout=subprocess.PIPE)
                 for who, key in (("bed1/operator", "mimics/bed1/**"),
                                  ("bed1/operator", "mimics/**"),
                                  ("bed2/operator", "mimics/bed1/**"),
                                  ("bed2/operator", "mimics/**"))}  # fmt: skip
        # section 5's two commands, side by side
        statuses = [rig.run("monitor", [*cli, "status", *args, "--timeout", "3", "--set",
                                        f'zenoh.config_file="{lab}/{who}.json5"'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                    for who, args in (("admin/admin", ["--all"]),
                                      ("bed1/operator", ["--station", "bed1"]))]  # fmt: skip
        for proc in statuses:
            out = (await asyncio.to_thread(proc.communicate, None, 60))[0]
            for service in ("scenario_bridge", "state_estimator", "rl_agent", "recorder"):
                assert f"bed1/{service}" in out, out
        seen = {who: json.loads(p.communicate(timeout=60)[0].splitlines()[-1])["keys"]
                for who, p in spies.items()}  # fmt: skip
        own = seen["bed1/operator", "mimics/bed1/**"]
        assert any(k.startswith("mimics/bed1/raw/") for k in own), seen
        assert seen["bed2/operator", "mimics/bed1/**"] == seen["bed2/operator", "mimics/**"] == []
        # outside its rights a subscription is refused whole: not even bed1's keys
        assert seen["bed1/operator", "mimics/**"] == [], seen

        # -- the RL host cut off; meanwhile the station's services killed, and a flood ---
        windows: list[tuple[str, int, int]] = []
        recovery: dict[str, float] = {}
        assert set(_services(station.pid)) == set(STATION), _services(station.pid)
        while not events.empty():  # what came before the cut
            ev = events.get_nowait()
            if ev["type"] == "DifficultyApplied":
                applied.append(ev)
        cut_until = time.monotonic() + CUT_S
        cut_ns = time.time_ns()
        rig.cut("rl")

        async def kill(name: str, pid: int) -> None:
            t0 = time.time_ns()
            os.kill(pid, signal.SIGKILL)
            recovery[f"kill {name}"] = await back(name, t0)
            await asyncio.sleep(0.5)  # its data flowing again, before the next fault
            windows.append((f"kill {name}", t0, time.time_ns()))

        # the flood first, on a station in its steady state (a hole a restarted recorder
        # leaves would otherwise end in the flood's window)
        t0 = time.time_ns()
        # 20 000 puts a second (40 MB/s: 100 x the router's cap on the key, ~1000 x the game's
        # rate), niced. The rig's four hosts share two cores: an unbounded flood (110 000-
        # 270 000 puts/s) measured the CPU the flooder and the router took from the station
        # beside a second test worker (66-134 raw chunks dropped at their source in CI), not
        # the router's defence; a flooder on a host of its own takes no CPU from the station
        flood = client("bed1/sim_game", "flood", "mimics/bed1/sim/subject", "3", "20000",
                       nice=19, stdout=subprocess.PIPE)  # fmt: skip
        puts = json.loads((await asyncio.to_thread(flood.communicate, None, 60))[0])["puts"]
        await asyncio.sleep(0.5)
        windows.append(("flood", t0, time.time_ns()))
        # then the game: a new game is a new person, whose session starts while the agent's
        # token still stands (for the lease), so that its periods end during the cut
        for name in ("sim_game", *(n for n in STATION if n != "sim_game")):
            await kill(name, _services(station.pid)[name])
        t0 = time.time_ns()
        await asyncio.sleep(max(0.0, cut_until - time.monotonic()))  # 30 s, or the faults'
        rig.mend("rl")
        mended = time.time_ns()
        cut_s = CUT_S + max(0.0, time.monotonic() - cut_until)
        held: list[int] = []
        after = await next_applied()
        # the first decision of rl's after the periods held meanwhile (one it sent just
        # before the cut may come first)
        while after["held"] or after["source"] != "rl" or not held:
            held += [after["period"]] if after["held"] else []
            after = await next_applied()
        recovery["partition, the rest"] = (time.time_ns() - mended) / 1e9
        windows.append(("partition, the rest", t0, time.time_ns()))

        # -- the remote agent killed; the router SIGKILLed and started again -------------
        await kill("rl_agent", _services(agent_up.pid)["rl_agent"])
        t0 = time.time_ns()
        router.kill()
        router.wait(10)
        router = await start_router()
        started = time.time_ns()
        pending = {*STATION, "rl_agent"}
        while pending:  # every token back through the new router
            t = await asyncio.wait_for(tokens.get(), 60)
            name = t["key"].rsplit("/", 1)[-1]
            if t["alive"] and t["wall_ns"] > started:
                pending.discard(name)
        recovery["router restart"] = (time.time_ns() - started) / 1e9
        await asyncio.sleep(1.0)
        windows.append(("router restart", t0, time.time_ns()))

        station.send_signal(signal.SIGINT)
        code = await asyncio.to_thread(station.wait, 120)
        assert code == 0, (tmp_path / "station.log").read_text()[-3000:]
        agent_up.send_signal(signal.SIGINT)
        assert await asyncio.to_thread(agent_up.wait, 60) == 0
        for f in forgers:
            f.kill()
        router.terminate()
        router.wait(10)

    records = []
    for part in sorted(tmp_path.glob("bed1*.mcap")):
        records += read_records(part)[0]
    assert len(list(tmp_path.glob("bed1*.mcap"))) == 2  # the recorder's restart: a new file
    keys = {r.key.split("/", 2)[2] for r in records}
    assert {"raw/physio", "raw/haptic", "features/physio", "features/haptic",
            "features/performance", "state/fusion", "state/compact", "command/difficulty",
            "game/events", "sim/subject"} <= keys, keys  # fmt: skip
    decoded = [m.decode(r.payload) for r in records
               if r.key.endswith(("/game/events", "/command/difficulty"))]  # fmt: skip
    assert not any(isinstance(x, m.PeriodEnd) and x.period == 99 for x in decoded)
    assert not any(isinstance(x, m.DifficultyCommand) and x.reason == "forged" for x in decoded)
    # each fault's window runs until the next one starts, the last one to the end
    windows = [(n, t0, windows[i + 1][1] if i + 1 < len(windows) else 2**63)
               for i, (n, t0, _) in enumerate(windows)]  # fmt: skip
    lost = _gaps(records, windows, epoch, SCALE)
    # the flood cost no sample chunk (events are never dropped by congestion, they wait;
    # a sparse key's hole that began in the router's restart may end in the flood's window)
    assert not lost["flood"].get("raw"), lost["flood"]
    assert puts > 10_000
    # the RL host's partition does not stop the station: the router once stood still for
    # ~9.5 s for everyone when the cut host's lease ran out (see ROUTER_RUNTIME). Each
    # service killed meanwhile stops only its own keys; the recorder's own restart, which
    # stops them all in the recording, is left out (what it misses is counted above)
    down = next((t0, t1) for n, t0, t1 in windows if n == "kill recorder")
    during = [r.log_time_ns for r in records if cut_ns <= r.log_time_ns <= mended]
    silence = max(b - a for a, b in itertools.pairwise(sorted(during))
                  if not down[0] - 1e9 <= a < down[1]) / 1e9  # fmt: skip
    assert silence < 4.0, f"the station silent for {silence:.1f} s while the RL host was cut off"
    assert held, "no period ended during the partition"
    assert after["period"] > held[-1]  # held: in order, across the new session the kill began
    # the periods as the station recorded them (receive times are wall clock, as the windows)
    done = [(r.log_time_ns, ev) for r in records if r.key.endswith("/game/events")
            if isinstance(ev := m.decode(r.payload), m.DifficultyApplied)]  # fmt: skip
    # a new game process is a new person (sim_game asks the bridge to replace the session):
    # the session its kill ends is not resumed; in each session no period is decided twice
    # (by a resumed bridge); one decided while the recorder was down is not in the recording
    starts = sorted(r.log_time_ns for r in records if r.key.endswith("/game/events")
                    if isinstance(ev := m.decode(r.payload), m.PeriodStart) and ev.period == 0)
    sessions: list[list[int]] = [[] for _ in starts]
    for t, ev in sorted(done, key=lambda x: x[0]):
        sessions[sum(s <= t for s in starts) - 1].append(ev.period)
    for periods in sessions:
        assert periods == sorted(set(periods)), sessions

    def decided(name: str) -> str:
        t0, t1 = next((a, b) for n, a, b in windows if n == name)
        during = [ev for t, ev in done if t0 <= t < t1]
        return ", ".join(f"{a.period}{' held' if a.held else ''}" for a in during) or "-"

    print(f"\nrig: {len(sessions)} sessions (a killed game is a new person: a new session), "
          f"periods {sessions}")

    print(f"rig: the RL host cut off for {cut_s:.1f} s (the station's longest silence "
          f"meanwhile {silence:.2f} s); forgeries recorded: none; "
          "bed2's operator saw nothing of bed1 (bed1's: "
          f"{len(seen['bed1/operator', 'mimics/bed1/**'])} keys); flood {puts} puts")
    # back: a killed service's health token up again; after the router restart (from its
    # new start) every token; after the partition (from the mend) rl's next decision
    for name, _, _ in windows:
        cost = {c: lost[name].get(c, 0) for c in CLASSES if lost[name].get(c)}
        print(f"  {name:<24} back {recovery.get(name, math.nan):5.2f} s  periods "
              f"{decided(name):<24} lost {cost or 0}")
