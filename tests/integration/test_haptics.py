"""The haptics service over zenoh: raw rows, trials, period aggregates, variables, commands."""

from __future__ import annotations

import asyncio
import math
import time

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.features import HAPTIC_NAMES, PARAMETER_NAMES, PERIOD_NAMES
from common.service import run_service
from services.haptics.channels import CHANNELS
from services.haptics.service import Haptics


async def test_haptics_streams_trials_windows_and_obeys_commands(
    bus: Bus, station: StationConfig
) -> None:
    """Contiguous 1 kHz rows, a trial per ball, a period aggregate, windows, mode switches."""
    config = msgspec.structs.replace(station, service={"haptics": {
        "sliding_window_s": 2.0, "sliding_step_s": 1.0, "seed": 3}})  # fmt: skip
    k = config.keys()
    watch = bus.watch_alive(k.health("haptics"))
    raw = bus.subscribe(k.raw("haptic"), m.SampleChunk)
    trials = bus.subscribe(k.haptics_trial(), m.TrialParameters)
    feats = bus.subscribe(k.features("haptic"), m.FeatureVector)
    state = bus.subscribe(k.haptics_assistance(), m.AssistanceState, delivery="latest")
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(Haptics, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        assert await events.wait_matched(5)
        events.put(m.PeriodStart(period=1, kind="task", difficulty=5, duration_s=6.0))
        chunks = [await raw.next(10) for _ in range(50)]
        firsts = [c.first_sample for c in chunks]
        pairs = zip(firsts, firsts[1:], chunks, strict=False)
        assert all(b == a + c.n_samples for a, b, c in pairs)
        assert all(c.data.shape == (20, len(CHANNELS)) and c.rate == 1000.0 for c in chunks)
        info = (await bus.query(k.info("haptic"), m.StreamInfo, timeout=3))[0].message
        assert info.channels == list(CHANNELS) and info.kind == "haptic"

        got: list[m.TrialParameters] = []
        async with asyncio.timeout(30):
            while not any(t.trial >= 0 and t.success for t in got):
                got.append(await trials.next(20))
        trial = next(t for t in got if t.trial >= 0)
        assert trial.names == list(PARAMETER_NAMES) and trial.period == 1
        assert trial.t_end_ns > trial.t_start_ns
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=5))
        async with asyncio.timeout(10):
            while not any(t.trial == -1 for t in got):
                got.append(await trials.next(10))
        agg = next(t for t in got if t.trial == -1)
        assert agg.names == list(PERIOD_NAMES)
        ce = agg.values[agg.names.index("catching_efficiency")]
        assert 0.0 < ce <= 1.0  # a healthy default subject catches balls

        fv: list[m.FeatureVector] = []
        async with asyncio.timeout(10):
            while not {"sliding", "period"} <= {f.window for f in fv}:
                fv.append(await feats.next(10))
        period = next(f for f in fv if f.window == "period")
        assert period.names == list(HAPTIC_NAMES) and period.period == 1
        assert period.valid[period.names.index("force_mean_n")]

        # a game's ball: the simulated arm goes for it, and its trial carries the game's number
        events.put(m.Spawn(ball=77, period=2, difficulty=5, speed=0.3, x=0.05))
        async with asyncio.timeout(15):
            while not any(t.trial == 77 for t in got):
                got.append(await trials.next(15))

        st = await state.next(5)
        assert st.mode == "adaptive" and st.force_max == 40.0 and not st.stale
        cmds = bus.publisher(k.command_assistance(), m.AssistanceCommand, congestion="block")
        assert await cmds.wait_matched(5)
        cmds.put(m.AssistanceCommand(source="test", mode="tunnel", enabled=True))
        cmds.put(m.AssistanceCommand(source="test", mode="adaptive", enabled=False))
        cmds.put(m.AssistanceCommand(source="test", mode="warp", enabled=True))  # refused
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            st = await state.next(5)
            if st.mode == "tunnel":
                break
        assert st.mode == "tunnel"
        stats = (await bus.query(k.stats("haptics"), m.ServiceStats, timeout=3))[0].message
        rejected = {s.key: s.rejected for s in stats.keys}
        assert rejected[k.command_assistance()] == 1
        caught = [t for t in got if t.trial >= 0 and t.success]
        assert caught, "a healthy default subject places some balls"
        work = caught[0].values[caught[0].names.index("work_toward_j")]
        assert math.isfinite(work) and work > 0
        # the movement intention of the transport: the basket reached, picked well before
        placed = caught[0]
        assert placed.intent_correct is True and placed.intent_target == placed.intent_reached
        assert placed.intent_target in (0, 1) and placed.intent_probability >= 0.9
        assert placed.intent_lead_ms > 100.0
        assert agg.intent_target == -1 and agg.intent_correct is None
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0
