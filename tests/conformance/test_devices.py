"""Every amplifier device follows one protocol; CSV replay gives back the file exactly."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from common.devices.base import to_sample_chunk, to_stream_info
from common.messages import SampleChunk, StreamInfo, decode, encode
from services.acquisition.devices.base import AmplifierDevice, ClockedDevice
from services.acquisition.devices.csvfile import CsvFileDevice
from services.acquisition.devices.simulated import SimulatedAmplifier
from tests.support import DATA

S = 1_000_000_000
T0 = 1_800_000_000 * S
EVENTRELATED = DATA / "nk_bio_eventrelated_100hz.csv"


def _data_file(path: Path) -> Path:
    if not path.is_file():
        pytest.fail(f"recording {path} is missing (expected in tests/data/)")
    return path


Clock = Callable[[], int] | None
Factory = Callable[..., ClockedDevice]


def _sim(clock: Clock = None) -> ClockedDevice:
    return SimulatedAmplifier(
        rate=256.0, channels=("ECG", "EDA", "RSP", "TEMP"), seed=1, clock=clock
    )


def _csv(clock: Clock = None) -> ClockedDevice:
    return CsvFileDevice(
        _data_file(EVENTRELATED),
        rate=100.0,
        columns={"ECG": "ECG", "EDA": "EDA", "RSP": "RSP"},
        clock=clock,
    )


def _csv_loop(clock: Clock = None) -> ClockedDevice:
    return CsvFileDevice(
        _data_file(EVENTRELATED), rate=100.0, columns=["EDA"], loop=True, clock=clock
    )


DEVICES: dict[str, Factory] = {"sim": _sim, "csv": _csv, "csv-loop": _csv_loop}


@pytest.fixture(params=sorted(DEVICES))
def make(request: pytest.FixtureRequest) -> Factory:
    return DEVICES[request.param]


def test_device_satisfies_the_protocol(make: Factory) -> None:
    """The device is an AmplifierDevice: start returns it, read needs start, stop ends it."""
    dev = make()
    assert isinstance(dev, AmplifierDevice) and not dev.running
    with pytest.raises(RuntimeError, match="not running"):
        dev.read(T0)
    assert dev.start(T0) is dev and dev.running
    with pytest.raises(RuntimeError, match="already running"):
        dev.start(T0)
    assert dev.read(T0 - 1) == []  # nothing is due before the start
    assert dev.read(T0 + S)
    dev.stop()
    dev.stop()  # idempotent
    assert not dev.running
    with pytest.raises(RuntimeError, match="not running"):
        dev.read(T0 + 2 * S)


def test_context_manager_starts_and_stops(make: Factory) -> None:
    """``with device`` starts it on the clock's now and stops it on exit, even on error."""
    now = [T0]
    dev = make(clock=lambda: now[0])  # the clock a shell would pass
    with pytest.raises(KeyError), dev as d:
        assert d is dev and d.running and d.start_ns == T0
        now[0] += S // 2
        assert d.read()  # read() without a time uses the clock
        raise KeyError("boom")
    assert not dev.running


def test_info_matches_the_data(make: Factory) -> None:
    """Chunks are float32 (n, channels) as info says, first_sample has no gaps, t0 is on time."""
    dev = make().start(T0)
    info = dev.info
    assert len(info.channels) == len(info.units) == info.n_channels
    assert info.dtype == "<f4" and info.source in {"sim", "file", "lsl", "replay"}
    chunks = dev.read(T0 + 3 * S) + dev.read(T0 + 3 * S + 7_000_000) + dev.read(T0 + 4 * S)
    assert chunks
    expected = 0
    for c in chunks:
        assert c.data.dtype == np.dtype(info.dtype) and c.data.ndim == 2
        assert c.data.shape[1] == info.n_channels and c.n_samples == dev.chunk_n
        assert c.first_sample == expected
        assert c.t0_ns == T0 + round(c.first_sample * S / info.rate)
        expected += c.n_samples
    assert dev.samples_read == expected
    msg = decode(encode(to_sample_chunk(chunks[-1], info)), SampleChunk)
    assert msg.data.shape == chunks[-1].data.shape and msg.device == info.name
    assert msg.times_ns()[-1] <= T0 + 4 * S
    si = decode(encode(to_stream_info(info)), StreamInfo)
    assert (si.rate, si.channels, si.units, si.version) == (
        info.rate,
        list(info.channels),
        list(info.units),
        info.version,
    )


def test_restart_begins_again_at_sample_zero(make: Factory) -> None:
    """stop() then start() restarts the stream at sample 0 with the same samples."""
    dev = make()
    with dev.start(T0):
        a = np.concatenate([c.data for c in dev.read(T0 + S)])
    dev.start(T0 + 10 * S)
    b = dev.read(T0 + 11 * S)
    assert b[0].first_sample == 0 and b[0].t0_ns == T0 + 10 * S
    np.testing.assert_array_equal(a, np.concatenate([c.data for c in b]))
    dev.stop()


# ---------------------------------------------------------------------------
# CSV replay
# ---------------------------------------------------------------------------


def _file_columns(path: Path, names: list[str]) -> np.ndarray:
    """The file's values read independently with the csv module, as float32."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return np.array([[float(r[n]) for n in names] for r in rows], dtype=np.float32)


def test_csv_replay_gives_exactly_the_file_in_order() -> None:
    """Replaying bio_eventrelated at 100 Hz yields every row, in order, then ends."""
    path = _data_file(EVENTRELATED)
    expected = _file_columns(path, ["RSP", "ECG"])
    dev = CsvFileDevice(path, rate=100.0, columns={"RSP": "RSP", "HEART": "ECG"}, chunk_s=0.25)
    assert dev.info.channels == ("RSP", "HEART") and dev.n_rows == len(expected) == 15000
    assert dev.info.source == "file" and dev.info.name == "nk_bio_eventrelated_100hz"
    np.testing.assert_array_equal(dev.read_all(), expected)
    with dev.start(T0):
        chunks = dev.read(T0 + 60 * S) + dev.read(T0 + 100 * S) + dev.read(T0 + 200 * S)
        assert dev.ended and dev.read(T0 + 300 * S) == []
    assert sum(c.n_samples for c in chunks) == 15000
    np.testing.assert_array_equal(np.concatenate([c.data for c in chunks]), expected)


def test_csv_replay_keeps_real_time() -> None:
    """After 12.34 s at 100 Hz exactly the 1230 samples of whole 100 ms chunks are out."""
    dev = CsvFileDevice(_data_file(EVENTRELATED), rate=100.0, columns=["EDA"], chunk_s=0.1)
    dev.start(T0)
    n = sum(c.n_samples for t in np.linspace(0.0, 12.34, 57) for c in dev.read(T0 + int(t * S)))
    assert n == 1230  # samples 0..1234 are due; 123 whole chunks of 10


def test_csv_loop_wraps_and_keeps_counting(tmp_path: Path) -> None:
    """A looping replay starts again at the first row; first_sample keeps counting."""
    f = tmp_path / "tiny.csv"
    f.write_text("A,B\n1,10\n2,20\n3,30\n")
    dev = CsvFileDevice(f, rate=10.0, columns=["B", "A"], loop=True, chunk_s=0.2).start(T0)
    chunks = dev.read(T0 + S)
    assert [c.first_sample for c in chunks] == [0, 2, 4, 6, 8]
    data = np.concatenate([c.data for c in chunks])
    np.testing.assert_array_equal(data[:, 1], [1, 2, 3, 1, 2, 3, 1, 2, 3, 1])
    assert dev.info.units == ("a.u.", "a.u.") and not dev.ended


def test_csv_short_last_chunk(tmp_path: Path) -> None:
    """Without looping the last chunk holds what is left of the file."""
    f = tmp_path / "five.csv"
    f.write_text("ECG\n" + "\n".join(str(i) for i in range(5)) + "\n")
    dev = CsvFileDevice(f, rate=100.0, chunk_s=0.02, units={"ECG": "uV"}).start(T0)
    chunks = dev.read(T0 + S)
    assert [c.n_samples for c in chunks] == [2, 2, 1] and dev.ended
    assert dev.info.units == ("uV",)


@pytest.mark.parametrize(
    ("text", "kwargs", "message"),
    [
        (None, {}, "not found"),
        ("ECG,EDA\n1,2\n", {"columns": {"ECG": "ECG", "TEMP": "SKT"}}, "no column 'SKT'"),
        ("ECG,EDA\n1,2\n3,x\n", {}, r"line 3, column 'EDA': 'x' is not a number"),
        ("ECG,EDA\n1,2\n3\n", {}, "line 3: 1 fields"),
        ("ECG,EDA\n1,\n", {}, "is not a number"),
        ("", {}, "empty file"),
        ("ECG\n", {}, "no data rows"),
        ("ECG\n1\n", {"rate": 0.0}, "rate must be"),
        ("ECG\n1\n", {"rate": -5}, "rate must be"),
        ("ECG\n1\n", {"rate": float("inf")}, "rate must be"),
        ("ECG\n1\n", {"rate": "100"}, "rate must be"),
        ("ECG\n1\n", {"columns": {}}, "columns is empty"),
        ("ECG\n1\n", {"columns": "ECG"}, "mapping or a list"),
        ("ECG\n1\n", {"units": {"EDA": "uS"}}, "unknown channels"),
        ("ECG\n1\n", {"chunk_s": -1.0}, "chunk_s must be"),
    ],
)
def test_csv_bad_input_raises_a_clear_value_error(
    tmp_path: Path, text: str | None, kwargs: dict, message: str
) -> None:
    """A missing file or column, a non-number, a bad rate or setting: a clear ValueError."""
    f = tmp_path / "rec.csv"
    if text is not None:
        f.write_text(text)
    args = {"rate": 100.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        CsvFileDevice(f, **args)
