"""McapReplayDevice: raw chunks recorded in MCAP replayed against the target clock."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from common.devices.replay import McapReplayDevice
from common.keys import Keys
from common.messages import NDArray, SampleChunk, encode
from services.acquisition.devices.base import AmplifierDevice
from services.recorder.mcap_writer import McapRecorder

RATE = 250.0
KEY = Keys("mimics", "s1").raw("physio")
T0 = 1_700_000_000_000_000_000


def _ramp(first: int, n: int, width: int = 3) -> np.ndarray:
    k = np.arange(first, first + n, dtype=np.float32)[:, None]
    return k * 10 + np.arange(width, dtype=np.float32)  # sample k, channel c -> 10k + c


def _record(
    path: Path, chunks: list[tuple[int, int]], *, width: int = 3, extra_key: bool = True
) -> None:
    """SampleChunks ``(first_sample, n)`` on mimics/s1/raw/physio (and on raw/robot)."""
    with McapRecorder(path, chunk_size=512) as rec:
        for seq, (first, n) in enumerate(chunks):
            msg = SampleChunk(
                seq=seq,
                t_ns=T0 + round(first * 1e9 / RATE),
                device="physio",
                t0_ns=T0 + round(first * 1e9 / RATE),
                rate=RATE,
                first_sample=first,
                data=NDArray.from_numpy(_ramp(first, n, width)),
            )
            rec.write(KEY, encode(msg), msg.t_ns)
            if extra_key:
                rec.write(Keys("mimics", "s1").raw("robot"), encode(msg), msg.t_ns)


def _all(dev: McapReplayDevice, now_ns: int) -> list:
    return dev.read(now_ns)


def test_replay_gives_the_recorded_samples_in_order(tmp_path: Path) -> None:
    """Every recorded sample comes back identical and in order, each chunk when it is due."""
    p = tmp_path / "rec.mcap"
    _record(p, [(100 + 5 * i, 5) for i in range(40)])  # 200 samples, first_sample from 100
    dev = McapReplayDevice(p, channels=["ECG", "EDA", "RSP"])
    assert isinstance(dev, AmplifierDevice)
    assert dev.info.rate == RATE and dev.info.channels == ("ECG", "EDA", "RSP")
    assert dev.info.source == "replay" and dev.key == KEY and dev.gaps == 0
    with dev.start(start_ns=0):
        assert dev.read(0) == []  # the first chunk's last sample (4) is not due yet
        first = dev.read(round(4 * 1e9 / RATE))
        assert [c.first_sample for c in first] == [0]
        rest = dev.read(10**12)
        assert dev.ended
    chunks = first + rest
    assert [c.first_sample for c in chunks] == list(range(0, 200, 5))
    assert all(c.t0_ns == round(c.first_sample * 1e9 / RATE) for c in chunks)
    got = np.concatenate([c.data for c in chunks])
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, _ramp(100, 200))
    np.testing.assert_array_equal(dev.read_all(), _ramp(100, 200))


def test_gap_is_counted_logged_and_replayed_as_a_gap(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A first_sample jump is counted, logged, and kept in the replayed first_sample and t0_ns."""
    p = tmp_path / "gap.mcap"
    _record(p, [(0, 10), (10, 10), (45, 10), (55, 10)])  # 25 samples missing at 20
    with caplog.at_level(logging.WARNING):
        dev = McapReplayDevice(p)
    assert (dev.gaps, dev.gap_samples, dev.overlap_samples) == (1, 25, 0)
    assert "gap of 25 samples" in caplog.text
    assert dev.info.channels == ("ch0", "ch1", "ch2")
    assert (dev.span, dev.n_samples) == (65, 40)
    chunks = dev.start(start_ns=0).read(10**12)
    assert [c.first_sample for c in chunks] == [0, 10, 45, 55]
    assert chunks[2].t0_ns == round(45 * 1e9 / RATE)
    filled = dev.read_all()
    assert filled.shape == (65, 3) and np.isnan(filled[20:45]).all()
    np.testing.assert_array_equal(filled[45:], _ramp(45, 20))
    np.testing.assert_array_equal(dev.read_all(fill=None)[20:], _ramp(45, 20))


def test_rechunking_never_spans_a_gap_and_speed_scales_delivery(tmp_path: Path) -> None:
    """chunk_s re-cuts gap-free runs (a gap ends a chunk early); speed=2 delivers twice as fast."""
    p = tmp_path / "rechunk.mcap"
    _record(p, [(0, 7), (7, 7), (30, 7)])
    dev = McapReplayDevice(p, chunk_s=4 / RATE, speed=2.0)
    dev.start(start_ns=0)
    last_due_at_speed_2 = round(36 * 1e9 / (RATE * 2))  # recorded sample 36, the last one
    chunks = dev.read(last_due_at_speed_2 - 1)
    assert [(c.first_sample, c.n_samples) for c in chunks] == [
        (0, 4),
        (4, 4),
        (8, 4),
        (12, 2),
        (30, 4),
    ]
    tail = dev.read(last_due_at_speed_2)
    assert [(c.first_sample, c.n_samples) for c in tail] == [(34, 3)] and dev.ended
    assert tail[0].t0_ns == round(34 * 1e9 / RATE)  # stamped on the stream's own timeline


def test_loop_keeps_counting_samples(tmp_path: Path) -> None:
    """With loop=True the recording starts again and first_sample keeps counting."""
    p = tmp_path / "loop.mcap"
    _record(p, [(0, 5), (5, 5)])
    dev = McapReplayDevice(p, loop=True).start(start_ns=0)
    chunks = dev.read(round(29 * 1e9 / RATE))
    assert [c.first_sample for c in chunks] == [0, 5, 10, 15, 20, 25] and not dev.ended
    np.testing.assert_array_equal(chunks[2].data, chunks[0].data)


def test_overlap_is_trimmed_and_torn_file_replays_what_is_complete(tmp_path: Path) -> None:
    """A chunk overlapping the previous one is trimmed and counted; a torn file still replays."""
    p = tmp_path / "torn.mcap"
    _record(p, [(0, 10), (5, 10), (15, 10)] + [(25 + 10 * i, 10) for i in range(50)])
    whole = p.read_bytes()
    p.write_bytes(whole[: len(whole) * 6 // 10])  # a recorder killed mid-file
    dev = McapReplayDevice(p)
    assert dev.torn and dev.overlap_samples == 5 and dev.gaps == 0
    got = dev.read_all(fill=None)
    np.testing.assert_array_equal(got, _ramp(0, got.shape[0]))
    assert 25 <= got.shape[0] < 525


def test_bad_input_gives_clear_errors(tmp_path: Path) -> None:
    """Missing file or key, wrong channel count, bad speed: ValueErrors naming the problem."""
    p = tmp_path / "rec.mcap"
    _record(p, [(0, 5)], extra_key=False)
    with pytest.raises(ValueError, match="not found"):
        McapReplayDevice(tmp_path / "nope.mcap")
    with pytest.raises(ValueError, match=r"no messages on \*/raw/eeg"):
        McapReplayDevice(p, device="eeg")
    with pytest.raises(ValueError, match="2 channel names for 3"):
        McapReplayDevice(p, channels=["ECG", "EDA"])
    with pytest.raises(ValueError, match="speed"):
        McapReplayDevice(p, speed=0)
    dev = McapReplayDevice(p)
    with pytest.raises(RuntimeError, match="not running"):
        dev.read(0)
