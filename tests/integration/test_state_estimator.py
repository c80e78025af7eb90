"""The state estimator over zenoh: a period's three families → UserState, compact, command."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from typing import Any

import msgspec
import numpy as np
import pytest

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.features import HAPTIC_NAMES, PERIOD_NAMES, PHYSIO_NAMES
from common.keys import Keys
from common.service import run_service
from services.state_estimator.methods import make, save_model
from services.state_estimator.service import StateEstimator
from services.state_estimator.variables import ALL_NAMES, GROUPS

T0 = 1_700_000_000 * 10**9


def _fv(family: str, names: tuple[str, ...], values: list[float], window: str, period: int):  # type: ignore[no-untyped-def]
    return m.FeatureVector(
        family=family, window=window, t_start_ns=T0, t_end_ns=T0 + 60 * 10**9,
        names=list(names), values=values, valid=[math.isfinite(v) for v in values],
        period=period,
    )  # fmt: skip


def _model(tmp_path, method: str, vote: bool):  # type: ignore[no-untyped-def]
    """A model of the performance+haptics group: "harder" when the subject caught a lot."""
    names = GROUPS["performance+haptics"]
    rng = np.random.default_rng(0)
    # rows like the ones sent below (difficulty 5, periods 1-3, haptics 0.5, all caught
    # balls placed), with noise, and the catching rate deciding the answer
    base = np.array([5.0, 2.0, 0.0, 100.0, 0.0] + [0.5] * len(HAPTIC_NAMES))
    X = base + rng.normal(scale=0.1, size=(200, len(names)))
    caught = names.index("caught_pct")
    X[:, caught] = rng.uniform(0, 100, 200)
    X[:, names.index("caught_placed_pct")] = X[:, caught]
    X[:, names.index("period")] = rng.integers(1, 4, 200)  # the periods sent, 1-3
    y = np.where(X[:, caught] > 50, "harder", "easier")
    est = make(method, vote=vote).fit(X, y)
    path = tmp_path / f"{method}{'-vote' if vote else ''}.npz"
    save_model(path, est, {"method": method, "group": "performance+haptics"}, variables=names)
    return path


async def _period(events, physio, haptic, trials, *, period: int, ce: float,  # type: ignore[no-untyped-def]
                  with_haptic: bool = True, levels: tuple[int, int] = (0, 0),
                  families_first: bool = False) -> None:  # fmt: skip
    start = m.PeriodStart(period=period, kind="task", difficulty=5, duration_s=60.0,
                          level_min=levels[0], level_max=levels[1])  # fmt: skip
    if not families_first:
        events.put(start)
    physio.put(_fv("physio", PHYSIO_NAMES, [1.0] * 20, "period", period))
    if with_haptic:
        haptic.put(_fv("haptic", HAPTIC_NAMES, [0.5] * 8, "period", period))
    agg = [math.nan] * len(PERIOD_NAMES)
    agg[0], agg[1] = ce, 1.0
    trials.put(m.TrialParameters(trial=-1, period=period, t_start_ns=T0, t_end_ns=T0 + 1,
                                 success=False, names=list(PERIOD_NAMES), values=agg))  # fmt: skip
    if families_first:  # they overtook the PeriodStart (other keys, other routes)
        events.put(start)
    events.put(m.PeriodEnd(period=period, kind="task", difficulty=5))


async def _inputs(bus: Bus, k: Keys) -> tuple[Any, Any, Any, Any]:
    """The estimator's inputs (game events, physio and haptic features, trials), each
    matched by the running service."""
    pubs = (
        bus.publisher(k.game_events(), m.GameEvent, congestion="block"),
        bus.publisher(k.features("physio"), m.FeatureVector, congestion="block"),
        bus.publisher(k.features("haptic"), m.FeatureVector, congestion="block"),
        bus.publisher(k.haptics_trial(), m.TrialParameters, congestion="block"),
    )
    for pub in pubs:
        assert await pub.wait_matched(5)
    return pubs


@contextlib.asynccontextmanager
async def _running(bus: Bus, config: StationConfig) -> AsyncIterator[None]:
    """The estimator service alive on ``config`` for the block, then stopped cleanly."""
    watch = bus.watch_alive(config.keys().health("state_estimator"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(StateEstimator, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True
        yield
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_estimator_classifies_fuses_the_answer_learns_and_says_unknown(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """Verdict, then the person's answer: ada fuses both into the band estimate and
    commands once both are in; the model learns from the answer; UserState and control
    report the updates and the agreement; unknown without an answer commands nothing."""
    path = _model(tmp_path, "kalda", vote=False)
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(path), "deadline_s": 2.5, "estimator": "kalda",
        "answer_wait_s": 2.0}})  # fmt: skip
    k = config.keys()
    states = bus.subscribe(k.state("kalda"), m.UserState)
    compact = bus.subscribe(k.state_compact(), m.CompactState)
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)

    async def control() -> dict[str, str]:
        reply = await bus.query(k.control("state_estimator"), m.ControlReply, timeout=3)
        return reply[0].message.settings

    async with _running(bus, config):
        events, physio, haptic, trials = await _inputs(bus, k)
        physio.put(_fv("physio", PHYSIO_NAMES, [0.0] * 20, "rest", 0))

        # caught a lot, and the person says "harder": both readings say the band is above 5
        await _period(events, physio, haptic, trials, period=1, ce=0.95)
        st = await states.next(5)
        assert (st.period, st.label, st.difficulty_delta) == (1, "too_easy", 1)
        assert st.decision > 0 and st.classes == ["too_hard", "too_easy"]
        assert (st.updates, st.answered) == (0, 0) and math.isnan(st.agreement)
        events.put(m.PreferenceAnswer(period=1, answer="harder"))
        cmd = await commands.next(5)
        assert (cmd.source, cmd.period) == ("ada", 1) and 6 <= cmd.level <= 7, cmd
        assert "answer harder" in cmd.reason and "band" in cmd.reason
        cs = await compact.next(5)
        assert cs.period == 1 and cs.values[cs.names.index("caught_pct")] == 95.0
        assert cs.values[cs.names.index("band_mean")] > 5.0
        # the verdict the RL agent reads: too easy, per unit weight
        assert 0.0 < cs.values[cs.names.index("strength")] <= 1.0

        # caught little, "easier": the band is around 5 after both periods, not above it
        await _period(events, physio, haptic, trials, period=2, ce=0.05)
        st = await states.next(5)
        assert (st.label, st.difficulty_delta) == ("too_hard", -1)
        assert (st.updates, st.answered, st.agreement) == (1, 1, 1.0)  # period 1 learnt, agreed
        events.put(m.PreferenceAnswer(period=2, answer="easier"))
        assert (await commands.next(5)).level <= 5

        # no haptic family: a multivariate model cannot classify; no answer either: no command
        await _period(events, physio, haptic, trials, period=3, ce=0.9, with_haptic=False)
        st = await states.next(5)  # after the 2.5 s deadline (a margin for a busy machine)
        assert st.label == "unknown" and "missing haptic" in st.reason

        # the bridge announces the session's levels 1..5: commands are bound by them
        await _period(events, physio, haptic, trials, period=4, ce=0.95, levels=(1, 5))
        assert (await states.next(5)).difficulty_delta == 1
        events.put(m.PreferenceAnswer(period=4, answer="harder"))
        cmd = await commands.next(8)
        assert (cmd.period, cmd.level) == (4, 5), cmd  # none came for period 3
        settings = await control()
        assert settings["classified"] == "3" and settings["unknown"] == "1"
        assert settings["learned"] == settings["updates"] == "3"  # periods 1, 2 and 4
        assert settings["agreement"] == "1.00" and settings["answered"] == "3"
        assert settings["levels"] == "1..5"
        assert 0.0 <= float(settings["verdict_gain"]) <= 2.0

        # families that arrive before their period's start are kept for it
        await _period(events, physio, haptic, trials, period=5, ce=0.05, families_first=True)
        st = await states.next(5)
        assert (st.period, st.label) == (5, "too_hard"), st.reason


async def test_a_vote_learns_from_the_variables_a_period_has(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """Without the haptic family a vote of KALDAs still learns from the answer: each voter
    from its own variable, the haptic voters not at all."""
    path = _model(tmp_path, "kalda", vote=True)
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(path), "deadline_s": 1.0, "estimator": "fusion"}})  # fmt: skip
    k = config.keys()
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    async with _running(bus, config):
        events, physio, haptic, trials = await _inputs(bus, k)
        await _period(events, physio, haptic, trials, period=1, ce=0.95, with_haptic=False)
        events.put(m.PreferenceAnswer(period=1, answer="harder", options=["harder", "easier"]))
        assert (await commands.next(8)).period == 1
        reply = await bus.query(k.control("state_estimator"), m.ControlReply, timeout=3)
        settings = reply[0].message.settings
        n_valid = len(GROUPS["performance+haptics"]) - len(HAPTIC_NAMES)
        assert settings["updates"] == "1"
        assert 0 < int(settings["voter_updates"]) <= n_valid


async def test_vote_model_classifies_with_what_is_valid(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """A weighted-vote model votes with the valid variables when a family is missing."""
    path = _model(tmp_path, "lda", vote=True)
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(path), "deadline_s": 2.5, "estimator": "fusion"}})  # fmt: skip
    k = config.keys()
    states = bus.subscribe(k.state("fusion"), m.UserState)
    async with _running(bus, config):
        events, physio, haptic, trials = await _inputs(bus, k)
        await _period(events, physio, haptic, trials, period=1, ce=0.95, with_haptic=False)
        st = await states.next(5)
        assert st.label == "too_easy" and "missing haptic" in st.reason
        assert st.vote_names == list(GROUPS["performance+haptics"])
        votes = dict(zip(st.vote_names, st.votes, strict=True))
        assert all(votes[n] == 0.0 for n in HAPTIC_NAMES)  # missing: no vote
        assert votes["caught_pct"] > 0  # the informative variable votes "harder"
        assert math.isclose(sum(st.votes), st.decision)
        assert set(ALL_NAMES) >= set(st.vote_names)


async def _band_after_one_period(bus: Bus, config: StationConfig) -> float:
    """The compact state's band centre after one period at level 5 with 30 balls, half
    caught and a fifth placed, the person answering "easier"."""
    k = config.keys()
    compact = bus.subscribe(k.state_compact(), m.CompactState)
    async with _running(bus, config):
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        physio = bus.publisher(k.features("physio"), m.FeatureVector, congestion="block")
        game = bus.publisher(k.features("performance"), m.FeatureVector, congestion="block")
        for pub in (events, physio, game):
            assert await pub.wait_matched(5)
        physio.put(_fv("physio", PHYSIO_NAMES, [0.0] * 20, "rest", 0))
        events.put(m.PeriodStart(period=1, kind="task", difficulty=5, duration_s=60.0))
        physio.put(_fv("physio", PHYSIO_NAMES, [1.0] * 20, "period", 1))
        names = ("level", "balls", "caught_pct", "placed_of_caught_pct", "caught_placed_pct")
        game.put(_fv("performance", names, [5.0, 30.0, 50.0, 40.0, 20.0], "period", 1))
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=5))
        events.put(m.PreferenceAnswer(period=1, answer="easier", options=["harder", "easier"]))
        cs = await compact.next(10)
        assert cs.period == 1 and cs.values[cs.names.index("balls")] == 30.0
        return float(cs.values[cs.names.index("band_mean")])


async def test_the_estimator_reads_the_labs_performance_curve(
    bus: Bus, station: StationConfig, tmp_path, caplog
) -> None:  # type: ignore[no-untyped-def]
    """``performance_curve`` (a file of `mimics fit-performance`) is the curve ada reads
    the balls on: in a game where the balls fall a level later than in the packaged one,
    the same half-caught period puts the band a level lower (the level was harder than
    the packaged curve made it look); a missing file stops the service at start (exit 2,
    a configuration error) with its name."""
    from common.band import PerformanceCurve

    path = _model(tmp_path, "kalda", vote=True)
    (a, mc, sc), (b, mp, sp) = PerformanceCurve().catch, PerformanceCurve().place
    PerformanceCurve(catch=(a, mc + 1.0, sc), place=(b, mp + 1.0, sp)).save(tmp_path / "lab.json")
    base = {"model_path": str(path), "deadline_s": 1.0, "estimator": "fusion",
            "answer_wait_s": 2.0}  # fmt: skip
    means = {}
    lab = {"performance_curve": str(tmp_path / "lab.json")}
    for name, extra in (("packaged", {}), ("lab", lab)):
        config = msgspec.structs.replace(station, service={"state_estimator": {**base, **extra}})
        means[name] = await _band_after_one_period(bus, config)
    assert means["packaged"] - means["lab"] > 0.6, means
    bad = msgspec.structs.replace(station, service={"state_estimator": {
        **base, "performance_curve": str(tmp_path / "missing.json")}})  # fmt: skip
    assert await asyncio.wait_for(run_service(StateEstimator, bad, install_signals=False), 10) == 2
    assert "missing.json': no such file" in caplog.text


@pytest.mark.parametrize("method", ["pca-lda", "pca-kalda", "mlp"])
async def test_the_studys_other_estimators_classify_online(
    bus: Bus, station: StationConfig, tmp_path, method: str
) -> None:  # type: ignore[no-untyped-def]
    """A model of the methods ``mimics train`` offers beside the study's tables, loaded
    from its file by the service: the same verdicts on the same period as offline."""
    path = _model(tmp_path, method, vote=False)
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(path), "deadline_s": 2.5, "estimator": method}})  # fmt: skip
    k = config.keys()
    states = bus.subscribe(k.state(method), m.UserState)
    async with _running(bus, config):
        events, physio, haptic, trials = await _inputs(bus, k)
        for period, ce, label in ((1, 0.95, "too_easy"), (2, 0.05, "too_hard")):
            await _period(events, physio, haptic, trials, period=period, ce=ce)
            st = await states.next(5)
            assert (st.period, st.label) == (period, label), st


def _three_state_model(tmp_path):  # type: ignore[no-untyped-def]
    """A three-state KALDA (pairwise) of the performance+haptics group: "easier" when
    the subject caught under a third of the balls, "harder" over two thirds, else "same"."""
    names = GROUPS["performance+haptics"]
    rng = np.random.default_rng(1)
    base = np.array([5.0, 2.0, 0.0, 100.0, 0.0] + [0.5] * len(HAPTIC_NAMES))
    X = base + rng.normal(scale=0.1, size=(300, len(names)))
    caught = names.index("caught_pct")
    X[:, caught] = rng.uniform(0, 100, 300)
    X[:, names.index("caught_placed_pct")] = X[:, caught]
    X[:, names.index("period")] = rng.integers(1, 4, 300)
    y = np.where(X[:, caught] > 67, "harder", np.where(X[:, caught] < 33, "easier", "same"))
    est = make("kalda", n_classes=3).fit(X, y)
    path = tmp_path / "kalda-three.npz"
    save_model(path, est, {"method": "kalda", "group": "performance+haptics",
                           "classes": sorted(set(y.tolist()))}, variables=names)  # fmt: skip
    return path


async def test_a_three_state_model_holds_the_level_when_suitable(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """A model trained on harder / same / easier: "suitable" holds (delta 0, strength 0
    in the compact state) and learns the answer "same"; "too easy" steps up."""
    path = _three_state_model(tmp_path)
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(path), "deadline_s": 2.5, "estimator": "three",
        "answer_wait_s": 2.0}})  # fmt: skip
    k = config.keys()
    states = bus.subscribe(k.state("three"), m.UserState)
    compact = bus.subscribe(k.state_compact(), m.CompactState)
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    async with _running(bus, config):
        events, physio, haptic, trials = await _inputs(bus, k)
        physio.put(_fv("physio", PHYSIO_NAMES, [0.0] * 20, "rest", 0))

        await _period(events, physio, haptic, trials, period=1, ce=0.5)
        st = await states.next(5)
        assert st.classes == ["too_hard", "suitable", "too_easy"]
        assert (st.period, st.label, st.difficulty_delta) == (1, "suitable", 0), st
        assert math.isfinite(st.decision) and st.confidence == 0.0
        events.put(m.PreferenceAnswer(period=1, answer="same"))
        cmd = await commands.next(5)
        assert cmd.period == 1 and "suitable" in cmd.reason and "answer same" in cmd.reason
        assert cmd.level == 5, cmd  # held
        cs = await compact.next(5)
        assert cs.values[cs.names.index("state")] == 0.0
        assert cs.values[cs.names.index("strength")] == 0.0

        await _period(events, physio, haptic, trials, period=2, ce=0.95)
        st = await states.next(5)
        assert (st.label, st.difficulty_delta) == ("too_easy", 1), st
        assert st.decision > 0 and st.updates == 1  # period 1's "same" was learnt
        events.put(m.PreferenceAnswer(period=2, answer="harder"))
        assert (await commands.next(5)).level > 5

        await _period(events, physio, haptic, trials, period=3, ce=0.05, with_haptic=False)
        st = await states.next(5)  # a multivariate three-state model needs every variable
        assert st.label == "unknown" and st.classes == ["too_hard", "suitable", "too_easy",
                                                         "unknown"]  # fmt: skip


async def test_a_model_the_verdict_would_misread_is_refused_at_start(
    bus: Bus, station: StationConfig, tmp_path, caplog
) -> None:  # type: ignore[no-untyped-def]
    """A model of "harder" and "same" (a three-answer dataset missing one answer) would read
    D > 0 as too easy where it means same: the service refuses it in one line, exit 2."""
    names = GROUPS["performance+haptics"]
    rng = np.random.default_rng(1)
    X = rng.normal(size=(40, len(names)))
    y = np.where(X[:, 0] > 0, "harder", "same")
    path = tmp_path / "two-of-three.npz"
    save_model(path, make("lda").fit(X, y), {"method": "lda"}, variables=names)
    config = msgspec.structs.replace(station, service={"state_estimator": {
        "model_path": str(path)}})  # fmt: skip
    code = await asyncio.wait_for(run_service(StateEstimator, config, install_signals=False), 10)
    assert code == 2
    assert "classes ['harder', 'same'] are not the answers" in caplog.text
