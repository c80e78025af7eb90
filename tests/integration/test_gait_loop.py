"""The gait station end to end: `mimics up --station-type gait` with the bridge, the gait game,
the simulated Lokomat and its walker, the amplifier, the estimator and the effort-driven RL
agent, on a station clock four times faster than real time. The controller is switched at run
time as an operator would: the protocol, then ada (both deciding the level the Lokomat
follows), then rl (the effort agent setting speed and guidance itself). Checked from the
recording."""

from __future__ import annotations

import asyncio
import json
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from common import messages as m
from common.bus import Bus
from common.gait_levels import gait_level
from common.keys import Keys
from services.gait.lokomat import CHANNELS
from tests.support import drive_station, free_port

SCALE = 4
# 10 s rest (standing), 12 s task periods: as the arm's loop test
SESSION = {"rest_s": 10, "period_s": 12, "answer_timeout_s": 4, "deadline_s": 40}
#: who decides each task period; at rl's periods the gait service is switched to rl too. A
#: controller decides at a period's end for the next one, so rl's first applied decision is
#: the one after period 3, which period 4 walks
PLAN = {1: "protocol", 2: "ada", 3: "rl", 4: "rl"}
PREFIX = "gaitlooptest"
STATION = "gait1"
pytestmark = pytest.mark.station  # `make test` runs the station modules after the rest
SPEED, GUIDANCE = CHANNELS.index("speed_kmh"), CHANNELS.index("guidance")


@dataclass
class Run:
    returncode: int
    stderr: str
    rrd: Path
    mcap: Path
    by_key: dict[str, list[m.Message]] = field(default_factory=dict)
    complete: bool = False
    switches: dict[int, list[m.ControlReply]] = field(default_factory=dict)


async def _switch(bus: Bus, start: m.PeriodStart) -> list[m.ControlReply] | None:
    """The operator's switch at a task period's start: rl is the gait service's source,
    the others the bridge's (the gait service following the level)."""
    who = PLAN.get(start.period)
    if who is None:
        return None
    keys = Keys(PREFIX, STATION)
    sets = [("scenario_bridge", "fixed" if who == "rl" else who),
            ("gait", "rl" if who == "rl" else "level")]  # fmt: skip
    out = []
    for service, value in sets:
        replies = await bus.query(
            keys.control(service), m.ControlReply, timeout=5,
            payload=m.ControlRequest(set={"controller": value}),
        )  # fmt: skip
        out.append(replies[0].message)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    from common.recording import read_records

    tmp = tmp_path_factory.mktemp("gaitloop")
    mcap, rrd = tmp / "gait.mcap", tmp / "gait.rrd"
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    sets = {
        **{f"service.scenario_bridge.{k}": v for k, v in SESSION.items()},
        "service.scenario_bridge.n_periods": len(PLAN),
        "service.state_estimator.deadline_s": 30,
        "service.scenario_bridge.port": port,
        "service.sim_game.url": json.dumps(f"ws://127.0.0.1:{port}"),
        "clock.scale": SCALE,
        "up.router": json.dumps(endpoint),
        "up.record": json.dumps(str(mcap)),
        "up.monitor": json.dumps(str(rrd)),
    }
    argv = [sys.executable, "-m", "services.cli", "up", "--station-type", "gait",
            "--duration", "600", "--prefix", PREFIX, "--controller", PLAN[1]]  # fmt: skip
    for k, v in sets.items():
        argv += ["--set", f"{k}={v}"]
    code, stderr, switches = asyncio.run(
        asyncio.wait_for(drive_station(argv, endpoint, Keys(PREFIX, STATION), _switch), 150)
    )
    (tmp / "up.stderr").write_text(stderr)
    out = Run(returncode=code, stderr=stderr, rrd=rrd, mcap=mcap, switches=switches)
    if mcap.exists():
        records, report = read_records(mcap)
        out.complete = report.complete
        root = f"{PREFIX}/{STATION}/"
        by_key: dict[str, list[m.Message]] = defaultdict(list)
        for r in records:
            by_key[r.key.removeprefix(root)].append(m.decode(r.payload))
        out.by_key = dict(by_key)
    return out


def _periods(run: Run) -> dict[int, tuple[m.PeriodStart, m.PeriodEnd]]:
    events = run.by_key["game/events"]
    starts = {e.period: e for e in events if isinstance(e, m.PeriodStart)}
    ends = {e.period: e for e in events if isinstance(e, m.PeriodEnd)}
    return {p: (starts[p], ends[p]) for p in starts if p in ends}


def _rows(run: Run, t0: int, t1: int) -> np.ndarray:
    chunks = [c for c in run.by_key["raw/gait"] if t0 <= c.t0_ns < t1]
    return np.concatenate([c.data.to_numpy() for c in chunks])


def test_the_gait_station_ran_the_session_and_stopped_cleanly(run: Run) -> None:
    """The game ended the session; every service exited 0; the recording is finished and
    holds every key of the gait loop."""
    assert run.returncode == 0, run.stderr[-3000:]
    assert "starting without" not in run.stderr
    codes = {"recorder": 0, "monitor": 0, "scenario_bridge": 0, "acquisition": 0, "gait": 0,
             "state_estimator": 0, "rl_agent": 0, "sim_game": 0}  # fmt: skip
    assert f"exit codes {json.dumps(codes)}" in run.stderr, run.stderr[-2000:]
    assert run.complete and run.rrd.exists() and run.rrd.stat().st_size > 0
    for key in ("game/events", "sim/subject", "raw/physio", "raw/gait", "features/physio",
                "features/gait", "features/performance", "state/compact", "command/difficulty",
                "command/gait"):  # fmt: skip
        assert run.by_key.get(key), f"nothing recorded on {key}"
    assert "raw/haptic" not in run.by_key  # no arm robot at this station


def test_nothing_was_lost(run: Run) -> None:
    """No seq gaps per key (per source on the command keys); the raw streams whole."""
    for key, msgs in run.by_key.items():
        groups: dict[str, list[int]] = defaultdict(list)
        for msg in msgs:
            src = msg.source if isinstance(msg, m.DifficultyCommand | m.GaitCommand) else ""
            groups[src].append(msg.seq)
        for src, seqs in groups.items():
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), (key, src, seqs[:20])
    for key in ("raw/physio", "raw/gait"):
        chunks = run.by_key[key]
        assert [c.first_sample for c in chunks] == [
            i * chunks[0].n_samples for i in range(len(chunks))], key  # fmt: skip


def test_the_lokomat_followed_the_level_and_then_the_effort_agent(run: Run) -> None:
    """Standing through the rest; in the protocol's and ada's periods the belt and the
    guidance reach their level's setting; in rl's period the agent's commands are applied
    (the setpoints are its, not the level's) and the walker's physiology is the station's."""
    periods = _periods(run)
    assert sorted(periods) == [0, *PLAN]
    rest = _rows(run, periods[0][0].t_ns, periods[0][1].t_ns)
    assert np.max(rest[len(rest) // 2 :, SPEED]) < 0.05  # standing (after braking)
    for p in (1, 2):
        start, end = periods[p]
        rows = _rows(run, start.t_ns, end.t_ns)
        spec = gait_level(start.difficulty)
        assert rows[-1, SPEED] == pytest.approx(spec.speed_kmh, abs=1e-3), p
        assert rows[-1, GUIDANCE] == pytest.approx(spec.guidance, abs=1e-3), p
    assert all(r.ok for replies in run.switches.values() for r in replies), run.switches
    rl = {c.period: c for c in run.by_key["command/gait"] if c.source == "rl"}
    assert 3 in rl, sorted(rl)
    rows = _rows(run, *(e.t_ns for e in periods[4]))
    # the agent's decision after period 3 is what period 4 walked (within the robot's steps)
    set_speed = rl[3].speed_kmh if np.isfinite(rl[3].speed_kmh) else rows[0, SPEED]
    set_guidance = rl[3].guidance if np.isfinite(rl[3].guidance) else rows[0, GUIDANCE]
    assert rows[-1, SPEED] == pytest.approx(set_speed, abs=1e-3)
    assert rows[-1, GUIDANCE] == pytest.approx(set_guidance, abs=1e-3)
    ada = [c for c in run.by_key["command/difficulty"] if c.source == "ada"]
    assert any(c.period == 2 for c in ada)  # ada decided its period from a gait row


def test_the_gait_game_played_and_the_walker_answered(run: Run) -> None:
    """The gait game's targets (protocol v1's trial frames) in every task period, none in
    the rest; an answer per task period; the walker is the one subject on sim/subject."""
    events = run.by_key["game/events"]
    periods = _periods(run)
    spawns = [e for e in events if isinstance(e, m.Spawn)]
    assert {e.period for e in spawns} == set(PLAN)
    assert [e.period for e in events if isinstance(e, m.PreferenceAnswer)] == list(PLAN)
    assert {s.model for s in run.by_key["sim/subject"]} == {"walker"}
    perf = {f.period for f in run.by_key["features/performance"] if f.window == "period"}
    assert set(PLAN) <= perf
    gait = {f.period for f in run.by_key["features/gait"] if f.window == "period"}
    assert set(PLAN) <= gait and periods
