"""sim_game in shadow mode over zenoh: fed a person's session on ``game/events``, it
publishes on ``sim/subject`` a subject whose challenge follows the person's results."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import msgspec
import pytest

from common import messages as m
from common.bus import Bus, Subscription
from common.config import ClockSettings, StationConfig
from common.service import run_service
from services.sim_game.service import SimGameService

UNIT = 6 / 9  # the level unit of the game's levels 1..7


async def _until(
    sub: Subscription[m.SubjectLatent], ok: Callable[[m.SubjectLatent], bool], timeout: float = 5.0
) -> m.SubjectLatent:
    """The first latent for which ``ok`` holds, within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        latent = await sub.next(max(0.01, deadline - time.monotonic()))
        if ok(latent):
            return latent


async def test_the_shadow_follows_the_persons_results(bus: Bus, station: StationConfig) -> None:
    config = msgspec.structs.replace(
        station, service={"sim_game": {"mode": "shadow", "rate_hz": 50.0, "seed": 2}}
    )
    k = config.keys()
    alive = bus.watch_alive(k.health("sim_game"))
    latents = bus.subscribe(k.sim_subject(), m.SubjectLatent, delivery="latest", maxlen=1)
    events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
    stop = asyncio.Event()
    service = asyncio.create_task(
        run_service(SimGameService, config, stop=stop, install_signals=False)
    )
    try:
        assert (await alive.next(15))[1] is True
        assert await events.wait_matched(5)
        first = await latents.next(5)
        assert first.subject == "shadow-healthy-2"
        events.put(m.PeriodStart(period=1, kind="task", difficulty=5, duration_s=60.0,
                                 level_min=1, level_max=7, n_periods=2))  # fmt: skip
        for ball in range(6):  # the person misses every ball
            events.put(m.Spawn(ball=ball, period=1, difficulty=5))
            events.put(m.Miss(ball=ball, period=1))
        hard = await _until(latents, lambda x: x.challenge > 1.5 * UNIT)
        assert hard.difficulty == 5.0
        for ball in range(6, 30):  # then catches and places every one
            events.put(m.Spawn(ball=ball, period=1, difficulty=5))
            events.put(m.Catch(ball=ball, period=1, reaction_time_s=0.4))
            events.put(m.Place(ball=ball, period=1, success=True, error_m=0.01))
        easy = await _until(latents, lambda x: x.challenge < -1.0 * UNIT)
        assert easy.p_catch > hard.p_catch + 0.3  # the subject agrees with the person
        reply = await bus.query(k.control("sim_game"), m.ControlReply, timeout=3)
        got = reply[0].message.settings
        want = ("shadow", "true", "6", "24")
        assert (got["mode"], got["in_task"], got["missed"], got["caught"]) == want
        await latents.next(2)  # (one published before the reply, perhaps)
        settled = await latents.next(2)  # after every ball: the estimate stays put now
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=5))
        events.put(m.DifficultyApplied(period=1, level=7, previous=5, source="ada"))
        harder = await _until(latents, lambda x: x.difficulty == 7.0)
        assert harder.challenge == pytest.approx(settled.challenge + 2.0)  # the same person
        bad = await bus.query(k.control("sim_game"), m.ControlReply, timeout=3,
                              payload=m.ControlRequest(set={"difficulty": "3"}))  # fmt: skip
        assert not bad[0].message.ok
        reply = await bus.query(k.control("sim_game"), m.ControlReply, timeout=3)
        assert reply[0].message.settings["in_task"] == "false"
    finally:
        stop.set()
        code = await asyncio.wait_for(service, 10)
    assert code == 0


async def test_a_shadow_refuses_a_scaled_clock(station: StationConfig) -> None:
    """It follows a person, who plays at the wall clock's speed: exit 2 before the bus."""
    config = msgspec.structs.replace(
        station, clock=ClockSettings(scale=4.0, epoch_ns=time.time_ns()),
        service={"sim_game": {"mode": "shadow"}},
    )  # fmt: skip
    assert await run_service(SimGameService, config, install_signals=False) == 2
