"""``mimics inspect --repair``: a torn recording copied into a finished file."""

from __future__ import annotations

from pathlib import Path

from mcap.records import Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from common.recording import ReadReport, _iter_mcap
from services.recorder.mcap_writer import DEFAULT_COMPRESSION

__all__ = ["repair"]


def repair(
    src: str | Path,
    dst: str | Path,
    *,
    compression: str = DEFAULT_COMPRESSION,
    chunk_size: int = 1024 * 1024,
) -> ReadReport:
    """Copy what is salvageable of ``src`` into a finished file ``dst`` (must not exist).

    Schemas, channels, metadata and messages are copied as they are (times, sequence
    and payload bytes unchanged); the result reads fully with a seeking reader.
    """
    report = ReadReport(str(src))
    comp = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}[
        compression
    ]
    with open(dst, "xb") as out:
        writer = Writer(out, chunk_size=chunk_size, compression=comp, index_types=IndexType.ALL)
        writer.start(library="mimics-recorder repair")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        schemas: dict[int, Schema] = {}
        for r, channels in _iter_mcap(src, report):
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Metadata):
                writer.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Message):
                cid = channel_ids.get(r.channel_id)
                if cid is None:
                    ch = channels[r.channel_id]
                    sid = 0
                    if ch.schema_id:
                        sid = schema_ids.get(ch.schema_id, 0)
                        if not sid:
                            s = schemas[ch.schema_id]
                            sid = writer.register_schema(s.name, s.encoding, s.data)
                            schema_ids[ch.schema_id] = sid
                    cid = writer.register_channel(
                        ch.topic, ch.message_encoding, sid, dict(ch.metadata)
                    )
                    channel_ids[r.channel_id] = cid
                writer.add_message(
                    cid,
                    log_time=r.log_time,
                    data=r.data,
                    publish_time=r.publish_time,
                    sequence=r.sequence,
                )
                report.records += 1
        writer.finish()
    return report
