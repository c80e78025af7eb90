"""The asyncio face of zenoh: publish, subscribe, query, serve, health (DESIGN §5).

zenoh-python calls back on its own threads. This module is the one place that
bridges them into asyncio, with :class:`_Inbox`: a thread appends to a
``collections.deque`` and wakes the loop only when a consumer is actually waiting,
so a busy stream costs one ``call_soon_threadsafe`` per *batch*, not per sample
(``docs/notes/zenoh-python.md``: 23–68 k msg/s per-sample vs ~300 k batched).

Subscriptions go one step further: zenoh queues their samples in a Rust FIFO
channel, and a pump thread waits on it with the GIL released and moves everything
that has arrived in one go (:func:`_pump`). A Python callback per sample would
take the GIL once per sample; on this 2-core machine the pump delivered ~1.5× the
raw-bytes rate of the callback bridge (tests/bench/bus.py, same run). Queries,
queryables and liveliness keep plain callbacks: they are rare.

Delivery (DESIGN §5): sample streams are published with congestion control DROP
and read through a bounded buffer where the newest data wins (``latest``); commands
and events are published with BLOCK and read through an unbounded FIFO (``fifo``).
Every key a bus touches has a :class:`KeyCounter` — messages, rejections, seq
gaps, local drops, staleness — that ``mimics status`` reads through the service's
``stats/<service>`` queryable.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
import json
import logging
import os
import socket
import ssl
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, TypeVar

import msgspec
import zenoh

from common import messages as m
from common.config import ZenohSettings

log = logging.getLogger("mimics.bus")

Delivery = Literal["latest", "fifo"]
Congestion = Literal["drop", "block"]
T = TypeVar("T")

_REPLY_ANY_KEY = zenoh.ReplyKeyExpr.ANY
_PUT = zenoh.SampleKind.PUT


# ---------------------------------------------------------------------------
# Figures per key
# ---------------------------------------------------------------------------


#: a seq this far past the last one is not loss (at 1000 msg/s it would be 17 minutes of
#: messages lost in one gap, which a link drop does not do: zenoh reconnects in seconds)
MAX_SEQ_JUMP = 1_000_000


@dataclass(slots=True)
class KeyCounter:
    """Live figures for one key in one direction (see :class:`common.messages.KeyStats`)."""

    key: str
    direction: Literal["in", "out"]
    messages: int = 0
    rejected: int = 0
    gaps: int = 0
    dropped: int = 0
    last_seq: int = -1
    last_mono_ns: int = 0
    jumps: int = 0
    # seq per publisher: several publishers may share a key (e.g. command/difficulty)
    _seq_by_source: dict[bytes, int] = field(default_factory=dict)
    # own drops whose hole in the seqs has not shown yet: a dropped message is never seen,
    # so the next one seen leaves a gap that is this service's doing, not the network's
    _drops_owed: int = 0

    def count_drop(self) -> None:
        self.dropped += 1
        self._drops_owed += 1

    def count_seq(self, source: bytes, seq: int) -> None:
        last = self._seq_by_source.get(source)
        if last is not None and seq > last + 1:
            missing = seq - last - 1
            if missing <= MAX_SEQ_JUMP:
                own = min(missing, self._drops_owed)
                self._drops_owed -= own
                self.gaps += missing - own
            else:  # one header with seq 2**63 - 1 made `status` show 9e18 gaps
                self.jumps += 1
        # seq <= last: the publisher restarted (or replays); start counting afresh
        self._seq_by_source[source] = seq
        self.last_seq = seq

    def snapshot(self, now_mono_ns: int) -> m.KeyStats:
        stale = (now_mono_ns - self.last_mono_ns) / 1e9 if self.last_mono_ns else float("nan")
        return m.KeyStats(
            key=self.key,
            direction=self.direction,
            messages=self.messages,
            rejected=self.rejected,
            gaps=self.gaps,
            dropped=self.dropped,
            staleness_s=stale,
            last_seq=self.last_seq,
            jumps=self.jumps,
        )


class _RateLimitedLog:
    """At most one warning per key every ``period_s``, with the count since the last."""

    def __init__(self, period_s: float = 5.0) -> None:
        self.period_ns = int(period_s * 1e9)
        self._last: dict[str, int] = {}
        self._pending: collections.Counter[str] = collections.Counter()

    def warn(self, key: str, text: str) -> None:
        now = time.monotonic_ns()
        self._pending[key] += 1
        if now - self._last.get(key, -self.period_ns) >= self.period_ns:
            n = self._pending.pop(key)
            self._last[key] = now
            log.warning("%s: %s (%d rejected since last report)", key, text, n)


# ---------------------------------------------------------------------------
# The thread → asyncio bridge
# ---------------------------------------------------------------------------


class _Inbox(Generic[T]):
    """A deque filled on zenoh's threads, drained on the event loop.

    The producer wakes the loop only if the consumer said it is about to wait:
    the consumer sets ``_waiting`` *before* its last look at the deque, and the
    producer reads it *after* appending, so under the GIL no item can be left
    behind without a wake-up (a spurious extra wake-up is harmless).
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        maxlen: int | None,
        on_drop: Callable[[list[T]], None] | None = None,
    ) -> None:
        self._loop = loop
        self._items: collections.deque[T] = collections.deque(maxlen=maxlen)
        self._maxlen = maxlen
        self._on_drop = on_drop  # told which items are dropped (on the producer's thread)
        self._event = asyncio.Event()
        self._waiting = False
        self._closed = False
        self.dropped = 0

    def push(self, item: T) -> None:
        """Called on a binding thread."""
        if self._maxlen is not None and len(self._items) >= self._maxlen:
            self.dropped += 1  # deque(maxlen) discards the oldest: newest data wins
            if self._on_drop is not None:
                self._on_drop([self._items[0]])
        self._items.append(item)
        if self._waiting:
            self._waiting = False
            with contextlib.suppress(RuntimeError):  # loop already closed at exit
                self._loop.call_soon_threadsafe(self._event.set)

    def push_many(self, batch: list[T]) -> None:
        """Called on a pump thread with everything the channel held."""
        if self._maxlen is not None:
            over = len(self._items) + len(batch) - self._maxlen
            if over > 0:
                self.dropped += over
                if self._on_drop is not None:
                    self._on_drop(list(itertools.islice(itertools.chain(self._items, batch), over)))
        self._items.extend(batch)
        if self._waiting:
            self._waiting = False
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._event.set)

    def close(self) -> None:
        """Called on the loop or a thread: wakes the consumer, which then stops."""
        self._closed = True
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._event.set)

    def __len__(self) -> int:
        return len(self._items)

    def take_all(self) -> list[T]:
        """Everything queued now, without waiting (the producer may go on appending)."""
        items = self._items
        popleft = items.popleft
        return [popleft() for _ in range(len(items))]

    async def drain(self, limit: int = 4096) -> list[T]:
        """Wait for at least one item, then return up to ``limit`` of them; [] when closed."""
        items = self._items
        while not items:
            if self._closed:
                return []
            self._event.clear()
            self._waiting = True
            if items or self._closed:
                self._waiting = False
                continue
            await self._event.wait()
        n = min(len(items), limit)
        popleft = items.popleft
        return [popleft() for _ in range(n)]


# ---------------------------------------------------------------------------
# Publishing
# ---------------------------------------------------------------------------


class Publisher:
    """Publishes messages of one type on one key; stamps ``seq`` and ``t_ns``.

    ``put`` mutates the message's envelope (``seq``, ``t_ns``) in place and
    returns the bytes sent. With ``congestion="block"`` a put can wait for the
    network; it is kept on the loop because events are rare and small, and BLOCK
    exists precisely so that they are not dropped.
    """

    def __init__(
        self,
        bus: Bus,
        key: str,
        message_type: Any,
        congestion: Congestion,
        express: bool | None = None,
    ) -> None:
        self.key = key
        self.message_type = message_type
        self._bus = bus
        cc = zenoh.CongestionControl.DROP if congestion == "drop" else zenoh.CongestionControl.BLOCK
        prio = zenoh.Priority.DATA if congestion == "drop" else zenoh.Priority.INTERACTIVE_HIGH
        # express (no batching) suits rare events: it cuts latency but caps a bulk BLOCK
        # stream at ~25 k msg/s (tests/bench/bus.py), so bulk senders pass express=False
        self.express = congestion == "block" if express is None else express
        self._pub = bus.session.declare_publisher(
            key, congestion_control=cc, priority=prio, express=self.express
        )
        self._source = zenoh.ZBytes(os.urandom(8))  # converted once, not on every put
        self._bus = bus
        self._seq = 0
        self.counter = bus._counter(key, "out")

    def put(self, message: m.Message) -> bytes:
        if self.message_type is not None and not isinstance(message, self.message_type):
            raise TypeError(
                f"{self.key} carries {m._type_name(self.message_type)}, "
                f"not {type(message).__name__}"
            )
        message.seq = self._seq
        message.t_ns = self._bus.time_ns()
        payload = m.encode(message)
        self._pub.put(payload, attachment=self._source)
        self._seq += 1
        self.counter.messages += 1
        self.counter.last_seq = message.seq
        self.counter.last_mono_ns = time.monotonic_ns()
        return payload

    def put_bytes(self, payload: bytes) -> None:
        """Publish bytes as they are (replay): no stamping, no type check."""
        self._pub.put(payload, attachment=self._source)
        self.counter.messages += 1
        self.counter.last_mono_ns = time.monotonic_ns()

    @property
    def matched(self) -> bool:
        return bool(self._pub.matching_status.matching)

    async def wait_matched(self, timeout: float = 5.0) -> bool:
        """Wait until at least one subscriber matches (instead of sleeping for discovery)."""
        if self.matched:
            return True
        loop = asyncio.get_running_loop()
        matched = asyncio.Event()

        def on_status(status: Any) -> None:
            if status.matching:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(matched.set)

        listener = self._pub.declare_matching_listener(on_status)
        try:
            if self.matched:
                return True
            try:
                await asyncio.wait_for(matched.wait(), timeout)
            except TimeoutError:
                return False
            return True
        finally:
            listener.undeclare()

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()


# ---------------------------------------------------------------------------
# Subscribing
# ---------------------------------------------------------------------------


class RawSample(msgspec.Struct, frozen=True, gc=False):
    """A sample as it arrived: the key, the payload bytes unchanged, and times.

    ``recv_ns`` is the wall-clock time the batch holding the sample was taken off
    the inbox (samples are taken as soon as they arrive, so this is within the
    loop's latency of the arrival; one clock read per batch keeps the hot path short).
    """

    key: str
    payload: bytes
    recv_ns: int  # receiver's wall clock
    source: bytes  # publisher id from the attachment (b"" if absent)


class Subscription(Generic[T]):
    """An async iterator of the messages on a key expression.

    ``async for msg in sub`` yields decoded messages of the expected type;
    ``async for batch in sub.batches()`` yields lists (cheaper on busy streams).
    Undecodable payloads and messages of the wrong type are counted per key as
    rejected and logged at a limited rate; iteration carries on.
    """

    def __init__(
        self,
        bus: Bus,
        key_expr: str,
        expected: Any,
        delivery: Delivery,
        maxlen: int,
        raw: bool,
    ) -> None:
        self.key_expr = key_expr
        self.expected = expected
        self.delivery = delivery
        self._bus = bus
        self._raw = raw
        # the keys of what the inbox dropped, appended on the pump thread, counted on the
        # loop (a deque's append and popleft are thread-safe; the counters' dict is not)
        self._dropped_keys: collections.deque[str] = collections.deque()
        self._inbox: _Inbox[zenoh.Sample] = _Inbox(
            bus.loop,
            maxlen if delivery == "latest" else None,
            on_drop=lambda items: self._dropped_keys.extend(str(x.key_expr) for x in items),
        )
        self._counters: dict[str, KeyCounter] = {}
        self._pending: collections.deque[Any] = collections.deque()
        # without wildcards the subscribed key is every sample's key: no per-sample str()
        wild = "*" in key_expr or "$" in key_expr
        self._fixed: KeyCounter | None = None if wild else self._counter(key_expr)
        # zenoh queues samples in Rust (no GIL); one pump thread per subscription moves
        # them to the inbox a batch at a time. The inbox bounds a `latest` subscription
        # (oldest dropped, counted); a `fifo` one is unbounded on purpose: events and
        # training data are never dropped here, so a consumer that cannot keep up shows
        # as growing memory, not as silent loss.
        self._sub = bus.session.declare_subscriber(
            key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY)
        )
        self._pump = threading.Thread(
            target=_pump,
            args=(self._sub.handler, self._inbox),
            daemon=True,
            name=f"mimics-pump {key_expr}",
        )
        self._pump.start()
        bus._pumps.append(self._pump)

    def _counter(self, key: str) -> KeyCounter:
        # per subscription, not per bus: two subscriptions that both see a key would
        # otherwise count its messages twice and take each other's seqs for gaps
        c = self._counters.get(key)
        if c is None:
            c = self._counters[key] = KeyCounter(key, "in")
        return c

    def _convert(self, batch: list[zenoh.Sample]) -> list[Any]:
        mono = time.monotonic_ns()
        drops = self._dropped_keys
        while drops:  # per key: a wildcard subscription's drops belong to their keys
            self._counter(drops.popleft()).count_drop()
        fixed = self._fixed
        if fixed is not None:
            fixed.messages += len(batch)
            fixed.last_mono_ns = mono
        if self._raw:
            return self._convert_raw(batch, fixed, mono)
        out: list[Any] = []
        append = out.append
        expected = self.expected
        decode = m.decode
        key = self.key_expr
        counter = fixed
        for sample in batch:
            if fixed is None:
                key = str(sample.key_expr)
                counter = self._counter(key)
                counter.messages += 1
                counter.last_mono_ns = mono
            # no kind check (0.2 us): nobody publishes deletes, and one would carry
            # an empty payload, which is counted as a rejection like any other
            try:
                msg = decode(sample.payload.to_bytes(), expected)
            except m.MessageRejected as exc:
                counter.rejected += 1  # type: ignore[union-attr]
                self._bus._rejections.warn(key, str(exc))
                continue
            att = sample.attachment
            counter.count_seq(att.to_bytes() if att is not None else b"", msg.seq)  # type: ignore[union-attr]
            append(msg)
        return out

    def _convert_raw(
        self, batch: list[zenoh.Sample], fixed: KeyCounter | None, mono: int
    ) -> list[RawSample]:
        out: list[RawSample] = []
        append = out.append
        recv_ns = time.time_ns()
        peek = m.peek_header
        key = self.key_expr
        counter = fixed
        for sample in batch:
            if fixed is None:
                key = str(sample.key_expr)
                counter = self._counter(key)
                counter.messages += 1
                counter.last_mono_ns = mono
            if sample.kind != _PUT:
                continue
            payload = sample.payload.to_bytes()
            att = sample.attachment
            source = att.to_bytes() if att is not None else b""
            header = peek(payload)
            if header is not None:
                counter.count_seq(source, header[1])  # type: ignore[union-attr]
            append(RawSample(key, payload, recv_ns, source))
        return out

    async def batches(self, limit: int = 4096) -> AsyncIterator[list[T]]:
        """Yield lists of messages as they arrive; ends when the subscription closes."""
        while True:
            if self._pending:
                items = list(self._pending)
                self._pending.clear()
                yield items
                continue
            raw = await self._inbox.drain(limit)
            if not raw:
                return
            items = self._convert(raw)
            if items:
                yield items

    def __aiter__(self) -> Subscription[T]:
        return self

    async def __anext__(self) -> T:
        while not self._pending:
            raw = await self._inbox.drain()
            if not raw:
                raise StopAsyncIteration
            self._pending.extend(self._convert(raw))
        return self._pending.popleft()

    async def next(self, timeout: float | None = None) -> T:
        """The next message, or ``TimeoutError``."""
        return await asyncio.wait_for(self.__anext__(), timeout)

    def take_pending(self) -> list[T]:
        """What has arrived but not been handed out yet, without waiting.

        For a service that must not lose what is already in its inbox when it
        stops (the recorder writes it before finishing its file). It ends the
        subscription: nothing more arrives afterwards.
        """
        items = list(self._pending)
        self._pending.clear()
        if self._pump.is_alive():
            # what zenoh still holds in the channel counts as arrived: undeclare, then
            # let the pump move the rest into the inbox before it sees the channel close
            with contextlib.suppress(zenoh.ZError):
                self._sub.undeclare()
            self._pump.join(timeout=1.0)
        raw = self._inbox.take_all()
        if raw:
            items.extend(self._convert(raw))
        return items

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()
        self._inbox.close()


# ---------------------------------------------------------------------------
# Queries
# ---------------------------------------------------------------------------


CHANNEL_CAPACITY = 1 << 16
PUMP_BATCH = 4096


def _pump(handler: Any, inbox: _Inbox[Any]) -> None:
    """Move samples from zenoh's channel to the inbox, a batch per GIL acquisition.

    ``recv`` waits in Rust with the GIL released; ``try_recv`` then empties what
    else has arrived, so a busy stream costs one hand-off per batch, not per sample.
    """
    recv, try_recv = handler.recv, handler.try_recv
    with contextlib.suppress(zenoh.ZError):  # the channel closes when undeclared
        while True:
            batch = [recv()]
            while len(batch) < PUMP_BATCH:
                item = try_recv()
                if item is None:
                    break
                batch.append(item)
            inbox.push_many(batch)


@dataclass(slots=True, frozen=True)
class IncomingQuery:
    """What a queryable's handler receives."""

    key: str  # the key expression that was asked
    parameters: str
    payload: bytes | None


Handler = Callable[[IncomingQuery], Awaitable["m.Message | bytes | None"]]


class Queryable:
    """Answers queries on a key with an async handler, one query at a time, in order."""

    def __init__(self, bus: Bus, key: str, handler: Handler) -> None:
        self.key = key
        self._bus = bus
        self._handler = handler
        self._inbox: _Inbox[zenoh.Query] = _Inbox(bus.loop, None)
        inbox = self._inbox
        self._q = bus.session.declare_queryable(key, zenoh.handlers.Callback(inbox.push))
        self._task = bus.loop.create_task(self._serve(), name=f"serve {key}")

    async def _serve(self) -> None:
        while True:
            batch = await self._inbox.drain()
            if not batch:
                return
            for query in batch:
                await self._answer(query)

    async def _answer(self, query: zenoh.Query) -> None:
        with query:  # always finishes the query, or the asker waits for its timeout
            try:
                payload = query.payload.to_bytes() if query.payload is not None else None
                incoming = IncomingQuery(str(query.key_expr), str(query.parameters), payload)
                result = await self._handler(incoming)
                if result is None:
                    return
                data = result if isinstance(result, bytes) else m.encode(result)
                query.reply(self.key, data)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # a bad query or result must not end the queryable
                log.exception("query on %s failed", self.key)
                with contextlib.suppress(Exception):
                    query.reply_err(f"{type(exc).__name__}: {exc}")

    async def aclose(self, timeout: float = 0.5) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._q.undeclare()
        self._inbox.close()
        # a handler still running gets a moment, then is cancelled: close is bounded
        done, _ = await asyncio.wait({self._task}, timeout=timeout)
        if not done:
            self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await self._task


@dataclass(slots=True, frozen=True)
class Reply:
    """One answer to a query: the message, or an error text."""

    key: str
    message: Any = None
    error: str | None = None


# ---------------------------------------------------------------------------
# The bus
# ---------------------------------------------------------------------------


def _check_key_files(conf: zenoh.Config, source: str) -> None:
    """A private key that others can read is refused before it is used (BusUnavailable)."""
    from common.lab import check_private

    try:
        tls = json.loads(conf.get_json("transport/link/tls"))
    except (zenoh.ZError, ValueError) as exc:
        raise BusUnavailable(f"{source}: {exc}") from None
    for name in ("connect_private_key", "listen_private_key"):
        path = (tls or {}).get(name)
        if path:
            try:
                check_private(path)
            except FileNotFoundError:
                raise BusUnavailable(f"{source}: {name} {path} does not exist") from None
            except ValueError as exc:
                raise BusUnavailable(str(exc)) from None


def diagnose_connect(settings: ZenohSettings, timeout_s: float = 2.0) -> tuple[str, str] | None:
    """(endpoint, why) for the first endpoint a client cannot use, or None if none is found.

    Tells apart what zenoh reports alike: nothing listening, a TLS router whose certificate
    the configured CA does not trust, and a router that refuses this identity's certificate.
    """
    try:
        conf = zenoh_config(settings)
        endpoints = list(settings.connect) or json.loads(conf.get_json("connect/endpoints"))
        tls = json.loads(conf.get_json("transport/link/tls"))
    except (zenoh.ZError, ValueError, TypeError):
        return None
    for endpoint in endpoints:
        proto, _, address = str(endpoint).partition("/")
        host, _, port = address.split("#")[0].rpartition(":")
        if proto not in ("tcp", "tls") or not port.isdigit():
            continue
        try:
            raw = socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s)
        except OSError as exc:
            return endpoint, (
                f"nothing answers on {host}:{port} ({exc.strerror or exc}): is the router "
                "running, and reachable from this host?"
            )
        with raw:
            if proto == "tls":
                why = _tls_problem(raw, host, tls or {}, timeout_s)
                if why:
                    return endpoint, why
    return None


def _tls_problem(raw: socket.socket, host: str, tls: dict[str, Any], timeout_s: float) -> str:
    ca = tls.get("root_ca_certificate") or None
    try:
        ctx = ssl.create_default_context(cafile=ca)
        if tls.get("enable_mtls") and tls.get("connect_certificate"):
            ctx.load_cert_chain(tls["connect_certificate"], tls.get("connect_private_key"))
    except (OSError, ssl.SSLError) as exc:
        return f"this identity's TLS files cannot be read: {exc}"
    try:
        with ctx.wrap_socket(raw, server_hostname=host) as conn:
            conn.settimeout(timeout_s)
            # TLS 1.3 tells a refused client certificate only after the handshake
            conn.recv(1)
    except ssl.SSLCertVerificationError as exc:
        return (
            f"the router's certificate is not trusted by root_ca_certificate {ca!r} "
            f"({exc.verify_message}): is it this lab's ca.pem?"
        )
    except ssl.SSLError as exc:
        alert = exc.reason or str(exc)
        if any(x in str(alert).upper() for x in ("CERTIFICATE", "UNKNOWN_CA", "BAD_CERT",
                                                 "DECRYPT_ERROR")):  # fmt: skip
            mtls = tls.get("enable_mtls") and tls.get("connect_certificate")
            mine = tls["connect_certificate"] if mtls else "none (enable_mtls is off)"
            return (
                f"the router refused this identity's certificate ({alert}; ours: {mine}): "
                "is it from this lab's `mimics lab init`?"
            )
        return f"TLS with the router failed: {alert}"
    except (TimeoutError, OSError):
        return ""  # the router took us and waits for zenoh's handshake: TLS is fine
    return ""


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A zenoh.Config from our settings (file first, then our explicit fields)."""
    conf = zenoh.Config.from_file(settings.config_file) if settings.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    elif settings.mode == "peer" and not settings.config_file:
        # zenoh's default peer listens on every interface; ours only where asked
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast))
    if not settings.multicast:
        # open() waits scouting/delay (500 ms for a router) for peers that scouting may
        # find; with multicast off there is nothing to wait for: a router opens in ~2 ms
        conf.insert_json5("scouting/delay", "0")
    tx = "transport/link/tx/queue"
    conf.insert_json5(
        f"{tx}/congestion_control/drop/wait_before_drop", str(round(settings.drop_wait_ms * 1000))
    )
    # two batches (zenoh's default) fill in one scheduling stall at a few hundred msg/s
    conf.insert_json5(f"{tx}/size/data", "4")
    return conf


#: zenoh's receiving runtime for a router (``ZENOH_RUNTIME``, read when the process's
#: first session opens; a value already set is kept). When a client's lease expires,
#: closing its link blocks one of these threads for up to zenoh's 10 s TCP/TLS linger if
#: data for it is still unsent; with zenoh's default (one per core here) a host cut off
#: with three sessions stopped the router for everyone for ~9.5 s (the multi-host rig);
#: with 8 it did not
ROUTER_RUNTIME = "(rx: (worker_threads: 8))"


class BusUnavailable(RuntimeError):
    """The zenoh session could not be opened (no router, port taken, bad endpoint)."""


class Bus:
    """One zenoh session seen from asyncio. Use ``async with await Bus.open(...)``.

    Create it inside a running loop; close it before the loop closes (an open
    session with callbacks keeps the process alive and calls into a dead loop).
    """

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop) -> None:
        self.session = session
        self.loop = loop
        self._counters: dict[tuple[str, str], KeyCounter] = {}
        self._rejections = _RateLimitedLog()
        self._closeables: list[Any] = []
        self._pumps: list[threading.Thread] = []
        self._subscriptions: list[Subscription[Any]] = []
        self._closed = False
        #: the clock that stamps ``t_ns`` on what this session publishes (the station's)
        self.time_ns: Callable[[], int] = time.time_ns

    @classmethod
    async def open(cls, settings: ZenohSettings, stop: asyncio.Event | None = None) -> Bus:
        """Open a session; raises :class:`BusUnavailable` with a readable reason.

        With ``settings.wait_for_router`` a client retries every second until its
        router answers or ``stop`` is set (then ``BusUnavailable`` too), so a service
        waiting for the lab's router still stops on a signal.
        """
        loop = asyncio.get_running_loop()
        if settings.mode == "router":
            os.environ.setdefault("ZENOH_RUNTIME", ROUTER_RUNTIME)
        try:
            conf = zenoh_config(settings)  # the file read once, for the check and the open
        except zenoh.ZError as exc:
            raise BusUnavailable(f"{settings.config_file or 'zenoh config'}: {exc}") from None
        if settings.config_file:
            _check_key_files(conf, settings.config_file)
        while True:
            try:
                session = await asyncio.to_thread(zenoh.open, conf)
                return cls(session, loop)
            except zenoh.ZError as exc:
                where = ", ".join(settings.connect or settings.listen) or "the default endpoints"
                text = str(exc).split(" at /")[0]  # drop the Rust source location
                reason = f"cannot open zenoh ({settings.mode}) on {where}: {text}"
                if settings.mode == "client":
                    # zenoh says the same for a router that is down, a wrong CA and a
                    # refused certificate: find out which
                    why = await asyncio.to_thread(diagnose_connect, settings)
                    if why:
                        reason = f"cannot open zenoh (client) on {why[0]}: {why[1]}"
                if not (settings.mode == "client" and settings.wait_for_router):
                    raise BusUnavailable(reason) from None
                log.warning("%s; retrying in 1 s", reason)
                if stop is not None:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stop.wait(), 1.0)
                    if stop.is_set():
                        raise BusUnavailable("stopped while waiting for the router") from None
                else:
                    await asyncio.sleep(1.0)

    async def __aenter__(self) -> Bus:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def zid(self) -> str:
        return str(self.session.zid())

    def _counter(self, key: str, direction: Literal["in", "out"]) -> KeyCounter:
        c = self._counters.get((direction, key))
        if c is None:
            c = self._counters[(direction, key)] = KeyCounter(key, direction)
        return c

    def count_rejected(self, key: str, reason: str) -> None:
        """Count (and log, rate-limited) a payload a service rejected itself, e.g. after
        decoding a raw sample, so that `mimics status` shows it on its key."""
        counter = next(
            (sub._counters[key] for sub in self._subscriptions if key in sub._counters),
            None,
        )
        (counter or self._counter(key, "in")).rejected += 1
        self._rejections.warn(key, reason)

    def key_stats(self) -> list[m.KeyStats]:
        """A snapshot of every key's figures (one row per subscription that saw it)."""
        now = time.monotonic_ns()
        rows = [c.snapshot(now) for c in self._counters.values()]
        for sub in self._subscriptions:
            rows += [c.snapshot(now) for c in sub._counters.values()]
        return rows

    # -- entities -----------------------------------------------------------

    def publisher(
        self, key: str, message_type: Any, *, congestion: Congestion, express: bool | None = None
    ) -> Publisher:
        """A publisher; ``congestion="drop"`` for sample streams, ``"block"`` for events.

        ``express`` (default: on for BLOCK) sends each message at once instead of
        batching; turn it off for bulk lossless streams such as a fast replay.
        """
        pub = Publisher(self, key, message_type, congestion, express)
        self._closeables.append(pub)
        return pub

    def subscribe(
        self, key_expr: str, expected: Any, *, delivery: Delivery = "fifo", maxlen: int = 256
    ) -> Subscription[Any]:
        """Decoded messages of type ``expected`` (a class or union; None = any message)."""
        if delivery not in ("latest", "fifo"):
            raise ValueError(f"delivery must be 'latest' or 'fifo', not {delivery!r}")
        if maxlen < 1:
            raise ValueError("maxlen must be at least 1")
        sub: Subscription[Any] = Subscription(self, key_expr, expected, delivery, maxlen, raw=False)
        self._closeables.append(sub)
        self._subscriptions.append(sub)
        return sub

    def subscribe_raw(
        self, key_expr: str, *, delivery: Delivery = "fifo", maxlen: int = 4096
    ) -> Subscription[RawSample]:
        """Payloads unchanged, decodable or not (for the recorder)."""
        sub: Subscription[RawSample] = Subscription(self, key_expr, None, delivery, maxlen, True)
        self._closeables.append(sub)
        self._subscriptions.append(sub)
        return sub

    def serve(self, key: str, handler: Handler) -> Queryable:
        """Answer queries on ``key`` with ``await handler(query)`` (a Message, bytes or None)."""
        q = Queryable(self, key, handler)
        self._closeables.append(q)
        return q

    async def query(
        self,
        selector: str,
        expected: Any = None,
        *,
        payload: m.Message | bytes | None = None,
        timeout: float = 2.0,
    ) -> list[Reply]:
        """Ask every matching queryable; returns their replies (``[]`` if none answers).

        Replies that are not a valid ``expected`` message come back as errors.
        """
        fut: asyncio.Future[None] = self.loop.create_future()
        replies: list[zenoh.Reply] = []
        lock = threading.Lock()

        def on_reply(reply: zenoh.Reply) -> None:
            with lock:
                replies.append(reply)

        def on_done() -> None:
            def resolve() -> None:
                if not fut.done():
                    fut.set_result(None)

            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(resolve)

        data = m.encode(payload) if isinstance(payload, m.Message) else payload
        self.session.get(
            selector,
            zenoh.handlers.Callback(on_reply, on_done),
            payload=data,
            timeout=timeout,
            accept_replies=_REPLY_ANY_KEY,
        )
        # zenoh ends the query at its own timeout; the margin covers a slow on_done
        await asyncio.wait_for(fut, timeout + 1.0)
        out: list[Reply] = []
        for reply in replies:
            ok = reply.ok
            if ok is None:
                err = reply.err
                text = err.payload.to_string() if err is not None else "error"
                out.append(Reply(key=selector, error=text))
                continue
            key = str(ok.key_expr)
            try:
                out.append(Reply(key=key, message=m.decode(ok.payload.to_bytes(), expected)))
            except m.MessageRejected as exc:
                self._counter(key, "in").rejected += 1
                out.append(Reply(key=key, error=str(exc)))
        return out

    # -- health -------------------------------------------------------------

    def token(self, key: str) -> Any:
        """Declare a liveliness token (alive while this session is, or until undeclared)."""
        tok = self.session.liveliness().declare_token(key)
        self._closeables.append(tok)
        return tok

    async def alive(self, key_expr: str, timeout: float = 2.0) -> list[str]:
        """Keys of the live tokens matching ``key_expr``."""
        fut: asyncio.Future[None] = self.loop.create_future()
        keys: list[str] = []

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                keys.append(str(reply.ok.key_expr))

        def on_done() -> None:
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(None))

        self.session.liveliness().get(
            key_expr, zenoh.handlers.Callback(on_reply, on_done), timeout=timeout
        )
        await asyncio.wait_for(fut, timeout + 1.0)
        return sorted(set(keys))

    def watch_alive(self, key_expr: str) -> AliveWatch:
        """An async iterator of ``(key, alive)``: current tokens first, then changes."""
        watch = AliveWatch(self, key_expr)
        self._closeables.append(watch)
        return watch

    # -- lifetime -----------------------------------------------------------

    async def close(self) -> None:
        """Undeclare everything and close the session (idempotent; the session is
        closed whatever else fails, since an open one keeps the process alive)."""
        if self._closed:
            return
        self._closed = True
        try:
            for thing in reversed(self._closeables):
                try:
                    if isinstance(thing, Queryable):
                        await thing.aclose()
                    elif hasattr(thing, "close"):
                        thing.close()
                    else:
                        thing.undeclare()
                except Exception as exc:
                    log.warning("while closing %s: %s", type(thing).__name__, exc)
            self._closeables.clear()
        finally:
            await asyncio.to_thread(self.session.close)
            for thing in self._pumps:
                thing.join(timeout=1.0)  # their channels closed with the session


class AliveWatch:
    """Liveliness changes on a key expression as ``(key, alive)`` pairs.

    Only changes: a token declared while the subscriber is being set up can come both
    from the history and live (seen on a loaded machine); the repeat is not reported.
    """

    def __init__(self, bus: Bus, key_expr: str) -> None:
        self._inbox: _Inbox[tuple[str, bool]] = _Inbox(bus.loop, None)
        self._pending: collections.deque[tuple[str, bool]] = collections.deque()
        inbox = self._inbox
        state: dict[str, bool] = {}  # on the binding's one callback thread only

        def on_sample(sample: zenoh.Sample) -> None:
            key, alive = str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT
            if state.get(key) is alive:
                return
            state[key] = alive
            inbox.push((key, alive))

        self._sub = bus.session.liveliness().declare_subscriber(
            key_expr, zenoh.handlers.Callback(on_sample), history=True
        )

    def __aiter__(self) -> AliveWatch:
        return self

    async def __anext__(self) -> tuple[str, bool]:
        while not self._pending:
            batch = await self._inbox.drain()
            if not batch:
                raise StopAsyncIteration
            self._pending.extend(batch)
        return self._pending.popleft()

    async def next(self, timeout: float | None = None) -> tuple[str, bool]:
        return await asyncio.wait_for(self.__anext__(), timeout)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()
        self._inbox.close()
