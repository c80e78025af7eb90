"""LslInletDevice against a real LSL outlet on this host (liblsl discovery on loopback)."""

from __future__ import annotations

import os
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

# before liblsl loads: discovery on 127.0.0.1 only (tests never touch other interfaces)
os.environ["LSLAPICFG"] = str(Path(__file__).resolve().parents[1] / "lsl_loopback.cfg")
import pylsl

from services.acquisition.devices.base import AmplifierDevice
from services.acquisition.devices.lsl import LslInletDevice, LslStreamNotFound

RATE = 250.0
WIDTH = 4


def _outlet(name: str) -> pylsl.StreamOutlet:
    info = pylsl.StreamInfo(name, "Biosig", WIDTH, RATE, pylsl.cf_float32, f"{name}-src")
    info.set_channel_labels(["ECG", "EDA", "RSP", "TEMP"])
    return pylsl.StreamOutlet(info)


def _ramp(k: int) -> list[float]:
    return [float(k), float(-k), float(1000 + k), float(k % 7)]


@pytest.fixture
def ramp_outlet() -> Iterator[tuple[str, list[float]]]:
    """An outlet pushing the ramp at 250 Hz in blocks of 5, stamped t_start + k / rate."""
    name = f"mimics-test-{uuid.uuid4().hex[:8]}"
    outlet = _outlet(name)
    stamps: list[float] = []
    stop = threading.Event()

    def push() -> None:
        t_start = pylsl.local_clock()
        k = 0
        while not stop.is_set():
            due = int((pylsl.local_clock() - t_start) * RATE) + 1
            while k < due:
                ts = t_start + k / RATE
                outlet.push_sample(_ramp(k), ts)
                stamps.append(ts)
                k += 1
            stop.wait(0.02)

    thread = threading.Thread(target=push, daemon=True)
    thread.start()
    yield name, stamps
    stop.set()
    thread.join(2)


def test_inlet_resolves_by_name_and_returns_the_ramp_in_order(
    ramp_outlet: tuple[str, list[float]],
) -> None:
    """By name, ~1 s of the ramp comes back complete, in order, mapped, stamped within 3 ms."""
    name, stamps = ramp_outlet
    dev = LslInletDevice(name=name, channels={"ECG": 0, "RSP": 2}, timeout_s=5.0)
    assert isinstance(dev, AmplifierDevice)
    assert dev.info.channels == ("ECG", "RSP") and dev.info.rate == RATE
    assert dev.info.source == "lsl" and dev.info.units == ("mV", "a.u.")
    chunks = []
    with dev:
        deadline = time.monotonic() + 10.0
        while sum(c.n_samples for c in chunks) < RATE and time.monotonic() < deadline:
            chunks += dev.read()
            time.sleep(0.005)  # poll like the service does: a busy loop starves the outlet
        offset_ns = dev.offset_ns
        correction = dev.correction_s
    n = sum(c.n_samples for c in chunks)
    assert n >= RATE, f"only {n} samples within 10 s"
    assert {c.n_samples for c in chunks} == {5}  # chunk_s 0.02 at 250 Hz
    assert [c.first_sample for c in chunks] == list(range(0, n, 5))
    got = np.concatenate([c.data for c in chunks])
    k0 = int(got[0, 0])  # the inlet joins a running stream
    k = np.arange(k0, k0 + n)
    np.testing.assert_array_equal(got, np.stack([k, 1000 + k], axis=1).astype(np.float32))
    # t0 of each chunk: the outlet's stamp of its first sample, on the Unix clock
    expected = np.array([stamps[k0 + c.first_sample] for c in chunks])
    independent = time.time_ns() - round(pylsl.local_clock() * 1e9)
    assert abs(offset_ns - independent) < 2_000_000
    t0 = np.array([c.t0_ns for c in chunks])
    err_ms = np.abs(t0 - (np.round((expected + correction) * 1e9) + offset_ns)) / 1e6
    assert err_ms.max() < 0.01
    err_independent_ms = np.abs(t0 - (expected * 1e9 + independent)) / 1e6
    assert err_independent_ms.max() < 3.0
    assert dev.gaps == 0 and dev.backwards == 0


def test_timestamp_jump_and_step_back_are_counted_and_end_a_chunk() -> None:
    """A 0.5 s step is a gap (indices skip 124 samples), a step back is out of order;
    both end a chunk."""
    name = f"mimics-test-{uuid.uuid4().hex[:8]}"
    outlet = _outlet(name)
    dev = LslInletDevice(name=name, type="Biosig", timeout_s=5.0, chunk_s=0.04)
    with dev:
        t = pylsl.local_clock()
        stamps = [t + k / RATE for k in range(12)]
        stamps += [stamps[-1] + 0.5 + k / RATE for k in range(12)]  # gap before sample 12
        stamps += [stamps[-1] - 0.2 + k / RATE for k in range(10)]  # back before sample 24
        for k, ts in enumerate(stamps):
            outlet.push_sample(_ramp(k), ts)
        chunks = []
        deadline = time.monotonic() + 10.0
        while sum(c.n_samples for c in chunks) < 30 and time.monotonic() < deadline:
            chunks += dev.read()
            time.sleep(0.005)
    assert dev.info.channels == ("ECG", "EDA", "RSP", "TEMP")  # LSL labels by default
    assert (dev.gaps, dev.backwards) == (1, 1)
    assert dev.samples_missing == round(0.5 * RATE) - 1 == 124
    sizes = [(c.first_sample, c.n_samples) for c in chunks]
    assert sizes == [(0, 10), (10, 2), (136, 10), (146, 2), (148, 10)]
    np.testing.assert_array_equal(
        np.concatenate([c.data for c in chunks])[:, 0], np.arange(34, dtype=np.float32)
    )
    del outlet


def test_missing_stream_is_a_clear_error_within_the_timeout() -> None:
    """No outlet of that name: LslStreamNotFound naming the query, after about timeout_s."""
    dev = LslInletDevice(name=f"no-such-stream-{uuid.uuid4().hex[:8]}", timeout_s=1.0)
    t = time.monotonic()
    with pytest.raises(
        LslStreamNotFound, match=r"no LSL stream with name='no-such-stream-.*' found within 1 s"
    ):
        dev.start()
    assert time.monotonic() - t < 3.0
    with pytest.raises(ValueError, match="name or type"):
        LslInletDevice()
