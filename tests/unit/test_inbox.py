"""The thread → asyncio bridge: nothing is lost or stuck, wake-ups are batched."""

from __future__ import annotations

import asyncio
import threading

from common.bus import _Inbox


async def test_items_from_many_threads_all_arrive_in_per_thread_order() -> None:
    """4 threads × 20 000 pushes: every item arrives once, each thread's in order, no hang."""
    loop = asyncio.get_running_loop()
    inbox: _Inbox[tuple[int, int]] = _Inbox(loop, None)
    n, threads = 20_000, 4

    def produce(tid: int) -> None:
        for i in range(n):
            inbox.push((tid, i))

    workers = [threading.Thread(target=produce, args=(t,)) for t in range(threads)]
    for w in workers:
        w.start()
    seen: dict[int, list[int]] = {t: [] for t in range(threads)}
    total = 0
    while total < n * threads:
        batch = await asyncio.wait_for(inbox.drain(), 10)
        for tid, i in batch:
            seen[tid].append(i)
        total += len(batch)
    for w in workers:
        w.join()
    assert all(seen[t] == list(range(n)) for t in range(threads))
    assert len(inbox) == 0


async def test_wakeups_are_fewer_than_items() -> None:
    """A burst costs far fewer loop wake-ups than items (the point of the bridge)."""
    loop = asyncio.get_running_loop()
    inbox: _Inbox[int] = _Inbox(loop, None)
    wakeups = 0
    real = loop.call_soon_threadsafe

    def counting(cb, *args):  # type: ignore[no-untyped-def]
        nonlocal wakeups
        wakeups += 1
        return real(cb, *args)

    loop.call_soon_threadsafe = counting  # type: ignore[method-assign]
    try:
        t = threading.Thread(target=lambda: [inbox.push(i) for i in range(50_000)])
        t.start()
        got = 0
        while got < 50_000:
            got += len(await asyncio.wait_for(inbox.drain(), 10))
        t.join()
    finally:
        del loop.call_soon_threadsafe
    assert wakeups < 5_000


async def test_bounded_inbox_keeps_newest_and_counts_drops() -> None:
    """With maxlen, the oldest items go first and every drop is counted."""
    loop = asyncio.get_running_loop()
    inbox: _Inbox[int] = _Inbox(loop, 8)
    for i in range(100):
        inbox.push(i)
    assert await inbox.drain() == list(range(92, 100))
    assert inbox.dropped == 92


async def test_close_ends_a_waiting_consumer() -> None:
    """Closing from another thread wakes a consumer blocked in drain, which gets []."""
    loop = asyncio.get_running_loop()
    inbox: _Inbox[int] = _Inbox(loop, None)
    waiter = asyncio.create_task(inbox.drain())
    await asyncio.sleep(0)  # let it start waiting
    threading.Thread(target=inbox.close).start()
    assert await asyncio.wait_for(waiter, 5) == []
