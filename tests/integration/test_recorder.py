"""The recorder over real zenoh: crash safety, clean finish, record → replay → record."""

from __future__ import annotations

import asyncio
import io
import logging
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from common import messages as m
from common.bus import Bus, Publisher
from common.config import StationConfig
from common.keys import Keys
from common.recording import METADATA_NAME, read_records
from common.service import run_service
from services.recorder.mcap_writer import McapRecorder
from services.recorder.replay import replay
from services.recorder.service import REJECTED_NAME, Recorder
from tests.support import free_port, python_env, spawn

Sent = dict[str, list[tuple[int, bytes]]]  # key -> [(publish wall time ns, payload)]


def sample_chunk(i: int) -> m.SampleChunk:
    """About 600 B on the wire: 16 samples x 16 int16 channels."""
    data = np.full((16, 16), i % 30000, dtype="<i2")
    return m.SampleChunk(
        device="physio",
        t0_ns=time.time_ns(),
        rate=16000.0,
        first_sample=16 * i,
        data=m.NDArray.from_numpy(data),
    )


class Traffic:
    """Publishes a mix at 1 kHz against a target clock and remembers every payload sent."""

    def __init__(self, bus: Bus, k: Keys) -> None:
        self.k = k
        self.raw = bus.publisher(k.raw("physio"), m.SampleChunk, congestion="block")
        self.events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        self.junk = bus.publisher(k.raw("junk"), None, congestion="block")  # undecodable
        self.unknown = bus.publisher(f"{k.root}/weird/thing", None, congestion="block")
        self.sent: Sent = defaultdict(list)
        self.i = 0

    @property
    def publishers(self) -> list[Publisher]:
        return [self.raw, self.events, self.junk, self.unknown]

    async def matched(self) -> None:
        for p in self.publishers:
            assert await p.wait_matched(10), p.key

    def tick(self) -> None:
        i = self.i
        self.i += 1
        now = time.time_ns()
        self.sent[self.raw.key].append((now, self.raw.put(sample_chunk(i))))
        if i % 10 == 0:
            ev = m.Spawn(ball=i, period=1, difficulty=3)
            self.sent[self.events.key].append((now, self.events.put(ev)))
        if i % 20 == 0:
            junk = b"\xc1" + os.urandom(50)
            self.junk.put_bytes(junk)
            self.sent[self.junk.key].append((now, junk))
        if i % 50 == 0:
            odd = b"not msgpack at all %d" % i
            self.unknown.put_bytes(odd)
            self.sent[self.unknown.key].append((now, odd))

    async def run(self, seconds: float, rate: float = 1000.0) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        n = int(seconds * rate)
        for j in range(n):
            delay = t0 + j / rate - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            self.tick()

    @property
    def total(self) -> int:
        return sum(len(v) for v in self.sent.values())

    @property
    def garbage(self) -> set[str]:
        """The keys of what the recorder must count and not store."""
        return {self.junk.key, self.unknown.key}

    @property
    def valid(self) -> int:
        return sum(len(v) for k, v in self.sent.items() if k not in self.garbage)


async def wait_alive(bus: Bus, key: str, timeout: float = 20.0) -> None:
    watch = bus.watch_alive(key)
    try:
        while True:
            k, alive = await watch.next(timeout)
            if k == key and alive:
                return
    finally:
        watch.close()


async def recorded_count(bus: Bus, k: Keys) -> int:
    replies = await bus.query(k.control("recorder"), m.ControlReply, timeout=2)
    assert replies and replies[0].message is not None, replies
    return int(replies[0].message.settings["messages"])


async def wait_recorded(bus: Bus, k: Keys, n: int, timeout: float = 10.0) -> None:
    """Ask the recorder for its count until it has written ``n`` messages."""
    deadline = time.monotonic() + timeout
    while (got := await recorded_count(bus, k)) < n:
        assert time.monotonic() < deadline, f"recorder has {got} of {n} messages"
        await asyncio.sleep(0.05)


def by_key(path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    for r in read_records(path)[0]:
        out[r.key].append(r.payload)
    return dict(out)


def recorder_proc(endpoint: str, prefix: str, path: Path, *extra: str) -> subprocess.Popen[bytes]:
    return spawn(
        "-m", "services.recorder", "--connect", endpoint, "--prefix", prefix,
        "--set", f'service.recorder.path="{path}"', "--set", "up.stats_interval_s=1", *extra,
    )  # fmt: skip


@pytest.mark.parametrize("chunk_kib", [64, 8192])  # 8 MiB: only the time bound closes chunks
async def test_sigkill_loses_at_most_the_last_second(
    router: Bus,
    bus: Bus,
    station: StationConfig,
    endpoint: str,
    prefix: str,
    tmp_path: Path,
    chunk_kib: int,
) -> None:
    """After SIGKILL mid-stream the file holds, in order and byte for byte, all but ≤ 1 s."""
    k = station.keys()
    path = tmp_path / "killed.mcap"
    proc = recorder_proc(endpoint, prefix, path, "--set", f"service.recorder.chunk_kib={chunk_kib}")
    try:
        await wait_alive(bus, k.health("recorder"))
        traffic = Traffic(bus, k)
        await traffic.matched()
        await traffic.run(3.3)
        t_kill = time.time_ns()
        proc.kill()
        assert await asyncio.to_thread(proc.wait, 10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    got, report = read_records(path)
    assert report.torn  # it never wrote its summary
    recorded = by_key(path)
    lost = 0
    assert not set(recorded) & traffic.garbage  # counted, never stored
    for key, items in traffic.sent.items():
        if key in traffic.garbage:
            continue
        payloads = [p for _, p in items]
        have = recorded.get(key, [])
        assert have == payloads[: len(have)], f"{key}: not the sent payloads in order"
        must = sum(1 for t, _ in items if t < t_kill - 1_000_000_000)
        assert len(have) >= must, f"{key}: {len(have)} recorded, {must} older than 1 s"
        lost += len(payloads) - len(have)
    assert set(recorded) <= set(traffic.sent) - traffic.garbage
    print(f"\nSIGKILL ({chunk_kib} KiB chunks): {traffic.total} sent in 3.3 s, "
          f"{len(got)} recovered, {lost} lost "
          f"({report.lost_bytes} B torn tail)")  # fmt: skip


async def test_sigint_finishes_a_file_the_seeking_reader_reads(
    router: Bus, bus: Bus, station: StationConfig, endpoint: str, prefix: str, tmp_path: Path
) -> None:
    """On SIGINT the recorder writes its summary and exits 0; every message is in the file,
    and what no reader could decode is counted instead of stored."""
    k = station.keys()
    path = tmp_path / "clean.mcap"
    proc = recorder_proc(endpoint, prefix, path)
    try:
        await wait_alive(bus, k.health("recorder"))
        traffic = Traffic(bus, k)
        await traffic.matched()
        await traffic.run(0.5)
        await wait_recorded(bus, k, traffic.valid)
        proc.send_signal(signal.SIGINT)
        assert await asyncio.to_thread(proc.wait, 10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        got: dict[str, list[bytes]] = defaultdict(list)
        for _, channel, msg in reader.iter_messages(log_time_order=False):
            got[channel.topic].append(bytes(msg.data))
        meta = {md.name: dict(md.metadata) for md in reader.iter_metadata()}
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == traffic.valid
    assert dict(got) == {key: [p for _, p in items] for key, items in traffic.sent.items()
                         if key not in traffic.garbage}  # fmt: skip
    # what was not stored is counted, per key and reason
    rejected = meta[REJECTED_NAME]
    assert rejected == {
        f"{traffic.junk.key} (undecodable payload (51 B))":
            str(len(traffic.sent[traffic.junk.key])),
        f"{traffic.unknown.key} (not a key of the key table)":
            str(len(traffic.sent[traffic.unknown.key])),
    }
    info = meta[METADATA_NAME]
    assert (info["station"], info["prefix"]) == ("s1", prefix)
    assert info["host"] and info["mimics_version"] and info["start_time"]


def synthetic_recording(path: Path, k: Keys, seconds: float = 1.0) -> dict[str, list[bytes]]:
    """A recording made by the core: 1 kHz chunks, events, junk and an unknown key."""
    rec = McapRecorder(path)
    t0 = time.time_ns()
    for i in range(int(seconds * 1000)):
        t = t0 + i * 1_000_000
        c = sample_chunk(i)
        c.seq, c.t_ns = i, t
        rec.write(k.raw("physio"), m.encode(c), t)
        if i % 10 == 0:
            rec.write(k.game_events(), m.encode(m.Miss(seq=i, t_ns=t, ball=i, period=2)), t)
        if i % 20 == 0:
            rec.write(k.raw("junk"), b"\xc1" + os.urandom(30), t)
        if i % 100 == 0:
            rec.write(f"{k.root}/weird/thing", b"opaque %d" % i, t)
    rec.finish()
    return by_key(path)


def moved(d: dict[str, list[bytes]], old: str, new: str) -> dict[str, list[bytes]]:
    return {new + key[len(old) :]: v for key, v in d.items()}


async def test_record_replay_record_gives_the_same_payloads(
    router: Bus, bus: Bus, station: StationConfig, tmp_path: Path
) -> None:
    """Replayed fast and at 4x (remapped beside each other), a recording is recorded again
    with the same payloads per key in the same order, timing kept at 4x."""
    k = station.keys()
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    original = synthetic_recording(first, k)
    total = sum(len(v) for v in original.values())
    # the recorder in-process, configured the way `mimics record OUT --keys EXPR` does it
    config = msgspec.structs.replace(
        station,
        # validate = false: the opaque keys too, byte for byte (`mimics record --all-payloads`)
        service={
            "recorder": {"path": str(second), "keys": f"{station.prefix}/**", "validate": False}
        },
    )
    stop = asyncio.Event()
    task = asyncio.create_task(run_service(Recorder, config, stop=stop, install_signals=False))
    try:
        await wait_alive(bus, k.health("recorder"))
        fast = await replay(station, str(first), fast=True, remap=(k.root, f"{k.prefix}/s2"))
        assert (fast.records, fast.unmatched, fast.stopped) == (total, [], False)
        timed = await replay(station, str(first), speed=4.0, remap=(k.root, f"{k.prefix}/s3"))
        assert timed.records == total and not timed.unmatched
        assert timed.duration_s >= 0.95 * timed.recorded_s / 4
        await wait_recorded(bus, k, 2 * total)
    finally:
        stop.set()
        code = await asyncio.wait_for(task, 10)
    assert code == 0
    again = by_key(second)
    expected = moved(original, k.root, f"{k.prefix}/s2") | moved(original, k.root, f"{k.prefix}/s3")
    assert again == expected
    print(f"\nreplay: {total} records fast in {fast.duration_s:.2f} s; at 4x in "
          f"{timed.duration_s:.2f} s for {timed.recorded_s:.2f} s recorded, "
          f"worst lateness {timed.max_late_s * 1e3:.1f} ms")  # fmt: skip


@pytest.mark.parametrize("fast", [True, False])
async def test_replay_waits_for_subscribers_so_the_first_records_arrive(
    router: Bus, bus: Bus, station: StationConfig, tmp_path: Path, fast: bool
) -> None:
    """A subscriber that appears after the replay started still gets the very first records."""
    k = station.keys()
    path = tmp_path / "tiny.mcap"
    with McapRecorder(path) as rec:
        for i in range(3):
            rec.write(k.game_events(), m.encode(m.Miss(seq=i, t_ns=1, ball=i, period=0)), 10 + i)
            rec.write(k.raw("physio"), m.encode(sample_chunk(i)), 10 + i)
    watch = bus.watch_alive(k.health("replay"))
    task = asyncio.create_task(replay(station, str(path), fast=fast, linger_s=0.1))
    try:
        assert await watch.next(10) == (k.health("replay"), True)  # its publishers exist
        events = bus.subscribe(k.game_events(), m.GameEvent)  # only now a subscriber
        raw = bus.subscribe(k.raw("physio"), m.SampleChunk)
        report = await asyncio.wait_for(task, 10)
    finally:
        if not task.done():
            task.cancel()
    assert report.records == 6 and not report.unmatched
    assert [(await events.next(5)).ball for _ in range(3)] == [0, 1, 2]
    assert [(await raw.next(5)).first_sample for _ in range(3)] == [0, 16, 32]


class FullDisk(Recorder):
    """A recorder whose disk fills up as soon as it has started."""

    async def start(self) -> None:
        await super().start()
        assert self.core is not None and self.core._sink is not None
        self.core._sink._raw.close()
        self.core._sink._raw = io.FileIO("/dev/full", "wb")


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
async def test_a_write_failure_stops_the_recorder_with_exit_code_1(
    router: Bus,
    bus: Bus,
    station: StationConfig,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A full disk is not carried on from silently: the recorder says so and exits 1."""
    k = station.keys()
    config = msgspec.structs.replace(
        station, service={"recorder": {"path": str(tmp_path / "full.mcap")}}
    )
    task = asyncio.create_task(run_service(FullDisk, config, install_signals=False))
    try:
        await wait_alive(bus, k.health("recorder"))
        traffic = Traffic(bus, k)
        await traffic.matched()
        traffic.tick()
        code = await asyncio.wait_for(task, 10)  # it stops by itself
    finally:
        if not task.done():
            task.cancel()
    assert code == 1
    loud = [r for r in caplog.records if r.levelno == logging.CRITICAL]
    assert loud and "CANNOT WRITE" in loud[0].getMessage()


def test_replay_with_no_router_says_so_in_one_line(tmp_path: Path, prefix: str) -> None:
    path = tmp_path / "tiny.mcap"
    with McapRecorder(path) as rec:
        rec.write(f"{prefix}/s1/game/events", m.encode(m.Miss(seq=0, t_ns=1, ball=0, period=0)), 1)
    nobody = f"tcp/127.0.0.1:{free_port()}"
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "replay", str(path), "--connect", nobody],
        capture_output=True, text=True, env=python_env(), timeout=60)  # fmt: skip
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    assert out.stderr.strip().count("\n") == 0 and nobody in out.stderr
    assert "nothing answers on 127.0.0.1" in out.stderr and "is the router running" in out.stderr
