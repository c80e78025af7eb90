"""The RL agent over zenoh: compact states in, rl commands out, control, bad input."""

from __future__ import annotations

import asyncio
import math

import msgspec
import pytest

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.service import run_service
from services.rl_agent.service import RlAgent
from services.state_estimator.service import COMPACT_NAMES


def _compact(period: int, *, perf: float, level: int, scl: float = 0.0) -> m.CompactState:
    # the estimator's own band estimate (band_mean, band_sd, p_in_band) is not read
    row = {
        "decision": 0.5, "state": 1.0, "difficulty": float(level), "caught_pct": perf,
        "caught_placed_pct": perf, "d_mean_hr_bpm": 2.0, "d_scl_mean_us": scl,
        "band_mean": 4.0, "band_sd": 1.0, "p_in_band": 0.3, "balls": 30.0,
        "strength": math.nan,  # no verdict: the band task reads answers and balls alone
    }  # fmt: skip
    return m.CompactState(period=period, names=list(COMPACT_NAMES),
                          values=[row[n] for n in COMPACT_NAMES])  # fmt: skip


async def test_rl_agent_decides_learns_and_obeys_control(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    saved = tmp_path / "agent.npz"
    config = msgspec.structs.replace(
        station,
        service={"rl_agent": {"save_path": str(saved), "seed": 3, "task": "performance"}},
    )
    k = config.keys()
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    watch = bus.watch_alive(k.health("rl_agent"))
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(RlAgent, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        states = bus.publisher(k.state_compact(), m.CompactState, congestion="block")
        assert await states.wait_matched(5)
        # another station's compact state must not reach it
        k2 = msgspec.structs.replace(config, station="s2").keys()
        foreign = bus.publisher(k2.state_compact(), m.CompactState, congestion="block")

        level = 5
        for period in range(1, 9):
            states.put(_compact(period, perf=90.0, level=level))
            cmd = await commands.next(5)
            assert cmd.source == "rl" and cmd.period == period
            assert abs(cmd.level - level) <= 1 and 1 <= cmd.level <= 10
            level = cmd.level
        # NaN, out of range, a name missing: no decision, counted
        states.put(_compact(9, perf=math.nan, level=level))
        states.put(_compact(10, perf=150.0, level=level))
        states.put(m.CompactState(period=11, names=["decision"], values=[1.0]))
        foreign.put(_compact(12, perf=50.0, level=level))
        await asyncio.sleep(0.7)
        assert commands.take_pending() == []  # (this ends that subscription)
        commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)

        async def control(**sets: str) -> m.ControlReply:
            replies = await bus.query(
                k.control("rl_agent"), m.ControlReply, timeout=3,
                payload=m.ControlRequest(set=dict(sets)),
            )  # fmt: skip
            return replies[0].message

        got = (await control()).settings
        assert got["decisions"] == "8" and got["rejected"] == "3" and got["learning"] == "on"
        assert got["episodes"] == "1" and int(got["updates"]) >= 7
        assert len(got["policy"].split()) == 5 and math.isfinite(float(got["mean_reward"]))
        off = await control(learning="off")
        assert off.ok and off.settings["learning"] == "off"
        bad = await control(learning="maybe")
        assert not bad.ok and "on or off" in bad.error
        snap = tmp_path / "snap.npz"
        assert (await control(save=str(snap))).ok and snap.exists()
        assert (await control(load=str(snap))).ok
        assert not (await control(load=str(tmp_path / "none.npz"))).ok
        states.put(_compact(13, perf=20.0, level=level))
        assert (await commands.next(5)).period == 13  # still deciding with learning off
        assert (await control(learning="on")).ok  # mid-session: a new episode, learning again
        for period in (14, 15):
            states.put(_compact(period, perf=60.0, level=level))
            assert (await commands.next(5)).period == period
        got = (await control()).settings
        assert got["episodes"] == "3" and got["learning"] == "on"
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0
    assert saved.exists()  # save_path: written at stop


async def test_preference_task_waits_for_the_answer_and_calibrates(
    bus: Bus, station: StationConfig
) -> None:
    """The preference task decides a period once its answer is in (either order), or
    answer_wait_s after its state; the answer calibrates the subject's own target."""
    config = msgspec.structs.replace(
        station, service={"rl_agent": {"seed": 1, "answer_wait_s": 1.0, "task": "preference"}}
    )
    k = config.keys()
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    watch = bus.watch_alive(k.health("rl_agent"))
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(RlAgent, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        states = bus.publisher(k.state_compact(), m.CompactState, congestion="block")
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        assert await states.wait_matched(5) and await events.wait_matched(5)

        async def settings() -> dict[str, str]:
            replies = await bus.query(
                k.control("rl_agent"), m.ControlReply, timeout=3, payload=m.ControlRequest()
            )
            return replies[0].message.settings

        assert float((await settings())["target_subject"]) == 0.65
        # the state first: it waits for its answer
        states.put(_compact(1, perf=40.0, level=4))
        await asyncio.sleep(0.5)
        assert commands.take_pending() == [] and (await settings())["waiting"] == "1"
        commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
        events.put(m.PreferenceAnswer(period=1, answer="same"))
        assert (await commands.next(5)).period == 1
        got = await settings()
        assert float(got["target_subject"]) == 0.525 and got["waiting"] == "0"  # halfway to 0.4
        # the answer first: the state is decided on arrival
        events.put(m.PreferenceAnswer(period=2, answer="easier"))
        events.put(m.DifficultyApplied(period=2, level=4, previous=4, source="rl"))  # ignored
        await asyncio.sleep(0.3)
        states.put(_compact(2, perf=50.0, level=4))
        cmd = await commands.next(5)
        assert cmd.period == 2 and "reward" in cmd.reason
        assert abs(float((await settings())["target_subject"]) - 0.5625) < 1e-3  # to 0.5 + 0.1
        # no answer: decided answer_wait_s later, the target unchanged
        states.put(_compact(3, perf=45.0, level=cmd.level))
        assert (await commands.next(5)).period == 3
        got = await settings()
        assert got["decided_without_answer"] == "1"
        assert abs(float(got["target_subject"]) - 0.5625) < 1e-3
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_the_agent_follows_the_session_the_bridge_announces(
    bus: Bus, station: StationConfig
) -> None:
    """A PeriodStart announcing levels 2..9 and four 30 s periods replaces the settings'
    1..7 and six 120 s periods: a state at level 9 (outside the settings) is decided."""
    config = msgspec.structs.replace(station, service={"rl_agent": {"task": "performance"}})
    k = config.keys()
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    watch = bus.watch_alive(k.health("rl_agent"))
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(RlAgent, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True

        async def session() -> str:
            r = await bus.query(k.control("rl_agent"), m.ControlReply, timeout=3)
            return r[0].message.settings["session"]

        assert await session() == "levels 1..7, 6 periods of 120 s"
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        states = bus.publisher(k.state_compact(), m.CompactState, congestion="block")
        assert await events.wait_matched(5) and await states.wait_matched(5)
        events.put(m.PeriodStart(period=1, kind="task", difficulty=9, duration_s=30.0,
                                 level_min=2, level_max=9, n_periods=4))  # fmt: skip
        for _ in range(50):
            if await session() == "levels 2..9, 4 periods of 30 s":
                break
        else:
            pytest.fail(f"the agent did not follow the session: {await session()}")
        states.put(_compact(1, perf=90.0, level=9))
        cmd = await commands.next(5)
        assert cmd.period == 1 and 8 <= cmd.level <= 9  # clipped to the session's 9, not 7
    finally:
        stop.set()
        assert await runner == 0


def _person(level: int, centre: float = 5.6) -> str:
    """A binary answer of a person whose band is centred at ``centre``."""
    return "harder" if level < centre else "easier"


async def test_band_task_decides_on_binary_answers_and_starts_sessions_anew(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """The band task, with the study's binary question (PreferenceAnswer.options):
    each period's answer moves the agent's own band estimate, the level follows it up from
    2, the agent learns; the rest period 0 of the next session forgets the person."""
    from dataclasses import replace

    from services.rl_agent.pretrain import pretrain_agent
    from services.rl_agent.settings import RlSettings

    env = replace(RlSettings(task="band").env(), answer_options=("harder", "easier"))
    prior, _ = pretrain_agent("healthy", env, sessions=60, subjects=6, seed=1,
                              start_levels=(2, 4, 6))  # fmt: skip
    prior.save(tmp_path / "prior.npz")
    config = msgspec.structs.replace(
        station,
        # a short prior that still learns online (the band task's default does not)
        service={"rl_agent": {"seed": 2, "answer_wait_s": 2.0, "task": "band", "learning": True,
                              "model_path": str(tmp_path / "prior.npz")}},
    )  # fmt: skip
    k = config.keys()
    commands = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    watch = bus.watch_alive(k.health("rl_agent"))
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(RlAgent, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        states = bus.publisher(k.state_compact(), m.CompactState, congestion="block")
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        assert await states.wait_matched(5) and await events.wait_matched(5)

        async def settings() -> dict[str, str]:
            replies = await bus.query(
                k.control("rl_agent"), m.ControlReply, timeout=3, payload=m.ControlRequest()
            )
            return replies[0].message.settings

        got = await settings()
        assert got["band"].endswith("0 periods") and got["target_subject"] == "off"

        def start(period: int, kind: m.PeriodKind, level: int) -> m.PeriodStart:
            return m.PeriodStart(period=period, kind=kind, difficulty=level, duration_s=120.0,
                                 level_min=1, level_max=7, n_periods=6)  # fmt: skip

        binary = ["harder", "easier"]
        async def announced(period: str) -> None:
            # the states come on another key: one that overtook the rest period 0's start
            # would be dropped with the last session's (a real rest lasts minutes)
            for _ in range(100):
                if (await settings())["period"] == period:
                    return
                await asyncio.sleep(0.02)
            pytest.fail(f"the agent never saw period {period} start")

        events.put(start(0, "rest", 2))
        await announced("0 rest")
        level, levels, reasons = 2, [], []
        for period in range(1, 7):
            events.put(start(period, "task", level))
            states.put(_compact(period, perf=float("nan"), level=level))  # the level is all
            if period == 3:  # "same" was not offered: ignored, the state waits on
                events.put(m.PreferenceAnswer(period=3, answer="same", options=binary))
                # no command for it; the subscription stays (take_pending would end it, and a
                # new one might not be matched before the next command goes out)
                with pytest.raises(TimeoutError):
                    await commands.next(0.3)
            events.put(m.PreferenceAnswer(period=period, answer=_person(level), options=binary))
            cmd = await commands.next(5)
            assert cmd.source == "rl" and cmd.period == period
            assert abs(cmd.level - level) <= 2 and 1 <= cmd.level <= 7
            reasons.append(cmd.reason)
            level = cmd.level
            levels.append(level)
        got = await settings()
        mean = float(got["band"].split()[1])
        assert 4.6 <= mean <= 6.6, got["band"]  # the person's band: between 5 and 6
        assert max(levels[2:]) >= 5 and levels[-1] in (5, 6), levels  # up from 2, into it
        assert got["decisions"] == "6" and got["episodes"] == "1" and got["waiting"] == "0"
        assert got["decided_without_answer"] == "0" and int(got["updates"]) >= 5
        assert all("reward" in r for r in reasons[1:]) and math.isfinite(float(got["mean_reward"]))
        assert len(got["policy"].split()) == 5
        # the next session: the rest period 0 forgets the person, a new episode starts
        events.put(start(0, "rest", 4))
        for _ in range(50):
            if (await settings())["band"].endswith("0 periods"):
                break
            await asyncio.sleep(0.05)
        else:
            pytest.fail("the band estimate was not reset by the new session")
        events.put(m.PreferenceAnswer(period=1, answer="easier", options=binary))  # answer first
        await asyncio.sleep(0.2)
        states.put(_compact(1, perf=50.0, level=4))
        cmd = await commands.next(5)
        assert cmd.period == 1 and cmd.level <= 4 and "reward" not in cmd.reason
        got = await settings()
        assert got["episodes"] == "2" and got["band"].endswith("1 periods")
        assert float(got["band"].split()[1]) < 4.0  # "easier" at 4, nothing else known
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0
