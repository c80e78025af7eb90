"""The acquisition service over zenoh: raw chunks, stream info, period and sliding features."""

from __future__ import annotations

import asyncio
import json
import logging
import time
import uuid

import msgspec
import pytest

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.features import PHYSIO_NAMES
from common.service import run_service
from services.acquisition.service import Acquisition


async def test_acquisition_streams_raw_and_cuts_windows(bus: Bus, station: StationConfig) -> None:
    """Contiguous raw chunks, StreamInfo on query, and period + sliding FeatureVectors."""
    config = msgspec.structs.replace(station, service={"acquisition": {
        "rate": 256.0, "sliding_window_s": 3.0, "sliding_step_s": 1.0}})
    k = config.keys()
    watch = bus.watch_alive(k.health("acquisition"))
    raw = bus.subscribe(k.raw("physio"), m.SampleChunk)
    feats = bus.subscribe(k.features("physio"), m.FeatureVector)
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(Acquisition, config, stop=stop,
                                             install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        chunks = [await raw.next(10) for _ in range(50)]
        firsts = [c.first_sample for c in chunks]
        sizes = [c.n_samples for c in chunks]
        assert all(b == a + n for a, b, n in zip(firsts, firsts[1:], sizes, strict=False))
        assert all(c.data.shape[1] == 4 and c.rate == 256.0 for c in chunks)
        info = (await bus.query(k.info("physio"), m.StreamInfo, timeout=3))[0].message
        assert info.channels == ["ECG", "EDA", "RSP", "TEMP"] and info.source == "sim"

        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        assert await events.wait_matched(5)
        events.put(m.PeriodStart(period=1, kind="task", difficulty=3, duration_s=2.0))
        t_end = time.monotonic() + 2.0
        got: list[m.FeatureVector] = []
        while time.monotonic() < t_end:
            got.append(await feats.next(5))  # sliding windows keep coming meanwhile
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=3))
        async with asyncio.timeout(10):
            while not any(f.window == "period" for f in got):
                got.append(await feats.next(5))
        period = next(f for f in got if f.window == "period")
        sliding = [f for f in got if f.window == "sliding"]
        assert period.period == 1 and period.names == list(PHYSIO_NAMES)
        assert 1.5e9 < period.t_end_ns - period.t_start_ns < 3.5e9
        assert sliding and all(abs(f.t_end_ns - f.t_start_ns - 3e9) < 1e7 for f in sliding)
        # 3 s windows are too short for HRV spectra: flagged invalid, never faked
        lf = period.names.index("lf_ms2")
        assert not period.valid[lf] and period.values[lf] != period.values[lf]
        assert period.valid[period.names.index("temp_mean_c")]
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_acquisition_replays_a_recording_sample_for_sample(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """source = "replay": a recording's raw chunks come out again, same samples, in order."""
    import numpy as np

    from common.devices.base import to_sample_chunk
    from services.acquisition.devices.simulated import SimulatedAmplifier
    from services.recorder.mcap_writer import McapRecorder

    amp = SimulatedAmplifier(rate=256.0, seed=5, name="physio")
    amp.start(start_ns=10**18)
    recorded = amp.read(10**18 + 2 * 10**9)  # 2 s of signal
    path = tmp_path / "rec.mcap"
    rec = McapRecorder(str(path))
    for i, c in enumerate(recorded):
        msg = to_sample_chunk(c, amp.info, seq=i, t_ns=c.t0_ns)
        rec.write("mimics/s1/raw/physio", m.encode(msg), c.t0_ns)
    rec.finish()
    config = msgspec.structs.replace(station, service={"acquisition": {
        "source": "replay", "replay_path": str(path), "loop": False,
        "replay_channels": ["ECG", "EDA", "RSP", "TEMP"]}})
    k = config.keys()
    raw = bus.subscribe(k.raw("physio"), m.SampleChunk)
    watch = bus.watch_alive(k.health("acquisition"))
    runner = asyncio.create_task(run_service(Acquisition, config, install_signals=False))
    assert (await watch.next(15))[1] is True
    got = [await raw.next(10) for _ in range(len(recorded))]
    assert await asyncio.wait_for(runner, 15) == 0  # the file ended: the service ends, 0
    np.testing.assert_array_equal(
        np.concatenate([g.data.to_numpy() for g in got]),
        np.concatenate([c.data for c in recorded]),
    )


async def test_bad_device_chunks_are_counted_and_the_service_carries_on(
    bus: Bus, station: StationConfig, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    """A chunk of the wrong width and one with NaNs: counted/flagged, later chunks still flow."""
    import numpy as np

    from common.devices.base import DeviceChunk
    from services.acquisition.devices.simulated import SimulatedAmplifier

    class Faulty(SimulatedAmplifier):
        def read(self, now_ns=None, **kw):  # type: ignore[no-untyped-def, override]
            out = super().read(now_ns, **kw)
            for i, c in enumerate(out):
                if c.first_sample == 5 * 10:  # the 11th chunk is too narrow
                    out[i] = DeviceChunk(t0_ns=c.t0_ns, first_sample=c.first_sample,
                                         data=c.data[:, :2].copy())
                elif c.first_sample == 5 * 20:  # the 21st holds NaNs
                    bad = c.data.copy()
                    bad[:, 0] = np.nan
                    out[i] = DeviceChunk(t0_ns=c.t0_ns, first_sample=c.first_sample, data=bad)
            return out

    monkeypatch.setattr(
        Acquisition, "_make_device",
        lambda self, s: Faulty(rate=s.rate, channels=s.channels, seed=1, chunk_s=s.chunk_s,
                               name=s.device))
    config = msgspec.structs.replace(station, service={"acquisition": {"rate": 256.0}})
    k = config.keys()
    raw = bus.subscribe(k.raw("physio"), m.SampleChunk)
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(Acquisition, config, stop=stop,
                                             install_signals=False))
    try:
        firsts = [(await raw.next(10)).first_sample for _ in range(40)]
        assert 50 not in firsts and 100 in firsts and firsts[-1] > 100
        reply = await bus.query(k.control("acquisition"), m.ControlReply, timeout=3)
        assert reply[0].message.settings["bad_chunks"] == "1"
        stats = (await bus.query(k.stats("acquisition"), m.ServiceStats, timeout=3))[0].message
        assert any(s.key == k.raw("physio") and s.rejected >= 1 for s in stats.keys)
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_an_lsl_stream_that_is_not_there_is_one_line_and_exit_2(
    bus: Bus, station: StationConfig, caplog: pytest.LogCaptureFixture
) -> None:
    name = f"no-such-amp-{uuid.uuid4().hex[:8]}"
    config = msgspec.structs.replace(station, service={"acquisition": {
        "source": "lsl", "lsl_name": name, "lsl_timeout_s": 0.5}})  # fmt: skip
    code = await asyncio.wait_for(
        run_service(Acquisition, config, install_signals=False), 20
    )
    assert code == 2
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and errors[0].exc_info is None, [r.getMessage() for r in errors]
    line = errors[0].getMessage()
    assert f"name='{name}'" in line and "within 0.5 s" in line and "lsl_timeout_s" in line


@pytest.mark.parametrize(
    ("field", "value", "why"),
    [
        ("lsl_channels", {"ecg": 0}, r"lsl_channels: roles \['ecg'\] .*did you mean ECG\?"),
        ("csv_columns", {"EMG": "emg"}, r"csv_columns: roles \['EMG'\] are not among"),
    ],
)
def test_a_channel_role_no_feature_reads_is_refused(field: str, value: object, why: str) -> None:
    from common.config import ConfigError, load
    from services.acquisition.service import AcquisitionSettings

    extra = {"lsl_channels": ['lsl_type="EEG"', 'source="lsl"'],
             "csv_columns": ['csv_path="x.csv"', 'source="csv"']}[field]  # fmt: skip
    sets = [f"service.acquisition.{x}" for x in extra]
    inline = "{" + ", ".join(f"{k} = {json.dumps(v)}" for k, v in value.items()) + "}"  # type: ignore[attr-defined]
    config = load(None, [*sets, f"service.acquisition.{field}={inline}"])
    with pytest.raises(ConfigError, match=why):
        config.section("acquisition", AcquisitionSettings)
