"""The recorder's cores: MCAP written crash-safe, read back even when torn, repaired."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from common import messages as m
from common.config import ConfigError, load
from common.recording import METADATA_NAME, ReadReport, iter_records, read_records, summary
from services.recorder.mcap_writer import McapRecorder, available_compressions, schema_for_key
from services.recorder.repair import repair
from services.recorder.replay import congestion_for, remap_key
from services.recorder.service import RecorderSettings, expand_path

P = "mimics/s1"
T0 = 1_700_000_000_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def chunk(i: int, n: int = 16) -> bytes:
    """A ~600 B SampleChunk payload (16 samples x 16 int16 channels) with seq i."""
    data = np.full((n, 16), i % 30000, dtype="<i2")
    msg = m.SampleChunk(
        seq=i,
        t_ns=T0 + i * 1_000_000 - 5_000,
        device="physio",
        t0_ns=T0 + i * 1_000_000,
        rate=1000.0,
        first_sample=i * n,
        data=m.NDArray.from_numpy(data),
    )
    return m.encode(msg)


def mixed(n: int) -> list[tuple[str, bytes, int]]:
    """(key, payload, log_time) on a stream, an event union, an unknown key, junk bytes."""
    out = []
    for i in range(n):
        t = T0 + i * 1_000_000
        out.append((f"{P}/raw/physio", chunk(i), t))
        if i % 10 == 0:
            ev = m.Spawn(seq=i // 10, t_ns=t - 7, ball=i, period=1, difficulty=3)
            out.append((f"{P}/game/events", m.encode(ev), t + 1))
        if i % 7 == 0:
            out.append((f"{P}/weird/thing", os.urandom(40) + b"\xc1", t + 2))
    return out


def write(path: Path, records: list[tuple[str, bytes, int]], **kw: object) -> McapRecorder:
    rec = McapRecorder(path, metadata={"station": "s1", "prefix": "mimics"}, **kw)  # type: ignore[arg-type]
    for key, payload, t in records:
        rec.write(key, payload, t)
    return rec


def test_round_trip_keeps_keys_payloads_times_and_order(tmp_path: Path) -> None:
    """Every record comes back in file order: key, payload bytes, log/publish time, seq."""
    f = tmp_path / "a.mcap"
    recs = mixed(300)
    write(f, recs).finish()
    got, report = read_records(f)
    assert report.complete and not report.error and report.records == len(recs)
    assert [(r.key, r.payload, r.log_time_ns) for r in got] == recs
    by_key = [r for r in got if r.key.endswith("raw/physio")]
    assert [r.sequence for r in by_key] == list(range(300))
    assert all(r.publish_time_ns == r.log_time_ns - 5_000 for r in by_key)
    assert report.metadata[METADATA_NAME] == {"station": "s1", "prefix": "mimics"}


def test_one_channel_per_key_with_json_schema_where_known(tmp_path: Path) -> None:
    """Known keys carry their JSON Schema (jsonschema); an unknown key has schema id 0."""
    f = tmp_path / "a.mcap"
    write(f, mixed(30)).finish()
    with open(f, "rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None
    channels = {c.topic: c for c in s.channels.values()}
    assert set(channels) == {f"{P}/raw/physio", f"{P}/game/events", f"{P}/weird/thing"}
    assert {c.message_encoding for c in channels.values()} == {"msgpack"}
    assert channels[f"{P}/weird/thing"].schema_id == 0
    raw = s.schemas[channels[f"{P}/raw/physio"].schema_id]
    assert raw.name == "SampleChunk" and raw.encoding == "jsonschema"
    assert "SampleChunk" in json.dumps(json.loads(raw.data))
    events = s.schemas[channels[f"{P}/game/events"].schema_id]
    assert set(events.name.split("|")) >= {"Spawn", "Catch", "PeriodEnd"}
    assert set(json.loads(events.data)["$defs"]) >= {"Spawn", "Catch"}
    assert schema_for_key("mimics/s1/health/recorder") is None  # a token, no message


def test_undecodable_bytes_are_kept_byte_for_byte(tmp_path: Path) -> None:
    """Garbage, an empty payload and a truncated message are stored unchanged, seq 0."""
    f = tmp_path / "a.mcap"
    junk = [b"", b"\xff" * 3, os.urandom(1000), chunk(5)[:-9]]
    rec = McapRecorder(f)
    for i, p in enumerate(junk):
        rec.write(f"{P}/raw/physio", p, T0 + i)
    assert rec.figures.unreadable_headers >= 3
    rec.finish()
    got, _ = read_records(f)
    assert [r.payload for r in got] == junk
    assert [r.publish_time_ns for r in got[:3]] == [T0, T0 + 1, T0 + 2]  # fell back to log time
    assert [r.sequence for r in got[:3]] == [0, 0, 0]


@pytest.mark.parametrize("compression", available_compressions())
def test_every_available_compression_round_trips(tmp_path: Path, compression: str) -> None:
    """none, lz4 and zstd (when installed) read back identically."""
    f = tmp_path / f"{compression}.mcap"
    recs = mixed(200)
    write(f, recs, compression=compression, chunk_size=8 * 1024).finish()
    got, report = read_records(f)
    assert report.complete and [(r.key, r.payload, r.log_time_ns) for r in got] == recs


def test_zstd_is_available_and_the_default() -> None:
    """mcap 1.6 brings zstandard and lz4, so recordings are compressed by default."""
    assert {"none", "lz4", "zstd"} <= set(available_compressions())
    assert RecorderSettings().compression == "zstd"


def test_torn_file_gives_everything_before_the_torn_chunk(tmp_path: Path) -> None:
    """Truncated inside its last chunk, a file still yields every earlier record, in order."""
    f = tmp_path / "a.mcap"
    recs = [(f"{P}/raw/physio", chunk(i), T0 + i * 1_000_000) for i in range(400)]
    write(f, recs, compression="zstd", chunk_size=16 * 1024).finish()
    with open(f, "rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None and len(s.chunk_indexes) >= 5
    last = max(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
    os.truncate(f, last.chunk_start_offset + last.chunk_length // 2)
    with open(f, "rb") as fh, pytest.raises(Exception):  # noqa: B017 - what mcap itself does
        list(make_reader(fh).iter_messages())
    expected = [r for r in recs if r[2] < last.message_start_time]
    report = ReadReport(str(f))
    got = list(iter_records(f, report=report))
    assert [(r.key, r.payload, r.log_time_ns) for r in got] == expected
    assert report.records == len(expected) > 300
    assert report.torn and report.error and report.lost_bytes > 0
    assert "torn" in report.describe()


def test_corrupt_chunk_in_the_middle_is_skipped_not_fatal(tmp_path: Path) -> None:
    """A chunk failing its CRC is skipped and counted; the chunks after it are still read."""
    f = tmp_path / "a.mcap"
    recs = [(f"{P}/raw/physio", chunk(i), T0 + i) for i in range(300)]
    write(f, recs, compression="none", chunk_size=16 * 1024).finish()
    with open(f, "rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None
    second = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)[1]
    data = bytearray(f.read_bytes())
    data[second.chunk_start_offset + second.chunk_length - 100] ^= 0xFF  # inside its records
    f.write_bytes(bytes(data))
    got, report = read_records(f)
    assert report.skipped_chunks == 1 and report.complete
    lost = [r for r in recs if second.message_start_time <= r[2] <= second.message_end_time]
    assert [(r.key, r.payload, r.log_time_ns) for r in got] == [r for r in recs if r not in lost]


def test_repair_gives_a_file_the_seeking_reader_reads_fully(tmp_path: Path) -> None:
    """repair() copies what is salvageable, schemas and metadata included, into a whole file."""
    f, fixed = tmp_path / "torn.mcap", tmp_path / "fixed.mcap"
    rec = write(f, mixed(500), chunk_size=8 * 1024)  # never finished: the writer "died"
    salvaged, before = read_records(f)
    assert before.torn and 0 < len(salvaged) < len(mixed(500))
    rep = repair(f, fixed)
    assert rep.records == len(salvaged)
    with open(fixed, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        msgs = list(reader.iter_messages(log_time_order=False))
        meta = {md.name: dict(md.metadata) for md in reader.iter_metadata()}
        summ = reader.get_summary()
    assert [(c.topic, bytes(x.data), x.log_time, x.sequence) for _, c, x in msgs] == [
        (r.key, r.payload, r.log_time_ns, r.sequence) for r in salvaged
    ]
    assert summ is not None and summ.statistics is not None
    assert summ.statistics.message_count == len(salvaged)
    topics = {c.topic: c.schema_id for c in summ.channels.values()}
    assert topics[f"{P}/weird/thing"] == 0
    assert summ.schemas[topics[f"{P}/raw/physio"]].name == "SampleChunk"
    assert meta[METADATA_NAME]["station"] == "s1"
    rec.abort()


def test_a_chunk_is_flushed_within_the_flush_interval_without_finish(tmp_path: Path) -> None:
    """With a fake clock: nothing readable before the interval, everything after it."""
    f = tmp_path / "a.mcap"
    clock = FakeClock()
    rec = McapRecorder(f, chunk_size=1 << 20, flush_interval_s=0.5, clock=clock)
    for i in range(3):
        rec.write(f"{P}/raw/physio", chunk(i), T0 + i)
    assert read_records(f)[1].records == 0  # still in the open chunk
    clock.now += 0.4
    assert not rec.maybe_flush()
    assert read_records(f)[1].records == 0
    clock.now += 0.1
    assert rec.maybe_flush()  # what the service's periodic task calls
    got, report = read_records(f)
    assert [r.sequence for r in got] == [0, 1, 2] and report.torn
    # a write that finds its chunk older than the interval closes it by itself
    rec.write(f"{P}/raw/physio", chunk(3), T0 + 3)
    clock.now += 0.6
    rec.write(f"{P}/raw/physio", chunk(4), T0 + 4)
    assert [r.sequence for r in read_records(f)[0]] == [0, 1, 2, 3, 4]
    assert not rec.maybe_flush()  # nothing open: nothing to do
    rec.finish()
    assert read_records(f)[1].complete


def test_chunks_are_also_bounded_in_size(tmp_path: Path) -> None:
    """With the clock stopped, all but the last few KiB are readable before finish."""
    f = tmp_path / "a.mcap"
    rec = McapRecorder(f, chunk_size=4 * 1024, flush_interval_s=None, clock=FakeClock())
    for i in range(200):
        rec.write(f"{P}/raw/physio", chunk(i), T0 + i)
    got, _ = read_records(f)
    assert 200 - 4096 // 600 - 1 <= len(got) < 200
    assert rec.figures.chunks_flushed >= 25
    rec.finish()


def test_refuses_to_overwrite_a_recording(tmp_path: Path) -> None:
    """An existing file is never truncated unless overwrite=True."""
    f = tmp_path / "a.mcap"
    f.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        McapRecorder(f)
    assert f.read_bytes() == b"precious"
    McapRecorder(f, overwrite=True).finish()
    assert read_records(f)[1].complete


def test_summary_from_index_and_from_a_scan_agree(tmp_path: Path) -> None:
    """summary() gives per-key counts and the span, finished file or torn file alike."""
    f = tmp_path / "a.mcap"
    recs = mixed(100)
    rec = write(f, recs)
    rec.flush()
    torn = summary(f)
    rec.finish()
    whole = summary(f)
    for s in (torn, whole):
        assert s.messages == len(recs)
        assert {k: v.messages for k, v in s.keys.items()} == {
            f"{P}/raw/physio": 100,
            f"{P}/game/events": 10,
            f"{P}/weird/thing": 15,
        }
        assert (s.start_ns, s.end_ns) == (T0, T0 + 99_000_000)
        assert s.keys[f"{P}/raw/physio"].schema == "SampleChunk"
        assert s.recording_info["station"] == "s1"
    assert whole.complete and whole.report is None
    assert not torn.complete and torn.report is not None


def test_write_after_finish_raises() -> None:
    """A finished recorder refuses more records instead of losing them."""
    import io

    rec = McapRecorder(io.BytesIO())
    rec.finish()
    with pytest.raises(RuntimeError):
        rec.write(f"{P}/raw/physio", b"x", T0)


def test_path_patterns_expand_station_and_time_only() -> None:
    """{station} and {time} are filled in; a literal path, braces and all, is kept."""
    import datetime as dt

    now = dt.datetime(2025, 3, 4, 5, 6, 7)
    assert expand_path("rec/{station}-{time}.mcap", "bed3", now) == "rec/bed3-20250304-050607.mcap"
    assert expand_path("/data/out {x}.mcap", "bed3", now) == "/data/out {x}.mcap"


def test_recorder_settings_are_checked() -> None:
    """Unknown fields and bad values are config errors, naming the field."""
    good = load(None, ['service.recorder.path="x.mcap"', "service.recorder.fsync=true"])
    s = good.section("recorder", RecorderSettings)
    assert (s.path, s.fsync, s.keys) == ("x.mcap", True, "{prefix}/**")
    with pytest.raises(ConfigError, match=r"service\.recorder\.nosuch: unknown field"):
        load(None, ["service.recorder.nosuch=1"]).section("recorder", RecorderSettings)
    with pytest.raises(ConfigError, match="compression"):
        load(None, ['service.recorder.compression="gzip"']).section("recorder", RecorderSettings)
    with pytest.raises(ConfigError, match="flush_interval_s"):
        load(None, ["service.recorder.flush_interval_s=0"]).section("recorder", RecorderSettings)


def test_remap_and_congestion_per_key() -> None:
    """Remap moves one prefix only; streams replay with DROP, the rest and fast mode BLOCK."""
    r = ("mimics/s1", "mimics/s2")
    assert remap_key("mimics/s1/raw/physio", r) == "mimics/s2/raw/physio"
    assert remap_key("mimics/s10/raw/physio", r) == "mimics/s10/raw/physio"
    assert remap_key("mimics/s1/raw/physio", None) == "mimics/s1/raw/physio"
    assert congestion_for("lab/a/s1/raw/physio") == "drop"
    assert congestion_for("mimics/s1/sim/subject") == "drop"
    assert congestion_for("mimics/s1/game/events") == "block"
    assert congestion_for("mimics/s1/weird/thing") == "block"
    assert congestion_for("mimics/s1/raw/physio", fast=True) == "block"
