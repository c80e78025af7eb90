"""Frames to one game, sent in order by their own task: the protocol clock never awaits a socket.

A game that stops reading its socket fills the kernel's buffers, and then every
``ws.send`` waits. Awaited in the bridge's 50 ms step loop, such a wait held a period's
``PeriodEnd`` back by seconds; awaited in the frame handler, it stopped the bridge reading
the game. Here the bridge only *puts* a frame; a writer task sends them one by one. A
game that does not keep up is given up on, its connection closed with 1008 (policy
violation) and the reason, when either

- ``max_frames`` frames are waiting (a game that reads nothing while the bridge answers a
  flood of its bad frames, or simply stopped reading), or
- one frame has waited ``send_timeout_s`` to be sent (a game that reads too slowly).

The session goes on without it; a game that reconnects with its session id resumes it
(the bridge restores the period, the level, an open question and the assistance).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

from websockets.asyncio.server import ServerConnection
from websockets.exceptions import ConnectionClosed

log = logging.getLogger(__name__)

POLICY_VIOLATION = 1008  # RFC 6455 close code: the peer broke the rules of the link


class Outbox:
    """An ordered, bounded queue of text frames to ``ws`` and the task that sends them."""

    def __init__(
        self,
        ws: ServerConnection,
        max_frames: int,
        send_timeout_s: float,
        on_give_up: Callable[[str], None] = lambda reason: None,
    ) -> None:
        self.ws = ws
        self.max_frames = max_frames
        self.send_timeout_s = send_timeout_s
        self.on_give_up = on_give_up
        self.given_up = ""  # why, once the game was given up on
        self.sent = 0
        self._queue: asyncio.Queue[str] = asyncio.Queue()
        self._writer = asyncio.get_running_loop().create_task(self._write())
        self._closing: asyncio.Task[None] | None = None

    def put(self, text: str) -> bool:
        """Queue ``text``; False if the game was or is now given up on (nothing queued)."""
        if self.given_up:
            return False
        if self._queue.qsize() >= self.max_frames:
            self._give_up(f"not reading: {self._queue.qsize()} frames waiting to be sent")
            return False
        self._queue.put_nowait(text)
        return True

    @property
    def waiting(self) -> int:
        return self._queue.qsize()

    async def flush(self, timeout_s: float) -> bool:
        """Wait until every queued frame is sent (True), at most ``timeout_s`` (False)."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._queue.join()
            return True
        except TimeoutError:
            return False

    async def aclose(self) -> None:
        """Stop the writer (the connection's end); frames still queued are not sent."""
        self._writer.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._writer
        if self._closing is not None:
            with contextlib.suppress(Exception):
                await self._closing

    async def _write(self) -> None:
        while True:
            text = await self._queue.get()
            try:
                async with asyncio.timeout(self.send_timeout_s):
                    await self.ws.send(text)
                self.sent += 1
            except TimeoutError:
                self._give_up(f"reading too slowly: a frame waited {self.send_timeout_s:g} s")
                return
            except ConnectionClosed:
                return  # the connection's handler sees the close and ends this task
            finally:
                self._queue.task_done()

    def _give_up(self, reason: str) -> None:
        if self.given_up:
            return
        self.given_up = reason
        while not self._queue.empty():  # what a given-up game would have got: a resume restores it
            self._queue.get_nowait()
            self._queue.task_done()
        self.on_give_up(reason)
        # not awaited: closing waits for the game's close frame (at most the connection's
        # close_timeout), and the caller is the clock
        self._closing = asyncio.get_running_loop().create_task(
            self.ws.close(POLICY_VIOLATION, reason[:120])
        )
