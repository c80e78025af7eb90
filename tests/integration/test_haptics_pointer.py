"""The haptics service with the pointer device: a scripted reach and transport over zenoh."""

from __future__ import annotations

import asyncio
import math
import time

import msgspec
import numpy as np

from common import messages as m
from common.bus import Bus, IncomingQuery
from common.config import ClockSettings, StationConfig
from common.service import run_service
from services.haptics.devices.pointer import UNMEASURED_PARAMETERS, UNMEASURED_VARIABLES
from services.haptics.service import Haptics

SCALE = 4.0
RATE = 60.0
HOME, CATCH, BASKET = np.array([0.0, 0.05]), np.array([0.1, 0.2]), np.array([0.25, 0.10])
D = float(np.linalg.norm(CATCH - HOME))  # both legs are 0.180 m
REACH = (0.9, 0.6)  # start, duration (s after the script's start)
TRANSPORT = (1.6, 0.8)
SPAWN_S, CATCH_S, PLACE_S, END_S = 0.5, 1.5, 2.5, 3.5


def _minjerk(a: np.ndarray, b: np.ndarray, t0: float, dur: float, t: float) -> np.ndarray:
    s = min(max((t - t0) / dur, 0.0), 1.0)
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def _pointer(t: float) -> np.ndarray:
    if t < TRANSPORT[0]:
        return _minjerk(HOME, CATCH, *REACH, t)
    return _minjerk(CATCH, BASKET, *TRANSPORT, t)


async def test_pointer_trial_assistance_and_what_a_pointer_cannot_measure(
    bus: Bus, station: StationConfig
) -> None:
    clock = ClockSettings(scale=SCALE, epoch_ns=time.time_ns())
    settings = {"source": "pointer", "chunk_s": 0.05, "stale_s": 0.5,
                "sliding_window_s": 2.0, "sliding_step_s": 1.0}  # fmt: skip
    config = msgspec.structs.replace(station, clock=clock, service={"haptics": settings})
    sc = config.station_clock()
    bus.time_ns = sc.time_ns  # the events are stamped on the station clock, as the bridge's
    k = config.keys()
    info = m.StreamInfo(device="pointer", kind="pointer", source="browser", rate=RATE,
                        channels=["x", "y", "gap"], units=["m", "m", "1"])  # fmt: skip

    async def serve_info(_q: IncomingQuery) -> m.Message:
        return info

    bus.serve(k.info("pointer"), serve_info)
    watch = bus.watch_alive(k.health("haptics"))
    trials = bus.subscribe(k.haptics_trial(), m.TrialParameters)
    feats = bus.subscribe(k.features("haptic"), m.FeatureVector)
    assist = bus.subscribe(k.haptics_assistance(), m.AssistanceState, maxlen=10_000)
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(Haptics, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        raw = bus.publisher(k.raw("pointer"), m.SampleChunk, congestion="block")
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        assert await raw.wait_matched(5) and await events.wait_matched(5)
        start_ns = sc.time_ns()
        script = [
            (0.2, m.PeriodStart(period=1, kind="task", difficulty=3, duration_s=3.0)),
            (SPAWN_S, m.Spawn(ball=5, period=1, difficulty=3, speed=0.4, x=0.1)),
            (CATCH_S, m.Catch(ball=5, period=1)),
            (PLACE_S, m.Place(ball=5, period=1, success=True, error_m=0.0)),
            (END_S, m.PeriodEnd(period=1, kind="task", difficulty=3)),
        ]
        sent = 0  # grid samples published
        while True:  # the browser and the bridge: a chunk every 50 ms, events on time
            now = (sc.time_ns() - start_ns) / 1e9
            n = math.floor(now * RATE) + 1
            if n > sent:
                rows = np.array([[*_pointer(i / RATE), 0.0] for i in range(sent, n)], np.float32)
                raw.put(m.SampleChunk(device="pointer", rate=RATE, first_sample=sent,
                                      t0_ns=start_ns + round(sent * 1e9 / RATE),
                                      data=m.NDArray.from_numpy(rows)))  # fmt: skip
                sent = n
            while script and script[0][0] <= now:
                events.put(script.pop(0)[1])
            if now > END_S + 0.3:
                break
            await asyncio.sleep(sc.real_s(0.02))

        got: list[m.TrialParameters] = []
        async with asyncio.timeout(10):
            while not {5, -1} <= {t.trial for t in got}:
                got.append(await trials.next(10))
        tr = next(t for t in got if t.trial == 5)
        v = dict(zip(tr.names, tr.values, strict=True))
        fl = dict(zip(tr.names, tr.flags, strict=True))
        # the scripted movement: 0.180 m legs, minimum-jerk peaks 1.875 D / T
        assert abs(v["reach_duration_s"] - (CATCH_S - SPAWN_S)) < 0.06
        assert abs(v["transport_duration_s"] - (PLACE_S - CATCH_S)) < 0.06
        assert abs(v["reach_path_m"] - D) < 0.03 * D
        assert abs(v["transport_path_m"] - D) < 0.03 * D
        assert abs(v["reach_peak_speed_ms"] - 1.875 * D / REACH[1]) < 0.05 * 1.875 * D / REACH[1]
        peak_t = 1.875 * D / TRANSPORT[1]
        assert abs(v["transport_peak_speed_ms"] - peak_t) < 0.05 * peak_t
        assert math.isfinite(v["deviation_error"]) and v["deviation_error"] < 0.05  # straight
        for name in UNMEASURED_PARAMETERS:
            assert math.isnan(v[name]) and fl[name] == "not_measured", name
        assert tr.success and tr.period == 1
        print(
            "pointer trial:",
            {n: round(x, 4) for n, x in v.items() if math.isfinite(x)},
            f"scripted D={D:.4f} m, peaks {1.875 * D / REACH[1]:.4f}, {peak_t:.4f} m/s",
        )

        fv: list[m.FeatureVector] = []
        async with asyncio.timeout(10):
            while not any(f.window == "period" for f in fv):
                fv.append(await feats.next(10))
        period = next(f for f in fv if f.window == "period")
        pf = dict(zip(period.names, period.flags, strict=True))
        assert period.valid[period.names.index("velocity_mean_ms")]
        for name in UNMEASURED_VARIABLES:
            assert not period.valid[period.names.index(name)] and pf[name] == "not_measured"

        states: list[m.AssistanceState] = []  # queued since the start (maxlen 10 000)
        async with asyncio.timeout(5):
            while not any(s.force > 0 for s in states):
                states.append(await assist.next(5))
        forces = [s.force for s in states]
        assert forces and all(math.isfinite(f) for f in forces) and max(forces) > 0.0
        print(f"assistance: {len(forces)} states, peak would-be force {max(forces):.2f} N")

        # the tab closed: no chunks; after stale_s the device is stale, rows not invented
        async with asyncio.timeout(10):
            while True:
                reply = await bus.query(k.control("haptics"), m.ControlReply,
                                        payload=m.ControlRequest(set={}), timeout=3)  # fmt: skip
                values = reply[0].message.settings
                if values.get("pointer_stale") == "true":
                    break
                await asyncio.sleep(sc.real_s(0.1))
        assert int(values["pointer_rows_missing"]) > 0
        async with asyncio.timeout(5):  # the queue holds older states: the stale one comes
            while not (await assist.next(5)).stale:
                pass
    finally:
        stop.set()
        await asyncio.wait_for(runner, 10)
