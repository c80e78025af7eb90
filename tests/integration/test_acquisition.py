"""The acquisition service over zenoh: raw chunks, stream info, period and sliding features."""

from __future__ import annotations

import asyncio
import time

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.service import run_service
from services.acquisition.features import PHYSIO_NAMES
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
