"""The state estimator at the gait station over zenoh: a gait model's period row from
physio + gait (no haptic family, no game performance), the heart-rate residual online."""

from __future__ import annotations

import asyncio
import json
import math
from typing import Any

import msgspec
import numpy as np

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.features import GAIT_NAMES, PHYSIO_NAMES
from common.service import run_service
from services.state_estimator import hr_model as hm
from services.state_estimator.methods import make, save_model
from services.state_estimator.service import StateEstimator, _families_of
from services.state_estimator.variables import ALL_NAMES, GAIT_GROUPS, HR_RESIDUAL
from tests.integration.test_estimator_hr_model import PARAMS, _fv, _session_started
from tests.integration.test_state_estimator import T0, _running

#: what the rows below send: physio values (all 1.0 over the rest's 0.5, the heart rate
#: aside), gait means of a walk at 2.5 km/h, 40 W
PHYSIO = dict.fromkeys(PHYSIO_NAMES, 1.0)
REST = dict.fromkeys(PHYSIO_NAMES, 0.5)
GAIT = {n: 1.0 for n in GAIT_NAMES} | {"speed_mean_kmh": 2.5, "power_pos_mean_w": 40.0}
REST_GAIT = {n: 0.0 for n in GAIT_NAMES}


def _gait_model(tmp_path: Any, group: str, decides: str, threshold: float) -> Any:
    """A multivariate LDA of a gait group: "easier" (too hard) when ``decides`` is above
    ``threshold``, else "harder"; the other variables near the values sent below."""
    names = GAIT_GROUPS[group]
    base = {f"d_{n}": 0.5 for n in PHYSIO_NAMES} | GAIT
    rng = np.random.default_rng(0)
    X = np.array([base.get(n, 0.0) for n in names]) + rng.normal(scale=0.1, size=(300, len(names)))
    if "level" in names:  # any level, either answer
        X[:, names.index("level")] = rng.integers(1, 8, 300)
    col = names.index(decides)
    X[:, col] = rng.uniform(threshold - 20.0, threshold + 20.0, 300)
    y = np.where(X[:, col] > threshold, "easier", "harder")
    path = tmp_path / f"gait-{group}.npz"
    save_model(path, make("lda").fit(X, y), {"method": "lda", "group": group}, variables=names)
    return path


def test_a_gait_model_waits_for_gait_and_an_arm_model_does_not() -> None:
    assert _families_of(list(GAIT_GROUPS["all"])) == {"physio", "rest", "gait"}
    assert _families_of(list(GAIT_GROUPS["all_residual"])) == {"physio", "rest", "gait",
                                                               "hr_model"}  # fmt: skip
    assert _families_of(list(ALL_NAMES)) == {"physio", "rest", "haptic", "performance"}


async def test_a_gait_model_classifies_a_gait_row_and_commands_the_next_level(
    bus: Bus, station: StationConfig, tmp_path: Any
) -> None:
    """A period's physio and gait features and its level, no haptic family: the gait row is
    classified as soon as the gait features are in (a 30 s deadline: it waits for no
    haptic, nor for the game's balls), the answer fused, the next level commanded; the
    compact and fuzzy states go out without the arm's families."""
    path = _gait_model(tmp_path, "all", "d_mean_hr_bpm", 15.0)
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(path), "deadline_s": 30.0, "estimator": "gait",
        "answer_wait_s": 5.0}})  # fmt: skip
    k = config.keys()
    states = bus.subscribe(k.state("gait"), m.UserState)
    compact = bus.subscribe(k.state_compact(), m.CompactState)
    fuzzy = bus.subscribe(k.state_fuzzy(), m.FuzzyState)
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    async with _running(bus, config):
        pubs = [bus.publisher(k.game_events(), m.GameEvent, congestion="block"),
                bus.publisher(k.features("physio"), m.FeatureVector, congestion="block"),
                bus.publisher(k.features("gait"), m.FeatureVector, congestion="block")]  # fmt: skip
        for pub in pubs:
            assert await pub.wait_matched(5)
        events, physio, gait = pubs
        physio.put(_fv("physio", PHYSIO_NAMES, REST | {"mean_hr_bpm": 70.0}, "rest", 0, T0, 120))
        for period, hr, level in ((1, 75.0, 4), (2, 100.0, 6)):
            t0 = T0 + period * 240 * 10**9
            events.put(m.PeriodStart(period=period, kind="task", difficulty=level,
                                     duration_s=120.0))  # fmt: skip
            physio.put(_fv("physio", PHYSIO_NAMES, PHYSIO | {"mean_hr_bpm": hr}, "period",
                           period, t0, 120))  # fmt: skip
            events.put(m.PeriodEnd(period=period, kind="task", difficulty=level))
            # the gait last: a verdict before it would be unknown (a multivariate model)
            gait.put(_fv("gait", GAIT_NAMES, GAIT, "period", period, t0, 120))
            st = await states.next(8)
            assert st.period == period and st.reason == "", st
            want = ("too_easy", 1) if hr - 70.0 < 15.0 else ("too_hard", -1)
            assert (st.label, st.difficulty_delta) == want, st
            answer = "harder" if want[1] > 0 else "easier"
            events.put(m.PreferenceAnswer(period=period, answer=answer))
            cmd = await commands.next(8)
            assert cmd.period == period and f"answer {answer}" in cmd.reason
            assert (cmd.level > level) if want[1] > 0 else (cmd.level < level), cmd
            cs = await compact.next(5)
            values = dict(zip(cs.names, cs.values, strict=True))
            assert values["difficulty"] == level and values["d_mean_hr_bpm"] == hr - 70.0
            assert math.isnan(values["caught_pct"]) and math.isnan(values["balls"])
            fz = await fuzzy.next(5)  # no haptic family to wait for: effort is NaN
            assert fz.period == period and fz.arousal_valid and not fz.effort_valid
        reply = await bus.query(k.control("state_estimator"), m.ControlReply, timeout=3)
        settings = reply[0].message.settings
        assert settings["station"] == "gait" and settings["classified"] == "2"


async def test_the_residual_online_from_the_measured_resting_rate(
    bus: Bus, station: StationConfig, tmp_path: Any, caplog: Any
) -> None:
    """A model of ``all_residual``: the period's ``d_hr_residual_bpm`` is its residual
    minus the rest's, both from the service's own heart-rate model; the model's baseline is
    the session's measured resting heart rate (63 bpm), not the file's (65): the rest's
    residual is 0 and the load's prediction starts from 63. A heart rate 1 bpm above the
    load's prediction reads too easy, 12 above too hard.
    A residual model without ``hr_model_path`` stops the service at start."""
    model = _gait_model(tmp_path, "all_residual", HR_RESIDUAL, 5.0)
    hr_path = tmp_path / "hr.json"
    hr_path.write_text(json.dumps(hm.model_document(PARAMS, ("speed", "power"))))
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(model), "hr_model_path": str(hr_path), "deadline_s": 30.0,
        "estimator": "gait", "answer_wait_s": 0.0}})  # fmt: skip
    k = config.keys()
    states = bus.subscribe(k.state("gait"), m.UserState)
    hr_out = bus.subscribe(k.features("hr_model"), m.FeatureVector)
    want = hm.HeartRateModel(PARAMS, hr_rest=63.0)
    rest_pred = hm.period_prediction(want, 120.0)
    async with _running(bus, config):
        pubs = [bus.publisher(k.game_events(), m.GameEvent, congestion="block"),
                bus.publisher(k.features("physio"), m.FeatureVector, congestion="block"),
                bus.publisher(k.features("gait"), m.FeatureVector, congestion="block")]  # fmt: skip
        for pub in pubs:
            assert await pub.wait_matched(5)
        events, physio, gait = pubs
        events.put(m.PeriodStart(period=0, kind="rest", difficulty=4, duration_s=120.0))
        events.put(m.PeriodEnd(period=0, kind="rest", difficulty=4))
        await _session_started(bus, k)  # the session's start clears the pending features
        physio.put(_fv("physio", PHYSIO_NAMES, REST | {"mean_hr_bpm": 63.0}, "rest", 0, T0, 120))
        gait.put(_fv("gait", GAIT_NAMES, REST_GAIT, "rest", 0, T0, 120))
        rest = await hr_out.next(5)
        assert rest.window == "rest" and rest.values == [63.0, 0.0] and rest_pred == 63.0
        for period, above, label in ((1, 1.0, "too_easy"), (2, 12.0, "too_hard")):
            pred = hm.period_prediction(want, 120.0, speed=2.5, power=40.0)
            hr = pred + above
            t0 = T0 + period * 120 * 10**9
            events.put(m.PeriodStart(period=period, kind="task", difficulty=4,
                                     duration_s=120.0))  # fmt: skip
            gait.put(_fv("gait", GAIT_NAMES, GAIT, "period", period, t0, 120))
            physio.put(_fv("physio", PHYSIO_NAMES, PHYSIO | {"mean_hr_bpm": hr}, "period",
                           period, t0, 120))  # fmt: skip
            events.put(m.PeriodEnd(period=period, kind="task", difficulty=4))
            out = await hr_out.next(5)
            assert out.period == period and abs(out.values[0] - pred) < 1e-9
            assert abs(out.values[1] - above) < 1e-9
            st = await states.next(8)
            assert (st.period, st.label) == (period, label), st
        reply = await bus.query(k.control("state_estimator"), m.ControlReply, timeout=3)
        assert reply[0].message.settings["hr_rest"] == "measured"
    bad = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(model)}})  # fmt: skip
    assert await asyncio.wait_for(run_service(StateEstimator, bad, install_signals=False), 10) == 2
    assert f"uses {HR_RESIDUAL}: set hr_model_path" in caplog.text


async def test_the_packaged_gait_model_classifies_a_walk(bus: Bus, station: StationConfig) -> None:
    """``models/gait.npz`` (a station file's ``model_path``) is a gait model: the service
    builds gait rows for it and gives a walking period a verdict, voting with what is valid."""
    from services.state_estimator.settings import GAIT_MODEL

    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(GAIT_MODEL), "deadline_s": 30.0, "answer_wait_s": 0.0}})  # fmt: skip
    k = config.keys()
    states = bus.subscribe(k.state("fusion"), m.UserState)
    async with _running(bus, config):
        pubs = [bus.publisher(k.game_events(), m.GameEvent, congestion="block"),
                bus.publisher(k.features("physio"), m.FeatureVector, congestion="block"),
                bus.publisher(k.features("gait"), m.FeatureVector, congestion="block")]  # fmt: skip
        for pub in pubs:
            assert await pub.wait_matched(5)
        events, physio, gait = pubs
        physio.put(_fv("physio", PHYSIO_NAMES, REST | {"mean_hr_bpm": 70.0}, "rest", 0, T0, 120))
        events.put(m.PeriodStart(period=1, kind="task", difficulty=4, duration_s=120.0))
        physio.put(_fv("physio", PHYSIO_NAMES, PHYSIO | {"mean_hr_bpm": 90.0}, "period", 1,
                       T0, 120))  # fmt: skip
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=4))
        gait.put(_fv("gait", GAIT_NAMES, GAIT, "period", 1, T0, 120))
        st = await states.next(8)
        assert st.period == 1 and st.label in ("too_easy", "too_hard") and st.reason == ""
        assert st.vote_names == list(GAIT_GROUPS["all"]) and math.isfinite(st.decision)
