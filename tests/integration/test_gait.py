"""The gait service over zenoh: the Lokomat's rows, its info, period features, commands."""

from __future__ import annotations

import asyncio
import itertools
import math
import time

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import ClockSettings, StationConfig
from common.features import GAIT_NAMES
from common.service import run_service
from services.gait.lokomat import CHANNELS
from services.gait.service import Gait

SCALE = 8.0  # station seconds per wall second
SPEED = CHANNELS.index("speed_kmh")


def _config(station: StationConfig, **gait: object) -> StationConfig:
    clock = ClockSettings(scale=SCALE, epoch_ns=time.time_ns())
    settings = {"seed": 2, "start_speed_kmh": 1.0, "controller": "rl", **gait}
    return msgspec.structs.replace(station, clock=clock, service={"gait": settings})


async def _control(bus: Bus, key: str, **set_: str) -> m.ControlReply:
    reply = await bus.query(key, m.ControlReply, payload=m.ControlRequest(set=set_), timeout=3)
    return reply[0].message


async def test_gait_streams_features_and_obeys_only_the_active_source(
    bus: Bus, station: StationConfig
) -> None:
    """200 Hz rows of the 14 channels, info, a period's features, commands screened and ramped."""
    config = _config(station)
    k = config.keys()
    bus.time_ns = config.station_clock().time_ns  # the bridge's events are on the station clock
    watch = bus.watch_alive(k.health("gait"))
    raw = bus.subscribe(k.raw("gait"), m.SampleChunk, maxlen=100_000)  # none dropped
    feats = bus.subscribe(k.features("gait"), m.FeatureVector)
    latents = bus.subscribe(k.sim_subject(), m.SubjectLatent, delivery="latest", maxlen=1)
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(Gait, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        info = (await bus.query(k.info("gait"), m.StreamInfo, timeout=3))[0].message
        assert info.channels == list(CHANNELS) and info.kind == "gait" and info.rate == 200.0
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        cmds = bus.publisher(k.command_gait(), m.GaitCommand, congestion="block")
        assert await events.wait_matched(5) and await cmds.wait_matched(5)

        chunks = [await raw.next(10) for _ in range(30)]
        firsts = [c.first_sample for c in chunks]
        assert all(
            b == a + c.n_samples for a, b, c in zip(firsts, firsts[1:], chunks, strict=False)
        )
        assert all(c.data.shape == (4, len(CHANNELS)) and c.rate == 200.0 for c in chunks)
        assert [c.seq for c in chunks] == list(range(chunks[0].seq, chunks[0].seq + 30))
        span_s = (chunks[-1].t0_ns - chunks[0].t0_ns) / 1e9  # station time: rate on the clock
        assert math.isclose(span_s, (firsts[-1] - firsts[0]) / 200.0, abs_tol=1e-3)
        latent = await latents.next(10)
        assert latent.model == "walker" and latent.heart_rate_bpm > 0

        # the belt ramps from standing to the start speed (1 km/h at 0.2 km/h/s: 5 s)
        c = chunks[-1]
        async with asyncio.timeout(20):
            while c.data.to_numpy()[0, SPEED] < 1.0 - 1e-6:
                c = await raw.next(10)
        # a task period of 4 station s (half a wall second): its features
        events.put(m.PeriodStart(period=1, kind="task", difficulty=4, duration_s=4.0))
        seen = c.first_sample
        while (await raw.next(10)).first_sample < seen + 4 * 200:
            pass
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=4))
        fv = await feats.next(10)
        assert fv.family == "gait" and fv.window == "period" and fv.period == 1
        assert fv.names == list(GAIT_NAMES) and all(fv.valid), fv.flags
        v = fv.as_dict()
        assert 3.5 < (fv.t_end_ns - fv.t_start_ns) / 1e9 < 5.0
        assert math.isclose(v["speed_mean_kmh"], 1.0, abs_tol=0.05)  # the start speed, reached
        assert v["guidance_mean"] == 1.0 and math.isclose(v["bws_mean"], 0.3, abs_tol=1e-6)
        assert 40 < v["cadence_mean_spm"] < 70 and v["power_pos_mean_w"] > 0
        assert 0.0 < v["effort_share"] < 1.0 and v["torque_abs_mean_nm"] > 0
        assert v["gait_deviation_deg"] < 1.0  # full guidance: the reference gait, sensor noise

        # the active source (rl) raises the speed: clipped to +0.5 and ramped at 0.2 km/h/s
        cmds.put(m.GaitCommand(source="rl", speed_kmh=2.0, period=1, reason="harder"))
        cmds.put(m.GaitCommand(source="ada", speed_kmh=0.5))  # not active: ignored
        cmds.put(m.GaitCommand(source="protocol", speed_kmh=0.5))  # forged: refused
        cmds.put(m.GaitCommand(source="rl", speed_kmh=3.3))  # above 3.2 km/h: refused
        speeds: list[float] = []
        async with asyncio.timeout(20):
            while not speeds or speeds[-1] < 1.5 - 1e-6:
                speeds.extend(float(x) for x in (await raw.next(10)).data.to_numpy()[:, SPEED])
        ramp = [s for s in speeds if 1.0 + 1e-6 < s < 1.5 - 1e-6]
        assert len(ramp) > 300  # 0.5 km/h at 0.2 km/h/s: 2.5 s, 500 rows
        steps = [b - a for a, b in itertools.pairwise(speeds)]
        assert max(steps) <= 0.2 / 200 + 1e-5 and min(steps) >= -1e-5  # never a jump
        ctl = await _control(bus, k.control("gait"))
        st = ctl.settings
        assert st["speed_set_kmh"] == "1.500" and st["controller"] == "rl"
        assert (st["commands_limited"], st["commands_refused"], st["commands_forged"]) == (
            "1", "1", "1",
        )  # fmt: skip
        assert st["ignored"] == "ada:1"
        stats = (await bus.query(k.stats("gait"), m.ServiceStats, timeout=3))[0].message
        assert {s.key: s.rejected for s in stats.keys}[k.command_gait()] == 2

        # control/gait: the operator's set (same safety), the controller switched
        bad = await _control(bus, k.control("gait"), speed_kmh="3.5")
        assert not bad.ok and "3.2 km/h" in bad.error and bad.settings["speed_set_kmh"] == "1.500"
        ok = await _control(bus, k.control("gait"), guidance="0.9", controller="ada")
        assert (
            ok.ok and ok.settings["guidance_set"] == "0.900" and ok.settings["controller"] == "ada"
        )
        wrong = await _control(bus, k.control("gait"), controller="nobody")
        assert not wrong.ok and wrong.settings["controller"] == "ada"
        cmds.put(m.GaitCommand(source="ada", speed_kmh=1.2, bws=math.nan))
        async with asyncio.timeout(10):
            while (await _control(bus, k.control("gait"))).settings["speed_set_kmh"] != "1.200":
                await raw.next(10)  # wait on the stream, not on a clock
        assert (await _control(bus, k.control("gait"))).settings["bws_set"] == "0.300"
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_a_start_speed_beyond_one_step_starts_under_the_refuse_policy(
    bus: Bus, station: StationConfig
) -> None:
    """``step_policy = "refuse"`` with a start speed two steps away: the service walks up
    to it in allowed steps instead of dying on its own first command; a rest stands the
    belt and the next task period walks again at that speed, in allowed steps too."""
    config = _config(station, step_policy="refuse", start_speed_kmh=1.0)
    k = config.keys()
    watch = bus.watch_alive(k.health("gait"))
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(Gait, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        settings = (await _control(bus, k.control("gait"))).settings
        assert float(settings["speed_set_kmh"]) == 1.0, settings
        # a rest stands, whoever is in charge (here rl); the next task period walks again
        raw = bus.subscribe(k.raw("gait"), m.SampleChunk, delivery="latest", maxlen=1)
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        assert await events.wait_matched(5)
        events.put(m.PeriodStart(period=0, kind="rest", difficulty=4, duration_s=10.0))
        await _until(bus, k, raw, speed_set_kmh="0.000")
        events.put(m.PeriodEnd(period=0, kind="rest", difficulty=4))
        events.put(m.PeriodStart(period=1, kind="task", difficulty=4, duration_s=10.0))
        await _until(bus, k, raw, speed_set_kmh="1.000", guidance_set="1.000")
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def _until(bus: Bus, k, raw, **want: str) -> dict[str, str]:  # type: ignore[no-untyped-def]
    """control/gait's settings once they show ``want`` (waiting on the stream, 10 s bound)."""
    async with asyncio.timeout(10):
        while True:
            st = (await _control(bus, k.control("gait"))).settings
            if all(st[n] == v for n, v in want.items()):
                return st
            await raw.next(10)


async def test_the_level_controller_follows_the_bridges_level_and_nothing_else(
    bus: Bus, station: StationConfig
) -> None:
    """``controller = "level"`` (under the refuse policy, so in allowed steps): standing at
    the start and through a rest, a task period at its level's speed and guidance (the gait
    levels), a level applied mid-period; every command on the bus ignored or refused."""
    config = _config(station, controller="level", step_policy="refuse")
    k = config.keys()
    watch = bus.watch_alive(k.health("gait"))
    raw = bus.subscribe(k.raw("gait"), m.SampleChunk, delivery="latest", maxlen=1)
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(Gait, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        cmds = bus.publisher(k.command_gait(), m.GaitCommand, congestion="block")
        assert await events.wait_matched(5) and await cmds.wait_matched(5)
        st = await _until(bus, k, raw, controller="level")
        assert st["speed_set_kmh"] == "0.000"  # a level session starts standing

        events.put(m.PeriodStart(period=0, kind="rest", difficulty=5, duration_s=10.0,
                                 level_min=1, level_max=7))  # fmt: skip
        events.put(m.PeriodEnd(period=0, kind="rest", difficulty=5))
        events.put(m.PeriodStart(period=1, kind="task", difficulty=5, duration_s=10.0,
                                 level_min=1, level_max=7))  # fmt: skip
        st = await _until(bus, k, raw, speed_set_kmh="2.333", guidance_set="0.600")
        assert st["bws_set"] == "0.000" and st["commands_refused"] == "0"
        cmds.put(m.GaitCommand(source="rl", speed_kmh=1.0))  # not the level: ignored
        cmds.put(m.GaitCommand(source="protocol", speed_kmh=1.0))  # forged: refused
        events.put(m.DifficultyApplied(period=1, level=7, previous=5, source="manual"))
        st = await _until(bus, k, raw, speed_set_kmh="3.000", guidance_set="0.400")
        assert st["ignored"] == "rl:1" and st["commands_forged"] == "1"
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=7))
        events.put(m.PeriodStart(period=2, kind="rest", difficulty=7, duration_s=10.0))
        await _until(bus, k, raw, speed_set_kmh="0.000", guidance_set="0.400")
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0
