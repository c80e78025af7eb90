"""The simulated game as a WebSocket client, against a tiny fake bridge in the test."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

import msgspec
import pytest
from websockets.asyncio.server import ServerConnection, serve

from common import messages as m
from common.bus import Bus
from common.config import ClockSettings, StationConfig
from common.game_protocol import (
    Answer,
    AskPreference,
    BallSpawned,
    EndSession,
    Error,
    Hello,
    StartPeriod,
    Welcome,
    decode_game,
    encode,
)
from common.service import run_service
from services.sim_game.game import SimGame
from services.sim_game.service import FatalBridgeError, SimGameClient, SimGameService

Handler = Callable[[ServerConnection], Awaitable[None]]
SPEED = 50.0  # game seconds per wall second


@contextlib.asynccontextmanager
async def bridge(handler: Handler) -> AsyncIterator[str]:
    """A fake bridge on 127.0.0.1 (a free port); yields its URL."""
    async with serve(handler, "127.0.0.1", 0) as server:
        port = server.sockets[0].getsockname()[1]
        yield f"ws://127.0.0.1:{port}"


async def recv(ws: ServerConnection, timeout: float = 5.0) -> Any:
    return decode_game(await asyncio.wait_for(ws.recv(), timeout))


async def recv_until(ws: ServerConnection, kind: type, got: list[Any]) -> Any:
    while True:
        frame = await recv(ws)
        got.append(frame)
        if isinstance(frame, kind):
            return frame


def client_for(url: str, seed: int = 0) -> SimGameClient:
    return SimGameClient(url, SimGame(seed=seed), speed=SPEED, tick_s=0.01,
                         backoff_s=(0.05, 0.2), welcome_timeout_s=2.0)  # fmt: skip


async def test_plays_a_session_answers_and_stops() -> None:
    got: list[Any] = []
    hellos: list[Hello] = []

    async def handler(ws: ServerConnection) -> None:
        hello = await recv(ws)
        hellos.append(hello)
        await ws.send(encode(Welcome(protocol=1, session="S1", level=3)))
        await ws.send(encode(StartPeriod(period=1, kind="task", duration_s=60, level=7)))
        for _ in range(3):
            await recv_until(ws, BallSpawned, got)
        await ws.send(encode(AskPreference(period=1)))
        answer = await recv_until(ws, Answer, got)
        assert answer.period == 1
        await ws.send(encode(EndSession(reason="protocol done")))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.wait_closed(), 2)

    async with bridge(handler) as url:
        client = client_for(url)
        assert await asyncio.wait_for(client.run(), 10) == "protocol done"
    # a fresh simulated game replaces a session left running; its retries resume
    assert hellos == [Hello(game="mimics-sim-game", protocol=1, levels=(1, 7), session="",
                            replace=True)]  # fmt: skip
    assert client.session == "S1" and client.connections == 1
    spawned = [f for f in got if isinstance(f, BallSpawned)]
    assert [s.ball for s in spawned[:3]] == [0, 1, 2]
    assert all(s.level == 7 for s in spawned)
    kinds = {type(f).__name__ for f in got}
    assert {"BallSpawned", "Answer"} <= kinds and kinds & {"BallCaught", "BallMissed"}
    assert client.game.ended


async def test_reconnects_with_the_session_id_after_a_drop() -> None:
    hellos: list[Hello] = []
    got: list[Any] = []

    async def handler(ws: ServerConnection) -> None:
        hello = await recv(ws)
        hellos.append(hello)
        if len(hellos) == 1:
            await ws.send(encode(Welcome(protocol=1, session="S42")))
            await ws.send(encode(StartPeriod(period=0, kind="task", duration_s=0, level=5)))
            await recv_until(ws, BallSpawned, got)
            ws.transport.abort()  # the network goes, no closing handshake
            return
        if len(hellos) == 2:
            await ws.close(1011, "bridge restarting")  # a refused resumption: try again
            return
        await ws.send(encode(Welcome(protocol=1, session=hello.session, resumed=True)))
        await recv_until(ws, BallSpawned, got)  # the game played on
        await ws.send(encode(EndSession(reason="bye")))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.wait_closed(), 2)

    async with bridge(handler) as url:
        client = client_for(url)
        assert await asyncio.wait_for(client.run(), 10) == "bye"
    assert [h.session for h in hellos] == ["", "S42", "S42"]
    assert client.connections == 2 and client.attempts == 3
    balls = [f.ball for f in got if isinstance(f, BallSpawned)]
    assert balls == sorted(set(balls)) and len(balls) >= 2  # ids go on, none repeated


async def test_malformed_frames_from_the_bridge_are_logged_and_survived(
    caplog: pytest.LogCaptureFixture,
) -> None:
    got: list[Any] = []

    async def handler(ws: ServerConnection) -> None:
        await recv(ws)
        await ws.send("not json at all")  # before the welcome, too
        await ws.send(encode(Welcome(protocol=1, session="S7")))
        for bad in ('{"type": "bogus"}', '{"type": "set_difficulty", "level": "x"}',
                    '{"type": "end_period"}', b"\xff\xfe", "[1, 2, 3]"):  # fmt: skip
            await ws.send(bad)
        await ws.send(encode(Error(code="invalid", message="that ball is unknown")))
        await ws.send(encode(StartPeriod(period=2, kind="task", duration_s=30, level=2)))
        await ws.send(encode(AskPreference(period=2)))
        await recv_until(ws, Answer, got)
        await ws.send(encode(EndSession()))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.wait_closed(), 2)

    caplog.set_level(logging.WARNING, logger="mimics.sim_game")
    async with bridge(handler) as url:
        client = client_for(url)
        await asyncio.wait_for(client.run(), 10)
    assert client.bad_frames == 6 and client.connections == 1
    assert sum("bad frame from bridge" in r.getMessage() for r in caplog.records) == 6
    assert any("that ball is unknown" in r.getMessage() for r in caplog.records)
    assert any(isinstance(f, Answer) and f.period == 2 for f in got)


async def test_a_question_without_same_gets_harder_or_easier() -> None:
    """``ask_preference`` with ``options = ["harder", "easier"]`` over the wire: the player,
    at the level where it would most often say "same", answers only harder or easier."""
    levels = range(1, 8)
    probe = SimGame(seed=0)
    p_same = []
    for lv in levels:
        probe.on_frame(Welcome(protocol=1, session="probe", level=lv), 0.0)
        p_same.append(probe.subject.answer_probabilities()["same"])
    level = levels[p_same.index(max(p_same))]
    assert max(p_same) > 0.3  # with "same" offered, the player would often choose it
    answers: list[Answer] = []

    async def handler(ws: ServerConnection) -> None:
        await recv(ws)
        await ws.send(encode(Welcome(protocol=1, session="S3", level=level)))
        for k in range(1, 13):
            await ws.send(encode(AskPreference(period=k, options=["harder", "easier"])))
            answers.append(await recv_until(ws, Answer, []))
        await ws.send(encode(EndSession(reason="done")))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.wait_closed(), 2)

    async with bridge(handler) as url:
        client = client_for(url)
        assert await asyncio.wait_for(client.run(), 10) == "done"
    assert [a.period for a in answers] == list(range(1, 13)) and client.bad_frames == 0
    assert {a.answer for a in answers} <= {"harder", "easier"}


async def test_a_version_refusal_ends_the_client() -> None:
    async def handler(ws: ServerConnection) -> None:
        await recv(ws)
        await ws.send(encode(Error(code="version", message="protocol 2 only")))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.wait_closed(), 2)

    async with bridge(handler) as url:
        client = client_for(url)
        with pytest.raises(FatalBridgeError, match="protocol 2 only"):
            await asyncio.wait_for(client.run(), 5)
    assert client.attempts == 1


async def test_service_publishes_the_player_and_ends_with_the_session(
    bus: Bus, station: StationConfig
) -> None:
    async def handler(ws: ServerConnection) -> None:
        await recv(ws)
        await ws.send(encode(Welcome(protocol=1, session="S9")))
        await ws.send(encode(StartPeriod(period=1, kind="task", duration_s=60, level=6)))
        await recv_until(ws, BallSpawned, [])
        await asyncio.sleep(0.5)  # some sim/subject at 10 Hz
        await ws.send(encode(EndSession(reason="done")))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.wait_closed(), 2)

    async with bridge(handler) as url:
        settings = {"url": url, "seed": 3, "population": "chronic_stroke"}
        # the game plays on the station's clock: 20 game seconds a wall second
        clock = ClockSettings(scale=20.0, epoch_ns=time.time_ns())
        config = msgspec.structs.replace(station, service={"sim_game": settings}, clock=clock)
        sub = bus.subscribe(config.keys().sim_subject(), m.SubjectLatent)
        code = await asyncio.wait_for(
            run_service(SimGameService, config, install_signals=False), 15
        )
    assert code == 0
    latents = []
    with contextlib.suppress(TimeoutError, asyncio.TimeoutError):
        while True:
            latents.append(await sub.next(0.2))
    assert len(latents) >= 3
    assert latents[-1].population == "chronic_stroke" and latents[-1].difficulty == 6
    assert latents[-1].sim_time_s > 1.0
