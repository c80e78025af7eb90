"""The scenario bridge shell: the game on a WebSocket, the station on zenoh.

It owns no algorithm. A game (a real one, or ``services/sim_game``) connects to
``ws://<host>:<port>`` and speaks :mod:`~services.scenario_bridge.protocol`. The
bridge runs the experiment protocol (:class:`~services.scenario_bridge.session.ExperimentSession`:
rest, task periods, the preference question) and decides the difficulty in one place
(:class:`~services.scenario_bridge.arbitration.Arbiter`: the active controller, level
bounds, at most ``max_step`` levels per decision, the deadline hold).

Publishes ``game/events`` (``PeriodStart``/``PeriodEnd``, ``Spawn``/``Catch``/
``Place``/``Miss`` from the game's frames, ``PreferenceAnswer``, and a
``DifficultyApplied`` for every decision, held ones included) and, per task period,
``features/performance`` (balls, catching and placing). Takes ``command/difficulty``
(only the active source counts; the others are ignored and counted) and
``command/assistance`` (forwarded to the game as ``set_assistance``).

One game at a time; a second connection gets an ``error`` frame and is closed. A game
that disconnects can reconnect with its session id (``hello.session``) and the session
resumes where it is (its clock kept running). A malformed or unknown frame gets an
``error`` frame back and the connection stays open. The active controller switches
at run time: ``control/scenario_bridge`` with ``controller = protocol|ada|rl|manual|fixed``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import secrets
import time
from typing import Annotated, Any, Literal

import msgspec
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from common import messages as m
from common.service import Input, Output, Service
from services.scenario_bridge import protocol as p
from services.scenario_bridge.arbitration import Arbiter, ArbitrationSettings, Decision
from services.scenario_bridge.session import (
    AskAction,
    EndPeriodAction,
    EndSessionAction,
    ExperimentSession,
    SessionSettings,
    StartPeriodAction,
)

log = logging.getLogger("mimics.scenario_bridge")

PERFORMANCE_NAMES = ["level", "balls", "caught_pct", "placed_of_caught_pct", "caught_placed_pct"]
_MAX_LOGS = 20


class BridgeSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.scenario_bridge]``: where games connect, the protocol, the controller."""

    host: str = "127.0.0.1"
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 8765
    controller: Literal["protocol", "ada", "rl", "manual", "fixed"] = "protocol"
    rest_s: Annotated[float, msgspec.Meta(ge=0)] = 120.0
    n_periods: Annotated[int, msgspec.Meta(ge=1)] = 6
    period_s: Annotated[float, msgspec.Meta(gt=0)] = 120.0
    answer_timeout_s: Annotated[float, msgspec.Meta(gt=0)] = 15.0
    start_level: int = 4
    fixed_level: int = 4
    max_step: Annotated[int, msgspec.Meta(ge=1)] = 2
    deadline_s: Annotated[float, msgspec.Meta(gt=0)] = 20.0
    seed: int = 0
    # after the welcome, before the session's first period: every service's subscription
    # to game/events must have reached the router, or the rest baseline is cut short
    start_delay_s: Annotated[float, msgspec.Meta(ge=0, le=60)] = 2.0
    end_when_done: bool = False  # stop the service (exit 0) when the session has ended


class ScenarioBridge(Service):
    """The only service that talks to the game (see the module docstring)."""

    name = "scenario_bridge"
    Settings = BridgeSettings

    commands = Input("command/difficulty", m.DifficultyCommand, delivery="fifo")
    assistance = Input("command/assistance", m.AssistanceCommand, delivery="fifo")
    events = Output("game/events", m.GameEvent)
    performance = Output("features/performance", m.FeatureVector)

    async def start(self) -> None:
        s: BridgeSettings = self.settings
        self.ws: ServerConnection | None = None
        self.session: ExperimentSession | None = None
        self.arbiter: Arbiter | None = None
        self.session_id = ""
        self.t0 = 0.0
        self.done = False
        self.frames_in = self.frames_bad = self.decisions = 0
        self._counts = {"balls": 0, "caught": 0, "placed": 0}
        self._task_period: StartPeriodAction | None = None
        self._pending_active: str | None = None
        self._ending: EndSessionAction | None = None  # held until the last decision is made
        self.server: Server = await serve(self._connection, s.host, s.port)
        sock = next(iter(self.server.sockets))
        self.port = int(sock.getsockname()[1])
        log.info(
            "scenario bridge: games connect to ws://%s:%d (controller %s)",
            s.host,
            self.port,
            s.controller,
        )

    # -- the WebSocket side -----------------------------------------------------------

    async def _connection(self, ws: ServerConnection) -> None:
        if self.ws is not None:
            await ws.send(p.encode(p.Error(code="state", message="a game is already connected")))
            await ws.close()
            return
        self.ws = ws
        log.info("scenario bridge: game connected from %s", ws.remote_address)
        try:
            async for data in ws:
                await self._frame(data)
        except ConnectionClosed:
            pass
        finally:
            if self.ws is ws:
                self.ws = None
            log.info("scenario bridge: game disconnected (session %s goes on)", self.session_id)

    async def _frame(self, data: str | bytes) -> None:
        self.frames_in += 1
        try:
            frame = p.decode_game(data)
        except p.ProtocolError as exc:
            await self._refuse(exc.code, str(exc), data)
            return
        if isinstance(frame, p.Hello):
            await self._hello(frame)
            return
        if self.session is None:
            await self._refuse("state", "send hello first", data)
            return
        period = self.session.period_
        level = self.session.level_
        if isinstance(frame, p.BallSpawned):
            self._counts["balls"] += 1
            self.events.put(
                m.Spawn(
                    ball=frame.ball, period=period, difficulty=level, speed=frame.speed, x=frame.x
                )
            )
        elif isinstance(frame, p.BallCaught):
            self._counts["caught"] += 1
            self.events.put(
                m.Catch(ball=frame.ball, period=period, reaction_time_s=_nan(frame.reaction_time_s))
            )
        elif isinstance(frame, p.BallPlaced):
            self._counts["placed"] += int(frame.success)
            self.events.put(
                m.Place(
                    ball=frame.ball,
                    period=period,
                    success=frame.success,
                    error_m=_nan(frame.error_m),
                )
            )
        elif isinstance(frame, p.BallMissed):
            self.events.put(m.Miss(ball=frame.ball, period=period))
        elif isinstance(frame, p.Answer):
            t = self._now()
            if self.session.on_answer(frame.period, frame.answer, t):
                self.events.put(m.PreferenceAnswer(period=frame.period, answer=frame.answer))
                proposed = self.session.proposed_level_
                if proposed is not None and self.arbiter is not None:
                    self._apply(
                        self.arbiter.offer(
                            "protocol", proposed, frame.period, t, f"protocol: {frame.answer}"
                        )
                    )
            else:
                log.info(
                    "scenario bridge: answer for period %d not awaited (ignored)", frame.period
                )

    async def _hello(self, hello: p.Hello) -> None:
        s: BridgeSettings = self.settings
        if hello.protocol != p.PROTOCOL_VERSION:
            await self._send(
                p.Error(
                    code="version",
                    message=(
                        f"this bridge speaks protocol {p.PROTOCOL_VERSION}, "
                        f"the game {hello.protocol}"
                    ),
                )
            )
            if self.ws is not None:
                await self.ws.close()
            return
        if self.session is not None and hello.session == self.session_id:
            await self._send(
                p.Welcome(
                    protocol=p.PROTOCOL_VERSION,
                    session=self.session_id,
                    resumed=True,
                    level=self.session.level_,
                )
            )
            if self._task_period is not None and self.session.phase_ == "task":
                sp = self._task_period  # replay the running period for a game that lost it
                left = self.session.remaining_s(self._now())
                await self._send(
                    p.StartPeriod(
                        period=sp.period, kind=sp.kind, duration_s=max(0.0, left), level=sp.level
                    )
                )
            log.info("scenario bridge: session %s resumed by %s", self.session_id, hello.game)
            return
        lo, hi = hello.levels
        if not lo < hi:
            await self._refuse("invalid", f"levels must be (low, high), got {hello.levels}", "")
            return
        start = min(hi, max(lo, s.start_level))
        fixed = min(hi, max(lo, s.fixed_level))
        self.session = ExperimentSession(
            SessionSettings(
                rest_s=s.rest_s,
                n_periods=s.n_periods,
                period_s=s.period_s,
                answer_timeout_s=s.answer_timeout_s,
                levels=(lo, hi),
                start_level=start,
                seed=s.seed,
            )
        )
        self.arbiter = Arbiter(
            ArbitrationSettings(
                active=self._pending_active or s.controller,
                levels=(lo, hi),
                max_step=s.max_step,
                deadline_s=s.deadline_s,
                fixed_level=fixed,
                start_level=start,
            )
        )
        self.session.set_level(self.arbiter.level_)
        self.session_id = secrets.token_hex(8)
        self.t0 = time.monotonic() + s.start_delay_s  # the session clock starts after it
        self.done = False
        await self._send(
            p.Welcome(
                protocol=p.PROTOCOL_VERSION, session=self.session_id, level=self.arbiter.level_
            )
        )
        log.info(
            "scenario bridge: session %s with %s, levels %d-%d, controller %s",
            self.session_id,
            hello.game,
            lo,
            hi,
            self.arbiter.active_,
        )

    async def _refuse(self, code: str, message: str, data: str | bytes) -> None:
        self.frames_bad += 1
        self.bus.count_rejected("game/websocket", message)
        if self.frames_bad <= _MAX_LOGS:
            log.warning("scenario bridge: game frame refused (%s): %s", code, message)
        text = data.decode(errors="replace") if isinstance(data, bytes) else str(data)
        await self._send(p.Error(code=code, message=message, frame=text[:200]))  # type: ignore[arg-type]

    async def _send(self, frame: Any) -> None:
        ws = self.ws
        if ws is None:
            return
        with contextlib.suppress(ConnectionClosed):
            await ws.send(p.encode(frame))

    # -- the session clock ------------------------------------------------------------

    def _now(self) -> float:
        return time.monotonic() - self.t0

    async def run(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            if self.session is None or self.arbiter is None or self.done:
                if self.done and self.settings.end_when_done:
                    return
                continue
            t = self._now()
            if t < 0:
                continue  # the start delay
            for action in self.session.step(t):
                if isinstance(action, EndSessionAction) and self.arbiter.awaiting:
                    self._ending = action  # the last period's decision first
                    continue
                await self._act(action)
            self._apply(self.arbiter.tick(t))
            if self._ending is not None and not self.arbiter.awaiting:
                ending, self._ending = self._ending, None
                await self._act(ending)

    async def _act(self, action: Any) -> None:
        assert self.session is not None and self.arbiter is not None
        if isinstance(action, StartPeriodAction):
            self._counts = dict.fromkeys(self._counts, 0)
            self._task_period = action if action.kind == "task" else None
            await self._send(
                p.StartPeriod(
                    period=action.period,
                    kind=action.kind,
                    duration_s=action.duration_s,
                    level=action.level,
                )
            )
            self.events.put(
                m.PeriodStart(
                    period=action.period,
                    kind=action.kind,
                    difficulty=action.level,
                    duration_s=action.duration_s,
                )
            )
        elif isinstance(action, EndPeriodAction):
            await self._send(p.EndPeriod(period=action.period))
            self.events.put(
                m.PeriodEnd(period=action.period, kind=action.kind, difficulty=action.level)
            )
            if action.kind == "task":
                self._publish_performance(action)
                self._apply(self.arbiter.period_ended(action.period, action.t_s))
            self._task_period = None
        elif isinstance(action, AskAction):
            await self._send(p.AskPreference(period=action.period))
        elif isinstance(action, EndSessionAction):
            await self._send(p.EndSession(reason=action.reason))
            self.done = True
            log.info("scenario bridge: session %s ended (%s)", self.session_id, action.reason)

    def _publish_performance(self, action: EndPeriodAction) -> None:
        c = self._counts
        balls, caught, placed = c["balls"], c["caught"], c["placed"]

        def pct(a: int, b: int) -> float:
            return 100.0 * a / b if b else math.nan

        values = [
            float(action.level),
            float(balls),
            pct(caught, balls),
            pct(placed, caught),
            pct(placed, balls),
        ]
        now = time.time_ns()
        dur = round(self.settings.period_s * 1e9)
        self.performance.put(
            m.FeatureVector(
                family="performance",
                window="period",
                t_start_ns=max(0, now - dur),
                t_end_ns=now,
                names=list(PERFORMANCE_NAMES),
                values=values,
                valid=[math.isfinite(v) for v in values],
                period=action.period,
            )
        )

    # -- decisions ----------------------------------------------------------------------

    def _apply(self, decision: Decision | None) -> None:
        if decision is None or self.session is None or self.done:
            return  # nothing to decide, or the session is over: the game is told nothing more
        self.decisions += 1
        self.session.set_level(decision.level)
        self.events.put(
            m.DifficultyApplied(
                period=decision.period,
                level=decision.level,
                previous=decision.previous,
                source=decision.source,
                held=decision.held,
                reason=decision.reason,
            )
        )
        if decision.level != decision.previous:
            log.info(
                "scenario bridge: level %d -> %d by %s (%s)",
                decision.previous,
                decision.level,
                decision.source,
                decision.reason,
            )
        asyncio.get_running_loop().create_task(
            self._send(
                p.SetDifficulty(
                    level=decision.level, source=decision.source, reason=decision.reason
                )
            )
        )

    async def on_commands(self, cmd: m.DifficultyCommand) -> None:
        if self.arbiter is None:
            self.bus.count_rejected(self.keys.command_difficulty(), "no session yet")
            return
        try:
            self._apply(
                self.arbiter.offer(cmd.source, cmd.level, cmd.period, self._now(), cmd.reason)
            )
        except ValueError as exc:
            self.bus.count_rejected(self.keys.command_difficulty(), str(exc))

    async def on_assistance(self, cmd: m.AssistanceCommand) -> None:
        await self._send(
            p.SetAssistance(mode=cmd.mode, enabled=cmd.enabled, params=dict(cmd.params))
        )

    # -- control --------------------------------------------------------------------------

    def control_get(self) -> dict[str, str]:
        a = self.arbiter
        out = {
            "controller": a.active_ if a else (self._pending_active or self.settings.controller),
            "port": str(self.port),
            "session": self.session_id,
            "game": "connected" if self.ws is not None else "none",
            "decisions": str(self.decisions),
            "frames_in": str(self.frames_in),
            "frames_refused": str(self.frames_bad),
        }
        if self.session is not None:
            out.update(
                period=str(self.session.period_),
                phase=self.session.phase_,
                level=str(self.session.level_),
            )
        if a is not None:
            out["ignored"] = ",".join(f"{k}:{v}" for k, v in a.ignored_.items() if v) or "0"
        return out

    def control_set(self, name: str, value: str) -> None:
        if name != "controller":
            raise ValueError(f"scenario_bridge has no runtime setting {name!r}")
        if value not in ("protocol", "ada", "rl", "manual", "fixed"):
            raise ValueError("controller must be protocol, ada, rl, manual or fixed")
        if self.arbiter is None:
            self._pending_active = value
            return
        self._apply(self.arbiter.set_active(value))

    async def stop(self) -> None:
        if self.ws is not None and not self.done:
            await self._send(p.EndSession(reason="bridge stopping"))
        self.server.close()
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self.server.wait_closed(), 1.0)


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)
