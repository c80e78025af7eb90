"""The monitor: everything of one station, live, in rerun (the thin async shell).

Subscribes to ``<prefix>/<station>/**`` as raw payloads (so it knows each
message's key), decodes them, checks each against its key's type, and hands them
to :class:`~services.monitor.rerun_log.StationLogger`. Sinks (any combination):
an ``.rrd`` file, a gRPC server a viewer connects to later, a viewer it connects
to, a viewer it spawns. A viewer that is dead or hung never stalls the monitor:
a viewer URL is probed before connecting, and :meth:`Monitor.stop` gives the
sinks at most ~1.5 s (the ``.rrd`` file is finalised first).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import socket
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

import msgspec
import rerun as rr

from common import messages as m
from common.bus import Bus, RawSample
from common.config import ConfigError, StationConfig
from common.keys import lookup
from common.service import Input, Service
from services.monitor.blueprint import station_blueprint
from services.monitor.rerun_log import StationLogger

try:  # the call RecordingStream.__exit__ uses to write a .rrd footer without touching gRPC
    from rerun_bindings import finalize_deferred_sinks as _finalize_files
except ImportError:  # pragma: no cover - older or newer SDKs: disconnect() does it
    _finalize_files = None

log = logging.getLogger("mimics.monitor")

#: what ``connect`` may start with (http/https are taken as rerun+http/rerun+https)
VIEWER_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://", "http://", "https://")
#: the whole of stop(): flush, finalise the file, disconnect
STOP_BUDGET_S = 1.4
#: how long a viewer URL may take to accept a TCP connection before it is given up
PROBE_TIMEOUT_S = 1.0
#: while a device's info/<device> is unanswered, ask again this often
INFO_RETRY_S = 5.0
#: yield to the event loop after this much logging in one batch
_SLICE_NS = 5_000_000


class MonitorSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Where the monitor sends the station's data; at least one sink must be set.

    ``save``: ``.rrd`` path (``{station}``, ``{time}`` = local ``YYYYmmdd-HHMMSS``).
    ``serve_port``: serve gRPC on ``serve_bind:serve_port`` (0 = off); a viewer
    started later (``rerun rerun+http://127.0.0.1:PORT/proxy``) gets the buffered
    rows, up to ``serve_memory_limit``. ``connect``: gRPC URL of a running viewer,
    e.g. ``rerun+http://127.0.0.1:9876/proxy`` (``http://HOST:PORT`` is taken as
    that). ``spawn``: start a viewer on ``spawn_port`` (needs a display).
    ``raw_layout``: ``channel`` (an entity per channel) or ``device`` (an entity
    per device, cheapest). ``window_s``: seconds of raw signal the layout shows.
    """

    save: str = ""
    serve_port: int = 0
    serve_bind: str = "127.0.0.1"
    serve_memory_limit: str = "1GiB"
    connect: str = ""
    spawn: bool = False
    spawn_port: int = 9876
    application_id: str = "mimics"
    raw_layout: Literal["channel", "device"] = "channel"
    window_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("serve_port", "spawn_port"):
            port = getattr(self, name)
            if not 0 <= port <= 65535:
                raise ValueError(f"{name} must be a TCP port (0-65535), got {port}")
        if self.connect and not self.connect.startswith(VIEWER_SCHEMES):
            raise ValueError(
                f"connect must be a rerun gRPC URL like rerun+http://127.0.0.1:9876/proxy, "
                f"got {self.connect!r}"
            )
        if not (self.window_s > 0 and math.isfinite(self.window_s)):
            raise ValueError(f"window_s must be a positive number of seconds, got {self.window_s}")

    @property
    def has_sink(self) -> bool:
        return bool(self.save or self.serve_port or self.connect or self.spawn)


def expand(pattern: str, station: str, now: time.struct_time | None = None) -> str:
    """``{station}`` and ``{time}`` filled in; every other character kept as it is."""
    stamp = time.strftime("%Y%m%d-%H%M%S", now or time.localtime())
    return pattern.replace("{station}", station).replace("{time}", stamp)


def viewer_url(url: str) -> str:
    """A viewer URL as rerun wants it: ``http://h:p`` → ``rerun+http://h:p/proxy``."""
    if url.startswith(("http://", "https://")):
        url = "rerun+" + url
    parts = urlsplit(url)
    if parts.path in ("", "/"):
        url = url.rstrip("/") + "/proxy"
    return url


def viewer_address(url: str) -> tuple[str, int]:
    """``(host, port)`` of a rerun gRPC URL (default port 9876, 443 for https)."""
    parts = urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "http://", 1))
    host = parts.hostname or "127.0.0.1"
    return host, parts.port or (443 if parts.scheme == "https" else 9876)


async def reachable(url: str, timeout: float = PROBE_TIMEOUT_S) -> bool:
    """Whether something accepts TCP connections at a viewer URL, retrying until ``timeout``."""
    host, port = viewer_address(url)
    deadline = time.monotonic() + timeout
    while True:
        try:
            _, writer = await asyncio.wait_for(
                asyncio.open_connection(host, port), max(0.05, deadline - time.monotonic())
            )
        except (OSError, TimeoutError):
            if time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.1)  # retry pacing for a viewer still starting, not a sync wait
            continue
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()
        return True


def _port_free(bind: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((bind, port))
        except OSError:
            return False
    return True


class Monitor(Service):
    """Live view of one station in rerun: every message, to .rrd / gRPC server / viewer."""

    name = "monitor"
    Settings = MonitorSettings

    asks = ("info/*",)  # the devices' StreamInfo (channel names, units)
    everything = Input("**", None, raw=True, delivery="latest", maxlen=4096)

    def __init__(self, settings: MonitorSettings, config: StationConfig, bus: Bus) -> None:
        super().__init__(settings, config, bus)
        self.recording: rr.RecordingStream | None = None
        self.logger: StationLogger | None = None
        self.sinks: list[str] = []
        self.rejected = 0
        self.mismatched = 0
        self._expected: dict[str, Any] = {}  # relative key → message type (None: unknown key)
        self._asked: dict[tuple[str, int], float] = {}  # (device, info version) → asked at
        self._layout_sent = -1
        self._warned: collections.Counter[str] = collections.Counter()

    # -- lifecycle ------------------------------------------------------------

    async def start(self) -> None:
        s = self.settings
        if not s.has_sink:
            raise ConfigError(
                "service.monitor: no sink; set save (.rrd path), serve_port, connect (viewer URL) "
                "or spawn"
            )
        station = self.keys.station
        rec = rr.RecordingStream(s.application_id, recording_id=uuid.uuid4())
        self.recording = rec
        self.logger = StationLogger(rec, station, raw_layout=s.raw_layout)
        sinks: list[Any] = []
        if s.save:
            path = Path(expand(s.save, station))
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(path))
            self.sinks.append(f"file {path}")
        if s.serve_port:
            if not _port_free(s.serve_bind, s.serve_port):
                raise RuntimeError(f"monitor: cannot serve on {s.serve_bind}:{s.serve_port}: "
                                   "port in use")
            server = rr.GrpcServerSink(
                bind_ip=s.serve_bind, port=s.serve_port, server_memory_limit=s.serve_memory_limit
            )
            sinks.append(server)
            self.sinks.append(f"serving {server.uri}")
        urls: list[str] = []
        if s.spawn:
            # blocks until the viewer listens (or gives up): keep the loop free meanwhile
            try:
                await asyncio.to_thread(
                    rr.spawn, port=s.spawn_port, connect=False, hide_welcome_screen=True
                )
            except Exception as exc:  # no display, no `rerun` executable, …
                log.error("monitor: could not spawn a rerun viewer: %s", exc)
            urls.append(f"rerun+http://127.0.0.1:{s.spawn_port}/proxy")
        if s.connect:
            urls.append(viewer_url(s.connect))
        for url in dict.fromkeys(urls):
            # a GrpcSink to a port nobody listens on blocks set_sinks and shutdown 5 s each
            if await reachable(url):
                sinks.append(rr.GrpcSink(url))
                self.sinks.append(f"viewer {url}")
            else:
                log.error("monitor: no rerun viewer at %s (start it first, e.g. "
                          "`rerun --port %d --bind 127.0.0.1`); not sending to it",
                          url, viewer_address(url)[1])
        if not sinks:
            raise RuntimeError("monitor: no rerun sink could be opened (see errors above)")
        blueprint = station_blueprint(station, [], raw_layout=s.raw_layout, window_s=s.window_s)
        await asyncio.to_thread(rec.set_sinks, *sinks, default_blueprint=blueprint)
        rec.send_recording_name(f"{self.keys.prefix}/{station}")
        log.info("monitor: %s", "; ".join(self.sinks))

    async def stop(self) -> None:
        rec = self.recording
        if rec is None:
            return
        loop = asyncio.get_running_loop()
        done = asyncio.Event()

        def close() -> None:
            try:
                try:
                    rec.flush(timeout_sec=0.5)
                except RuntimeError as exc:  # a viewer that does not take the data
                    log.warning("monitor: flush: %s", exc)
                if _finalize_files is not None:
                    _finalize_files(recording=rec.to_native())  # the .rrd is complete now
                rec.disconnect()
            except Exception:
                log.exception("monitor: closing the recording failed")
            finally:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(done.set)

        threading.Thread(target=close, name="monitor-close", daemon=True).start()
        try:
            await asyncio.wait_for(done.wait(), STOP_BUDGET_S)
        except TimeoutError:
            # a viewer that accepted the connection and went silent: rerun's exit handler
            # would wait for it forever. The data are in the file (its footer may be
            # missing: finalising can wait on the viewer too), so skip that wait.
            rr.unregister_shutdown()
            log.warning("monitor: rerun viewer did not answer within %.1f s; "
                        "its pending data is dropped", STOP_BUDGET_S)
        if self.logger is not None:
            log.info("monitor: logged %d messages (%s), ignored %d, rejected %d",
                     self.logger.logged, dict(self.logger.counts),
                     sum(self.logger.ignored.values()), self.rejected + self.mismatched)

    # -- input ----------------------------------------------------------------

    async def on_everything_batch(self, samples: list[RawSample]) -> None:
        logger = self.logger
        if logger is None:
            return
        root = self.keys.root + "/"
        started = time.monotonic_ns()
        chunks: dict[str, list[m.SampleChunk]] = {}  # logged together: one column per batch
        for sample in samples:
            rel = sample.key[len(root):] if sample.key.startswith(root) else sample.key
            msg = self._decode(sample.key, rel, sample.payload)
            if msg is None:
                continue
            try:
                if isinstance(msg, m.SampleChunk):
                    await self._ensure_info(rel, msg)
                    chunks.setdefault(rel, []).append(msg)
                else:
                    logger.log(rel, msg)
            except Exception as exc:  # one message rerun cannot take costs only itself
                self._count_rejected(sample.key, f"not drawable: {type(exc).__name__}: {exc}")
            if time.monotonic_ns() - started > _SLICE_NS:
                self._log_chunks(logger, chunks)
                await asyncio.sleep(0)  # let queries and the bridge run during a long batch
                started = time.monotonic_ns()
        self._log_chunks(logger, chunks)
        if logger.layout_version != self._layout_sent:
            self._send_blueprint()

    def _log_chunks(self, logger: StationLogger, chunks: dict[str, list[m.SampleChunk]]) -> None:
        for rel, run in chunks.items():
            try:
                logger.log_chunks(rel, run)
            except Exception as exc:  # a batch rerun cannot take costs only itself
                key = f"{self.keys.root}/{rel}"
                self._count_rejected(key, f"not drawable: {type(exc).__name__}: {exc}")
        chunks.clear()

    def _decode(self, key: str, rel: str, payload: bytes) -> Any:
        if rel not in self._expected:
            try:
                self._expected[rel] = lookup(rel).message
            except ValueError:
                self._expected[rel] = None  # not in the key table: any message is drawn
        try:
            msg = m.decode(payload)
        except m.MessageRejected as exc:
            self.rejected += 1
            self._count_rejected(key, str(exc))
            return None
        expected = self._expected[rel]
        if expected is not None and not isinstance(msg, expected):
            self.mismatched += 1
            self._count_rejected(key, f"{type(msg).__name__} on a key of {m._type_name(expected)}")
            return None
        return msg

    def _count_rejected(self, key: str, text: str) -> None:
        # the subscription counts messages per key; rejections are ours to count (raw input)
        self.bus.count_rejected(key, f"monitor: {text}")

    async def _ensure_info(self, rel: str, chunk: m.SampleChunk) -> None:
        """Ask ``info/<device>`` for channel names: once per stream version, again every
        :data:`INFO_RETRY_S` while nobody has answered (a publisher may start serving late)."""
        assert self.logger is not None
        device = rel.split("/", 1)[1] if rel.startswith("raw/") else chunk.device
        info = self.logger.stream_info(device)
        if info is not None and info.version == chunk.info_version:
            return
        now = time.monotonic()
        asked = self._asked.get((device, chunk.info_version))
        if asked is not None and (info is not None or now - asked < INFO_RETRY_S):
            return
        self._asked[(device, chunk.info_version)] = now
        try:
            replies = await self.bus.query(self.keys.info(device), m.StreamInfo, timeout=1.0)
        except (TimeoutError, ValueError) as exc:
            log.warning("monitor: info/%s: %s", device, exc)
            return
        for reply in replies:
            if reply.message is not None:
                self.logger.set_stream_info(device, reply.message)
                return
            log.warning("monitor: info/%s: %s", device, reply.error)
        if not replies and asked is None:
            log.info("monitor: nobody serves info/%s yet; channels named ch0… until it does",
                     device)

    def _send_blueprint(self) -> None:
        assert self.logger is not None and self.recording is not None
        self._layout_sent = self.logger.layout_version
        bp = station_blueprint(
            self.keys.station,
            self.logger.devices,
            channels=self.logger.channels,
            raw_layout=self.settings.raw_layout,
            window_s=self.settings.window_s,
        )
        self.recording.send_blueprint(bp, make_active=True, make_default=True)

    # -- control --------------------------------------------------------------

    def control_get(self) -> dict[str, str]:
        """Figures and sinks (read-only): ``logged``, ``ignored``, ``rejected``, ``sinks``."""
        lg = self.logger
        return {
            "logged": str(lg.logged if lg else 0),
            "ignored": str(sum(lg.ignored.values()) if lg else 0),
            "rejected": str(self.rejected + self.mismatched),
            "devices": ",".join(lg.devices) if lg else "",
            "sinks": "; ".join(self.sinks),
        }
