"""The whole loop, end to end: one `mimics up` with the bridge, the simulated game and every
service, on a station clock four times faster than real time; the active controller is
switched at run time through `control/scenario_bridge`, so one session exercises the
protocol, the RL agent and the estimator in turn. Checked from the recording."""

from __future__ import annotations

import asyncio
import json
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from common import messages as m
from common.bus import Bus
from common.keys import Keys
from tests.support import drive_station, free_port

SCALE = 4  # station seconds per wall second: every device, the game and the player are simulated
# a short protocol: 10 s rest, 12 s task periods (EDA needs >= 10 s). The deadlines are
# station seconds: at 4x a second of a busy machine's lateness is four, so they are wide
# (the estimator's 30 s, the bridge's 40 s); on time the next period starts at once
SESSION = {"rest_s": 10, "period_s": 12, "answer_timeout_s": 4, "deadline_s": 40}
#: who decides each task period: two where the second period's path matters (the
#: protocol's moves; the RL agent's rewards), one for ada (its verdict is per period)
PLAN = {1: "protocol", 2: "protocol", 3: "rl", 4: "rl", 5: "ada"}
PREFIX = "looptest"
pytestmark = pytest.mark.station  # `make test` runs the station modules after the rest


@dataclass
class Run:
    """What one shared station run left: its exit, the recording, the switches."""

    returncode: int
    stderr: str
    rrd: Path
    mcap: Path
    by_key: dict[str, list[m.Message]] = field(default_factory=dict)
    complete: bool = False
    switches: dict[int, m.ControlReply] = field(default_factory=dict)


async def _switch(bus: Bus, start: m.PeriodStart) -> m.ControlReply | None:
    """The controller of ``PLAN`` at each task period's start, through control/scenario_bridge."""
    if start.period not in PLAN:
        return None
    replies = await bus.query(
        Keys(PREFIX, "s1").control("scenario_bridge"), m.ControlReply, timeout=5,
        payload=m.ControlRequest(set={"controller": PLAN[start.period]}),
    )  # fmt: skip
    return replies[0].message


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """One station for every test of this module (the suite's most expensive fixture)."""
    from common.recording import read_records

    tmp = tmp_path_factory.mktemp("loop")
    mcap, rrd = tmp / "loop.mcap", tmp / "loop.rrd"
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
        "up.monitor": json.dumps(str(rrd)),  # `make run`'s path: the monitor on
    }
    argv = [sys.executable, "-m", "services.cli", "up", "--duration", "600", "--prefix", PREFIX,
            "--controller", PLAN[1]]  # fmt: skip
    for k, v in sets.items():
        argv += ["--set", f"{k}={v}"]
    code, stderr, switches = asyncio.run(
        asyncio.wait_for(drive_station(argv, endpoint, Keys(PREFIX, "s1"), _switch), 150)
    )
    (tmp / "up.stderr").write_text(stderr)  # the whole log, for a failure's post-mortem
    out = Run(returncode=code, stderr=stderr, rrd=rrd, mcap=mcap, switches=switches)
    if mcap.exists():
        records, report = read_records(mcap)
        out.complete = report.complete
        root = f"{PREFIX}/s1/"
        by_key: dict[str, list[m.Message]] = defaultdict(list)
        for r in records:
            by_key[r.key.removeprefix(root)].append(m.decode(r.payload))
        out.by_key = dict(by_key)
    return out


def _applied(run: Run) -> dict[int, m.DifficultyApplied]:
    events = run.by_key["game/events"]
    return {e.period: e for e in events if isinstance(e, m.DifficultyApplied)}


def test_the_station_ran_the_session_and_stopped_cleanly(run: Run) -> None:
    """The game ended the session; every service (monitor, recorder last) exited 0; the
    recording is finished and holds every key of the loop."""
    assert run.returncode == 0, run.stderr[-3000:]
    assert "starting without" not in run.stderr  # the session waited for every service
    assert "session" in run.stderr and "ended" in run.stderr
    codes = {"recorder": 0, "monitor": 0, "scenario_bridge": 0, "acquisition": 0, "haptics": 0,
             "state_estimator": 0, "rl_agent": 0, "sim_game": 0}  # fmt: skip
    assert f"exit codes {json.dumps(codes)}" in run.stderr, run.stderr[-2000:]
    assert run.complete
    for key in ("game/events", "sim/subject", "raw/physio", "raw/haptic", "features/physio",
                "features/haptic", "features/performance", "haptics/trial", "state/fusion",
                "state/compact", "command/difficulty"):  # fmt: skip
        assert run.by_key.get(key), f"nothing recorded on {key}"


def test_nothing_was_lost(run: Run) -> None:
    """No seq gaps per key (per source on command/difficulty), from each first message;
    the raw streams hold every sample in order at four times real time."""
    for key, msgs in run.by_key.items():
        groups: dict[str, list[int]] = defaultdict(list)
        for msg in msgs:
            src = msg.source if isinstance(msg, m.DifficultyCommand) else ""
            groups[src].append(msg.seq)
        for src, seqs in groups.items():
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), (key, src, seqs[:20])
            assert seqs[0] == 0, (key, src)
    for key in ("raw/physio", "raw/haptic"):
        chunks = run.by_key[key]
        assert [c.first_sample for c in chunks] == [
            i * chunks[0].n_samples for i in range(len(chunks))], key  # fmt: skip
    assert run.by_key["raw/haptic"][0].n_samples == 20  # 20 ms blocks


def test_the_clock_ran_four_times_faster(run: Run) -> None:
    """Sample times follow the station's clock: a 12 s period spans 12 s of samples and
    of event stamps, though it lasted 3 wall seconds."""
    events = run.by_key["game/events"]
    start = next(e for e in events if isinstance(e, m.PeriodStart) and e.period == 1)
    end = next(e for e in events if isinstance(e, m.PeriodEnd) and e.period == 1)
    assert (end.t_ns - start.t_ns) / 1e9 == pytest.approx(SESSION["period_s"], abs=0.5)
    physio = [c for c in run.by_key["raw/physio"] if start.t_ns <= c.t0_ns <= end.t_ns]
    span = (physio[-1].first_sample - physio[0].first_sample) / physio[0].rate
    assert span == pytest.approx(SESSION["period_s"], abs=0.5)


def test_periods_have_every_family_and_a_verdict(run: Run) -> None:
    """Rest then five task periods; each has its physio, haptic and performance features,
    an answer and a verdict of the estimator; the game's balls reached the robot."""
    events = run.by_key["game/events"]
    starts = [e for e in events if isinstance(e, m.PeriodStart)]
    tasks = list(PLAN)
    assert [(e.period, e.kind) for e in starts] == [(0, "rest")] + [(k, "task") for k in tasks]
    assert all(e.levels == (1, 7) and e.n_periods == len(PLAN) for e in starts)  # announced
    assert any(isinstance(e, m.Spawn) for e in events)
    assert [e.period for e in events if isinstance(e, m.PreferenceAnswer)] == tasks
    for family in ("physio", "haptic", "performance"):
        periods = {f.period for f in run.by_key[f"features/{family}"] if f.window == "period"}
        assert set(tasks) <= periods, (family, periods)
    verdicts = [s for s in run.by_key["state/fusion"] if s.period in tasks]
    assert len(verdicts) == len(tasks)
    assert all(v.label in ("too_easy", "too_hard") for v in verdicts)


def test_the_controller_switched_at_run_time(run: Run) -> None:
    """Every switch through control/scenario_bridge was accepted, and each period's level
    was set by the controller active then, in time, within the rules."""
    assert sorted(run.switches) == list(PLAN)
    for period, reply in run.switches.items():
        assert reply.ok and reply.settings["controller"] == PLAN[period], reply
    applied = _applied(run)
    assert sorted(applied) == list(PLAN)
    for period, a in applied.items():
        assert a.source == PLAN[period], a
        assert 1 <= a.level <= 7 and abs(a.level - a.previous) <= 2
        assert not a.held, a  # the active controller decided in time


@pytest.mark.parametrize("controller", ["protocol", "rl", "ada"])
def test_each_controller_commanded_its_periods(run: Run, controller: str) -> None:
    """The controller's own commands for its periods are what the bridge applied (ada: the
    estimator's verdict's step, or a hold)."""
    mine = [p for p, c in PLAN.items() if c == controller]
    applied = _applied(run)
    if controller == "protocol":  # the bridge's own proposal: 1 or 2 levels the way answered
        answers = {e.period: e.answer for e in run.by_key["game/events"]
                   if isinstance(e, m.PreferenceAnswer)}  # fmt: skip
        for p in mine:
            move = applied[p].level - applied[p].previous
            if answers[p] == "harder":
                assert move > 0 or applied[p].level == 7
            elif answers[p] == "easier":
                assert move < 0 or applied[p].level == 1
        return
    commands = {c.period: c for c in run.by_key["command/difficulty"] if c.source == controller}
    for p in mine:
        assert p in commands, (controller, p, sorted(commands))
        assert applied[p].level == commands[p].level, (applied[p], commands[p])
    if controller == "ada":
        verdicts = {v.period: v for v in run.by_key["state/fusion"]}
        for p in mine:
            a = applied[p]
            assert a.level - a.previous in (verdicts[p].difficulty_delta, 0)


def test_the_monitor_saw_the_station(run: Run) -> None:
    """The .rrd the monitor saved holds the subject's heart rate and the named raw channels.

    ``sim/subject`` is a stream (newest wins): a monitor starved of CPU at four times real
    time may skip a few of its states, never most."""
    from services.monitor.rerun_log import read_rrd

    entities = read_rrd(run.rrd, {"sim/subject/heart_rate_bpm", "raw/physio/ECG"})
    shown = len(entities.get("sim/subject/heart_rate_bpm", []))
    assert shown >= 0.95 * len(run.by_key["sim/subject"])
    assert "raw/physio/ECG" in entities  # channel names from the info/physio queryable


def test_fit_performance_reads_the_recorded_session(run: Run) -> None:
    """`mimics fit-performance`'s reader takes the recording's task periods: each one's
    level, the game's balls and the person's answer with the question's options, as
    recorded; the fit takes this one session whole."""
    from common.band import performance_counts
    from common.performance_fit import fit_curve
    from services.offline.fit_performance import sessions_from_mcap

    sessions = sessions_from_mcap(run.mcap)
    assert len(sessions) == 1 and len(sessions[0]) == len(PLAN)
    events = run.by_key["game/events"]
    starts = {e.period: e for e in events if isinstance(e, m.PeriodStart) and e.kind == "task"}
    answers = {e.period: e for e in events if isinstance(e, m.PreferenceAnswer)}
    games = {f.period: f for f in run.by_key["features/performance"] if f.window == "period"}
    for period, r in zip(sorted(starts), sessions[0], strict=True):
        assert r.level == starts[period].difficulty
        assert r.answer == answers[period].answer
        assert r.options == tuple(answers[period].options or ("harder", "same", "easier"))
        g = dict(zip(games[period].names, games[period].values, strict=True))
        counts = performance_counts(g["balls"], g["caught_pct"], g["caught_placed_pct"])
        assert (r.balls, r.caught, r.placed) == counts and r.balls > 0
    fit = fit_curve(sessions)  # the reader's sessions are what the fit takes
    assert fit.sessions == 1 and fit.periods == fit.answered == len(PLAN)
