"""The gait game over the wire: sim_game in gait mode against a real scenario bridge, its
player a stand-in for the gait service's walker on ``sim/subject``."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time

import msgspec
import pytest

from common import messages as m
from common.bus import Bus
from common.config import ClockSettings, StationConfig
from common.service import run_service
from services.scenario_bridge.service import ScenarioBridge
from services.sim_game.service import SimGameService

SCALE = 16.0  # station seconds per wall second
PERIODS = 2
BELT_KMH = 3.0
CHALLENGE = 4.0  # far above the band: p_reach 0.03


def _walker(seq: int) -> m.SubjectLatent:
    """An over-challenged walker, as the gait service would publish it (answer_noise 0: its
    answer is "easier" with probability 0.9997)."""
    return m.SubjectLatent(
        seq=seq, subject="test-walker", population="chronic_stroke", difficulty=BELT_KMH,
        skill=2.0, challenge=CHALLENGE, arousal=0.7, valence=0.0, effort=0.9, fatigue=0.1,
        p_catch=math.nan, p_place=math.nan, heart_rate_bpm=110.0, hrv_scale=0.6,
        lf_hf_ratio=2.5, scl_us=8.0, scr_rate_per_min=5.0, scr_amplitude_us=0.3,
        resp_rate_bpm=22.0, resp_depth=1.5, skin_temp_c=32.5, impairment=0.6, band=1.0,
        model="walker", recent_challenge=CHALLENGE, answer_noise=0.0,
    )  # fmt: skip


async def test_the_gait_game_plays_a_session_on_the_walkers_latents(
    bus: Bus, station: StationConfig, caplog: pytest.LogCaptureFixture
) -> None:
    """The bridge's performance is the navigation task's (targets at the walker's belt speed,
    few reached by an over-challenged walker), its answers "easier", and sim_game publishes
    nothing on sim/subject."""
    caplog.set_level(logging.INFO, logger="mimics.scenario_bridge")
    clock = ClockSettings(scale=SCALE, epoch_ns=time.time_ns())
    bridge_settings = {
        "port": 0, "wait_for": [], "rest_s": 1.0, "n_periods": PERIODS, "period_s": 12.0,
        "answer_timeout_s": 4.0, "deadline_s": 4.0, "controller": "fixed", "fixed_level": 1,
        "start_level": 1,
    }  # fmt: skip
    config = msgspec.structs.replace(
        station, clock=clock, service={"scenario_bridge": bridge_settings}
    )
    k = config.keys()
    bus.time_ns = config.station_clock().time_ns
    events = bus.subscribe(k.game_events(), m.GameEvent, maxlen=10_000)
    perf = bus.subscribe(k.features("performance"), m.FeatureVector)
    heard = bus.subscribe(k.sim_subject(), m.SubjectLatent, maxlen=10_000)
    watch = bus.watch_alive(k.health("scenario_bridge"))
    game_alive = bus.watch_alive(k.health("sim_game"))
    walker = bus.publisher(k.sim_subject(), m.SubjectLatent, congestion="drop")
    stop = asyncio.Event()
    bridge = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )

    async def walk() -> None:
        # the gait service's 10 Hz of station time (every 0.8 station s here)
        for seq in range(1_000_000):
            walker.put(_walker(seq))
            await asyncio.sleep(0.05)

    walking = asyncio.create_task(walk())
    try:
        assert (await watch.next(15))[1] is True
        reply = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        url = f"ws://127.0.0.1:{reply[0].message.settings['port']}"
        game_config = msgspec.structs.replace(
            config, service={"sim_game": {"game": "gait", "url": url, "seed": 5}}
        )
        game = asyncio.create_task(run_service(SimGameService, game_config, install_signals=False))
        assert (await game_alive.next(15))[1] is True
        fvs = [await perf.next(15) for _ in range(PERIODS)]
        assert await asyncio.wait_for(game, 15) == 0  # the session ended: so did the game
        # the last answer may still be on its way through the router: wait for it (bounded)
        evs: list[m.Message] = []
        async with asyncio.timeout(10):
            while sum(isinstance(e, m.PreferenceAnswer) for e in evs) < PERIODS:
                evs.append(await events.next(10))
    finally:
        walking.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await walking
        stop.set()
        assert await asyncio.wait_for(bridge, 10) == 0

    evs += events.take_pending()
    spawns = [e for e in evs if isinstance(e, m.Spawn)]
    answers = [e for e in evs if isinstance(e, m.PreferenceAnswer)]
    total = reached = 0
    for fv in fvs:
        v = fv.as_dict()
        mine = [s for s in spawns if s.period == fv.period]
        assert v["balls"] == len(mine) >= 4, (fv.period, v)  # ~7 targets in 12 s at 3 km/h
        total += len(mine)
        reached += round(v["balls"] * v["caught_pct"] / 100.0)
    assert reached <= 0.3 * total, (reached, total)  # the over-challenged walker misses
    assert sum(isinstance(e, m.Catch) for e in evs) == reached
    assert all(s.speed == pytest.approx(BELT_KMH / 3.6) for s in spawns)  # the walker's belt
    assert [a.answer for a in answers] == ["easier"] * PERIODS
    # everything on sim/subject was the stand-in walker's: the game published none
    latents = heard.take_pending()
    assert latents and {x.subject for x in latents} == {"test-walker"}
    assert any("with mimics-gait-game" in r.getMessage() for r in caplog.records)
