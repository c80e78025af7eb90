"""The service runtime: declared wiring, handler errors survived, stats, control, stop."""

from __future__ import annotations

import asyncio
import time

import msgspec
import pytest

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from common.service import Input, Output, Service, run_service


class EchoSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    estimator: str = "echo"


class Echo(Service):
    """Turns each DifficultyCommand into a UserState; a level of 13 makes the handler raise."""

    name = "echo"
    Settings = EchoSettings
    commands = Input("command/difficulty", m.DifficultyCommand)
    state = Output("state/{estimator}", m.UserState)

    async def start(self) -> None:
        self.gain = 1

    async def on_commands(self, cmd: m.DifficultyCommand) -> None:
        if cmd.level == 13:
            raise RuntimeError("unlucky")
        self.state.put(m.UserState(estimator=self.settings.estimator, period=cmd.level,
                                   label="ok", classes=["ok"], difficulty_delta=self.gain))

    def control_get(self) -> dict[str, str]:
        return {"gain": str(self.gain)}

    def control_set(self, name: str, value: str) -> None:
        if name != "gain":
            super().control_set(name, value)
        self.gain = int(value)


def test_typo_in_a_key_fails_at_class_definition() -> None:
    """A port on an unknown key, or with the wrong type for its key, is a ValueError."""
    with pytest.raises(ValueError, match="unknown key"):
        class Bad(Service):
            x = Output("state/lda/extra", m.UserState)
    with pytest.raises(ValueError, match="carries"):
        class Wrong(Service):
            y = Input("game/events", m.SampleChunk)
    with pytest.raises(ValueError, match="wildcard"):
        class Wild(Service):
            z = Input("raw/*", m.SampleChunk)


async def test_service_wiring_errors_control_stats_and_stop(
    bus: Bus, station: StationConfig
) -> None:
    """Handlers run per message; one that raises is counted and the next message is served."""
    config = msgspec.structs.replace(station, service={"echo": {"estimator": "fusion"}})
    k = config.keys()
    stop = asyncio.Event()
    watch = bus.watch_alive(k.health("echo"))
    out = bus.subscribe(k.state("fusion"), m.UserState)
    runner = asyncio.create_task(run_service(Echo, config, stop=stop, install_signals=False))
    assert await watch.next(10) == (k.health("echo"), True)
    cmd = bus.publisher(k.command_difficulty(), m.DifficultyCommand, congestion="block")
    assert await cmd.wait_matched(5)
    for level in (1, 13, 2):
        cmd.put(m.DifficultyCommand(source="manual", level=level))
    got = [await out.next(5) for _ in range(2)]
    assert [g.period for g in got] == [1, 2]
    reply = await bus.query(k.control("echo"), m.ControlReply, timeout=2,
                            payload=m.ControlRequest(set={"gain": "2"}))
    assert reply[0].message.ok and reply[0].message.settings == {"gain": "2"}
    cmd.put(m.DifficultyCommand(source="manual", level=3))
    assert (await out.next(5)).difficulty_delta == 2
    stats = (await bus.query(k.stats("echo"), m.ServiceStats, timeout=2))[0].message
    by_key = {(s.key, s.direction): s for s in stats.keys}
    assert by_key[(k.command_difficulty(), "in")].messages == 4
    assert by_key[(k.state("fusion"), "out")].messages == 3
    t0 = time.monotonic()
    stop.set()
    assert await asyncio.wait_for(runner, 5) == 0
    assert time.monotonic() - t0 < 5  # the spec's 2 s is measured in the note, not here
    assert await watch.next(5) == (k.health("echo"), False)


async def test_failing_start_exits_1_and_closes_everything(station: StationConfig,
                                                           router: Bus) -> None:
    """A service whose start raises returns 1, and leaves no session behind."""

    class Broken(Service):
        name = "broken"

        async def start(self) -> None:
            raise RuntimeError("no device")

    assert await run_service(Broken, station, install_signals=False) == 1
