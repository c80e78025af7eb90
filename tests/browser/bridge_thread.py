"""A real scenario bridge on a real zenoh router, in a thread of its own (Selenium blocks).

Used by ``tests/browser/test_game.py`` and ``tests/bench/browser.py``: the router, the
bridge (``run_service``, exactly as ``mimics up`` runs it) and a peer session for the
test's own subscriptions and queries, all on one event loop in a daemon thread. Calls
from the test thread go through :meth:`BridgeThread.call` with a bound.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from collections.abc import Awaitable, Callable
from concurrent.futures import Future
from typing import Any, TypeVar

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import StationConfig, ZenohSettings, load
from common.service import run_service
from services.scenario_bridge.service import ScenarioBridge
from tests.support import free_port

T = TypeVar("T")


class BridgeThread:
    """Start with :meth:`start`, end with :meth:`stop`; ``url`` is the bridge's origin."""

    def __init__(self, scale: float = 4.0, **settings: object) -> None:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.prefix = f"t-browser-{uuid.uuid4().hex[:8]}"
        overrides = [
            f'prefix="{self.prefix}"',
            f'zenoh.connect=["{endpoint}"]',
            "up.stats_interval_s=5.0",
        ]
        if scale != 1.0:
            overrides += [f"clock.scale={scale}", f"clock.epoch_ns={time.time_ns()}"]
        base = load(None, overrides)
        self.config: StationConfig = msgspec.structs.replace(
            base, service={"scenario_bridge": {"port": 0, "wait_for": [], **settings}}
        )
        self.endpoint = endpoint
        self.keys = self.config.keys()
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.url = ""
        self.bus: Bus | None = None
        self._router: Bus | None = None
        self._stop: asyncio.Event | None = None
        self._runner: asyncio.Task[int] | None = None

    def call(self, fn: Callable[[], Awaitable[T]], timeout: float = 10.0) -> T:
        """Run ``fn()`` on the bridge's loop and wait for it, at most ``timeout`` s."""
        fut: Future[T] = asyncio.run_coroutine_threadsafe(fn(), self.loop)  # type: ignore[arg-type]
        return fut.result(timeout)

    def start(self) -> BridgeThread:
        self.thread.start()
        self.call(self._start, 20)
        return self

    async def _start(self) -> None:
        self._router = await Bus.open(ZenohSettings(mode="router", listen=(self.endpoint,)))
        self.bus = await Bus.open(self.config.zenoh)
        watch = self.bus.watch_alive(self.keys.health("scenario_bridge"))
        self._stop = asyncio.Event()
        self._runner = asyncio.create_task(
            run_service(ScenarioBridge, self.config, stop=self._stop, install_signals=False)
        )
        assert (await watch.next(15))[1] is True
        port = int((await self.control())["port"])
        self.url = f"http://127.0.0.1:{port}"

    async def control(self, **sets: str) -> dict[str, str]:
        assert self.bus is not None
        r = await self.bus.query(
            self.keys.control("scenario_bridge"),
            m.ControlReply,
            timeout=3,
            payload=m.ControlRequest(set=dict(sets)) if sets else None,
        )
        return dict(r[0].message.settings)

    def subscribe(self, key: str, type_: Any, maxlen: int = 10_000) -> Any:
        """A fifo subscription made on the loop (read it with :meth:`drain`)."""

        async def sub() -> Any:
            assert self.bus is not None
            return self.bus.subscribe(key, type_, delivery="fifo", maxlen=maxlen)

        return self.call(sub)

    def collect(self, sub: Any, until: Callable[[list[Any]], bool], timeout: float) -> list[Any]:
        """Messages of ``sub`` (all so far, kept on ``sub``) once ``until`` holds of them."""

        async def run() -> list[Any]:
            seen: list[Any] = sub.__dict__.setdefault("_seen", [])
            deadline = self.loop.time() + timeout
            while not until(seen):
                left = deadline - self.loop.time()
                if left <= 0:
                    raise TimeoutError(f"not seen in {timeout} s; seen {len(seen)}")
                try:
                    seen.append(await sub.next(left))
                except TimeoutError:
                    continue
            return list(seen)

        return self.call(run, timeout + 5)

    def publish(self, key: str, type_: Any, message: Any) -> None:
        async def put() -> None:
            assert self.bus is not None
            pub = self.bus.publisher(key, type_, congestion="block")
            await pub.wait_matched(3)
            pub.put(message)

        self.call(put)

    def stop(self) -> None:
        async def _stop() -> None:
            if self._stop is not None and self._runner is not None:
                self._stop.set()
                await asyncio.wait_for(self._runner, 10)
            if self.bus is not None:
                await self.bus.close()
            if self._router is not None:
                await self._router.close()

        try:
            self.call(_stop, 20)
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(5)
