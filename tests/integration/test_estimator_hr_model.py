"""The estimator's heart-rate model over zenoh: physio + gait of a period → features/hr_model."""

from __future__ import annotations

import asyncio
import json
import math

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.features import GAIT_NAMES, PHYSIO_NAMES
from common.service import run_service
from services.state_estimator import hr_model as hm
from services.state_estimator.service import StateEstimator
from tests.integration.test_state_estimator import T0, _running

PARAMS = hm.HrParams(hr_rest=65.0, k_speed=3.0, k_accel=2.0, k_power=0.1,
                     k_fatigue_speed=0.5, k_fatigue_power=0.02, t_fatigue=1200.0)  # fmt: skip


def _fv(family: str, names: tuple[str, ...], values: dict[str, float], window: str,
        period: int, t0: int, seconds: float) -> m.FeatureVector:  # fmt: skip
    row = [values.get(n, math.nan) for n in names]
    return m.FeatureVector(
        family=family, window=window, t_start_ns=t0, t_end_ns=t0 + int(seconds * 1e9),
        names=list(names), values=row, valid=[math.isfinite(v) for v in row], period=period,
    )  # fmt: skip


def _model_file(tmp_path):  # type: ignore[no-untyped-def]
    path = tmp_path / "hr.json"
    path.write_text(json.dumps(hm.model_document(PARAMS, ("speed", "power"))), encoding="utf-8")
    return path


async def _session_started(bus: Bus, k) -> None:  # type: ignore[no-untyped-def]
    """Until the estimator reports a session (its figures appear in control), 10 s bound."""
    for _ in range(200):
        reply = await bus.query(k.control("state_estimator"), m.ControlReply, timeout=3)
        if reply and "decided" in reply[0].message.settings:
            return
        await asyncio.sleep(0.05)
    raise AssertionError("the estimator never started the session")


async def test_each_period_publishes_the_predicted_heart_rate_and_the_residual(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """A rest and a task period, each physio + gait: the model, stepped through each with
    the period's means held over its duration and its state carried over, gives the
    prediction; the residual is the recorded mean heart rate minus it. Its baseline is the
    session's measured resting heart rate (63 bpm), not the file's (65): the rest's
    residual is 0."""
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "hr_model_path": str(_model_file(tmp_path)), "deadline_s": 1.0}})  # fmt: skip
    k = config.keys()
    out = bus.subscribe(k.features("hr_model"), m.FeatureVector)
    want = hm.HeartRateModel(PARAMS, hr_rest=63.0)  # the rest's recorded mean
    rest_pred = hm.period_prediction(want, 120.0, speed=0.0, power=0.0)
    task_pred = hm.period_prediction(want, 240.0, speed=2.5, power=40.0)
    async with _running(bus, config):
        pubs = [bus.publisher(k.game_events(), m.GameEvent, congestion="block"),
                bus.publisher(k.features("physio"), m.FeatureVector, congestion="block"),
                bus.publisher(k.features("gait"), m.FeatureVector, congestion="block")]  # fmt: skip
        for pub in pubs:
            assert await pub.wait_matched(5)
        events, physio, gait = pubs
        events.put(m.PeriodStart(period=0, kind="rest", difficulty=5, duration_s=120.0))
        events.put(m.PeriodEnd(period=0, kind="rest", difficulty=5))
        # a session's start clears what is pending; the inputs are separate queues, so the
        # features must not be handled before the start (in a real session they come 2 min
        # after it)
        await _session_started(bus, k)
        physio.put(_fv("physio", PHYSIO_NAMES, {"mean_hr_bpm": 63.0}, "rest", 0, T0, 120))
        gait.put(_fv("gait", GAIT_NAMES, {"speed_mean_kmh": 0.0, "power_pos_mean_w": 0.0},
                     "rest", 0, T0, 120))  # fmt: skip
        rest = await out.next(5)
        assert (rest.family, rest.window, rest.period) == ("hr_model", "rest", 0)
        assert rest.names == ["hr_predicted_bpm", "hr_residual_bpm"] and all(rest.valid)
        assert rest.values == [rest_pred, 0.0] and rest_pred == 63.0

        events.put(m.PeriodStart(period=1, kind="task", difficulty=5, duration_s=240.0))
        t1 = T0 + 120 * 10**9
        # the gait first this time: the order of arrival does not matter
        gait.put(_fv("gait", GAIT_NAMES, {"speed_mean_kmh": 2.5, "power_pos_mean_w": 40.0},
                     "period", 1, t1, 240))  # fmt: skip
        physio.put(_fv("physio", PHYSIO_NAMES, {"mean_hr_bpm": 90.0}, "period", 1, t1, 240))
        task = await out.next(5)
        assert (task.window, task.period) == ("period", 1) and all(task.valid)
        assert abs(task.values[0] - task_pred) < 1e-9
        assert abs(task.values[1] - (90.0 - task_pred)) < 1e-9
        assert task_pred > rest_pred  # the load raised it

        # an invalid input: published invalid, the model not stepped
        gait.put(_fv("gait", GAIT_NAMES, {"speed_mean_kmh": 2.5}, "period", 2, t1, 240))
        physio.put(_fv("physio", PHYSIO_NAMES, {"mean_hr_bpm": 90.0}, "period", 2, t1, 240))
        bad = await out.next(5)
        assert bad.period == 2 and bad.valid == [False, False]
        assert bad.flags[0] == "invalid power_pos_mean_w"
        reply = await bus.query(k.control("state_estimator"), m.ControlReply, timeout=3)
        assert reply[0].message.settings["hr_model"] == "3"
        assert reply[0].message.settings["hr_rest"] == "measured"


async def test_off_by_default_and_a_bad_model_file_stops_the_service(
    bus: Bus, station: StationConfig, tmp_path, caplog
) -> None:  # type: ignore[no-untyped-def]
    async with _running(bus, station):
        reply = await bus.query(station.keys().control("state_estimator"), m.ControlReply,
                                timeout=3)  # fmt: skip
        assert reply[0].message.settings["hr_model"] == "off"
    path = tmp_path / "broken.json"
    path.write_text('{"format": "something else"}', encoding="utf-8")
    bad = msgspec.structs.replace(station, service={"state_estimator": {
        "hr_model_path": str(path)}})  # fmt: skip
    assert await asyncio.wait_for(run_service(StateEstimator, bad, install_signals=False), 10) == 2
    assert "broken.json" in caplog.text and "not a heart-rate model" in caplog.text
