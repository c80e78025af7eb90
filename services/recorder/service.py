"""The recorder's shell: every sample under the key expression into one MCAP file.

It owns no algorithm: samples come from one raw subscription (payload bytes
unchanged, FIFO, nothing dropped locally) and go to :class:`McapRecorder`; a
periodic task closes the chunk when traffic stops, so that a killed recorder loses
at most its last ``flush_interval_s`` (plus one tick). A write failure is never
carried on from: it is logged as critical and the service exits with code 1,
leaving a file that :func:`services.recorder.repair.repair` can salvage.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import os
import socket
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Literal

import msgspec

from common.bus import Bus, RawSample
from common.config import ConfigError, StationConfig
from common.service import Input, Service
from services.recorder.admission import Admission
from services.recorder.mcap_writer import DEFAULT_COMPRESSION, McapRecorder

REJECTED_NAME = "mimics.rejected"  # metadata: payloads not recorded, counted per key

log = logging.getLogger("mimics.recorder")

__all__ = ["Recorder", "RecorderSettings", "RecordingFailed", "expand_path"]


class RecorderSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.recorder]``.

    ``path`` may hold ``{station}`` and ``{time}`` (local time, ``YYYYmmdd-HHMMSS``);
    nothing else in it is expanded, and an existing file is refused unless
    ``overwrite``. ``keys`` is a zenoh key expression; ``{prefix}`` and ``{station}``
    are filled in (default: the whole prefix, every station).
    """

    path: str = "recordings/{station}-{time}.mcap"
    keys: str = "{prefix}/**"
    chunk_kib: int = 64
    flush_interval_s: float = 0.5
    compression: Literal["none", "lz4", "zstd"] = DEFAULT_COMPRESSION
    fsync: bool = False
    overwrite: bool = False
    # store only payloads that decode as their key's message (admission.py); the others
    # are counted per key, in `status` and the file's mimics.rejected metadata
    validate: bool = True

    def __post_init__(self) -> None:
        if not self.path:
            raise ValueError("path must not be empty")
        if not self.keys:
            raise ValueError("keys must not be empty")
        if self.chunk_kib < 1:
            raise ValueError("chunk_kib must be at least 1")
        if not 0 < self.flush_interval_s <= 60:
            raise ValueError("flush_interval_s must be in (0, 60] seconds")


class RecordingFailed(RuntimeError):
    """The file could not be written: the recorder stops rather than lose data quietly."""


def expand_path(pattern: str, station: str, now: dt.datetime | None = None) -> str:
    """``{station}`` and ``{time}`` filled in; every other character kept as it is."""
    now = now or dt.datetime.now()
    return pattern.replace("{station}", station).replace("{time}", now.strftime("%Y%m%d-%H%M%S"))


def _mimics_version() -> str:
    try:
        return version("mimics")
    except PackageNotFoundError:
        return "unknown"


def _size(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


class Recorder(Service):
    """Records every message under a key expression to an MCAP file, crash-safe."""

    name = "recorder"
    Settings = RecorderSettings
    everything = Input("{keys}", None, raw=True, absolute=True, delivery="fifo")

    settings: RecorderSettings

    def __init__(self, settings: RecorderSettings, config: StationConfig, bus: Bus) -> None:
        super().__init__(settings, config, bus)
        self.path = ""
        self.core: McapRecorder | None = None
        self.error = ""  # the write failure, if any
        self.unwritten = 0  # samples received after a failure
        self._failed = asyncio.Event()
        self.admission: Admission | None = Admission() if settings.validate else None

    def full_key(self, relative: str, *, absolute: bool = False) -> str:
        # settings.keys may itself hold {prefix}/{station}: fill them in too
        key = super().full_key(relative, absolute=absolute)
        return key.replace("{prefix}", self.keys.prefix).replace("{station}", self.keys.station)

    async def start(self) -> None:
        s = self.settings
        started_ns = time.time_ns()
        started = dt.datetime.fromtimestamp(started_ns / 1e9).astimezone()
        self.path = expand_path(s.path, self.keys.station, started)
        if Path(self.path).exists() and not s.overwrite:
            raise ConfigError(
                f"service.recorder.path: {self.path} exists; choose another name "
                "or set service.recorder.overwrite=true"
            )
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        keys = self.full_key(self.inputs["everything"].key, absolute=True)
        self.core = McapRecorder(
            self.path,
            chunk_size=s.chunk_kib * 1024,
            flush_interval_s=s.flush_interval_s,
            compression=s.compression,
            fsync=s.fsync,
            overwrite=s.overwrite,
            metadata={
                "station": self.keys.station,
                "prefix": self.keys.prefix,
                "keys": keys,
                "start_time": started.isoformat(timespec="milliseconds"),
                "start_time_ns": str(started_ns),
                "host": socket.gethostname(),
                "pid": str(os.getpid()),
                "mimics_version": _mimics_version(),
                "zenoh_id": self.bus.zid,
                "compression": s.compression,
            },
        )
        log.info(
            "recorder: %s -> %s (%s, chunks of %d KiB, flushed every %.2f s)",
            keys,
            self.path,
            s.compression,
            s.chunk_kib,
            s.flush_interval_s,
        )

    # -- data ---------------------------------------------------------------

    def _write(self, samples: list[RawSample]) -> None:
        core = self.core
        if core is None or self.error:
            self.unwritten += len(samples)
            return
        admit = self.admission
        for i, s in enumerate(samples):
            if admit is not None and (why := admit.reason(s.key, s.payload)):
                self.bus.count_rejected(s.key, f"not recorded: {why}")
                continue
            try:
                core.write(s.key, s.payload, s.recv_ns)
            except Exception as exc:
                self.unwritten += len(samples) - i
                self._fail(exc)
                return

    async def on_everything_batch(self, samples: list[RawSample]) -> None:
        self._write(samples)

    def _fail(self, exc: BaseException) -> None:
        self.error = f"{type(exc).__name__}: {exc}"
        log.critical(
            "recorder: CANNOT WRITE %s: %s; stopping (what was flushed before "
            "is salvageable with repair)",
            self.path,
            self.error,
        )
        if self.core is not None:
            with contextlib.suppress(Exception):
                self.core.abort()
        self._failed.set()

    async def run(self) -> None:
        """Enforce the flush interval when traffic stops; raise when writing failed."""
        tick = self.settings.flush_interval_s / 4
        while not self._failed.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._failed.wait(), tick)
            if self.core is not None and not self._failed.is_set():
                try:
                    self.core.maybe_flush()
                except Exception as exc:
                    self._fail(exc)
        raise RecordingFailed(f"{self.path}: {self.error}")

    async def stop(self) -> None:
        """Write what already arrived, then the summary and the indexes."""
        core = self.core
        if core is None:
            return
        sub = self._subscriptions.get("everything")
        if sub is not None:
            self._write(sub.take_pending())
        if self.error:
            log.error(
                "recorder: %s is incomplete: %s (%d samples not written)",
                self.path,
                self.error,
                self.unwritten,
            )
            raise RecordingFailed(f"{self.path}: {self.error}")
        try:
            if self.admission is not None and self.admission.rejected:
                core.add_metadata(REJECTED_NAME, self.admission.counts())
                log.warning(
                    "recorder: %d payloads not recorded (not their key's message): %s",
                    sum(self.admission.rejected.values()),
                    self.admission.counts(),
                )
            core.finish()
        except Exception as exc:
            self._fail(exc)
            raise RecordingFailed(f"{self.path}: {self.error}") from exc
        f = core.figures
        log.info(
            "recorder: %s finished: %d messages on %d keys, %s of payload, %s on disk",
            self.path,
            f.messages,
            f.keys,
            _size(f.payload_bytes),
            _size(f.file_bytes),
        )

    def control_get(self) -> dict[str, str]:
        f = self.core.figures if self.core is not None else None
        return {
            "path": self.path,
            "messages": str(f.messages if f else 0),
            "bytes": str(f.payload_bytes if f else 0),
            "file_bytes": str(f.file_bytes if f else 0),
            "keys": str(f.keys if f else 0),
            "chunks": str(f.chunks_flushed if f else 0),
            "compression": self.settings.compression,
            "flush_interval_s": str(self.settings.flush_interval_s),
            "error": self.error,
            "unwritten": str(self.unwritten),
            "not_recorded": str(sum(self.admission.rejected.values()) if self.admission else 0),
        }
