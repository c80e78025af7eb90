"""The RL agent's effort task over zenoh: a gait station's period features in, GaitCommands out."""

from __future__ import annotations

import asyncio
import math
import time

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import ClockSettings, StationConfig
from common.features import GAIT_NAMES, PHYSIO_NAMES
from common.service import run_service
from services.rl_agent.effort_task import make_effort_agent
from services.rl_agent.gait_env import ACTIONS
from services.rl_agent.policies import make_difficulty_agent
from services.rl_agent.service import RlAgent
from services.state_estimator.service import COMPACT_NAMES

SCALE = 8.0  # station seconds per wall second: the inputs' deadline passes in a quarter second
GAIT = {
    "speed_mean_kmh": 1.6, "guidance_mean": 0.7, "bws_mean": 0.3, "power_pos_mean_w": 12.0,
    "torque_abs_mean_nm": 0.5, "cadence_mean_spm": 62.0, "effort_share": 0.9,
    "gait_deviation_deg": 1.0,
}  # fmt: skip


def _fv(family: str, names: tuple[str, ...], values: dict[str, float], window: str,
        period: int) -> m.FeatureVector:  # fmt: skip
    row = [values.get(n, math.nan) for n in names]
    t0 = time.time_ns()
    return m.FeatureVector(
        family=family, window=window, t_start_ns=t0, t_end_ns=t0 + 1, names=list(names),
        values=row, valid=[math.isfinite(v) for v in row], period=period,
    )  # fmt: skip


def _agent_file(path: str) -> str:
    """A hand-made effort agent: "speed+" greedy everywhere."""
    agent = make_effort_agent(0, epsilon=0.0)
    w = agent.weights
    w[[a[0] for a in ACTIONS].index("speed+")] += 1.0
    agent.weights = w
    agent.save(path)
    return path


async def test_the_effort_task_commands_the_gait_robot_and_never_the_difficulty(
    bus: Bus, station: StationConfig, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    """Rest HR → band; a task period's gait + physio (either order) → a GaitCommand from rl
    (speed+ from 1.6 km/h); an invalid period and one whose physio never comes give none
    (counted); a compact state gives no DifficultyCommand; a difficulty agent file is refused."""
    model = _agent_file(str(tmp_path / "effort.npz"))
    config = msgspec.structs.replace(
        station,
        clock=ClockSettings(scale=SCALE, epoch_ns=time.time_ns()),
        service={"rl_agent": {"task": "effort", "model_path": model, "inputs_wait_s": 2.0}},
    )
    k = config.keys()
    gait_cmds = bus.subscribe(k.command_gait(), m.GaitCommand)
    difficulty = bus.subscribe(k.command_difficulty(), m.DifficultyCommand)
    watch = bus.watch_alive(k.health("rl_agent"))
    stop = asyncio.Event()
    runner = asyncio.create_task(run_service(RlAgent, config, stop=stop, install_signals=False))
    try:
        assert (await watch.next(15))[1] is True
        events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
        gait = bus.publisher(k.features("gait"), m.FeatureVector, congestion="block")
        physio = bus.publisher(k.features("physio"), m.FeatureVector, congestion="block")
        compact = bus.publisher(k.state_compact(), m.CompactState, congestion="block")
        for pub in (events, gait, physio, compact):
            assert await pub.wait_matched(5)

        async def control(**sets: str) -> m.ControlReply:
            replies = await bus.query(
                k.control("rl_agent"), m.ControlReply, timeout=3,
                payload=m.ControlRequest(set=dict(sets)),
            )  # fmt: skip
            return replies[0].message

        async def until(**want: str) -> dict[str, str]:
            async with asyncio.timeout(5):  # inputs are separate queues: wait for each
                while True:
                    got = (await control()).settings
                    if all(got[n] == v for n, v in want.items()):
                        return got

        events.put(m.PeriodStart(period=0, kind="rest", difficulty=4, duration_s=120.0))
        await until(period="0 rest")
        physio.put(_fv("physio", PHYSIO_NAMES, {"mean_hr_bpm": 70.0}, "rest", 0))
        got = await until(band="70.0-98.8 bpm (HR_max 166)")  # Tanaka at 60, 0.3 of the reserve
        assert got["task"] == "effort" and got["learning"] == "off"

        events.put(m.PeriodStart(period=1, kind="task", difficulty=4, duration_s=120.0,
                                 level_min=1, level_max=7, n_periods=6))  # fmt: skip
        await until(period="1 task")
        events.put(m.PeriodEnd(period=1, kind="task", difficulty=4))
        gait.put(_fv("gait", GAIT_NAMES, GAIT, "period", 1))
        physio.put(_fv("physio", PHYSIO_NAMES, {"mean_hr_bpm": 80.0}, "period", 1))
        cmd = await gait_cmds.next(5)
        assert (cmd.source, cmd.period) == ("rl", 1) and cmd.reason.startswith("rl: speed+")
        assert cmd.speed_kmh == 1.8  # only what the action changes: guidance and BWS as they are
        assert math.isnan(cmd.guidance) and math.isnan(cmd.bws)
        compact.put(m.CompactState(period=1, names=list(COMPACT_NAMES),
                                   values=[0.5] * len(COMPACT_NAMES)))  # fmt: skip

        # period 2: the belt's share not valid: no command, counted on features/gait
        gait.put(_fv("gait", GAIT_NAMES, {**GAIT, "effort_share": math.nan}, "period", 2))
        physio.put(_fv("physio", PHYSIO_NAMES, {"mean_hr_bpm": 82.0}, "period", 2))
        await until(rejected="1")
        # period 3: physio first, then gait; stepping from the 1.8 km/h it commanded
        physio.put(_fv("physio", PHYSIO_NAMES, {"mean_hr_bpm": 84.0}, "period", 3))
        gait.put(_fv("gait", GAIT_NAMES, {**GAIT, "speed_mean_kmh": 1.79}, "period", 3))
        cmd = await gait_cmds.next(5)
        assert cmd.period == 3 and cmd.speed_kmh == 2.0
        # period 4: its physio never comes: nothing once the deadline has passed
        events.put(m.PeriodEnd(period=4, kind="task", difficulty=4))
        gait.put(_fv("gait", GAIT_NAMES, GAIT, "period", 4))
        got = await until(incomplete="1")
        assert got["decisions"] == "2" and got["rejected"] == "1" and got["waiting"] == "0"
        assert gait_cmds.take_pending() == [] and difficulty.take_pending() == []
        stats = (await bus.query(k.stats("rl_agent"), m.ServiceStats, timeout=3))[0].message
        figures = {(s.key, s.direction): s for s in stats.keys}
        assert figures[(k.features("gait"), "in")].rejected == 1
        assert figures[(k.state_compact(), "in")].messages == 1
        assert figures[(k.command_difficulty(), "out")].messages == 0

        wrong = tmp_path / "band.npz"
        make_difficulty_agent(0, task="band").save(wrong)
        refused = await control(load=str(wrong))
        assert not refused.ok and f"{wrong} is a difficulty agent" in refused.error
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0
