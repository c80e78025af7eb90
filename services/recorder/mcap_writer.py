"""Recording bus traffic to MCAP, crash-safe: the pure core of the recorder.

One MCAP channel per key (topic = the full key), message encoding ``msgpack``, and
the JSON Schema of the key's message type (schema encoding ``jsonschema``) where the
key table knows it; keys it does not know get a channel without a schema (id 0).
Payload bytes are written unchanged, decodable or not. ``log_time`` is the receive
time, ``publish_time`` the message's own ``t_ns`` and ``sequence`` its ``seq``
where the payload's header can be read (``log_time`` and 0 otherwise).

Crash safety (``docs/notes/mcap.md``): a recorder killed with SIGKILL loses
only its unfinished chunk, so chunks are small (``chunk_size``, uncompressed bytes)
*and* time-bounded: a chunk is closed and written to the OS no later than
``flush_interval_s`` after its first message arrived (checked on every write and
by :meth:`McapRecorder.maybe_flush`, which the service calls periodically when
traffic stops). The file is unbuffered at the Python level, so every closed chunk
reaches the OS with its ``write``; ``fsync=True`` also forces it to the disk (for
power loss, not needed for a killed process). :meth:`McapRecorder.finish` writes
the summary and the indexes, so that a seeking reader can read the file.

Pure: mcap, msgspec and the standard library; no zenoh, no asyncio.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from common import messages as m
from common.keys import message_type_for
from common.recording import METADATA_NAME

__all__ = [
    "COMPRESSIONS",
    "DEFAULT_COMPRESSION",
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "Compression",
    "McapRecorder",
    "RecorderFigures",
    "available_compressions",
    "schema_for_key",
]

Compression = Literal["none", "lz4", "zstd"]
COMPRESSIONS: tuple[str, ...] = ("none", "lz4", "zstd")
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
PROFILE = ""  # no well-known profile fits msgpack arrays

_U32 = 0xFFFF_FFFF
_U64 = 0xFFFF_FFFF_FFFF_FFFF
# opcode 1 + length 8 + channel 2 + sequence 4 + log_time 8 + publish_time 8
_MESSAGE_RECORD_OVERHEAD = 31


def available_compressions() -> tuple[str, ...]:
    """The compressions the installed mcap can write (zstd and lz4 need their packages)."""
    out = ["none"]
    if importlib.util.find_spec("lz4") is not None:
        out.append("lz4")
    if importlib.util.find_spec("zstandard") is not None:
        out.append("zstd")
    return tuple(out)


#: zstd when ``zstandard`` is installed (mcap 1.6 depends on it), else none.
DEFAULT_COMPRESSION: Compression = "zstd" if "zstd" in available_compressions() else "none"

_MCAP_COMPRESSION = {
    "none": CompressionType.NONE,
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
}


def schema_for_key(key: str) -> tuple[str, bytes] | None:
    """``(name, JSON Schema bytes)`` of the message type a full key carries, or None.

    None for keys the key table does not know and for keys that carry no message
    (liveliness tokens).
    """
    tp = message_type_for(key)
    if tp is None:
        return None
    args = getattr(tp, "__args__", None)
    if args:  # a union, e.g. GameEvent
        name = "|".join(a.__name__ for a in args)
        schema = m.json_schema(tuple(args))
    else:
        name = tp.__name__
        schema = m.schema_of(tp)
    return name, json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()


class _Sink:
    """An unbuffered file for the mcap Writer: every ``write`` goes to the OS in full.

    The Writer writes whole records (a closed chunk is one call), so nothing waits
    in a Python buffer; partial writes are retried; ``tell`` is tracked, not asked.
    """

    def __init__(self, raw: io.FileIO, fsync: bool) -> None:
        self._raw = raw
        self._fsync = fsync
        self.position = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        total = len(view)
        while view:
            n = self._raw.write(view)
            if n is None or n <= 0:  # pragma: no cover - non-blocking files only
                raise OSError(f"could not write to {self._raw.name!r}")
            view = view[n:]
        self.position += total
        return total

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        if self._fsync:
            os.fsync(self._raw.fileno())

    def close(self) -> None:
        self._raw.close()


@dataclass(slots=True)
class RecorderFigures:
    """What a recorder has done so far."""

    messages: int = 0
    payload_bytes: int = 0
    file_bytes: int = 0
    chunks_flushed: int = 0  # flushes that wrote a chunk (size- or time-bound, or finish)
    keys: int = 0
    unreadable_headers: int = 0  # payloads whose seq/t_ns could not be read (kept anyway)


class McapRecorder:
    """Writes ``(key, payload, receive time)`` records to one MCAP file.

    Parameters
    ----------
    output : str | Path | binary file
        A path (created, or refused if it exists unless ``overwrite``) or an open
        binary stream (then ``fsync`` is ignored and the stream is not closed).
    chunk_size : int
        Uncompressed bytes after which a chunk is closed.
    flush_interval_s : float | None
        Longest time a message may wait in an unfinished chunk; None: no time bound.
    compression : "none" | "lz4" | "zstd"
    fsync : bool
        fsync the file at each flush (power-loss safety; costs milliseconds).
    metadata : mapping of str to str
        Written as the ``mimics.recording`` metadata record at the start.
    clock : callable returning seconds
        Monotonic clock for the time bound (injectable for tests).
    """

    def __init__(
        self,
        output: str | Path | IO[bytes],
        *,
        chunk_size: int = 64 * 1024,
        flush_interval_s: float | None = 0.5,
        compression: str = DEFAULT_COMPRESSION,
        fsync: bool = False,
        overwrite: bool = False,
        metadata: Mapping[str, str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}, not {compression!r}")
        if compression not in available_compressions():
            raise ValueError(
                f"compression {compression!r} needs a package that is not installed "
                f"(available: {', '.join(available_compressions())})"
            )
        if chunk_size < 1:
            raise ValueError("chunk_size must be positive")
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise ValueError("flush_interval_s must be a positive number of seconds, or None")
        self.compression = compression
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._sink: _Sink | None = None
        if isinstance(output, str | Path):
            self.path: str = str(output)
            mode = "wb" if overwrite else "xb"  # never overwrite a recording by accident
            self._sink = _Sink(io.FileIO(self.path, mode), fsync)
            stream: Any = self._sink
        else:
            self.path = getattr(output, "name", "<stream>")
            stream = output
        self._stream = stream
        # Chunks are closed here, not by the Writer (its size limit is set out of reach),
        # so that the time bound always knows whether a chunk is open.
        self._writer = Writer(
            stream,
            chunk_size=_U64,
            compression=_MCAP_COMPRESSION[compression],
            use_chunking=True,
        )
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._chunk_started: float | None = None  # clock time of the unfinished chunk's 1st msg
        self._chunk_bytes = 0
        self._chunk_limit = chunk_size
        self._finished = False
        self.figures = RecorderFigures()
        self._writer.start(profile=PROFILE, library=f"mimics-recorder ({LIBRARY_IDENTIFIER})")
        if metadata:
            self._writer.add_metadata(METADATA_NAME, {str(k): str(v) for k, v in metadata.items()})
        self._update_file_bytes()

    # -- writing --------------------------------------------------------------

    def channel(self, key: str) -> int:
        """The channel id of a key (registered with its schema on first use)."""
        cid = self._channels.get(key)
        if cid is not None:
            return cid
        found = schema_for_key(key)
        schema_id = 0
        if found is not None:
            name, data = found
            schema_id = self._schemas.get(name, 0)
            if not schema_id:
                schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, data)
                self._schemas[name] = schema_id
        cid = self._writer.register_channel(key, MESSAGE_ENCODING, schema_id)
        self._channels[key] = cid
        self.figures.keys = len(self._channels)
        return cid

    def write(
        self,
        key: str,
        payload: bytes,
        log_time_ns: int,
        *,
        publish_time_ns: int | None = None,
        sequence: int | None = None,
    ) -> None:
        """Add one record; ``publish_time_ns``/``sequence`` default to the payload's header.

        Raises ``OSError`` when the file cannot be written (the caller must not
        carry on silently) and ``RuntimeError`` after :meth:`finish`.
        """
        if self._finished:
            raise RuntimeError(f"{self.path}: recording already finished")
        if publish_time_ns is None or sequence is None:
            header = m.peek_header(payload)
            if header is None:
                self.figures.unreadable_headers += 1
                seq, t_ns = 0, log_time_ns
            else:
                _, seq, t_ns = header
                if not 0 < t_ns <= _U64:
                    t_ns = log_time_ns
            if publish_time_ns is None:
                publish_time_ns = t_ns
            if sequence is None:
                sequence = seq
        cid = self.channel(key)
        now = self._clock()
        if self._chunk_started is None:
            self._chunk_started = now
        self._writer.add_message(
            cid,
            log_time=log_time_ns,
            data=payload,
            publish_time=publish_time_ns,
            sequence=sequence & _U32 if sequence >= 0 else 0,
        )
        self.figures.messages += 1
        self.figures.payload_bytes += len(payload)
        self._chunk_bytes += len(payload) + _MESSAGE_RECORD_OVERHEAD
        if self._chunk_bytes >= self._chunk_limit or self._due(now):
            self.flush()

    def _due(self, now: float) -> bool:
        return (
            self.flush_interval_s is not None
            and self._chunk_started is not None
            and now - self._chunk_started >= self.flush_interval_s
        )

    def maybe_flush(self) -> bool:
        """Close the unfinished chunk if it is older than the flush interval; True if done."""
        if self._finished or not self._due(self._clock()):
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the unfinished chunk now and hand it to the OS (and the disk with fsync)."""
        if self._finished:
            return
        had_chunk = self._chunk_started is not None
        self._writer.flush()  # finalises the chunk, writes it, flushes the stream
        self._chunk_started = None
        self._chunk_bytes = 0
        if had_chunk:
            self.figures.chunks_flushed += 1
        self._update_file_bytes()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (e.g. the counts of what was not recorded), before finish."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def finish(self) -> None:
        """Write the last chunk, the summary and the indexes; close the file (idempotent)."""
        if self._finished:
            return
        self._finished = True
        had_chunk = self._chunk_started is not None
        try:
            self._writer.finish()
            if had_chunk:
                self.figures.chunks_flushed += 1
            self._update_file_bytes()
            if self._sink is not None:
                self._sink.flush()
        finally:
            if self._sink is not None:
                self._sink.close()

    def abort(self) -> None:
        """Close the file without a summary (after a write error); it stays salvageable."""
        if self._finished:
            return
        self._finished = True
        if self._sink is not None:
            self._sink.close()

    @property
    def finished(self) -> bool:
        return self._finished

    def _update_file_bytes(self) -> None:
        tell = getattr(self._stream, "tell", None)
        if tell is not None:
            with contextlib.suppress(OSError, ValueError):  # an unseekable stream
                self.figures.file_bytes = int(tell())

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()
