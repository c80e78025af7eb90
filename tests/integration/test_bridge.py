"""The scenario bridge: a game on a WebSocket, the protocol, arbitration, events on zenoh."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import subprocess
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

import msgspec
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from common import game_protocol as p
from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.keys import Keys
from common.service import run_service
from services.scenario_bridge.service import ScenarioBridge


async def _recv(ws, kind: type, timeout: float = 5.0):  # type: ignore[no-untyped-def]
    """The next frame of ``kind`` from the bridge (others are skipped)."""
    async with asyncio.timeout(timeout):
        while True:
            frame = p.decode_bridge(await ws.recv())
            if isinstance(frame, kind):
                return frame


async def _event(sub, kind: type, timeout: float = 5.0):  # type: ignore[no-untyped-def]
    async with asyncio.timeout(timeout):
        while True:
            ev = await sub.next(timeout)
            if isinstance(ev, kind):
                return ev


@contextlib.asynccontextmanager
async def _bridge(
    bus: Bus, station: StationConfig, **settings: object
) -> AsyncIterator[tuple[Keys, Callable[[], Awaitable[dict[str, str]]]]]:
    """A bridge running in this process with ``settings``: its keys and its control reader."""
    config = msgspec.structs.replace(station, service={"scenario_bridge": settings})
    k = config.keys()
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )

    async def control() -> dict[str, str]:
        r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        return r[0].message.settings

    try:
        assert (await watch.next(15))[1] is True
        yield k, control
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_bridge_runs_the_protocol_and_arbitrates(bus: Bus, station: StationConfig) -> None:
    config = msgspec.structs.replace(station, service={"scenario_bridge": {
        "port": 0, "wait_for": [], "rest_s": 0.5, "n_periods": 2, "period_s": 1.5,
        "answer_timeout_s": 2.0, "deadline_s": 3.0, "seed": 7}})  # fmt: skip
    k = config.keys()
    events = bus.subscribe(k.game_events(), m.GameEvent)
    perf = bus.subscribe(k.features("performance"), m.FeatureVector)
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True

        async def control(**sets: str) -> m.ControlReply:
            r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3,
                                payload=m.ControlRequest(set=dict(sets)))  # fmt: skip
            return r[0].message

        port = int((await control()).settings["port"])
        url = f"ws://127.0.0.1:{port}"
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            welcome = await _recv(ws, p.Welcome)
            assert welcome.level == 4 and not welcome.resumed and welcome.session
            # a malformed frame: an error back, the connection stays open
            await ws.send("{not json")
            err = await _recv(ws, p.Error)
            assert err.code == "malformed"
            await ws.send(json.dumps({"type": "teleport"}))
            assert (await _recv(ws, p.Error)).code == "unknown_type"

            rest = await _event(events, m.PeriodStart)
            assert (rest.period, rest.kind) == (0, "rest")
            start = await _recv(ws, p.StartPeriod)
            assert start.kind == "rest"
            task = await _recv(ws, p.StartPeriod)
            assert (task.period, task.kind, task.level) == (1, "task", 4)
            for frame in (
                p.BallSpawned(ball=1, t=1.0, x=0.1, speed=0.3, level=4),
                p.BallCaught(ball=1, t=2.0, reaction_time_s=0.4),
                p.BallPlaced(ball=1, t=3.0, success=True, error_m=0.01),
                p.BallSpawned(ball=2, t=4.0, x=-0.1, speed=0.3, level=4),
                p.BallMissed(ball=2, t=5.0),
            ):
                await ws.send(p.encode(frame))
            ask = await _recv(ws, p.AskPreference)
            assert ask.period == 1
            fv = await perf.next(5)
            vals = dict(zip(fv.names, fv.values, strict=True))
            assert fv.period == 1 and vals["balls"] == 2 and vals["caught_pct"] == 50.0
            assert vals["placed_of_caught_pct"] == 100.0 and vals["caught_placed_pct"] == 50.0

            # a command from a source that is not active is ignored
            cmds = bus.publisher(k.command_difficulty(), m.DifficultyCommand, congestion="block")
            assert await cmds.wait_matched(5)
            cmds.put(m.DifficultyCommand(source="ada", level=1, period=1, reason="test"))
            await ws.send(p.encode(p.Answer(period=1, answer="harder")))
            applied = await _event(events, m.DifficultyApplied)
            assert applied.source == "protocol" and applied.period == 1
            assert applied.level - applied.previous in (1, 2)  # harder by 1 or 2, never stay
            setd = await _recv(ws, p.SetDifficulty)
            assert setd.level == applied.level and setd.source == "protocol"
            # the command came over zenoh, the answer over the WebSocket: either may be first
            until = time.monotonic() + 10
            while "ada:1" not in (ignored := (await control()).settings["ignored"]):
                assert time.monotonic() < until, ignored

        # the game drops; it reconnects with its session id and the session resumes
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7),
                                           session=welcome.session)))  # fmt: skip
            again = await _recv(ws, p.Welcome)
            assert again.resumed and again.session == welcome.session
            assert again.level == applied.level
            # run-time switch to ada: its command for period 2 is the one applied
            assert (await control(controller="ada")).ok
            await _recv(ws, p.AskPreference, timeout=8)  # period 2 has ended
            cmds.put(m.DifficultyCommand(source="ada", level=applied.level - 1, period=2,
                                         reason="estimator: too hard"))  # fmt: skip
            ev = await _event(events, m.DifficultyApplied)
            assert (ev.source, ev.level, ev.period) == ("ada", applied.level - 1, 2)
            assert (await _recv(ws, p.EndSession, timeout=8)).reason
        settings = (await control()).settings
        assert settings["frames_refused"] == "2" and settings["controller"] == "ada"
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_second_game_and_other_version_are_refused(bus: Bus, station: StationConfig) -> None:
    config = msgspec.structs.replace(
        station, service={"scenario_bridge": {"port": 0, "wait_for": []}}
    )
    k = config.keys()
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True
        reply = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        url = f"ws://127.0.0.1:{reply[0].message.settings['port']}"
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="old", protocol=99, levels=(1, 7))))
            assert (await _recv(ws, p.Error)).code == "version"
        async with connect(url) as first, connect(url) as second:
            await first.send(p.encode(p.Hello(game="a", protocol=1, levels=(1, 7))))
            await _recv(first, p.Welcome)
            assert (await _recv(second, p.Error)).code == "state"
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_resume_restores_the_session_and_late_balls_count(
    bus: Bus, station: StationConfig
) -> None:
    """A ball resolved after its period's end counts in that period; a hello without
    the running session's id is refused unless it asks to replace the session; a
    resume restores the assistance, the running period and an open question; the next
    period waits for the ended one's decision; control shows what was lost."""
    config = msgspec.structs.replace(station, service={"scenario_bridge": {
        "port": 0, "wait_for": [], "rest_s": 0.5, "n_periods": 2, "period_s": 1.5,
        "answer_timeout_s": 4.0, "deadline_s": 2.5, "seed": 3, "controller": "manual",
        "close_grace_s": 3.0}})  # fmt: skip
    k = config.keys()
    events = bus.subscribe(k.game_events(), m.GameEvent)
    perf = bus.subscribe(k.features("performance"), m.FeatureVector)
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True

        async def control() -> dict[str, str]:
            r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3,
                                payload=m.ControlRequest())  # fmt: skip
            return r[0].message.settings

        url = f"ws://127.0.0.1:{(await control())['port']}"
        assist = bus.publisher(k.command_assistance(), m.AssistanceCommand, congestion="block")
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            welcome = await _recv(ws, p.Welcome)
            # another hello without the session's id: refused, the connection stays open
            await ws.send(p.encode(p.Hello(game="other", protocol=1, levels=(1, 7))))
            err = await _recv(ws, p.Error)
            assert err.code == "state" and welcome.session in err.message
            assert await assist.wait_matched(5)
            assist.put(m.AssistanceCommand(source="test", mode="adaptive", enabled=True,
                                           params={"gain": 0.5}))  # fmt: skip
            assert (await _recv(ws, p.SetAssistance)).enabled
            task = await _recv(ws, p.StartPeriod)
            while task.kind != "task":
                task = await _recv(ws, p.StartPeriod)
            await ws.send(p.encode(p.BallSpawned(ball=7, t=1.0, x=0.0, speed=0.3, level=4)))
            await ws.send(p.encode(p.BallCaught(ball=7, t=1.5, reaction_time_s=0.3)))
        # the game is offline when period 1 ends and its question is asked
        ended = await _event(events, m.PeriodEnd)
        while ended.period != 1:
            ended = await _event(events, m.PeriodEnd)
        await asyncio.sleep(0.3)
        assert perf.take_pending() == []  # its performance waits for ball 7, still carried
        perf = bus.subscribe(k.features("performance"), m.FeatureVector)
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7),
                                           session=welcome.session)))  # fmt: skip
            assert (await _recv(ws, p.Welcome)).resumed
            assert (await _recv(ws, p.SetAssistance)).mode == "adaptive"
            assert (await _recv(ws, p.AskPreference)).period == 1  # the open question again
            await ws.send(p.encode(p.BallPlaced(ball=7, t=3.5, success=True, error_m=0.01)))
            fv = await perf.next(5)
            vals = dict(zip(fv.names, fv.values, strict=True))
            assert fv.period == 1 and vals["balls"] == 1 and vals["caught_placed_pct"] == 100.0
            assert (await _event(events, m.Place)).period == 1
            await ws.send(p.encode(p.Answer(period=1, answer="harder")))
            # manual is silent: the next period waits for the deadline's hold, then starts
            held = await _event(events, m.DifficultyApplied, timeout=6)
            nxt = await _event(events, m.PeriodStart, timeout=6)
            assert held.held and held.period == 1 and nxt.period == 2
        got = await control()
        assert int(got["frames_undelivered"]) >= 2 and got["hello_refused"] == "1"  # end, ask
        assert got["clipped"] == "0" and got["rejected"] == "0"
        # a hello that asks to replace the running session starts a new one
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="new", protocol=1, levels=(1, 7), replace=True)))
            fresh = await _recv(ws, p.Welcome)
            assert not fresh.resumed and fresh.session != welcome.session
            closed = await _event(events, m.PeriodEnd)  # the replaced session's period
            assert closed.period == 2
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_the_session_starts_once_the_station_listens(
    bus: Bus, station: StationConfig
) -> None:
    """After the welcome the rest baseline waits for the services named in wait_for (their
    health tokens), not for a fixed delay: it starts the moment the last one is alive."""
    config = msgspec.structs.replace(station, service={"scenario_bridge": {
        "port": 0, "wait_for": ["ghost"], "start_timeout_s": 60, "rest_s": 5}})  # fmt: skip
    k = config.keys()
    events = bus.subscribe(k.game_events(), m.GameEvent)
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True
        r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        async with connect(f"ws://127.0.0.1:{r[0].message.settings['port']}") as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            await _recv(ws, p.Welcome)
            with pytest.raises(TimeoutError):  # nobody called ghost is alive: no period yet
                await _event(events, m.PeriodStart, timeout=1.5)
            bus.token(k.health("ghost"))  # the service the bridge waits for comes up
            start = await _event(events, m.PeriodStart, timeout=5)
            assert (start.period, start.kind, start.level_min, start.level_max) == (
                0, "rest", 1, 7)  # fmt: skip
            assert (await _recv(ws, p.StartPeriod)).kind == "rest"
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_a_question_without_same(bus: Bus, station: StationConfig) -> None:
    """answer_options = ["harder", "easier"]: the question carries them, a "same" is refused
    (``invalid``, counted, not published) and the question stays open, also across a
    reconnect, until a valid answer is taken and published."""
    config = msgspec.structs.replace(station, service={"scenario_bridge": {
        "port": 0, "wait_for": [], "rest_s": 0, "n_periods": 1, "period_s": 0.5,
        "answer_timeout_s": 6.0, "deadline_s": 8.0, "seed": 1,
        "answer_options": ["harder", "easier"]}})  # fmt: skip
    k = config.keys()
    events = bus.subscribe(k.game_events(), m.GameEvent)
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True

        async def control() -> dict[str, str]:
            r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3,
                                payload=m.ControlRequest())  # fmt: skip
            return r[0].message.settings

        url = f"ws://127.0.0.1:{(await control())['port']}"
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            welcome = await _recv(ws, p.Welcome)
            ask = await _recv(ws, p.AskPreference)
            assert (ask.period, ask.options) == (1, ["harder", "easier"])
            same = p.encode(p.Answer(period=1, answer="same"))
            await ws.send(same)
            err = await _recv(ws, p.Error)
            assert err.code == "invalid" and err.frame == same
            assert "'same' is not offered" in err.message and "harder, easier" in err.message
        got = await control()
        assert (got["answers_refused"], got["frames_refused"], got["phase"]) == ("1", "1", "asking")
        # the game drops and resumes: the open question comes again, with its options
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7),
                                           session=welcome.session)))  # fmt: skip
            assert (await _recv(ws, p.Welcome)).resumed
            again = await _recv(ws, p.AskPreference)
            assert (again.period, again.options) == (1, ["harder", "easier"])
            await ws.send(p.encode(p.Answer(period=1, answer="harder")))
            # the first answer on the bus is the valid one: the refused "same" never went out
            answer = await _event(events, m.PreferenceAnswer)
            assert (answer.period, answer.answer) == (1, "harder")
            applied = await _event(events, m.DifficultyApplied)
            assert applied.source == "protocol" and applied.level - applied.previous in (1, 2)
            assert (await _recv(ws, p.EndSession, timeout=10)).reason == "completed"
        got = await control()
        assert got["answers_refused"] == "1" and got["phase"] == "done"
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_a_game_that_floods_and_does_not_read_is_dropped_and_the_clock_goes_on(
    bus: Bus, station: StationConfig
) -> None:
    """A game that sends bad frames and never reads the error frames they earn: the bridge
    keeps reading it (it never waits on the socket), closes it with 1008 once
    send_queue_frames wait, the session's periods go on meanwhile, and the game resumes."""
    events = bus.subscribe(station.keys().game_events(), m.GameEvent)
    async with _bridge(bus, station, port=0, wait_for=[], rest_s=0.5, n_periods=3,
                       period_s=1.5, answer_timeout_s=1.0, deadline_s=1.0, seed=3,
                       controller="fixed", send_queue_frames=50,
                       send_timeout_s=30) as (_, control):  # fmt: skip
        port = int((await control())["port"])
        # a small receive window and a one-frame client queue: the bridge's writes back up
        # after a few kB instead of the kernel's megabytes
        sock = socket.create_connection(("127.0.0.1", port))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
        async with connect(f"ws://127.0.0.1:{port}", sock=sock, max_queue=1) as ws:
            await ws.send(p.encode(p.Hello(game="flood", protocol=1, levels=(1, 7))))
            session = (await _recv(ws, p.Welcome)).session
            bad = "{not json " + "x" * 180  # each earns an error frame of some 400 B
            with contextlib.suppress(ConnectionClosed):  # the bridge closes it at some point
                async with asyncio.timeout(30):  # the old bridge stopped reading: this hung
                    while (await control())["games_dropped"] == "0":
                        for _ in range(200):
                            await ws.send(bad)
                async with asyncio.timeout(20):  # now read: the error frames, then the close
                    while True:
                        await ws.recv()
            assert ws.close_code == 1008 and "not reading" in (ws.close_reason or "")
        got = await control()
        assert got["games_dropped"] == "1" and got["game"] == "none"
        assert int(got["frames_refused"]) > 50  # it read on while its writes were backed up
        # the clock went on without the game: the first task period ends on the bus
        ended = await _event(events, m.PeriodEnd, timeout=10)
        async with connect(f"ws://127.0.0.1:{port}") as again:
            await again.send(p.encode(p.Hello(game="flood", protocol=1, levels=(1, 7),
                                              session=session)))  # fmt: skip
            assert (await _recv(again, p.Welcome)).resumed
            later = await _event(events, m.PeriodEnd, timeout=10)
            assert later.period > ended.period


async def test_a_protocol_command_from_the_bus_is_refused(bus: Bus, station: StationConfig) -> None:
    """The protocol controller is the bridge's own: a DifficultyCommand with source
    "protocol" on the bus (sent after a period's end, before the answer) moves nothing."""
    events = bus.subscribe(station.keys().game_events(), m.GameEvent)
    async with _bridge(bus, station, port=0, wait_for=[], rest_s=0.3, n_periods=1,
                       period_s=1.0, answer_timeout_s=5.0, deadline_s=8.0, seed=7,
                       start_level=4) as (k, control):  # fmt: skip
        forger = bus.publisher(k.command_difficulty(), m.DifficultyCommand, congestion="block")
        async with connect(f"ws://127.0.0.1:{(await control())['port']}") as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            await _recv(ws, p.Welcome)
            assert await forger.wait_matched(5)
            ask = await _recv(ws, p.AskPreference)
            forger.put(m.DifficultyCommand(source="protocol", level=2, period=ask.period,
                                           reason="protocol: easier"))  # fmt: skip
            async with asyncio.timeout(5):
                while (await control())["forged_refused"] == "0":
                    await asyncio.sleep(0.05)
            await ws.send(p.encode(p.Answer(period=ask.period, answer="harder")))
            applied = await _event(events, m.DifficultyApplied)
        assert applied.source == "protocol" and applied.previous == 4
        assert applied.level in (5, 6), applied  # the answer's move, not the forged level 2
        assert (await control())["forged_refused"] == "1"


async def test_a_bridge_killed_mid_session_resumes_it_when_started_again(
    bus: Bus, station: StationConfig, endpoint: str, prefix: str, tmp_path: Path
) -> None:
    """With state_file, a bridge SIGKILLed during period 2 and started again takes the
    session up: the game's hello with its id is welcomed as a resume, the session's clock
    has gone on, and the periods continue from where they were to the session's end."""
    from tests.support import free_port, spawn

    port, state = free_port(), tmp_path / "bridge.json"
    sets = {"port": port, "wait_for": "[]", "rest_s": 0.3, "n_periods": 3, "period_s": 1.5,
            "answer_timeout_s": 0.5, "deadline_s": 1.0, "seed": 5, "controller": '"fixed"',
            "state_file": json.dumps(str(state))}  # fmt: skip
    argv = ["-m", "services.cli", "run", "scenario_bridge", "--connect", endpoint,
            "--prefix", prefix]  # fmt: skip
    for k, v in sets.items():
        argv += ["--set", f"service.scenario_bridge.{k}={v}"]
    k = station.keys()
    events = bus.subscribe(k.game_events(), m.GameEvent)
    watch = bus.watch_alive(k.health("scenario_bridge"))
    first = spawn(*argv)
    second = None
    try:
        assert (await watch.next(20))[1] is True
        async with connect(f"ws://127.0.0.1:{port}") as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            session = (await _recv(ws, p.Welcome)).session
            seen = []
            while 2 not in seen:  # on the bus: a kill may beat a message still in flight
                ev = await events.next(10)
                if isinstance(ev, m.PeriodStart):
                    seen.append(ev.period)
            first.kill()  # mid-period 2
            assert await asyncio.to_thread(first.wait, 10) == -9
        assert seen == [0, 1, 2]
        assert json.loads(state.read_text())["session_id"] == session
        second = spawn(*argv, stderr=subprocess.PIPE, text=True)
        assert await watch.next(20) == (k.health("scenario_bridge"), False)
        assert await watch.next(20) == (k.health("scenario_bridge"), True)
        async with connect(f"ws://127.0.0.1:{port}") as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7),
                                           session=session)))  # fmt: skip
            again = await _recv(ws, p.Welcome)
            assert again.resumed and again.session == session
            assert (await _recv(ws, p.EndSession, timeout=20)).reason
        later: list[int] = []
        async with asyncio.timeout(5):
            while 3 not in later:
                ev = await events.next(5)
                if isinstance(ev, m.PeriodStart):
                    later.append(ev.period)
        assert later == [3]  # the session went on: no new rest, no period again
        assert json.loads(state.read_text())["done"] is True
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        if second is not None and second.stderr is not None:
            print(second.stderr.read())


async def test_the_operator_pauses_resumes_and_ends_a_session(
    bus: Bus, station: StationConfig
) -> None:
    """control/scenario_bridge ``session``: pause lets the running period end and ask, then
    holds the next one until resume; end closes the running period now and the game is told
    once its decision is in; without a session, or with an unknown value, refused."""
    async with _bridge(bus, station, port=0, wait_for=[], rest_s=0, n_periods=3,
                       period_s=0.5, answer_timeout_s=0.3, deadline_s=0.5,
                       seed=1) as (k, control):  # fmt: skip
        events = bus.subscribe(k.game_events(), m.GameEvent)

        async def set_(value: str) -> m.ControlReply:
            r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3,
                                payload=m.ControlRequest(set={"session": value}))  # fmt: skip
            return r[0].message

        refused = await set_("pause")
        assert not refused.ok and "no session is running" in refused.error
        url = f"ws://127.0.0.1:{(await control())['port']}"
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            await _recv(ws, p.Welcome)
            assert (await _recv(ws, p.StartPeriod)).period == 1
            assert (await set_("pause")).settings["paused"] == "true"
            assert (await _event(events, m.PeriodEnd)).period == 1  # it plays to its end
            assert (await _recv(ws, p.AskPreference)).period == 1  # and asks
            held = await control()
            async with asyncio.timeout(5):  # the question times out; the next period waits
                while held["phase"] != "between":
                    await _event(events, m.DifficultyApplied)
                    held = await control()
            assert held["period"] == "1" and held["paused"] == "true"
            assert (await set_("resume")).settings["paused"] == "false"
            assert (await _recv(ws, p.StartPeriod)).period == 2
            bad = await set_("later")
            assert not bad.ok and "pause, resume or end" in bad.error
            assert (await set_("end")).ok
            end = await _event(events, m.PeriodEnd)
            assert end.period == 2  # closed now, not after its 0.5 s
            assert (await _recv(ws, p.EndSession)).reason == "ended by the operator"
        assert (await control())["phase"] == "done"
        assert not (await set_("resume")).ok
