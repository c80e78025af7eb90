"""The therapist's console in a real headless Chromium: the period shows, a tap switches.

Uses the ``browser`` fixture (a Selenium WebDriver on the system's chromedriver, from
``tests/browser/conftest.py``, which skips without a browser). The station here is a real
bridge and the console's API on a real bus, in a thread of their own (Selenium blocks);
the page is served by ``http.route`` exactly as the bridge's HTTP hook routes it.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import uuid
from collections.abc import Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import msgspec
import pytest
from websockets.asyncio.client import connect

from common import game_protocol as p
from common import messages as m
from common.bus import Bus
from common.config import ZenohSettings, load
from common.service import run_service
from services.scenario_bridge import http
from services.scenario_bridge.console import ConsoleApi
from services.scenario_bridge.service import ScenarioBridge
from tests.support import REPO, free_port

pytestmark = pytest.mark.browser

ARTIFACTS = REPO / "test-artifacts"
TOKEN = uuid.uuid4().hex


@dataclass
class Station:
    url: str  # http://127.0.0.1:<port>, the console's origin
    loop: asyncio.AbstractEventLoop
    bus: Bus
    control_key: str

    def controller(self) -> str:
        async def ask() -> str:
            r = await self.bus.query(self.control_key, m.ControlReply, timeout=3)
            return r[0].message.settings["controller"]

        return asyncio.run_coroutine_threadsafe(ask(), self.loop).result(10)


async def _serve_http(api: ConsoleApi, reader: Any, writer: Any) -> None:
    """The bridge's HTTP hook in miniature: one GET, routed by ``http.route``."""
    try:
        line = (await reader.readline()).decode("latin-1").split()
        while (await reader.readline()) not in (b"\r\n", b"\n", b""):
            pass
        if len(line) < 2:
            return
        reply = http.route(line[0], line[1])
        if isinstance(reply, http.ApiCall):
            status, kind, body = await api.handle(reply.path, reply.query)
            reply = http.HttpReply(status, kind, body)
        head = [f"HTTP/1.1 {reply.status} X", *(f"{k}: {v}" for k, v in reply.all_headers())]
        head += [f"Content-Length: {len(reply.body)}", "Connection: close", "", ""]
        writer.write("\r\n".join(head).encode() + reply.body)
        await writer.drain()
    finally:
        writer.close()


@pytest.fixture
def console_station() -> Iterator[Station]:
    """A bridge with a game in its first task period, its console API and pages over HTTP."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    station = load(None, [f'prefix="t-console-{uuid.uuid4().hex[:8]}"',
                          f'zenoh.connect=["{endpoint}"]'])  # fmt: skip
    config = msgspec.structs.replace(station, service={"scenario_bridge": {
        "port": 0, "wait_for": [], "rest_s": 0.2, "n_periods": 2, "period_s": 120.0}})  # fmt: skip
    k = config.keys()
    loop = asyncio.new_event_loop()
    ready: Future[Station] = Future()
    stop_all = asyncio.Event()

    async def main() -> None:
        router = await Bus.open(ZenohSettings(mode="router", listen=(endpoint,)))
        bus = await Bus.open(config.zenoh)
        stop = asyncio.Event()
        runner = asyncio.create_task(
            run_service(ScenarioBridge, config, stop=stop, install_signals=False)
        )
        api = ConsoleApi(bus, k, TOKEN)
        server = await asyncio.start_server(lambda r, w: _serve_http(api, r, w), "127.0.0.1", 0)
        try:
            watch = bus.watch_alive(k.health("scenario_bridge"))
            assert (await watch.next(15))[1] is True
            r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
            ws_port = r[0].message.settings["port"]
            async with connect(f"ws://127.0.0.1:{ws_port}") as ws:
                await ws.send(p.encode(p.Hello(game="browser-test", protocol=1, levels=(1, 7))))
                http_port = server.sockets[0].getsockname()[1]
                ready.set_result(
                    Station(
                        f"http://127.0.0.1:{http_port}", loop, bus, k.control("scenario_bridge")
                    )
                )
                reads = asyncio.create_task(_drain(ws))
                await stop_all.wait()
                reads.cancel()
        except BaseException as exc:
            if not ready.done():
                ready.set_exception(exc)
            raise
        finally:
            server.close()
            await api.aclose()
            stop.set()
            await asyncio.wait_for(runner, 10)
            await bus.close()
            await router.close()

    thread = threading.Thread(target=loop.run_until_complete, args=(main(),), daemon=True)
    thread.start()
    try:
        yield ready.result(30)
    finally:
        loop.call_soon_threadsafe(stop_all.set)
        thread.join(20)
        loop.close()


async def _drain(ws: Any) -> None:
    with contextlib.suppress(Exception):
        async for _ in ws:
            pass


def test_console_shows_the_period_and_switches_the_controller(
    browser: Any, console_station: Station
) -> None:
    """The page shows period 1 and its countdown; tapping ada switches the bridge's controller."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    def text(id_: str) -> str:
        return browser.find_element(By.ID, id_).text

    wait = WebDriverWait(browser, 10)
    browser.set_window_size(1024, 768)  # a tablet, landscape
    browser.get(f"{console_station.url}/console?token={TOKEN}")
    wait.until(lambda _: text("period") == "1 of 2")
    wait.until(lambda _: text("left").endswith("left") and text("controller") == "protocol")
    assert text("level") == "4" and "scenario_bridge" in text("services")

    browser.find_element(By.CSS_SELECTOR, "button[data-controller='ada']").click()
    wait.until(lambda _: text("controller") == "ada")
    assert console_station.controller() == "ada"
    pressed = browser.find_element(By.CSS_SELECTOR, "button[data-controller='ada']")
    assert pressed.get_attribute("aria-pressed") == "true"

    # ending asks first; "no" sends nothing
    browser.find_element(By.ID, "end").click()
    assert browser.find_element(By.ID, "confirm").is_displayed()
    browser.find_element(By.ID, "confirm-no").click()
    assert not browser.find_element(By.ID, "confirm").is_displayed()
    assert text("period") == "1 of 2"

    ARTIFACTS.mkdir(exist_ok=True)
    assert browser.save_screenshot(str(ARTIFACTS / "console.png"))

    # a wrong token: the page says so, and the state is never shown
    browser.get(f"{console_station.url}/console?token=wrong")
    wait.until(lambda _: "token" in text("error"))
    assert text("period") == "—"
