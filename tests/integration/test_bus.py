"""common.bus over real zenoh on loopback: pub/sub, queries, health, delivery, figures."""

from __future__ import annotations

import asyncio
import contextlib
import json

import msgspec
import numpy as np

from common import messages as m
from common.bus import Bus, zenoh_config
from common.config import StationConfig, ZenohSettings


def chunk(i: int) -> m.SampleChunk:
    data = np.full((8, 2), i, dtype=np.float32)
    return m.SampleChunk(
        device="physio", t0_ns=i, rate=256.0, first_sample=8 * i, data=m.NDArray.from_numpy(data)
    )


def stat(bus: Bus, key: str, direction: str = "in") -> m.KeyStats:
    return next(s for s in bus.key_stats() if s.key == key and s.direction == direction)


async def test_pubsub_delivers_in_order_with_envelope(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """Messages arrive decoded, in order, stamped with seq from 0 and a wall-clock t_ns."""
    k = station.keys()
    sub = bus2.subscribe(k.raw("physio"), m.SampleChunk)
    pub = bus.publisher(k.raw("physio"), m.SampleChunk, congestion="block")
    assert await pub.wait_matched(5)
    for i in range(50):
        pub.put(chunk(i))
    got = [await sub.next(5) for _ in range(50)]
    assert [g.seq for g in got] == list(range(50))
    assert [int(g.data.to_numpy()[0, 0]) for g in got] == list(range(50))
    assert all(g.t_ns > 1_600_000_000 * 10**9 for g in got)
    s = stat(bus2, k.raw("physio"))
    assert (s.messages, s.rejected, s.gaps, s.last_seq) == (50, 0, 0, 49)
    assert s.staleness_s >= 0


async def test_rejections_are_counted_and_iteration_carries_on(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """Garbage and wrong-type payloads are counted as rejected; the next good one arrives."""
    k = station.keys()
    sub = bus2.subscribe(k.game_events(), m.GameEvent)
    pub = bus.publisher(k.game_events(), None, congestion="block")
    assert await pub.wait_matched(5)
    pub.put_bytes(b"\x00garbage")
    pub.put_bytes(m.encode(chunk(1)))  # a valid message, but not a game event
    pub.put_bytes(m.encode(m.Miss(ball=3, period=1)))
    got = await sub.next(5)
    assert isinstance(got, m.Miss) and got.ball == 3
    s = stat(bus2, k.game_events())
    assert (s.messages, s.rejected) == (3, 2)


async def test_seq_gaps_are_counted_per_publisher(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """Missing seq numbers count as gaps; a second publisher on the same key is no gap."""
    k = station.keys()
    key = k.command_difficulty()
    sub = bus2.subscribe(key, m.DifficultyCommand)
    a = bus.publisher(key, m.DifficultyCommand, congestion="block")
    b = bus.publisher(key, m.DifficultyCommand, congestion="block")
    assert await a.wait_matched(5)
    # 3, 4, 7, 8 lost; then a header with the largest seq (corrupt or hostile) is a jump,
    # not 9e18 gaps, and counting goes on from it
    top = 2**63 - 1
    for seq in (0, 1, 2, 5, 6, 9, top - 3, top - 1):
        a.put_bytes(m.encode(m.DifficultyCommand(seq=seq, source="rl", level=1)))
    for _ in range(3):
        b.put(m.DifficultyCommand(source="manual", level=2))
    got = [await sub.next(5) for _ in range(11)]
    assert len(got) == 11
    s = stat(bus2, key)
    assert (s.gaps, s.jumps) == (4 + 1, 1)


async def test_fifo_keeps_everything_latest_keeps_the_newest(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """With a consumer that is not reading, fifo keeps all; latest keeps the newest N."""
    k = station.keys()
    fifo = bus2.subscribe(k.raw("physio"), m.SampleChunk, delivery="fifo")
    latest = bus2.subscribe(k.raw("physio"), m.SampleChunk, delivery="latest", maxlen=10)
    pub = bus.publisher(k.raw("physio"), m.SampleChunk, congestion="block")
    assert await pub.wait_matched(5)
    n = 500
    for i in range(n):
        pub.put(chunk(i))
    got_fifo = [await fifo.next(10) for _ in range(n)]
    assert [g.seq for g in got_fifo] == list(range(n))
    # read `latest` until the last message: whatever it held was the newest 10 at a time
    got_latest: list[int] = []
    async with asyncio.timeout(10):
        async for batch in latest.batches():
            assert len(batch) <= 10
            got_latest += [g.seq for g in batch]
            if got_latest[-1] == n - 1:
                break
    assert got_latest == sorted(got_latest)
    rows = {r.dropped > 0: r for r in bus2.key_stats() if r.key == k.raw("physio")}
    assert set(rows) == {False, True}  # one row per subscription, each counting its own
    assert (rows[False].messages, rows[False].gaps) == (n, 0)  # fifo: all, no false gaps
    assert rows[True].messages == len(got_latest)
    assert rows[True].dropped + len(got_latest) == n
    assert rows[True].gaps == 0  # its drops are its own, not loss on the way


async def test_a_wildcard_subscriptions_drops_are_counted_per_key(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """A `latest` subscription on raw/* that cannot keep up drops on both keys: each key's
    row counts its own drops (they used to go to one row named after the wildcard)."""
    k = station.keys()
    latest = bus2.subscribe(f"{k.root}/raw/*", m.SampleChunk, delivery="latest", maxlen=8)
    pubs = [bus.publisher(k.raw(d), m.SampleChunk, congestion="block") for d in ("a", "b")]
    for pub in pubs:
        assert await pub.wait_matched(5)
    n = 300
    for i in range(n):
        for d, pub in zip(("a", "b"), pubs, strict=True):
            pub.put(msgspec.structs.replace(chunk(i), device=d))
    seen: dict[str, int] = {}
    async with asyncio.timeout(10):
        async for batch in latest.batches():
            for g in batch:
                seen[g.device] = g.seq
            if all(seen.get(d) == n - 1 for d in ("a", "b")):
                break
    rows = {r.key: r for r in bus2.key_stats() if r.key in (k.raw("a"), k.raw("b"))}
    assert set(rows) == {k.raw("a"), k.raw("b")}
    for row in rows.values():
        assert row.dropped > 0 and row.messages + row.dropped == n
    assert not any(r.key.endswith("/raw/*") for r in bus2.key_stats())


async def test_drop_publisher_keeps_order_and_never_waits(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """A DROP publisher keeps going with a slow subscriber; what arrives is in order."""
    k = station.keys()
    sub = bus2.subscribe(k.raw("physio"), m.SampleChunk, delivery="latest", maxlen=64)
    pub = bus.publisher(k.raw("physio"), m.SampleChunk, congestion="drop")
    assert await pub.wait_matched(5)
    for i in range(3000):
        pub.put(chunk(i))
    seqs: list[int] = []
    with contextlib.suppress(TimeoutError):  # the end: 1 s without a message
        while True:
            seqs += [g.seq for g in await asyncio.wait_for(anext(sub.batches()), 1.0)]
    assert seqs, "nothing arrived"
    assert seqs == sorted(set(seqs)) and set(seqs) <= set(range(3000))
    assert stat(bus, k.raw("physio"), "out").messages == 3000


async def test_query_with_and_without_queryable(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """A query gets the queryable's reply; with none it returns [] without waiting long."""
    k = station.keys()
    info = m.StreamInfo(
        device="physio", kind="physio", source="sim", rate=256.0, channels=["ECG"], units=["mV"]
    )

    async def handler(q):  # type: ignore[no-untyped-def]
        return info

    bus.serve(k.info("physio"), handler)
    for _ in range(50):  # the queryable's declaration travels like any other
        replies = await bus2.query(k.info("physio"), m.StreamInfo, timeout=1.0)
        if replies:
            break
    assert len(replies) == 1 and replies[0].message.channels == ["ECG"]
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    assert await bus2.query(k.info("nothing"), m.StreamInfo, timeout=6.0) == []
    assert loop.time() - t0 < 3  # no queryable: zenoh answers at once, not at the timeout


async def test_query_handler_errors_and_payloads(
    bus: Bus, bus2: Bus, station: StationConfig
) -> None:
    """A handler that raises sends an error reply; the queryable keeps serving."""
    k = station.keys()
    calls: list[bytes | None] = []

    async def handler(q):  # type: ignore[no-untyped-def]
        calls.append(q.payload)
        if len(calls) == 1:
            raise RuntimeError("boom")
        return m.ControlReply(service="x", ok=True)

    bus.serve(k.control("x"), handler)
    replies: list = []
    for _ in range(50):
        replies = await bus2.query(
            k.control("x"), m.ControlReply, payload=m.ControlRequest(), timeout=1.0
        )
        if replies:
            break
    assert replies[0].error is not None and "boom" in replies[0].error
    ok = await bus2.query(k.control("x"), m.ControlReply, timeout=1.0)
    assert ok[0].message.ok is True
    assert calls[0] is not None and isinstance(m.decode(calls[0]), m.ControlRequest)


async def test_health_tokens_appear_and_disappear(bus: Bus, station: StationConfig) -> None:
    """A service's token is listed while its session lives and goes when it closes."""
    k = station.keys()
    watch = bus.watch_alive(k.health_all())
    other = await Bus.open(station.zenoh)
    try:
        other.token(k.health("acquisition"))
        assert await watch.next(5) == (k.health("acquisition"), True)
        # the router's token table and its liveliness notifications are not updated in one
        # step: a query right after the notification may still miss the token (seen once
        # on a loaded 2-core CI run), so the query is asked until it agrees, briefly
        assert await _alive_soon(bus, k.health_all(), [k.health("acquisition")])
    finally:
        await other.close()
    assert await watch.next(5) == (k.health("acquisition"), False)
    assert await _alive_soon(bus, k.health_all(), [])


async def _alive_soon(bus: Bus, key_expr: str, expected: list[str], within_s: float = 3.0) -> bool:
    deadline = asyncio.get_running_loop().time() + within_s
    while True:
        if await bus.alive(key_expr) == expected:
            return True
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.05)


def test_sample_streams_ride_out_a_scheduling_stall() -> None:
    """A DROP stream waits drop_wait_ms (not zenoh's 1 ms) for room in four batches."""
    q = json.loads(zenoh_config(ZenohSettings()).get_json("transport/link/tx/queue"))
    assert q["congestion_control"]["drop"]["wait_before_drop"] == 20_000  # µs
    assert q["size"]["data"] == 4
    tx = zenoh_config(ZenohSettings(drop_wait_ms=2.5)).get_json("transport/link/tx/queue")
    q = json.loads(tx)
    assert q["congestion_control"]["drop"]["wait_before_drop"] == 2_500
    for bad in (0.0, -1.0, 5000.0):
        try:
            msgspec.convert({"drop_wait_ms": bad}, ZenohSettings)
        except msgspec.ValidationError as e:
            assert "drop_wait_ms" in str(e)
        else:
            raise AssertionError(f"drop_wait_ms={bad} accepted")
