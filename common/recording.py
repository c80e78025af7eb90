"""Reading recordings back, torn or not: the pure core of replay and analysis.

:func:`iter_records` reads a file front to back, chunk by chunk, with CRCs checked
(``docs/notes/mcap.md``: a seeking reader reads 0 messages of a torn file, a
sorting one too). It yields every message of every complete chunk in file order and
stops cleanly where the file is torn (a recorder killed mid-chunk), leaving what
happened in a :class:`ReadReport`. A chunk whose CRC fails in the middle of a file is
skipped and counted, and reading goes on. :func:`summary` gives per-key counts and
the time span; the recorder's ``repair`` copies what is salvageable into a finished
file. This is the one reader of recordings: the recorder's replay and repair, the
replay devices (:mod:`common.devices.replay`) and the offline datasets all read
through it.

Pure: mcap and the standard library; no zenoh, no asyncio.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

__all__ = [
    "METADATA_NAME",
    "KeySummary",
    "ReadReport",
    "Record",
    "RecordingSummary",
    "iter_records",
    "read_records",
    "summary",
]


#: the name of the recorder's own metadata record (station, prefix, start time, host)
METADATA_NAME = "mimics.recording"


@dataclass(frozen=True, slots=True)
class Record:
    """One recorded message: its key, its payload bytes unchanged, and its times."""

    key: str
    payload: bytes
    log_time_ns: int  # when the recorder received it
    publish_time_ns: int  # the message's own t_ns (log time if unreadable)
    sequence: int  # the message's seq (0 if unreadable)


@dataclass(slots=True)
class ReadReport:
    """How reading a file went; filled in while :func:`iter_records` runs."""

    path: str
    records: int = 0  # complete messages recovered
    complete: bool = False  # the footer was reached: the file was finished properly
    error: str = ""  # why reading stopped early, or what was skipped ("" = nothing)
    skipped_chunks: int = 0  # chunks in the middle of the file that failed their CRC
    file_bytes: int = 0
    good_bytes: int = 0  # bytes up to the end of the last complete record
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def torn(self) -> bool:
        """The file ends without its summary (its writer died, or it was truncated)."""
        return not self.complete

    @property
    def lost_bytes(self) -> int:
        """Bytes past the last complete record (the torn tail)."""
        return self.file_bytes - self.good_bytes

    def describe(self) -> str:
        if self.complete and not self.skipped_chunks:
            return f"{self.path}: {self.records} records, complete"
        state = "complete" if self.complete else f"torn, {self.lost_bytes} B unreadable at the end"
        skipped = f", {self.skipped_chunks} corrupt chunks skipped" if self.skipped_chunks else ""
        why = f" ({self.error})" if self.error else ""
        return f"{self.path}: {self.records} records recovered, {state}{skipped}{why}"


def _why(exc: BaseException) -> str:
    if isinstance(exc, struct.error | EOFError) or not str(exc):
        return "unexpected end of file"
    return f"{type(exc).__name__}: {exc}"


def _iter_mcap(path: str | Path, report: ReadReport) -> Iterator[Any]:
    """Schema, Channel, Message and Metadata records in file order, salvaging."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        report.file_bytes = size
        # A record cannot be longer than the file: a torn length field cannot make us
        # try to allocate gigabytes.
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=size)
        channels: dict[int, Channel] = {}
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except OSError:
                raise  # the disk, not the file: let the caller know
            except (McapError, ValueError, struct.error, EOFError) as exc:
                report.error = _why(exc)  # the torn tail
                return
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:  # CRC, zstd or lz4 error: this chunk only
                    report.skipped_chunks += 1
                    report.error = f"skipped a chunk at byte {report.good_bytes}: {_why(exc)}"
                    report.good_bytes = f.tell()
                    continue
            else:
                inner = [record]
            for r in inner:
                if isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message) and r.channel_id not in channels:
                    report.error = f"message on unknown channel {r.channel_id}"
                    return
                elif isinstance(r, Metadata):
                    report.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, Footer):
                    report.complete = True
                if isinstance(r, Message | Channel | Schema | Metadata):
                    yield r, channels
            report.good_bytes = f.tell()


def iter_records(path: str | Path, *, report: ReadReport | None = None) -> Iterator[Record]:
    """Every complete record of a recording, in file order; stops cleanly at a torn tail.

    Pass a :class:`ReadReport` to learn how many records were recovered and why
    reading stopped (it is complete once the iterator is exhausted).
    """
    report = report if report is not None else ReadReport(str(path))
    for r, channels in _iter_mcap(path, report):
        if isinstance(r, Message):
            report.records += 1
            yield Record(
                key=channels[r.channel_id].topic,
                payload=bytes(r.data),
                log_time_ns=r.log_time,
                publish_time_ns=r.publish_time,
                sequence=r.sequence,
            )


def read_records(path: str | Path) -> tuple[list[Record], ReadReport]:
    """All salvageable records of a file and the report (convenience for small files)."""
    report = ReadReport(str(path))
    return list(iter_records(path, report=report)), report


@dataclass(frozen=True, slots=True)
class KeySummary:
    key: str
    messages: int
    schema: str  # schema name, "" for keys recorded without one
    message_encoding: str


@dataclass(frozen=True, slots=True)
class RecordingSummary:
    """Per-key counts and the time span (log times, ns) of a recording."""

    path: str
    messages: int
    start_ns: int  # 0 when empty
    end_ns: int
    keys: dict[str, KeySummary]
    complete: bool  # finished properly (the summary section was read)
    metadata: dict[str, dict[str, str]]
    report: ReadReport | None = None  # set when the file had to be scanned

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.messages else 0.0

    @property
    def recording_info(self) -> dict[str, str]:
        """The recorder's own metadata (station, prefix, start time, host, version)."""
        return self.metadata.get(METADATA_NAME, {})


def summary(path: str | Path) -> RecordingSummary:
    """Counts per key and time span: from the index of a finished file, else by scanning."""
    fast = _summary_from_index(path)
    if fast is not None:
        return fast
    report = ReadReport(str(path))
    counts: dict[str, int] = {}
    info: dict[str, tuple[str, str]] = {}
    schemas: dict[int, str] = {}
    start = end = 0
    n = 0
    for r, channels in _iter_mcap(path, report):
        if isinstance(r, Schema):
            schemas[r.id] = r.name
        elif isinstance(r, Channel):
            info[r.topic] = (schemas.get(r.schema_id, ""), r.message_encoding)
            counts.setdefault(r.topic, 0)
        elif isinstance(r, Message):
            key = channels[r.channel_id].topic
            counts[key] += 1
            start = r.log_time if n == 0 else min(start, r.log_time)
            end = max(end, r.log_time)
            n += 1
    report.records = n
    keys = {k: KeySummary(k, c, *info[k]) for k, c in counts.items()}
    return RecordingSummary(
        str(path), n, start, end, keys, report.complete, dict(report.metadata), report
    )


def _summary_from_index(path: str | Path) -> RecordingSummary | None:
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            s = reader.get_summary()
            if s is None or s.statistics is None:
                return None
            meta = {md.name: dict(md.metadata) for md in reader.iter_metadata()}
    except (McapError, ValueError, struct.error, EOFError):
        return None
    st = s.statistics
    keys: dict[str, KeySummary] = {}
    for cid, ch in s.channels.items():
        schema = s.schemas.get(ch.schema_id)
        before = keys[ch.topic].messages if ch.topic in keys else 0  # a topic on 2 channels
        keys[ch.topic] = KeySummary(
            ch.topic,
            before + st.channel_message_counts.get(cid, 0),
            schema.name if schema is not None else "",
            ch.message_encoding,
        )
    n = st.message_count
    return RecordingSummary(
        str(path),
        n,
        st.message_start_time if n else 0,
        st.message_end_time if n else 0,
        keys,
        True,
        meta,
    )
