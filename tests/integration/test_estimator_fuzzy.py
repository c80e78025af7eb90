"""The state estimator over zenoh publishes a period's fuzzy arousal, valence and effort
on ``state/fuzzy``, NaN where an input is missing, and never lets it break the verdict."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from typing import Any

import msgspec
import pytest

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.features import HAPTIC_NAMES, PERIOD_NAMES, PHYSIO_NAMES
from common.keys import Keys
from common.service import run_service
from services.state_estimator.fuzzy import INPUT_NAMES, FuzzyEstimator
from services.state_estimator.service import StateEstimator

T0 = 1_700_000_000 * 10**9
# the packaged model (a vote over all 33 variables) waits for every family, then votes
REST = {"scl_mean_us": 4.0, "resp_rate_mean_bpm": 14.0, "temp_mean_c": 33.0}
TASK = {"scl_mean_us": 6.0, "resp_rate_mean_bpm": 20.0, "temp_mean_c": 32.9}


def _fv(family: str, names: tuple[str, ...], values: dict[str, float], window: str,
        period: int) -> m.FeatureVector:  # fmt: skip
    vals = [float(values.get(n, 1.0)) for n in names]
    return m.FeatureVector(
        family=family, window=window, t_start_ns=T0, t_end_ns=T0 + 60 * 10**9,
        names=list(names), values=vals, valid=[True] * len(vals), period=period,
    )  # fmt: skip


@contextlib.asynccontextmanager
async def _running(bus: Bus, config: StationConfig) -> AsyncIterator[tuple[Any, ...]]:
    """The estimator alive on ``config``, with publishers of its inputs it has matched."""
    k: Keys = config.keys()
    watch = bus.watch_alive(k.health("state_estimator"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(StateEstimator, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True
        pubs = (
            bus.publisher(k.game_events(), m.GameEvent, congestion="block"),
            bus.publisher(k.features("physio"), m.FeatureVector, congestion="block"),
            bus.publisher(k.features("haptic"), m.FeatureVector, congestion="block"),
            bus.publisher(k.haptics_trial(), m.TrialParameters, congestion="block"),
        )
        for pub in pubs:
            assert await pub.wait_matched(5)
        yield pubs
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


def _period(pubs: tuple[Any, ...], period: int, *, haptic: dict[str, float] | None) -> None:
    events, physio, hap, trials = pubs
    events.put(m.PeriodStart(period=period, kind="task", difficulty=4, duration_s=60.0))
    physio.put(_fv("physio", PHYSIO_NAMES, TASK, "period", period))
    if haptic is not None:
        hap.put(_fv("haptic", HAPTIC_NAMES, haptic, "period", period))
    agg = [math.nan] * len(PERIOD_NAMES)
    agg[0], agg[1] = 0.9, 0.9
    trials.put(m.TrialParameters(trial=-1, period=period, t_start_ns=T0, t_end_ns=T0 + 1,
                                 success=False, names=list(PERIOD_NAMES), values=agg))  # fmt: skip
    events.put(m.PeriodEnd(period=period, kind="task", difficulty=4))


async def _control(bus: Bus, k: Keys) -> dict[str, str]:
    reply = await bus.query(k.control("state_estimator"), m.ControlReply, timeout=3)
    return reply[0].message.settings


async def test_a_period_gives_its_fuzzy_state_and_a_missing_robot_no_effort(
    bus: Bus, station: StationConfig
) -> None:
    """Period 1 (every family): a FuzzyState with all three outputs, its inputs relative
    to the rest and, for effort, to this first period itself (no change: effort 0.5).
    Period 2 without the haptic family: at the deadline, effort NaN and flagged, arousal
    and valence as before; period 3 with the robot again: effort from the change."""
    config = msgspec.structs.replace(
        station, service={"state_estimator": {"deadline_s": 1.0, "answer_wait_s": 0.0}}
    )
    k = config.keys()
    fuzzy = bus.subscribe(k.state_fuzzy(), m.FuzzyState)
    states = bus.subscribe(k.state("fusion"), m.UserState)
    async with _running(bus, config) as pubs:
        pubs[1].put(_fv("physio", PHYSIO_NAMES, REST, "rest", 0))
        _period(pubs, 1, haptic={"force_mean_n": 3.0, "velocity_mean_ms": 0.2})
        fs = await fuzzy.next(5)
        assert fs.period == 1 and (fs.arousal_valid, fs.valence_valid, fs.effort_valid) == (
            True, True, True,
        )  # fmt: skip
        x = dict(zip(fs.names, fs.values, strict=True))
        assert fs.names == list(INPUT_NAMES) and all(fs.valid) and fs.reason == ""
        assert x["scl_change_pct"] == pytest.approx(50.0)
        assert x["resp_change_bpm"] == pytest.approx(6.0)
        assert x["force_change_pct"] == 0.0 and fs.effort == pytest.approx(0.5)
        assert fs.arousal > 0.7  # SCL +50 %, breathing +6/min: high
        assert (await states.next(5)).period == 1  # the verdict as ever

        _period(pubs, 2, haptic=None)
        fs = await fuzzy.next(5)  # at the 1 s deadline
        assert fs.period == 2 and math.isnan(fs.effort) and not fs.effort_valid
        assert fs.arousal_valid and fs.valence_valid and "missing haptic" in fs.reason

        _period(pubs, 3, haptic={"force_mean_n": 4.5, "velocity_mean_ms": 0.3})
        fs = await fuzzy.next(5)
        assert fs.period == 3 and fs.effort_valid and fs.effort > 0.7  # +50 % on period 1
        settings = await _control(bus, k)
        assert settings["fuzzy"] == "3" and settings["fuzzy_failed"] == "0"


async def test_a_failing_fuzzy_inference_is_counted_and_the_verdict_goes_on(
    bus: Bus, station: StationConfig, monkeypatch: pytest.MonkeyPatch, caplog
) -> None:  # type: ignore[no-untyped-def]
    """An exception in the fuzzy inference is logged and counted; the period's UserState
    is still published and the service keeps running."""

    def boom(self: FuzzyEstimator, inputs: Any) -> Any:
        raise RuntimeError("fuzzy exploded")

    monkeypatch.setattr(FuzzyEstimator, "estimate", boom)
    config = msgspec.structs.replace(
        station, service={"state_estimator": {"deadline_s": 1.0, "answer_wait_s": 0.0}}
    )
    k = config.keys()
    states = bus.subscribe(k.state("fusion"), m.UserState)
    async with _running(bus, config) as pubs:
        pubs[1].put(_fv("physio", PHYSIO_NAMES, REST, "rest", 0))
        for period in (1, 2):
            _period(pubs, period, haptic={"force_mean_n": 3.0, "velocity_mean_ms": 0.2})
            st = await states.next(5)
            assert st.period == period and st.label != "unknown"
        settings = await _control(bus, k)
        assert settings["fuzzy_failed"] == "2" and settings["fuzzy"] == "0"
    assert "fuzzy inference failed" in caplog.text


async def test_fuzzy_off_publishes_nothing_on_state_fuzzy(bus: Bus, station: StationConfig) -> None:
    """``fuzzy = false``: the verdict as ever, and no FuzzyState (control says ``off``)."""
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "deadline_s": 1.0, "answer_wait_s": 0.0, "fuzzy": False}})  # fmt: skip
    k = config.keys()
    fuzzy = bus.subscribe(k.state_fuzzy(), m.FuzzyState)
    states = bus.subscribe(k.state("fusion"), m.UserState)
    async with _running(bus, config) as pubs:
        pubs[1].put(_fv("physio", PHYSIO_NAMES, REST, "rest", 0))
        _period(pubs, 1, haptic={"force_mean_n": 3.0, "velocity_mean_ms": 0.2})
        assert (await states.next(5)).period == 1
        assert (await _control(bus, k))["fuzzy"] == "off"
    assert fuzzy.take_pending() == []  # nothing arrived while the service ran
