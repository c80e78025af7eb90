"""The bridge's outbox (``services/scenario_bridge/outbox.py``): putting never waits, frames
go out in order, and a game that does not read is given up on with 1008."""

from __future__ import annotations

import asyncio

from services.scenario_bridge.outbox import POLICY_VIOLATION, Outbox


class _Game:
    """A game's end of the socket whose reading the test controls."""

    def __init__(self) -> None:
        self.reading = asyncio.Event()
        self.got: list[str] = []
        self.closed: list[tuple[int, str]] = []

    async def send(self, text: str) -> None:
        await self.reading.wait()
        self.got.append(text)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        self.closed.append((code, reason))


async def test_frames_go_out_in_order_once_the_game_reads() -> None:
    game = _Game()
    box = Outbox(game, max_frames=10, send_timeout_s=60)  # type: ignore[arg-type]
    assert all(box.put(f"f{i}") for i in range(10))
    assert box.waiting >= 9 and game.got == []  # put returned without any send done
    game.reading.set()
    assert await box.flush(5)
    assert game.got == [f"f{i}" for i in range(10)] and box.sent == 10
    assert not box.given_up and game.closed == []
    await box.aclose()


async def test_a_game_that_does_not_read_is_closed_when_the_queue_is_full() -> None:
    game, reasons = _Game(), []
    box = Outbox(game, max_frames=5, send_timeout_s=60, on_give_up=reasons.append)  # type: ignore[arg-type]
    accepted = [box.put(f"f{i}") for i in range(8)]
    assert accepted[:5] == [True] * 5 and accepted[5:] == [False] * 3
    assert len(reasons) == 1 and "not reading" in reasons[0]
    assert box.waiting == 0  # what it would have got is dropped: a resume restores it
    await box.aclose()
    assert game.closed == [(POLICY_VIOLATION, reasons[0])]
    assert not box.put("later")


async def test_a_game_that_reads_too_slowly_is_closed_after_the_send_timeout() -> None:
    game, gave_up = _Game(), asyncio.Event()
    box = Outbox(game, max_frames=100, send_timeout_s=0.05, on_give_up=lambda r: gave_up.set())  # type: ignore[arg-type]
    assert box.put("stuck")
    async with asyncio.timeout(5):
        await gave_up.wait()
    assert "too slowly" in box.given_up and box.sent == 0
    await box.aclose()
    assert game.closed and game.closed[0][0] == POLICY_VIOLATION
    assert await box.flush(1)  # nothing left to wait for: stop() does not hang on it
