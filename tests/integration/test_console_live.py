"""The console API over a real bus with a real bridge running a short session."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from typing import Any

import msgspec
from websockets.asyncio.client import connect

from common import game_protocol as p
from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.service import run_service
from services.scenario_bridge.console import ConsoleApi
from services.scenario_bridge.service import ScenarioBridge

TOKEN = "t0ken-for-the-test"


async def _until(
    api: ConsoleApi, cond: Callable[[dict[str, Any]], bool], timeout: float = 8.0
) -> dict[str, Any]:
    """The first /api/state body that satisfies ``cond`` (a bounded wait on the state)."""
    deadline = time.monotonic() + timeout
    while True:
        status, kind, body = await api.handle("/api/state", {"token": TOKEN})
        assert status == 200 and kind == "application/json"
        state = json.loads(body)
        if cond(state):
            return state
        assert time.monotonic() < deadline, state
        await asyncio.sleep(0.05)


async def test_console_shows_the_session_and_switches_the_controller(
    bus: Bus, station: StationConfig
) -> None:
    """State shows period and level; a switch reaches the bridge; bad token and names do not."""
    config = msgspec.structs.replace(station, service={"scenario_bridge": {
        "port": 0, "wait_for": [], "rest_s": 0.3, "n_periods": 2, "period_s": 30.0,
        "answer_timeout_s": 2.0, "deadline_s": 3.0, "seed": 1}})  # fmt: skip
    k = config.keys()
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )
    api = ConsoleApi(bus, k, TOKEN, control_timeout_s=2.0)

    async def controller() -> str:
        r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        return r[0].message.settings["controller"]

    try:
        assert (await watch.next(15))[1] is True
        state = await _until(api, lambda s: s["bridge"]["ok"])
        assert state["bridge"]["controller"] == "protocol" and state["period"] is None
        port = (await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3))[0]
        url = f"ws://127.0.0.1:{port.message.settings['port']}"
        async with connect(url) as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            state = await _until(
                api, lambda s: (s["period"] or {}).get("kind") == "task", timeout=10
            )
            period = state["period"]
            assert period["period"] == 1 and period["running"] and period["n_periods"] == 2
            assert 0 < period["left_s"] <= 30.0
            assert state["level"]["level"] == 4 and state["level"]["source"] == "start"
            assert state["bridge"]["game"] == "connected" and "scenario_bridge" in state["services"]
            await ws.send(p.encode(p.BallSpawned(ball=1, t=1.0, x=0.0, speed=0.3, level=4)))
            await _until(api, lambda s: s["balls"]["spawned"] == 1)

            # a wrong, missing or overlong token: 403 and the controller stays
            for q in ({"token": "wrong", "name": "controller", "value": "ada"},
                      {"name": "controller", "value": "ada"},
                      {"token": TOKEN + "x", "name": "controller", "value": "ada"}):  # fmt: skip
                status, _, body = await api.handle("/api/control", q)
                assert status == 403 and "token" in json.loads(body)["error"]
            assert (await api.handle("/api/state", {"token": ""}))[0] == 403
            assert await controller() == "protocol"

            # outside the whitelist: 400, the bridge is not asked
            for name, value in (("port", "1"), ("controller", "evil"), ("decisions", "0")):
                q = {"token": TOKEN, "name": name, "value": value}
                status, _, body = await api.handle("/api/control", q)
                assert status == 400 and "must be one of" in json.loads(body)["error"]
            assert await controller() == "protocol"
            assert (await api.handle("/api/nope", {"token": TOKEN}))[0] == 404

            # the switch goes through control/scenario_bridge
            q = {"token": TOKEN, "name": "controller", "value": "ada"}
            status, _, body = await api.handle("/api/control", q)
            assert status == 200 and json.loads(body)["bridge"]["controller"] == "ada"
            assert await controller() == "ada"
            state = await _until(api, lambda s: s["bridge"]["controller"] == "ada")

            # a whitelisted set the bridge refuses is the bridge's error, as a 400
            q = {"token": TOKEN, "name": "session", "value": "pause"}
            status, _, body = await api.handle("/api/control", q)
            reply = json.loads(body)
            assert status in (200, 400), reply
            if status == 400:
                assert reply["error"] and reply["bridge"]["ok"]  # the bridge answered
            else:
                assert reply["bridge"]["paused"]
                q["value"] = "resume"
                assert (await api.handle("/api/control", q))[0] == 200
    finally:
        await api.aclose()
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0
