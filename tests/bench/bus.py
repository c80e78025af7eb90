"""Bus benchmark: ``common.bus`` against raw zenoh and a plain asyncio TCP socket.

Run with ``make bench`` or ``.venv/bin/python tests/bench/bus.py [--quick] [--out FILE]``.
See ``tests/bench/README.md`` for how to read the figures.

Every case runs between two *worker processes* (spawned once, reused, killed by pid
when a case overruns) over TCP loopback with multicast scouting off and explicit
endpoints. Variants are interleaved, each repeated, and the medians reported, so
that ratios are measured under the same load. Nothing is asserted: the goals are
printed as PASS/MISS lines and recorded in the JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import importlib.metadata
import importlib.util
import multiprocessing as mp
import os
import re
import signal
import struct
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from benchlib import free_port, machine, median, table, write_json

from common import messages as m
from common.bus import Bus, zenoh_config
from common.config import ZenohSettings

PING_KEY = "bench/ping"
PONG_KEY = "bench/pong"
TP_KEY = "bench/tp"
SIZES = {"64 B": 64, "4 KiB": 4096}
IDLE_S = 0.5  # a subscriber stops after this long without a message (DROP loses some)
START_TIMEOUT_S = 10.0  # ... or if nothing at all arrives within this long

perf = time.perf_counter_ns

# ---------------------------------------------------------------------------
# Payloads and sessions
# ---------------------------------------------------------------------------


def make_chunk(target: int) -> m.SampleChunk:
    """A SampleChunk whose encoding is as close to ``target`` bytes as float32 rows allow."""
    cols = 1 if target < 256 else 8

    def chunk(rows: int) -> m.SampleChunk:
        data = np.zeros((rows, cols), dtype="<f4")
        return m.SampleChunk(
            device="bench",
            t0_ns=time.time_ns(),
            rate=1000.0,
            first_sample=0,
            data=m.NDArray.from_numpy(data),
            seq=1000,  # a seq of a realistic width (3 bytes of msgpack)
            t_ns=time.time_ns(),
        )

    overhead = len(m.encode(chunk(0)))
    rows = max(1, round((target - overhead) / (4 * cols)))
    return chunk(rows)


_IMPLS: dict[str, Any] = {}


def bus_class(impl: str | None) -> type[Bus]:
    """``common.bus.Bus``, or the ``Bus`` of a candidate copy of ``common/bus.py``."""
    if not impl:
        return Bus
    if impl not in _IMPLS:
        spec = importlib.util.spec_from_file_location(f"_candidate_{len(_IMPLS)}", impl)
        if spec is None or spec.loader is None:
            raise RuntimeError(f"cannot load {impl}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up
        spec.loader.exec_module(module)
        _IMPLS[impl] = module
    return _IMPLS[impl].Bus  # type: ignore[no-any-return]


def settings(listen_port: int, connect_port: int | None) -> ZenohSettings:
    """A peer listening on 127.0.0.1:listen_port, connecting to connect_port if given."""
    return ZenohSettings(
        mode="peer",
        listen=(f"tcp/127.0.0.1:{listen_port}",),
        connect=(f"tcp/127.0.0.1:{connect_port}",) if connect_port else (),
        multicast=False,
    )


def zenoh_qos(congestion: str) -> dict[str, Any]:
    """The same QoS as ``common.bus.Publisher`` uses, so raw zenoh is compared like for like."""
    if congestion == "drop":
        return dict(
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA,
            express=False,
        )
    return dict(
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.INTERACTIVE_HIGH,
        express=True,
    )


def wait_matched_sync(pub: Any, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            raise RuntimeError("publisher found no subscriber")
        time.sleep(0.005)


def frame(payload: bytes) -> bytes:
    return struct.pack("<I", len(payload)) + payload


# ---------------------------------------------------------------------------
# Throughput: subscriber side (sends "ready", then "result")
# ---------------------------------------------------------------------------


class Tally:
    """Count, and the times of the first and last arrival (for first→last rates)."""

    def __init__(self) -> None:
        self.count = 0
        self.first_n = 0
        self.t_first = 0
        self.t_last = 0

    def add(self, k: int) -> None:
        t = perf()
        if self.count == 0:
            self.t_first = t
            self.first_n = k
        self.count += k
        self.t_last = t

    def result(self, n: int, **extra: Any) -> dict[str, Any]:
        span = (self.t_last - self.t_first) / 1e9
        counted = self.count - self.first_n  # messages that arrived after t_first
        rate = counted / span if span > 0 and counted > 0 else float("nan")
        return dict(received=self.count, sent=n, rate=rate, span_s=span, **extra)


async def watch_idle(task: asyncio.Task[Any], tally: Tally, n: int) -> None:
    """Cancel ``task`` when the stream goes idle (DROP lost the tail) or never starts."""
    started = time.monotonic()
    last_count, last_change = 0, started
    while not task.done():
        await asyncio.wait({task}, timeout=0.1)
        now = time.monotonic()
        if tally.count != last_count:
            last_count, last_change = tally.count, now
        idle = now - last_change > IDLE_S if tally.count else now - started > START_TIMEOUT_S
        if idle:
            task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


def tp_sub_zenoh(
    conn: Any, port: int, n: int, decode: bool = False, copy: bool = False, **_: Any
) -> None:
    session = zenoh.open(zenoh_config(settings(port, None)))
    try:
        tally = Tally()
        done = threading.Event()
        decode_ = m.decode
        chunk_type = m.SampleChunk

        def on_sample(sample: zenoh.Sample) -> None:
            if decode:
                decode_(sample.payload.to_bytes(), chunk_type)
            elif copy:
                sample.payload.to_bytes()  # what any consumer of the bytes must do
            tally.add(1)
            if tally.count >= n:
                done.set()

        sub = session.declare_subscriber(TP_KEY, zenoh.handlers.Callback(on_sample))
        conn.send({"ready": True})
        started = time.monotonic()
        last_count, last_change = 0, started
        while not done.wait(0.1):
            now = time.monotonic()
            if tally.count != last_count:
                last_count, last_change = tally.count, now
            if tally.count and now - last_change > IDLE_S:
                break
            if not tally.count and now - started > START_TIMEOUT_S:
                break
        sub.undeclare()
        conn.send({"result": tally.result(n)})
    finally:
        session.close()


async def tp_sub_bus(
    conn: Any, port: int, n: int, raw: bool, impl: str | None = None, **_: Any
) -> None:
    async with await bus_class(impl).open(settings(port, None)) as bus:
        if raw:
            sub: Any = bus.subscribe_raw(TP_KEY, delivery="fifo")
        else:
            sub = bus.subscribe(TP_KEY, m.SampleChunk, delivery="fifo")
        tally = Tally()

        async def consume() -> None:
            async for batch in sub.batches():
                tally.add(len(batch))
                if tally.count >= n:
                    return

        task = asyncio.create_task(consume())
        conn.send({"ready": True})
        await watch_idle(task, tally, n)
        stats = {s.key: s for s in bus.key_stats() if s.direction == "in"}
        ks = stats.get(TP_KEY)
        extra = dict(gaps=ks.gaps, rejected=ks.rejected) if ks else {}
        conn.send({"result": tally.result(n, **extra)})


async def tp_sub_tcp(conn: Any, port: int, n: int, **_: Any) -> None:
    tally = Tally()
    finished = asyncio.Event()

    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        unpack = struct.Struct("<I").unpack
        try:
            while tally.count < n:
                (length,) = unpack(await reader.readexactly(4))
                await reader.readexactly(length)
                tally.add(1)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        finally:
            finished.set()
            writer.close()

    server = await asyncio.start_server(on_client, "127.0.0.1", port)
    try:
        conn.send({"ready": True})
        task = asyncio.create_task(finished.wait())
        await watch_idle(task, tally, n)
    finally:
        server.close()
    conn.send({"result": tally.result(n)})


# ---------------------------------------------------------------------------
# Throughput: publisher side (sends "sent", waits for "close", sends "closed")
# ---------------------------------------------------------------------------


def tp_pub_zenoh(
    conn: Any, port: int, peer: int, n: int, size: int, cc: str, max_s: float, **_: Any
) -> None:
    payload = m.encode(make_chunk(size))
    session = zenoh.open(zenoh_config(settings(port, peer)))
    try:
        pub = session.declare_publisher(TP_KEY, **zenoh_qos(cc))
        wait_matched_sync(pub)
        put = pub.put
        t0 = perf()
        deadline = t0 + int(max_s * 1e9)
        sent = n
        for i in range(n):
            put(payload)
            if i & 255 == 255 and perf() > deadline:
                sent = i + 1
                break
        elapsed = (perf() - t0) / 1e9
        conn.send({"sent": dict(n=sent, put_rate=sent / elapsed, bytes=len(payload))})
        conn.recv()  # keep the session open until the subscriber is done
        pub.undeclare()
    finally:
        session.close()
    conn.send({"closed": True})


async def tp_pub_bus(
    conn: Any,
    port: int,
    peer: int,
    n: int,
    size: int,
    cc: str,
    raw: bool,
    max_s: float,
    impl: str | None = None,
    **_: Any,
) -> None:
    chunk = make_chunk(size)
    payload = m.encode(chunk)
    async with await bus_class(impl).open(settings(port, peer)) as bus:
        pub = bus.publisher(TP_KEY, m.SampleChunk, congestion=cc)  # type: ignore[arg-type]
        if not await pub.wait_matched(10.0):
            raise RuntimeError("publisher found no subscriber")
        put = pub.put_bytes if raw else pub.put
        item: Any = payload if raw else chunk
        sleep = asyncio.sleep
        t0 = perf()
        deadline = t0 + int(max_s * 1e9)
        sent = n
        for i in range(n):
            put(item)
            if i & 255 == 255:
                await sleep(0)  # a service's loop must breathe
                if perf() > deadline:
                    sent = i + 1
                    break
        elapsed = (perf() - t0) / 1e9
        conn.send({"sent": dict(n=sent, put_rate=sent / elapsed, bytes=len(payload))})
        await asyncio.to_thread(conn.recv)
    conn.send({"closed": True})


async def tp_pub_tcp(conn: Any, peer: int, n: int, size: int, max_s: float, **_: Any) -> None:
    data = frame(m.encode(make_chunk(size)))
    _reader, writer = await asyncio.open_connection("127.0.0.1", peer)
    t0 = perf()
    deadline = t0 + int(max_s * 1e9)
    sent = n
    for i in range(n):
        writer.write(data)
        if i & 127 == 127:
            await writer.drain()
            if i & 255 == 255 and perf() > deadline:
                sent = i + 1
                break
    await writer.drain()
    elapsed = (perf() - t0) / 1e9
    conn.send({"sent": dict(n=sent, put_rate=sent / elapsed, bytes=len(data) - 4)})
    await asyncio.to_thread(conn.recv)
    writer.close()
    with contextlib.suppress(ConnectionError):
        await writer.wait_closed()
    conn.send({"closed": True})


# ---------------------------------------------------------------------------
# Round trip: pong side (sends "ready", waits for "close", sends "closed")
# ---------------------------------------------------------------------------


def rt_pong_zenoh(conn: Any, port: int, **_: Any) -> None:
    session = zenoh.open(zenoh_config(settings(port, None)))
    try:
        pub = session.declare_publisher(PONG_KEY, **zenoh_qos("block"))
        put = pub.put
        sub = session.declare_subscriber(
            PING_KEY, zenoh.handlers.Callback(lambda sample: put(sample.payload))
        )
        conn.send({"ready": True})
        conn.recv()
        sub.undeclare()
        pub.undeclare()
    finally:
        session.close()
    conn.send({"closed": True})


async def rt_pong_bus(conn: Any, port: int, impl: str | None = None, **_: Any) -> None:
    async with await bus_class(impl).open(settings(port, None)) as bus:
        sub = bus.subscribe(PING_KEY, m.SampleChunk, delivery="fifo")
        pub = bus.publisher(PONG_KEY, m.SampleChunk, congestion="block")

        async def serve() -> None:
            async for msg in sub:
                pub.put(msg)

        task = asyncio.create_task(serve())
        conn.send({"ready": True})
        await asyncio.to_thread(conn.recv)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    conn.send({"closed": True})


async def rt_pong_tcp(conn: Any, port: int, **_: Any) -> None:
    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        unpack = struct.Struct("<I").unpack
        try:
            while True:
                head = await reader.readexactly(4)
                body = await reader.readexactly(unpack(head)[0])
                writer.write(head + body)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        finally:
            writer.close()

    server = await asyncio.start_server(on_client, "127.0.0.1", port)
    conn.send({"ready": True})
    await asyncio.to_thread(conn.recv)
    server.close()
    conn.send({"closed": True})


# ---------------------------------------------------------------------------
# Round trip: ping side (sends "result" with the round trips in µs)
# ---------------------------------------------------------------------------


def rt_result(rtts_ns: list[int], lost: int) -> dict[str, Any]:
    us = np.asarray(rtts_ns, dtype=np.float64) / 1e3
    return dict(
        n=len(rtts_ns),
        lost=lost,
        p50=float(np.percentile(us, 50)),
        p90=float(np.percentile(us, 90)),
        p99=float(np.percentile(us, 99)),
        max=float(us.max()),
        mean=float(us.mean()),
    )


def rt_ping_zenoh_event(
    conn: Any, port: int, peer: int, n: int, warmup: int, size: int, **_: Any
) -> None:
    payload = m.encode(make_chunk(size))
    session = zenoh.open(zenoh_config(settings(port, peer)))
    try:
        echoed = threading.Event()
        sub = session.declare_subscriber(
            PONG_KEY, zenoh.handlers.Callback(lambda _sample: echoed.set())
        )
        pub = session.declare_publisher(PING_KEY, **zenoh_qos("block"))
        wait_matched_sync(pub)
        for _ in range(warmup):
            echoed.clear()
            pub.put(payload)
            echoed.wait(0.5)
        time.sleep(0.05)  # late echoes of lost warm-up pings land here
        put, wait, clear = pub.put, echoed.wait, echoed.clear
        rtts: list[int] = []
        lost = 0
        for _ in range(n):
            clear()
            t0 = perf()
            put(payload)
            if not wait(2.0):
                lost += 1
                continue
            rtts.append(perf() - t0)
        sub.undeclare()
        pub.undeclare()
    finally:
        session.close()
    conn.send({"result": rt_result(rtts, lost)})


def rt_ping_zenoh_fifo(
    conn: Any, port: int, peer: int, n: int, warmup: int, size: int, **_: Any
) -> None:
    payload = m.encode(make_chunk(size))
    session = zenoh.open(zenoh_config(settings(port, peer)))
    try:
        sub = session.declare_subscriber(PONG_KEY, zenoh.handlers.FifoChannel(64))
        pub = session.declare_publisher(PING_KEY, **zenoh_qos("block"))
        wait_matched_sync(pub)
        for _ in range(warmup):
            pub.put(payload)
            deadline = time.monotonic() + 0.5
            while sub.try_recv() is None and time.monotonic() < deadline:
                time.sleep(0.0002)
        time.sleep(0.05)
        while sub.try_recv() is not None:
            pass
        put, recv = pub.put, sub.recv
        rtts: list[int] = []
        for _ in range(n):
            t0 = perf()
            put(payload)
            recv()  # no timeout in the API: a lost echo hangs; the parent kills the case
            rtts.append(perf() - t0)
        sub.undeclare()
        pub.undeclare()
    finally:
        session.close()
    conn.send({"result": rt_result(rtts, 0)})


async def rt_ping_bus(
    conn: Any,
    port: int,
    peer: int,
    n: int,
    warmup: int,
    size: int,
    impl: str | None = None,
    **_: Any,
) -> None:
    chunk = make_chunk(size)
    async with await bus_class(impl).open(settings(port, peer)) as bus:
        sub = bus.subscribe(PONG_KEY, m.SampleChunk, delivery="fifo")
        pub = bus.publisher(PING_KEY, m.SampleChunk, congestion="block")
        if not await pub.wait_matched(10.0):
            raise RuntimeError("publisher found no subscriber")
        # ids in first_sample tell a late warm-up echo from the awaited one (warm-up ids
        # are above the measured ones: first_sample is a count, never negative)
        for ident in range(10**9, 10**9 + warmup):
            chunk.first_sample = ident
            pub.put(chunk)
            with contextlib.suppress(TimeoutError):
                while (await sub.next(0.5)).first_sample != ident:
                    pass
        rtts: list[int] = []
        anext_ = sub.__anext__
        put = pub.put
        async with asyncio.timeout(5.0 + n * 0.01):
            for ident in range(n):
                chunk.first_sample = ident
                t0 = perf()
                put(chunk)
                while (await anext_()).first_sample != ident:
                    pass
                rtts.append(perf() - t0)
    conn.send({"result": rt_result(rtts, 0)})


async def rt_ping_tcp(conn: Any, peer: int, n: int, warmup: int, size: int, **_: Any) -> None:
    data = frame(m.encode(make_chunk(size)))
    body_len = len(data) - 4
    reader, writer = await asyncio.open_connection("127.0.0.1", peer)
    rtts: list[int] = []
    for i in range(warmup + n):
        t0 = perf()
        writer.write(data)
        await reader.readexactly(4)
        await reader.readexactly(body_len)
        if i >= warmup:
            rtts.append(perf() - t0)
    writer.close()
    with contextlib.suppress(ConnectionError):
        await writer.wait_closed()
    conn.send({"result": rt_result(rtts, 0)})


# ---------------------------------------------------------------------------
# Worker process
# ---------------------------------------------------------------------------


def _asyncio(fn: Callable[..., Any]) -> Callable[..., None]:
    def run(conn: Any, **kw: Any) -> None:
        asyncio.run(fn(conn, **kw))

    return run


OPS: dict[str, Callable[..., None]] = {
    "tp_sub_zenoh": tp_sub_zenoh,
    "tp_sub_bus": _asyncio(tp_sub_bus),
    "tp_sub_tcp": _asyncio(tp_sub_tcp),
    "tp_pub_zenoh": tp_pub_zenoh,
    "tp_pub_bus": _asyncio(tp_pub_bus),
    "tp_pub_tcp": _asyncio(tp_pub_tcp),
    "rt_pong_zenoh": rt_pong_zenoh,
    "rt_pong_bus": _asyncio(rt_pong_bus),
    "rt_pong_tcp": _asyncio(rt_pong_tcp),
    "rt_ping_zenoh_event": rt_ping_zenoh_event,
    "rt_ping_zenoh_fifo": rt_ping_zenoh_fifo,
    "rt_ping_bus": _asyncio(rt_ping_bus),
    "rt_ping_tcp": _asyncio(rt_ping_tcp),
}


def worker_main(conn: Any) -> None:
    """Run the cases the parent sends, one at a time, until told to exit."""
    while True:
        try:
            cmd = conn.recv()
        except EOFError:
            return
        op = cmd.pop("op")
        if op == "exit":
            return
        try:
            OPS[op](conn, **cmd)
        except Exception:
            conn.send({"error": f"{op}: {traceback.format_exc()}"})


class CaseFailed(RuntimeError):
    pass


class Worker:
    """A spawned worker process and the parent's end of its pipe."""

    def __init__(self, ctx: Any, name: str) -> None:
        self.name = name
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=worker_main, args=(child,), name=name, daemon=True)
        self.proc.start()
        child.close()

    def send(self, **cmd: Any) -> None:
        self.conn.send(cmd)

    def expect(self, what: str, timeout: float) -> Any:
        if not self.conn.poll(timeout):
            raise CaseFailed(f"{self.name}: no {what!r} within {timeout:.0f} s")
        try:
            reply = self.conn.recv()
        except EOFError:
            raise CaseFailed(f"{self.name}: died while waiting for {what!r}") from None
        if "error" in reply:
            raise CaseFailed(f"{self.name}: {reply['error']}")
        if what not in reply:
            raise CaseFailed(f"{self.name}: expected {what!r}, got {reply!r}")
        return reply[what]

    def kill(self) -> None:
        if self.proc.is_alive() and self.proc.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.join(5)
        self.conn.close()

    def stop(self) -> None:
        with contextlib.suppress(OSError, BrokenPipeError):
            self.send(op="exit")
        self.proc.join(10)
        if self.proc.is_alive():
            self.kill()
        else:
            self.conn.close()


class Pair:
    """Two workers; both are replaced when a case fails, so no case inherits a mess."""

    def __init__(self) -> None:
        self.ctx = mp.get_context("spawn")
        self.a = Worker(self.ctx, "bench-a")
        self.b = Worker(self.ctx, "bench-b")

    def reset(self) -> None:
        self.a.kill()
        self.b.kill()
        self.a = Worker(self.ctx, "bench-a")
        self.b = Worker(self.ctx, "bench-b")

    def stop(self) -> None:
        self.a.stop()
        self.b.stop()


# ---------------------------------------------------------------------------
# Cases as the parent runs them
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TpVariant:
    name: str
    label: str
    pub_op: str
    sub_op: str
    args: dict[str, Any]
    ref: str | None = None  # the raw zenoh variant its ratio is taken against


@dataclass(frozen=True)
class RtVariant:
    name: str
    label: str
    ping_op: str
    pong_op: str
    args: dict[str, Any] = field(default_factory=dict)


TP_BASE = [
    TpVariant(
        "zenoh drop",
        "raw zenoh, callback counts, DROP",
        "tp_pub_zenoh",
        "tp_sub_zenoh",
        dict(cc="drop"),
    ),
    TpVariant(
        "zenoh block",
        "raw zenoh, callback counts, BLOCK",
        "tp_pub_zenoh",
        "tp_sub_zenoh",
        dict(cc="block"),
    ),
    TpVariant(
        "zenoh drop bytes",
        "raw zenoh, callback takes the bytes, DROP",
        "tp_pub_zenoh",
        "tp_sub_zenoh",
        dict(cc="drop", copy=True),
        "zenoh drop",
    ),
    TpVariant(
        "zenoh drop decode",
        "raw zenoh, callback decodes, DROP",
        "tp_pub_zenoh",
        "tp_sub_zenoh",
        dict(cc="drop", decode=True),
        "zenoh drop",
    ),
    TpVariant(
        "bus drop",
        "common.bus, decoded, DROP",
        "tp_pub_bus",
        "tp_sub_bus",
        dict(cc="drop", raw=False),
        "zenoh drop",
    ),
    TpVariant(
        "bus block",
        "common.bus, decoded, BLOCK",
        "tp_pub_bus",
        "tp_sub_bus",
        dict(cc="block", raw=False),
        "zenoh block",
    ),
    TpVariant(
        "bus raw drop",
        "common.bus, put_bytes/subscribe_raw, DROP",
        "tp_pub_bus",
        "tp_sub_bus",
        dict(cc="drop", raw=True),
        "zenoh drop",
    ),
    TpVariant(
        "bus raw block",
        "common.bus, put_bytes/subscribe_raw, BLOCK",
        "tp_pub_bus",
        "tp_sub_bus",
        dict(cc="block", raw=True),
        "zenoh block",
    ),
    TpVariant(
        "tcp", "asyncio TCP stream, length-prefixed", "tp_pub_tcp", "tp_sub_tcp", {}, "zenoh drop"
    ),
]
RT_BASE = [
    RtVariant(
        "zenoh event",
        "raw zenoh: blocking ping (callback+Event), callback pong",
        "rt_ping_zenoh_event",
        "rt_pong_zenoh",
    ),
    RtVariant(
        "zenoh fifo",
        "raw zenoh: blocking ping (FIFO recv), callback pong",
        "rt_ping_zenoh_fifo",
        "rt_pong_zenoh",
    ),
    RtVariant("bus", "common.bus: asyncio ping, asyncio pong", "rt_ping_bus", "rt_pong_bus"),
    RtVariant(
        "bus ping zenoh pong",
        "common.bus asyncio ping, raw zenoh callback pong",
        "rt_ping_bus",
        "rt_pong_zenoh",
    ),
    RtVariant("tcp", "asyncio TCP stream ping-pong", "rt_ping_tcp", "rt_pong_tcp"),
]
RT_REFERENCE = "zenoh event"
# common.bus ≥ 0.8× raw zenoh. Each goal names its reference: the literal one
# (a callback that only counts and never reads the payload), and the same-work ones
# (a callback that takes the bytes, or decodes, as the bus subscriber does).
GOAL_TP = {
    "bus drop": 0.8,
    "bus block": 0.8,
    "bus raw drop": 0.8,
    "bus raw drop vs bytes": 0.8,
    "bus drop vs decode": 0.8,
}
GOAL_TP_REF = {
    "bus raw drop vs bytes": ("bus raw drop", "zenoh drop bytes"),
    "bus drop vs decode": ("bus drop", "zenoh drop decode"),
}
# async p99 ≤ 1.5× raw zenoh blocking ping p99: the async ping against the same
# callback pong (one asyncio hop, as in docs/notes/zenoh-python.md), and bus to bus
GOAL_RT = {"bus ping zenoh pong": 1.5, "bus": 1.5}


def with_candidates(
    candidates: list[str],
) -> tuple[list[TpVariant], list[RtVariant], dict[str, float], dict[str, float]]:
    """The base variants plus, per candidate bus.py, a copy of every ``bus`` variant."""
    tp, rt = list(TP_BASE), list(RT_BASE)
    goal_tp, goal_rt = dict(GOAL_TP), dict(GOAL_RT)
    for i, path in enumerate(candidates, 1):
        tag, where = f"cand{i}", Path(path).name
        for v in TP_BASE:
            if v.name.startswith("bus"):
                name = v.name.replace("bus", tag, 1)
                label = v.label.replace("common.bus", f"{tag} ({where})")
                tp.append(replace(v, name=name, label=label, args={**v.args, "impl": path}))
                if v.name in GOAL_TP:
                    goal_tp[name] = GOAL_TP[v.name]
        for r in RT_BASE:
            if r.name.startswith("bus"):
                name = r.name.replace("bus", tag, 1)
                label = r.label.replace("common.bus", f"{tag} ({where})")
                rt.append(replace(r, name=name, label=label, args={"impl": path}))
                if r.name in GOAL_RT:
                    goal_rt[name] = GOAL_RT[r.name]
    return tp, rt, goal_tp, goal_rt


def run_tp(pair: Pair, v: TpVariant, size: int, n: int, max_s: float) -> dict[str, Any]:
    port, port2 = free_port(), free_port()
    sub, pub = pair.a, pair.b
    sub.send(op=v.sub_op, port=port, n=n, size=size, **v.args)
    sub.expect("ready", 20)
    pub.send(op=v.pub_op, port=port2, peer=port, n=n, size=size, max_s=max_s, **v.args)
    sent = pub.expect("sent", max_s + 20)
    result = sub.expect("result", START_TIMEOUT_S + 10)
    pub.send(op="close")
    pub.expect("closed", 20)
    result.update(sent=sent["n"], put_rate=sent["put_rate"], bytes=sent["bytes"])
    result["delivered"] = result["received"] / sent["n"]
    return result


def run_rt(pair: Pair, v: RtVariant, size: int, n: int, warmup: int) -> dict[str, Any]:
    port, port2 = free_port(), free_port()
    pong, ping = pair.a, pair.b
    pong_args = v.args if v.pong_op == "rt_pong_bus" else {}
    pong.send(op=v.pong_op, port=port, size=size, **pong_args)
    pong.expect("ready", 20)
    ping.send(op=v.ping_op, port=port2, peer=port, n=n, warmup=warmup, size=size, **v.args)
    result = ping.expect("result", 20 + n * 0.005)
    pong.send(op="close")
    pong.expect("closed", 20)
    return result


def attempt(pair: Pair, what: str, fn: Callable[[], dict[str, Any]]) -> dict[str, Any] | None:
    t0 = time.monotonic()
    try:
        res = fn()
    except CaseFailed as exc:
        print(f"  ! {what}: {str(exc).strip().splitlines()[-1]}", file=sys.stderr, flush=True)
        pair.reset()
        return None
    res["wall_s"] = round(time.monotonic() - t0, 3)
    return res


def rotated(items: list[Any], k: int) -> list[Any]:
    k %= len(items)
    return items[k:] + items[:k]


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------


def fmt_rate(x: float) -> str:
    return "—" if x != x else f"{x / 1e3:,.0f} k"


def fmt_ratio(x: float | None) -> str:
    return "" if x is None or x != x else f"{x:.2f}×"


def fmt_us(x: float) -> str:
    return "—" if x != x else f"{x:.0f}"


def paired_ratio(
    runs: dict[tuple[str, str], list[dict[str, Any] | None]],
    variant: str,
    ref: str,
    label: str,
    key: str,
) -> float:
    """Median over repetitions of variant/ref, each pair measured back to back."""
    mine, theirs = runs.get((variant, label)), runs.get((ref, label))
    if not mine or not theirs:
        return float("nan")
    return median([a[key] / b[key] for a, b in zip(mine, theirs, strict=True) if a and b])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default="bench-results/bus.json", help="JSON results file")
    ap.add_argument("--quick", action="store_true", help="a short smoke run (one repetition)")
    ap.add_argument("--reps", type=int, default=None, help="repetitions of every case")
    ap.add_argument(
        "--only",
        default="",
        help="regex: run only the variants whose name matches (their references are added)",
    )
    ap.add_argument(
        "--candidate",
        action="append",
        default=[],
        metavar="PATH",
        help="a modified copy of common/bus.py: its Bus runs every bus variant too, "
        "interleaved with the current one (repeatable)",
    )
    args = ap.parse_args(argv)

    quick = args.quick
    reps = args.reps or (1 if quick else 3)
    tp_n = {"64 B": 20_000, "4 KiB": 5_000} if quick else {"64 B": 200_000, "4 KiB": 50_000}
    max_s = 1.0 if quick else 2.0  # a slow (BLOCK) variant stops publishing after this
    rt_n, rt_warm = (300, 50) if quick else (2000, 200)
    candidates = [str(Path(c).resolve()) for c in args.candidate]
    for c in candidates:
        bus_class(c)  # fail now, not in a worker
    tp_vars, rt_vars, goal_tp, goal_rt = with_candidates(candidates)
    if args.only:
        pattern = re.compile(args.only)
        keep = {v.name for v in tp_vars if pattern.search(v.name)}
        keep |= {v.ref for v in tp_vars if v.name in keep and v.ref}
        tp_vars = [v for v in tp_vars if v.name in keep]
        keep_rt = {v.name for v in rt_vars if pattern.search(v.name)}
        rt_vars = [v for v in rt_vars if v.name in keep_rt or (keep_rt and v.name == RT_REFERENCE)]

    started = time.monotonic()
    info = machine()
    payload_bytes = {label: len(m.encode(make_chunk(size))) for label, size in SIZES.items()}
    print(
        f"bus benchmark ({'quick' if quick else 'full'}, {reps} repetition(s)): "
        f"{info['nproc']} CPUs, Python {info['python']}, "
        f"zenoh {info['versions']['eclipse-zenoh']}; "
        f"SampleChunk payloads {payload_bytes}",
        flush=True,
    )

    tp_runs: dict[tuple[str, str], list[dict[str, Any] | None]] = {}
    rt_runs: dict[tuple[str, str], list[dict[str, Any] | None]] = {}
    pair = Pair()
    try:
        for rep in range(reps):
            for label, size in SIZES.items():
                # rotate the order each repetition: no variant always runs first or last
                for tv in rotated(tp_vars, rep):
                    res = attempt(
                        pair,
                        f"throughput {tv.name} {label}",
                        lambda v=tv, s=size, lb=label: run_tp(pair, v, s, tp_n[lb], max_s),
                    )
                    tp_runs.setdefault((tv.name, label), []).append(res)
                for rv in rotated(rt_vars, rep):
                    res = attempt(
                        pair,
                        f"round trip {rv.name} {label}",
                        lambda v=rv, s=size: run_rt(pair, v, s, rt_n, rt_warm),
                    )
                    rt_runs.setdefault((rv.name, label), []).append(res)
            elapsed = time.monotonic() - started
            print(f"  repetition {rep + 1}/{reps} done at {elapsed:.0f} s", flush=True)
    finally:
        pair.stop()

    # -- summaries: medians over repetitions; ratios paired within a repetition
    throughput: dict[str, dict[str, Any]] = {}
    for tv in tp_vars:
        entry: dict[str, Any] = {"label": tv.label, "reference": tv.ref}
        for label in SIZES:
            runs = tp_runs.get((tv.name, label), [])
            good = [r for r in runs if r]
            entry[label] = dict(
                payload_bytes=payload_bytes[label],
                rate=median([r["rate"] for r in good]),
                delivered=median([r["delivered"] for r in good]),
                put_rate=median([r["put_rate"] for r in good]),
                ratio=paired_ratio(tp_runs, tv.name, tv.ref, label, "rate") if tv.ref else None,
                runs=runs,
            )
        throughput[tv.name] = entry
    round_trip: dict[str, dict[str, Any]] = {}
    for rv in rt_vars:
        entry = {"label": rv.label, "reference": None if rv.name == RT_REFERENCE else RT_REFERENCE}
        for label in SIZES:
            runs = rt_runs.get((rv.name, label), [])
            good = [r for r in runs if r]
            summary: dict[str, Any] = {
                k: median([r[k] for r in good]) for k in ("p50", "p90", "p99", "max")
            }
            if rv.name != RT_REFERENCE:
                for k in ("p50", "p99"):
                    summary[f"{k}_ratio"] = paired_ratio(rt_runs, rv.name, RT_REFERENCE, label, k)
            summary.update(payload_bytes=payload_bytes[label], runs=runs)
            entry[label] = summary
        round_trip[rv.name] = entry

    goals = []
    for label in SIZES:
        for name, target in goal_tp.items():
            variant, ref = GOAL_TP_REF.get(name, (name, None))
            if variant in throughput:
                if ref is None:
                    ratio = throughput[variant][label]["ratio"]
                    ref = throughput[variant]["reference"]
                else:
                    ratio = paired_ratio(tp_runs, variant, ref, label, "rate")
                goals.append(
                    dict(
                        goal=f"throughput '{name}' {label} ≥ {target}× '{ref}'",
                        value=ratio,
                        target=target,
                        met=bool(ratio == ratio and ratio >= target),
                    )
                )
        for name, target in goal_rt.items():
            if name in round_trip:
                ratio = round_trip[name][label]["p99_ratio"]
                goals.append(
                    dict(
                        goal=f"round trip p99 '{name}' {label} ≤ {target}× '{RT_REFERENCE}'",
                        value=ratio,
                        target=target,
                        met=bool(ratio == ratio and ratio <= target),
                    )
                )

    # -- print
    print()
    print(
        f"Throughput: msg/s received (first→last message at the subscriber), median of {reps}; "
        "ratio = median of paired runs against the 'vs' variant; pub put/s = publisher loop"
    )
    header = ["variant", "name"]
    for label in SIZES:
        header += [f"{label} msg/s", "deliv.", "ratio", "put/s"]
    header += ["vs"]
    rows = []
    for name, entry in throughput.items():
        row = [entry["label"], name]
        for label in SIZES:
            e = entry[label]
            deliv = e["delivered"]
            row += [
                fmt_rate(e["rate"]),
                "—" if deliv != deliv else f"{deliv * 100:.0f} %",
                fmt_ratio(e["ratio"]),
                fmt_rate(e["put_rate"]),
            ]
        row.append(entry["reference"] or "")
        rows.append(row)
    print(table(header, rows, left=2))
    print()
    print(
        f"Round trip, µs: median over {reps} run(s) of {rt_n} round trips (after {rt_warm} "
        f"warm-up); ratio = median of paired runs against '{RT_REFERENCE}'"
    )
    header = ["variant", "name"]
    for label in SIZES:
        header += [f"{label} p50", "p90", "p99", "p99 ratio"]
    rows = []
    for name, entry in round_trip.items():
        row = [entry["label"], name]
        for label in SIZES:
            e = entry[label]
            row += [
                fmt_us(e["p50"]),
                fmt_us(e["p90"]),
                fmt_us(e["p99"]),
                fmt_ratio(e.get("p99_ratio")),
            ]
        rows.append(row)
    print(table(header, rows, left=2))
    print()
    for g in goals:
        print(f"{'PASS' if g['met'] else 'MISS'}  {g['goal']}: {fmt_ratio(g['value']) or 'n/a'}")
    failed = sum(r is None for runs in (*tp_runs.values(), *rt_runs.values()) for r in runs)
    if failed:
        print(f"({failed} case(s) failed and were left out; see the messages above)")
    wall = time.monotonic() - started
    print(f"total {wall:.0f} s")

    doc = dict(
        benchmark="bus",
        date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        mode="quick" if quick else "full",
        repetitions=reps,
        wall_s=round(wall, 1),
        machine=info,
        setup=dict(
            transport="two processes, peer to peer, TCP loopback 127.0.0.1, "
            "multicast scouting off, explicit endpoints",
            throughput_messages=tp_n,
            publish_limit_s=max_s,
            idle_stop_s=IDLE_S,
            round_trips=rt_n,
            warmup=rt_warm,
            candidates=candidates,
        ),
        throughput=throughput,
        round_trip=round_trip,
        goals=goals,
        failed_cases=failed,
    )
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
