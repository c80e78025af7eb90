"""The simulated game as a real WebSocket client of the scenario bridge.

:class:`SimGameClient` connects to the bridge, says :class:`Hello`, plays a
:class:`~services.sim_game.game.SimGame` (the ball game) or a
:class:`~services.sim_game.gait_game.GaitGame` (the gait station's navigation task) on a
real clock (``speed`` times real time: game seconds per wall second), sends its frames
and hands the bridge's frames to the game. A dropped connection (or a refused one) is
retried with exponential backoff, the ``Hello`` then carrying the session id from the
last ``Welcome`` so the bridge can resume the session; the game plays on meanwhile and
what it produced while offline is sent on reconnection (bounded buffer).
``EndSession`` ends the client; so does an ``Error`` of code ``version``.
Malformed or unknown frames from the bridge are logged and skipped.

:class:`SimGameService` runs the client inside a mimics service; it ends (exit 0) when
the bridge ends the session. With ``game = "balls"`` it publishes the player's latent
state on ``sim/subject`` (so the simulated amplifier and robot express the same person):
it is the arm station's one publisher of ``sim/subject``, and with ``mode = "scripted"``
it plays a protocol of its own (:mod:`~services.sim_game.script`) without any bridge.
With ``game = "gait"`` the player is the gait service's walker: the service reads
``sim/subject`` and publishes nothing on it. It runs on the station's clock: at
``[clock] scale`` 4 the game plays four game seconds a wall second (the client's
``speed``).

With ``mode = "shadow"`` (a person plays, ``mimics up --game browser``) it plays no game:
a :class:`~services.sim_game.shadow.ShadowSubject` follows the session on ``game/events``
and publishes, on ``sim/subject``, a virtual subject whose challenge follows the person's
results in the game, so the simulated amplifier expresses the player through the game.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Annotated, Any, Literal

import msgspec
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake

from common import messages as m
from common.ball_game import GAME_LEVELS
from common.gait_levels import GAIT_LEVEL_RANGE
from common.game_protocol import (
    PROTOCOL_VERSION,
    EndSession,
    Error,
    Hello,
    ProtocolError,
    Welcome,
    decode_bridge,
    encode,
)
from common.service import Input, Output, Service
from common.sim.family import get_model, sample_person
from services.sim_game.gait_game import GaitGame
from services.sim_game.game import GAME_NAME, SimGame
from services.sim_game.script import Script
from services.sim_game.shadow import ShadowSubject

__all__ = ["SimGameClient", "SimGameService", "SimGameSettings"]

log = logging.getLogger("mimics.sim_game")

Game = SimGame | GaitGame


class FatalBridgeError(RuntimeError):
    """The bridge refused the game for good (another protocol version)."""


class SimGameClient:
    """Play ``game`` against the bridge at ``url`` until it ends the session.

    Parameters
    ----------
    url : str
        The bridge's WebSocket URL, e.g. ``ws://127.0.0.1:8765``.
    game : SimGame or GaitGame
        The game played; ``hello.game`` is its ``name`` (the ball game's ``mimics-sim-game``).
    speed : float
        Game seconds per wall-clock second (> 0); 1 is real time.
    tick_s : float
        Wall-clock period of the game loop.
    backoff_s : (float, float)
        First and longest wait between connection attempts (doubling).
    welcome_timeout_s : float
        How long to wait for ``Welcome`` after ``Hello`` before reconnecting.
    max_outbox : int
        Frames kept while disconnected (the oldest are dropped beyond).
    clock : callable
        Wall clock in seconds (monotonic).
    """

    def __init__(
        self,
        url: str,
        game: Game,
        *,
        speed: float = 1.0,
        tick_s: float = 0.02,
        backoff_s: tuple[float, float] = (0.2, 5.0),
        welcome_timeout_s: float = 5.0,
        max_outbox: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed!r}")
        self.url = url
        self.game = game
        self.speed = float(speed)
        self.tick_s = float(tick_s)
        self.backoff_s = (float(backoff_s[0]), float(backoff_s[1]))
        self.welcome_timeout_s = float(welcome_timeout_s)
        self.clock = clock
        self.session = ""
        self.connections = 0  # successful handshakes (Welcome received)
        self.attempts = 0
        self.sent = 0
        self.bad_frames = 0  # malformed/unknown frames from the bridge
        self.outbox: deque[Any] = deque(maxlen=max_outbox)
        self.connected = False
        self._t0: float | None = None
        self._wake = asyncio.Event()

    # -- clock ----------------------------------------------------------------

    def now(self) -> float:
        """Game time, s: ``speed`` times the wall time since :meth:`run` started."""
        if self._t0 is None:
            return 0.0
        return max(0.0, (self.clock() - self._t0) * self.speed)

    # -- main loop --------------------------------------------------------------

    async def run(self) -> str:
        """Connect, play, reconnect, until ``EndSession``; returns its reason."""
        if self._t0 is None:
            self._t0 = self.clock()
        backoff = self.backoff_s[0]
        offline = asyncio.get_running_loop().create_task(self._offline_play())
        try:
            while not self.game.ended:
                self.attempts += 1
                try:
                    async with connect(
                        self.url, open_timeout=self.welcome_timeout_s, max_queue=64
                    ) as ws:
                        if await self._handshake(ws):
                            backoff = self.backoff_s[0]
                            await self._play(ws)
                except FatalBridgeError:
                    raise
                except (OSError, TimeoutError, ConnectionClosed, InvalidHandshake) as exc:
                    log.warning("bridge %s: %s", self.url, exc or type(exc).__name__)
                finally:
                    self.connected = False
                if self.game.ended:
                    break
                log.info("reconnecting to %s in %.1f s", self.url, backoff)
                await asyncio.sleep(backoff)
                backoff = min(2.0 * backoff, self.backoff_s[1])
        finally:
            offline.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await offline
        log.info("session %s ended: %s", self.session, self.game.end_reason or "(no reason)")
        return self.game.end_reason

    async def _handshake(self, ws: ClientConnection) -> bool:
        """Hello → Welcome; False to reconnect, FatalBridgeError to give up."""
        hello = Hello(
            game=getattr(self.game, "name", GAME_NAME),
            protocol=PROTOCOL_VERSION,
            levels=self.game.levels,
            session=self.session,
            # a fresh simulated game is a new person: it ends a session left running by
            # an earlier game (a real game would ask its operator first)
            replace=not self.session,
        )
        await ws.send(encode(hello))
        deadline = self.clock() + self.welcome_timeout_s
        while True:
            left = deadline - self.clock()
            if left <= 0:
                log.warning("no welcome from %s within %.1f s", self.url, self.welcome_timeout_s)
                return False
            raw = await asyncio.wait_for(ws.recv(), left)
            frame = self._decode(raw)
            if frame is None:
                continue
            if isinstance(frame, Welcome):
                break
            if isinstance(frame, Error):
                if frame.code == "version":
                    raise FatalBridgeError(f"bridge refused the game: {frame.message}")
                log.warning("bridge error before welcome %s: %s", frame.code, frame.message)
                continue
            log.warning("expected welcome, got %s: ignored", type(frame).__name__)
        if self.session and not frame.resumed:
            log.warning("bridge did not resume session %s: new session %s",
                        self.session, frame.session)  # fmt: skip
        self.session = frame.session
        self.connections += 1
        self.connected = True
        log.info(
            "%s session %s (protocol %d)",
            "resumed" if frame.resumed else "joined", frame.session, frame.protocol,
        )  # fmt: skip
        self._take(frame)
        return True

    async def _play(self, ws: ClientConnection) -> None:
        """Run the game on this connection until it closes or the session ends."""
        receiver = asyncio.get_running_loop().create_task(self._receive(ws))
        try:
            while True:
                self.outbox.extend(self.game.step(self.now()))
                while self.outbox:
                    await ws.send(encode(self.outbox[0]))
                    self.outbox.popleft()
                    self.sent += 1
                if self.game.ended:
                    await ws.close(1000, "session ended")
                    return
                if receiver.done():
                    receiver.result()  # raises ConnectionClosed & co.
                    return
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), self.tick_s)
        finally:
            receiver.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
                await receiver

    async def _receive(self, ws: ClientConnection) -> None:
        async for raw in ws:
            frame = self._decode(raw)
            if frame is None:
                continue
            if isinstance(frame, Error) and frame.code == "version":
                raise FatalBridgeError(frame.message)
            self._take(frame)
            self._wake.set()
            if isinstance(frame, EndSession):
                return

    async def _offline_play(self) -> None:
        """Keep the game's clock and player going while there is no connection."""
        while True:
            await asyncio.sleep(self.tick_s)
            if not self.connected and not self.game.ended:
                self.outbox.extend(self.game.step(self.now()))

    def _decode(self, raw: str | bytes) -> Any:
        try:
            return decode_bridge(raw)
        except ProtocolError as exc:
            self.bad_frames += 1
            text = raw if isinstance(raw, str) else raw[:200].decode("utf-8", "replace")
            log.warning("bad frame from bridge (%s): %s: %.200s", exc.code, exc, text)
            return None

    def _take(self, frame: Any) -> None:
        try:
            self.outbox.extend(self.game.on_frame(frame, self.now()))
        except Exception:  # a frame the game cannot take must not end the session
            log.exception("game failed on %s", type(frame).__name__)


# -- the service ---------------------------------------------------------------------


class SimGameSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.sim_game]``: where the bridge is, who plays, and what without a bridge.

    ``mode = "game"`` plays against the scenario bridge at ``url``; ``"scripted"`` plays
    a protocol of its own (``rest_s``, then ``period_s`` periods through ``schedule``)
    with no bridge, so an amplifier and a robot can express a person without a game;
    ``"shadow"`` plays nothing and follows a person's session on ``game/events``,
    publishing a subject whose challenge follows their results (ball game only).
    ``game = "balls"`` is the ball game, whose player (``seed``, ``model``,
    ``population``) it publishes on ``sim/subject``; ``"gait"`` the gait station's
    navigation task, whose player is the gait service's walker, read from ``sim/subject``
    (``model`` and ``population`` unused; ``mode = "game"`` only). The game runs on the
    station's clock (``[clock] scale``).
    """

    mode: Literal["game", "scripted", "shadow"] = "game"
    game: Literal["balls", "gait"] = "balls"
    url: str = "ws://127.0.0.1:8765"
    seed: int = 0
    population: Literal["healthy", "subacute_stroke", "chronic_stroke"] = "healthy"
    model: str = "reference"  # a member of the family of simulated people (common.sim.family)
    levels: tuple[int, int] = GAME_LEVELS
    rate_hz: Annotated[float, msgspec.Meta(gt=0, le=1000)] = 10.0
    rest_s: Annotated[float, msgspec.Meta(ge=0)] = 30.0
    period_s: Annotated[float, msgspec.Meta(gt=0)] = 30.0
    schedule: Annotated[tuple[int, ...], msgspec.Meta(min_length=1)] = (2, 4, 6, 7, 5, 3)

    def __post_init__(self) -> None:
        # msgspec turns these into ConfigErrors naming the field: exit 2, one line
        lo, hi = self.levels
        if not lo < hi:
            raise ValueError(f"levels must be (lowest, highest), got {self.levels}")
        get_model(self.model)  # an unknown model is a one-line config error
        outside = [x for x in self.schedule if not lo <= x <= hi]
        if outside:
            raise ValueError(f"schedule levels {outside} are outside levels {self.levels}")
        if self.game == "gait":
            if self.mode != "game":
                # scripted exists to publish a player for the devices; the gait game's
                # player is the gait service's walker, so a scripted one would do nothing
                raise ValueError('game = "gait" plays only against the bridge (mode = "game")')
            glo, ghi = GAIT_LEVEL_RANGE
            if not glo <= lo < hi <= ghi:
                raise ValueError(f"levels {self.levels} are outside the gait levels {glo}..{ghi}")


class SimGameService(Service):
    """The simulated game: plays against the scenario bridge over WebSocket (or, scripted,
    a protocol of its own). The ball game's player is the station's ``sim/subject``; the
    gait game's player is read from it (the gait service's walker)."""

    name = "sim_game"
    Settings = SimGameSettings

    subject = Output("sim/subject", m.SubjectLatent)  # the ball game's player only
    walker = Input("sim/subject", m.SubjectLatent, delivery="latest", maxlen=4)  # gait only
    events = Input("game/events", m.GameEvent, delivery="fifo")  # shadow only
    shadow: ShadowSubject | None = None

    @classmethod
    def real_time_only(cls, settings: SimGameSettings, config: Any) -> str:
        if settings.mode == "shadow":
            return 'mode = "shadow" follows a person\'s game'
        return ""

    async def start(self) -> None:
        s: SimGameSettings = self.settings
        if s.mode == "shadow":
            # the person's stand-in: resting physiology and reactivity drawn, the rest
            # from their game; named so that a recording says it was no simulated player
            params = sample_person(s.model, s.population, s.seed, levels=s.levels,
                                   subject=f"shadow-{s.population}-{s.seed}")  # fmt: skip
            self.shadow = ShadowSubject(params, s.levels)
            log.info("%s: shadow of the person's game (game/events), stand-in %s, %g Hz",
                     self.instance, params.subject, s.rate_hz)  # fmt: skip
            return
        self.game: Game
        if s.game == "gait":
            self.game = GaitGame(s.levels, seed=s.seed)
        else:
            params = sample_person(s.model, s.population, s.seed, levels=s.levels)
            self.game = SimGame(s.levels, seed=s.seed, params=params)
        self.client = SimGameClient(s.url, self.game, speed=self.clock.scale)
        self.script = (
            Script(rest_s=s.rest_s, period_s=s.period_s, schedule=s.schedule)
            if s.mode == "scripted"
            else None
        )
        where = s.url if self.script is None else "scripted, no bridge"
        if isinstance(self.game, GaitGame):
            log.info("%s: gait game, the walker from sim/subject, %s, clock x%g",
                     self.instance, where, self.clock.scale)  # fmt: skip
        else:
            log.info("%s: player %s (%s), %s, clock x%g",
                     self.instance, self.game.params.subject, s.population, where,
                     self.clock.scale)  # fmt: skip

    async def on_walker(self, latent: m.SubjectLatent) -> None:
        # the ball game publishes its own player here: zenoh hands it back, and it is ignored
        if self.shadow is None and isinstance(self.game, GaitGame):
            self.game.observe(latent)

    async def on_events(self, event: m.GameEvent) -> None:
        if self.shadow is not None:  # the games learn the session from the bridge's frames
            self.shadow.on_event(event)

    async def run(self) -> None:
        if self.shadow is not None:
            await self._run_shadow(self.shadow)
            return
        if self.script is not None:
            await self._run_scripted(self.script)
            return
        client = asyncio.get_running_loop().create_task(self.client.run(), name="client")
        period_s = self.clock.real_s(1.0 / self.settings.rate_hz)
        next_t = time.monotonic()
        game = self.game
        try:
            while not client.done():
                self.client.outbox.extend(game.step(self.client.now()))
                if isinstance(game, SimGame):  # the gait game's player publishes itself
                    self.subject.put(game.latent())
                next_t += period_s
                await asyncio.wait({client}, timeout=max(0.0, next_t - time.monotonic()))
            client.result()
        finally:
            client.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await client

    async def _run_scripted(self, script: Script) -> None:
        """Play the script on the station's clock; the frames the game makes go nowhere."""
        assert isinstance(self.game, SimGame)  # the settings allow only the ball game
        period_s = self.clock.real_s(1.0 / self.settings.rate_hz)
        t0 = self.clock.monotonic()
        next_t = time.monotonic()
        while True:
            t = self.clock.monotonic() - t0
            for frame in script.frames(t):
                self.game.on_frame(frame, t)
            self.game.step(t)
            self.subject.put(self.game.latent())
            next_t += period_s
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))

    async def _run_shadow(self, shadow: ShadowSubject) -> None:
        """Publish the shadow at ``rate_hz`` until stopped: the session's end is not on
        ``game/events``, and exiting at the last ``PeriodEnd`` would stop `up`'s station
        (a child exiting 0 on its own does) before the bridge has the last answer and
        decision; under `up` the bridge ends the station (``end_when_done``)."""
        period_s = self.clock.real_s(1.0 / self.settings.rate_hz)
        t0 = self.clock.monotonic()
        next_t = time.monotonic()
        while True:
            shadow.step(self.clock.monotonic() - t0)
            self.subject.put(shadow.latent())
            next_t += period_s
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))

    def control_get(self) -> dict[str, str]:
        sh = self.shadow
        if sh is not None:
            out = {"mode": "shadow", "game": self.settings.game, "level": str(sh.level),
                   "period": str(sh.period), "in_task": str(sh.in_task).lower(),
                   "challenge": f"{sh.challenge:.3f}"}  # fmt: skip
            out.update({k: str(v) for k, v in sh.counts.items()})
            return out
        g = self.game
        out = {
            "mode": self.settings.mode,
            "game": self.settings.game,
            "session": self.client.session,
            "connected": str(self.client.connected).lower(),
            "level": str(g.level),
            "period": str(g.period),
            "in_task": str(g.in_task).lower(),
        }
        if isinstance(g, GaitGame):
            names = ("targets", "reached", "obstacles", "cleared", "answers_without_latent",
                     "latents", "latents_rejected")  # fmt: skip
            out.update({k: str(g.counts[k]) for k in names})
            out["walking"] = str(g.walking).lower()
        else:
            out.update({"balls": str(g.balls), "caught": str(g.counts["caught"])})
        out["bad_frames"] = str(self.client.bad_frames)
        return out

    def control_set(self, name: str, value: str) -> None:
        if self.shadow is not None:
            raise ValueError(f"sim_game has no runtime setting {name!r} (shadow: the game's)")
        if name != "difficulty" or self.script is None:
            raise ValueError(
                f"sim_game has no runtime setting {name!r}"
                + ("" if self.script is None else " (scripted: difficulty = LEVEL)")
            )
        try:
            level = int(value)
        except ValueError:
            raise ValueError(f"difficulty must be an integer level, not {value!r}") from None
        lo, hi = self.game.levels
        if not lo <= level <= hi:
            raise ValueError(f"difficulty must lie in {lo}..{hi}, not {level}")
        for frame in self.script.set_level(level):
            self.game.on_frame(frame, self.game.t)
