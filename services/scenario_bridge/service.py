"""The scenario bridge shell: the game on a WebSocket, the station on zenoh.

It owns no algorithm. A game (a real one, or ``services/sim_game``) connects to
``ws://<host>:<port>`` and speaks :mod:`~common.game_protocol`. The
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
``error`` frame back and the connection stays open, and so does an answer the question
does not offer (``answer_options``; counted in ``answers_refused``). The active
controller switches at run time: ``control/scenario_bridge`` with
``controller = protocol|ada|rl|manual|fixed``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import secrets
import socket
import time
from http import HTTPStatus
from typing import Annotated, Any, Literal

import msgspec
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from common import game_protocol as p
from common import messages as m
from common.ball_game import TaskGeometry
from common.bus import IncomingQuery
from common.config import ConfigError, StationConfig
from common.service import Input, Output, Service
from common.sources import forged
from services.scenario_bridge import http as routes
from services.scenario_bridge import persist
from services.scenario_bridge.arbitration import Arbiter, ArbitrationSettings, Decision
from services.scenario_bridge.console import CONSOLE_TOKEN_ENV, ConsoleApi
from services.scenario_bridge.outbox import Outbox
from services.scenario_bridge.pointer import (
    PointerResampler,
    pointer_stream_info,
    to_chunk_message,
)
from services.scenario_bridge.session import (
    AnswerRefused,
    AskAction,
    EndPeriodAction,
    EndSessionAction,
    ExperimentSession,
    SessionSettings,
    StartPeriodAction,
)

log = logging.getLogger("mimics.scenario_bridge")
# websockets logs every plain HTTP answer as a refused handshake at INFO: pages are not news
_ws_log = logging.getLogger("mimics.scenario_bridge.websockets")
_ws_log.setLevel(logging.WARNING)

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
    # after the welcome, the session's first period waits for these services to be alive
    # (None: the station's up.services but this one and sim_game), at most start_timeout_s
    # (wall seconds: process start-up does not scale with the clock), so that none misses
    # the start of the rest baseline
    wait_for: tuple[str, ...] | None = None
    start_timeout_s: Annotated[float, msgspec.Meta(gt=0, le=120)] = 20.0
    # after a task period's end, wait at most this long for its balls still in play
    # (rolling or carried) before publishing its performance
    close_grace_s: Annotated[float, msgspec.Meta(ge=0, le=30)] = 5.0
    end_when_done: bool = False  # stop the service (exit 0) when the session has ended
    # the answers the question offers: the data-collection protocol asked only "harder or
    # easier?"; sent as AskPreference.options only when "same" is left out, so a game that
    # predates the field sees the frame it knows
    answer_options: tuple[p.Preference, ...] = p.ANSWER_OPTIONS
    # a game that does not read its socket is closed (1008) once this many frames wait to
    # be sent, or one frame has waited send_timeout_s (wall seconds): see outbox.py
    send_queue_frames: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 1000
    send_timeout_s: Annotated[float, msgspec.Meta(gt=0, le=300)] = 10.0
    # the session is kept in this file ({station} filled in) so that a bridge started again
    # (up restarts a crashed one) resumes it, if saved less than resume_within_s station
    # seconds ago; "" = not kept (persist.py)
    state_file: str = ""
    resume_within_s: Annotated[float, msgspec.Meta(gt=0)] = 300.0
    # the browser's pointer (pointer frames) resampled onto raw/pointer at this rate, Hz
    pointer_rate: Annotated[float, msgspec.Meta(gt=0, le=1000)] = 60.0
    # haptics/assistance forwarded to the game (assistance frames) at most this often, Hz
    assistance_rate: Annotated[float, msgspec.Meta(gt=0, le=200)] = 20.0
    # the console's token (the API refuses a request without it); "" = a random one per
    # start, printed in the bridge's log line with the console's address
    console_token: str = ""
    # browser pages of other origins that may open the game's WebSocket (e.g. a game served
    # elsewhere: "https://games.lab.example"); the bridge's own page and native games may
    allowed_origins: tuple[str, ...] = ()
    # names (or addresses) this bridge is reached by besides its bind address, the loopback
    # names and, bound to every interface, the machine's own: a request for another host
    # name is refused (421), so a page whose name was made to resolve here cannot use it
    allowed_hosts: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        p.check_answer_options(self.answer_options, "answer_options")


class ScenarioBridge(Service):
    """The only service that talks to the game (see the module docstring)."""

    name = "scenario_bridge"
    Settings = BridgeSettings

    @classmethod
    def real_time_only(cls, settings: BridgeSettings, config: StationConfig) -> str:
        if "sim_game" in config.up.services:
            return ""
        return "its game is a person's: sim_game is not among up.services"

    commands = Input("command/difficulty", m.DifficultyCommand, delivery="fifo")
    assistance = Input("command/assistance", m.AssistanceCommand, delivery="fifo")
    haptic_assist = Input("haptics/assistance", m.AssistanceState, delivery="latest", maxlen=1)
    events = Output("game/events", m.GameEvent)
    performance = Output("features/performance", m.FeatureVector)
    pointer_raw = Output("raw/pointer", m.SampleChunk)
    serves = ("info/pointer",)  # StreamInfo of the browser's pointer

    async def start(self) -> None:
        s: BridgeSettings = self.settings
        self.ws: ServerConnection | None = None
        self.session: ExperimentSession | None = None
        self.arbiter: Arbiter | None = None
        self.session_id = ""
        self.t0 = math.inf
        self._starting: asyncio.Task[None] | None = None
        self.done = False
        self.frames_in = self.frames_bad = self.decisions = 0
        self.undelivered = 0  # frames due while no game was connected
        self.hello_refused = 0  # hellos without the running session's id
        self.answers_refused = 0  # answers the question does not offer
        self._counts: dict[int, dict[str, int]] = {}  # per task period: balls/caught/placed
        self._ball_period: dict[int, int] = {}  # the period each ball was spawned in
        self._in_play: dict[int, int] = {}  # balls spawned, not yet missed or placed
        self._closing: dict[int, tuple[EndPeriodAction, float]] = {}  # ended, balls in play
        self._running: StartPeriodAction | None = None  # the period running now
        self._assist: dict[str, p.SetAssistance] = {}  # the modes last sent, for a resume
        self._end_reason = ""
        self._pending_active: str | None = None
        self._ending: EndSessionAction | None = None  # held until the last decision is made
        self._end_request: str | None = None  # the operator's end, for the run loop
        self.outbox: Outbox | None = None
        self.games_dropped = 0
        self.forged = 0  # "protocol" commands from the bus, refused
        self.state_path = s.state_file.replace("{station}", self.keys.station)
        self._dirty = False
        self._saved_mono = -math.inf
        self.resumed_from_file = False
        self._await_listeners = False
        if self.state_path:
            self._restore_from_file()
        self.pointer = PointerResampler(s.pointer_rate, scale=self.clock.scale)
        self.pointer_frames = 0
        self._pointer_logged = 0
        self._assist_on = False  # this connection sent a pointer frame: it gets assistance
        self._assist_last = -math.inf
        self.assist_sent = 0
        self._geometry = TaskGeometry()
        self.bus.serve(self.keys.info("pointer"), self._serve_pointer_info)
        self.http_requests = 0
        self.origins_refused = 0
        self.hosts_refused = 0
        self._host_names: frozenset[str] | None = None
        # the token from `mimics up --game browser` comes in the environment, not on the
        # command line, where every local user could read it (ps)
        self.console_token = (s.console_token or os.environ.get(CONSOLE_TOKEN_ENV, "")
                              or secrets.token_urlsafe(18))  # fmt: skip
        self.console: ConsoleApi | None = None
        try:
            self.console = ConsoleApi(self.bus, self.keys, self.console_token, clock=self.clock)
        except Exception:  # the console is an extra: the game must run without it
            log.exception("scenario bridge: the console's API failed to start (503)")
        self.server: Server | None = None
        try:
            self.server = await serve(
                self._connection,
                s.host,
                s.port,
                process_request=self._http,
                logger=_ws_log,
            )
        except OSError as exc:  # the port is taken, or the host is not this machine's
            raise ConfigError(
                f"service.scenario_bridge: cannot listen on {s.host}:{s.port} "
                f"({exc.strerror or exc}); set service.scenario_bridge.port (0: any free "
                "port) or .host, or stop what holds it"
            ) from None
        sock = next(iter(self.server.sockets))
        self.port = int(sock.getsockname()[1])
        log.info(
            "scenario bridge: games connect to ws://%s:%d (controller %s); the game page "
            "http://%s:%d/game, the console http://%s:%d/console?token=%s",
            s.host,
            self.port,
            s.controller,
            s.host,
            self.port,
            s.host,
            self.port,
            self.console_token,
        )

    # -- HTTP on the same port (http.py routes, console.py answers /api) -----------------

    async def _http(self, conn: ServerConnection, request: Request) -> Response | None:
        """A plain GET gets a page (``http.py``); a WebSocket upgrade goes on (None)."""
        try:
            host = request.headers.get("Host")
            origin = request.headers.get("Origin")
            fetch_site = request.headers.get("Sec-Fetch-Site")
            upgrade = request.headers.get("Upgrade", "")
        except Exception:  # a header sent twice: nobody's honest request
            return _refusal(400, "Bad Request", b"a header sent twice\n")
        if not routes.host_allowed(host, self._hosts()):
            self.hosts_refused += 1
            if self.hosts_refused <= _MAX_LOGS:
                log.warning("scenario bridge: a request for host %r refused (not this bridge's "
                            "name: set allowed_hosts to serve it)", (host or "")[:200])  # fmt: skip
            return _refusal(421, "Misdirected Request", b"not this bridge's host name\n")
        if upgrade.lower() == "websocket":
            if routes.origin_allowed(origin, host, self.settings.allowed_origins,
                                     self._hosts()):  # fmt: skip
                return None
            self.origins_refused += 1
            self.bus.count_rejected("game/websocket", f"origin {(origin or '')[:80]!r} refused")
            if self.origins_refused <= _MAX_LOGS:
                log.warning("scenario bridge: a game from origin %r refused (not this bridge's "
                            "page nor in allowed_origins)", (origin or "")[:200])  # fmt: skip
            return _refusal(403, "Forbidden", b"origin not allowed\n")
        self.http_requests += 1
        # websockets parses GET requests only (older versions have no .method)
        reply = routes.route(getattr(request, "method", "GET"), request.path)
        if isinstance(reply, routes.ApiCall):
            if routes.cross_site(fetch_site):  # another site's page: never, token or not
                return _refusal(403, "Forbidden", b"cross-site request refused\n")
            reply = await self._api(reply)
        headers = Headers(reply.all_headers())
        headers["Content-Length"] = str(len(reply.body))
        headers["Connection"] = "close"
        return Response(reply.status, HTTPStatus(reply.status).phrase, headers, reply.body)

    def _hosts(self) -> frozenset[str]:
        """The bridge's own ``host:port`` names (``http.bridge_hosts``), once its port is known."""
        if self._host_names is None:
            s: BridgeSettings = self.settings
            names = [s.host, *s.allowed_hosts]
            if s.host in ("0.0.0.0", "::", ""):  # every interface: the machine's own names
                with contextlib.suppress(OSError):
                    me = socket.gethostname()
                    names += [me, socket.getfqdn(), *socket.gethostbyname_ex(me)[2]]
            self._host_names = routes.bridge_hosts(tuple(names), self.port)
        return self._host_names

    async def _api(self, call: routes.ApiCall) -> routes.HttpReply:
        if self.console is None:
            return routes.HttpReply(503, "text/plain; charset=utf-8", b"no console API\n")
        try:
            async with asyncio.timeout(5.0):
                status, ctype, body = await self.console.handle(call.path, call.query)
        except Exception:  # a console bug is a 500 for that request, never the bridge's end
            log.exception("scenario bridge: console API %s failed", call.path)
            return routes.HttpReply(500, "text/plain; charset=utf-8", b"console API failed\n")
        return routes.HttpReply(int(status), ctype, bytes(body))

    # -- the pointer (pointer.py) and the assistance back --------------------------------

    async def _serve_pointer_info(self, _q: IncomingQuery) -> m.Message:
        return pointer_stream_info(self.settings.pointer_rate)

    def _on_pointer(self, frame: p.Pointer) -> None:
        self.pointer_frames += 1
        self._assist_on = True
        before = sum(self.pointer.refused_.values())
        for chunk in self.pointer.feed(frame.samples, self.clock.time_ns()):
            self.pointer_raw.put(to_chunk_message(chunk, self.settings.pointer_rate))
        refused = sum(self.pointer.refused_.values()) - before
        if refused:
            self.bus.count_rejected("game/websocket", f"{refused} pointer sample(s) refused")
            self._pointer_logged += 1
            if self._pointer_logged <= _MAX_LOGS:
                log.warning(
                    "scenario bridge: %d pointer sample(s) refused (so far %s)",
                    refused,
                    dict(self.pointer.refused_),
                )

    async def on_haptic_assist(self, st: m.AssistanceState) -> None:
        if not self._assist_on or self.outbox is None:
            return  # only a game that sends its pointer asked for the assistance
        mono = time.monotonic()
        if mono - self._assist_last < 1.0 / self.settings.assistance_rate:
            return
        self._assist_last = mono
        baskets = self._geometry.baskets
        target = st.intent_target if 0 <= st.intent_target < len(baskets) else -1
        self.assist_sent += 1
        self._send(
            p.Assistance(
                t=self.pointer.to_browser_s(st.t_ns),
                mode=st.mode,
                force=_finite(st.force),
                force_max=_finite(st.force_max),
                stiffness=_finite(st.stiffness),
                stale=st.stale,
                target=target,
                target_x=baskets[target][0] if target >= 0 else None,
                target_y=baskets[target][1] if target >= 0 else None,
                probability=_none_if_nan(st.intent_probability),
            )
        )

    # -- the WebSocket side -----------------------------------------------------------

    async def _connection(self, ws: ServerConnection) -> None:
        if self.ws is not None:
            # this handler is the second game's own task: waiting here holds up nothing else
            with contextlib.suppress(TimeoutError, ConnectionClosed):
                async with asyncio.timeout(self.settings.send_timeout_s):
                    busy = p.Error(code="state", message="a game is already connected")
                    await ws.send(p.encode(busy))
            await ws.close()
            return
        s: BridgeSettings = self.settings
        self.ws = ws
        self.pointer.reconnect()  # a new page, or the same one: its clock is mapped anew
        self._assist_on = False
        self.outbox = Outbox(ws, s.send_queue_frames, s.send_timeout_s, self._gave_up)
        outbox = self.outbox
        log.info("scenario bridge: game connected from %s", ws.remote_address)
        try:
            async for data in ws:
                await self._frame(data)
        except ConnectionClosed:
            pass
        finally:
            if self.ws is ws:
                self.ws = None
                self.outbox = None
            await outbox.aclose()
            log.info("scenario bridge: game disconnected (session %s goes on)", self.session_id)

    def _gave_up(self, reason: str) -> None:
        """The outbox closes a game that does not read; later frames wait for its resume."""
        self.games_dropped += 1
        log.warning(
            "scenario bridge: game dropped, %s (it may reconnect with session %s)",
            reason,
            self.session_id,
        )
        self.bus.count_rejected("game/websocket", f"game dropped: {reason}")
        self.ws = None
        self.outbox = None

    async def _frame(self, data: str | bytes) -> None:
        self.frames_in += 1
        try:
            frame = p.decode_game(data)
        except p.ProtocolError as exc:
            await self._refuse(exc.code, str(exc), data)
            return
        if not isinstance(frame, p.Pointer):
            self._dirty = True  # a ball or an answer: the run loop keeps it (at most 4 a second)
        if isinstance(frame, p.Hello):
            await self._hello(frame)
            return
        if self.session is None:
            await self._refuse("state", "send hello first", data)
            return
        if isinstance(frame, p.Pointer):
            self._on_pointer(frame)
            return
        level = self.session.level_
        if isinstance(frame, p.BallSpawned):
            period = self.session.period_
            self._ball_period[frame.ball] = period
            self._in_play[frame.ball] = period
            self._count(period, "balls")
            self.events.put(
                m.Spawn(
                    ball=frame.ball, period=period, difficulty=level, speed=frame.speed, x=frame.x
                )
            )
        elif isinstance(frame, p.BallCaught):
            period = self._ball_period.get(frame.ball, self.session.period_)
            self._count(period, "caught")
            self.events.put(
                m.Catch(ball=frame.ball, period=period, reaction_time_s=_nan(frame.reaction_time_s))
            )
        elif isinstance(frame, p.BallPlaced):
            period = self._ball_period.get(frame.ball, self.session.period_)
            self._count(period, "placed", int(frame.success))
            self.events.put(
                m.Place(
                    ball=frame.ball,
                    period=period,
                    success=frame.success,
                    error_m=_nan(frame.error_m),
                )
            )
            self._resolved(frame.ball)
        elif isinstance(frame, p.BallMissed):
            period = self._ball_period.get(frame.ball, self.session.period_)
            self.events.put(m.Miss(ball=frame.ball, period=period))
            self._resolved(frame.ball)
        elif isinstance(frame, p.Answer):
            t = self._now()
            try:
                accepted = self.session.on_answer(frame.period, frame.answer, t)
            except AnswerRefused as exc:
                # not published and the question stays open: the subject may still answer
                self.answers_refused += 1
                await self._refuse("invalid", str(exc), data)
                return
            if accepted:
                options = self.session.settings.answer_options
                self.events.put(
                    m.PreferenceAnswer(
                        period=frame.period,
                        answer=frame.answer,
                        # said only when the question left "same" out
                        options=[] if "same" in options else list(options),
                    )
                )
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
        if hello.protocol != p.PROTOCOL_VERSION:
            self._send(
                p.Error(
                    code="version",
                    message=(
                        f"this bridge speaks protocol {p.PROTOCOL_VERSION}, "
                        f"the game {hello.protocol}"
                    ),
                )
            )
            if self.ws is not None and self.outbox is not None:
                await self.outbox.flush(self.settings.send_timeout_s)  # the error before the close
                await self.ws.close()
            return
        if self.session is not None and hello.session == self.session_id:
            await self._resume(hello)
            return
        if self.session is not None and not self.done:
            if not hello.replace:
                await self._refuse_hello(hello)
                return
            self._end_for(hello)
        elif hello.session:
            log.info(
                "scenario bridge: %s asked to resume session %s, which is not running: "
                "a new session starts",
                hello.game,
                hello.session,
            )
        lo, hi = hello.levels
        if not lo < hi:
            await self._refuse("invalid", f"levels must be (low, high), got {hello.levels}", "")
            return
        await self._new_session(hello, (lo, hi))

    async def _refuse_hello(self, hello: p.Hello) -> None:
        """A hello that neither resumes the running session nor replaces it."""
        self.hello_refused += 1
        got = f"session {hello.session!r}" if hello.session else "no session id"
        await self._refuse(
            "state",
            f"session {self.session_id} is running and this hello has {got}: resume "
            "it with its id, or send replace = true to end it and start a new one",
            "",
        )

    def _end_for(self, hello: p.Hello) -> None:
        """The running session ends because a game asked for a new one."""
        assert self.session is not None
        log.warning(
            "scenario bridge: session %s (period %d, %s) ended: %s asked for a new one",
            self.session_id,
            self.session.period_,
            self.session.phase_,
            hello.game,
        )
        if self._running is not None:  # the station's services close the period too
            self.events.put(
                m.PeriodEnd(
                    period=self._running.period,
                    kind=self._running.kind,
                    difficulty=self.session.level_,
                )
            )

    async def _new_session(self, hello: p.Hello, levels: tuple[int, int]) -> None:
        s: BridgeSettings = self.settings
        lo, hi = levels
        start = min(hi, max(lo, s.start_level))
        self.session = ExperimentSession(
            SessionSettings(
                rest_s=s.rest_s,
                n_periods=s.n_periods,
                period_s=s.period_s,
                answer_timeout_s=s.answer_timeout_s,
                levels=levels,
                start_level=start,
                seed=s.seed,
                answer_options=s.answer_options,
            )
        )
        self.arbiter = Arbiter(
            ArbitrationSettings(
                active=self._pending_active or s.controller,
                levels=levels,
                max_step=s.max_step,
                deadline_s=s.deadline_s,
                fixed_level=min(hi, max(lo, s.fixed_level)),
                start_level=start,
            )
        )
        self.session.set_level(self.arbiter.level_)
        self.session_id = secrets.token_hex(8)
        self.t0 = math.inf  # the session clock starts once the station listens
        self.done = False
        self._ending = None
        self._running = None
        self._end_reason = ""
        self._counts.clear()
        self._ball_period.clear()
        self._in_play.clear()
        self._closing.clear()
        self._send(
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
        if self._starting is not None:
            self._starting.cancel()
        self._starting = asyncio.get_running_loop().create_task(self._start_when_listened())
        self._save_state(force=True)

    async def _start_when_listened(self) -> None:
        """Start the session clock once every service that must see the rest baseline
        from its first second is subscribed: their health tokens are alive (a service
        declares its subscriptions before its token) and ``game/events`` has a match."""
        s: BridgeSettings = self.settings
        wanted = self._listeners()
        keys = {self.keys.health(n) for n in wanted}
        # wall seconds, not the station's: starting processes is the machine's pace
        deadline = time.monotonic() + s.start_timeout_s
        missing = sorted(wanted)
        while True:
            alive = set(await self.bus.alive(self.keys.health_all(), timeout=0.5))
            missing = sorted(k.rsplit("/", 1)[-1] for k in keys - alive)
            left = deadline - time.monotonic()
            if not missing and await self.events.wait_matched(max(0.05, left)):
                break
            if left <= 0:
                log.warning(
                    "scenario bridge: starting without %s (not alive after %g s)",
                    ", ".join(missing) or "any subscriber to game/events",
                    s.start_timeout_s,
                )
                break
            await asyncio.sleep(min(0.1, left))
        self.t0 = self.clock.monotonic()
        self._save_state(force=True)
        log.info("scenario bridge: session %s starts (%s listening)", self.session_id,
                 ", ".join(sorted(wanted)) or "game/events")  # fmt: skip

    def _listeners(self) -> set[str]:
        """The services the session waits for (``wait_for``; default: the station's)."""
        s: BridgeSettings = self.settings
        if s.wait_for is not None:
            return set(s.wait_for)
        return {n for n in self.config.up.services if n not in (self.name, "sim_game")}

    async def _refuse(self, code: str, message: str, data: str | bytes) -> None:
        self.frames_bad += 1
        self.bus.count_rejected("game/websocket", message)
        if self.frames_bad <= _MAX_LOGS:
            log.warning("scenario bridge: game frame refused (%s): %s", code, message)
        text = data.decode(errors="replace") if isinstance(data, bytes) else str(data)
        self._send(p.Error(code=code, message=message, frame=text[:200]))  # type: ignore[arg-type]

    async def _resume(self, hello: p.Hello) -> None:
        """Welcome back, then what the game needs to be where the session is."""
        assert self.session is not None
        session, now = self.session, self._now()
        self._send(
            p.Welcome(
                protocol=p.PROTOCOL_VERSION,
                session=self.session_id,
                resumed=True,
                level=session.level_,
            )
        )
        for frame in self._assist.values():
            self._send(frame)
        sp = self._running
        if sp is not None and session.phase_ in ("rest", "task"):
            left = max(0.0, session.remaining_s(now))  # the period, for the time it has left
            self._send(
                p.StartPeriod(period=sp.period, kind=sp.kind, duration_s=left, level=sp.level)
            )
        elif session.phase_ == "asking":
            # the question is open: asked again, with its options
            self._send(_ask(session.period_, session.ask_options))
        elif self.done:
            self._send(p.EndSession(reason=self._end_reason))
        log.info(
            "scenario bridge: session %s resumed by %s (%s; %d frames were undelivered)",
            self.session_id,
            hello.game,
            session.phase_,
            self.undelivered,
        )

    def _send(self, frame: Any) -> None:
        """Queue ``frame`` for the game; never waits (outbox.py says why)."""
        if self.outbox is not None and self.outbox.put(p.encode(frame)):
            return
        self.undelivered += 1
        if self.undelivered <= _MAX_LOGS:
            log.info(
                "scenario bridge: no game connected, %s not delivered (a resume restores "
                "the period, the level, an open question and the assistance)",
                type(frame).__name__,
            )

    # -- the session on disk (persist.py) ---------------------------------------------

    def _state(self) -> dict[str, Any]:
        assert self.session is not None and self.arbiter is not None
        a = self.arbiter.settings
        run = self._running
        mono = self.clock.monotonic()
        return {
            "session_id": self.session_id,
            "t_session": self._now() if math.isfinite(self.t0) else None,
            "wall_ns": self.clock.time_ns(),
            "session": self.session.snapshot(),
            "arbiter": self.arbiter.snapshot(),
            "arbitration": {
                "levels": list(a.levels),
                "max_step": a.max_step,
                "deadline_s": a.deadline_s,
                "fixed_level": a.fixed_level,
                "start_level": a.start_level,
            },
            "done": self.done,
            "end_reason": self._end_reason,
            "ending": self._ending.reason if self._ending is not None else None,
            "decisions": self.decisions,
            "counts": {str(k): v for k, v in self._counts.items()},
            "ball_period": {str(b): q for b, q in self._ball_period.items()},
            "in_play": {str(b): q for b, q in self._in_play.items()},
            "closing": [
                [e.period, e.kind, e.level, e.t_s, max(0.0, due - mono)]
                for e, due in self._closing.values()
            ],
            "running": None
            if run is None
            else [run.period, run.kind, run.duration_s, run.level, run.t_s],
            "assist": {
                k: {"enabled": f.enabled, "params": dict(f.params)} for k, f in self._assist.items()
            },
        }

    def _save_state(self, force: bool = False) -> None:
        """Write the session down when it changed (at most every 0.25 s unless forced)."""
        if not self.state_path or self.session is None or not (self._dirty or force):
            return
        mono = time.monotonic()
        if not force and mono - self._saved_mono < 0.25:
            return
        try:
            persist.save(self.state_path, self._state())
        except (OSError, ValueError) as exc:
            log.error("scenario bridge: cannot keep the session in %s: %s", self.state_path, exc)
        self._saved_mono, self._dirty = mono, False

    def _restore_from_file(self) -> None:
        """Take up the session a bridge before this one kept, if it is recent and not over."""
        try:
            st = persist.load(self.state_path)
        except ValueError as exc:
            log.warning("scenario bridge: %s; a new session will start", exc)
            return
        if st is None:
            return
        if st.get("done"):
            log.info(
                "scenario bridge: the session in %s is over; a new one will start", self.state_path
            )
            return
        age_s = (self.clock.time_ns() - int(st["wall_ns"])) / 1e9
        if age_s > self.settings.resume_within_s:
            log.warning(
                "scenario bridge: the session in %s was saved %.0f s ago (more than "
                "resume_within_s): a new one will start",
                self.state_path,
                age_s,
            )
            return
        try:
            snap = st["session"]
            ss = dict(snap["settings"])
            ss["levels"] = tuple(ss["levels"])
            ss["answer_options"] = tuple(ss["answer_options"])
            session = ExperimentSession(SessionSettings(**ss))
            session.restore(snap)
            arb = st["arbitration"]
            arbiter = Arbiter(
                ArbitrationSettings(
                    active=st["arbiter"]["active"],
                    levels=tuple(arb["levels"]),
                    max_step=arb["max_step"],
                    deadline_s=arb["deadline_s"],
                    fixed_level=arb["fixed_level"],
                    start_level=arb["start_level"],
                )
            )
            arbiter.restore(st["arbiter"])
        except (KeyError, TypeError, ValueError) as exc:
            log.warning(
                "scenario bridge: cannot resume from %s (%s); a new session will start",
                self.state_path,
                exc,
            )
            return
        self.session, self.arbiter = session, arbiter
        self.session_id = str(st["session_id"])
        mono = self.clock.monotonic()
        if st["t_session"] is None:
            self.t0 = math.inf
            self._starting = asyncio.get_running_loop().create_task(self._start_when_listened())
        else:  # the session's clock went on while no bridge ran
            self.t0 = mono - (float(st["t_session"]) + age_s)
            self._await_listeners = True  # what it missed goes out once someone listens
        self.done = False
        self._end_reason = str(st["end_reason"])
        if st["ending"] is not None:
            self._ending = EndSessionAction(reason=str(st["ending"]))
        self.decisions = int(st["decisions"])
        self._counts = {int(k): dict(v) for k, v in st["counts"].items()}
        self._ball_period = {int(b): int(q) for b, q in st["ball_period"].items()}
        self._in_play = {int(b): int(q) for b, q in st["in_play"].items()}
        self._closing = {
            int(q): (
                EndPeriodAction(period=int(q), kind=kind, level=int(lv), t_s=float(t)),
                mono + float(left),
            )
            for q, kind, lv, t, left in st["closing"]
        }
        run = st["running"]
        self._running = (
            None
            if run is None
            else StartPeriodAction(
                period=int(run[0]),
                kind=run[1],
                duration_s=float(run[2]),
                level=int(run[3]),
                t_s=float(run[4]),
            )
        )
        self._assist = {
            k: p.SetAssistance(mode=k, enabled=bool(v["enabled"]), params=dict(v["params"]))
            for k, v in st["assist"].items()
        }
        self.resumed_from_file = True
        log.warning(
            "scenario bridge: resuming session %s from %s (period %d, %s, level %d, "
            "saved %.1f s ago); the game resumes it with its session id",
            self.session_id,
            self.state_path,
            session.period_,
            session.phase_,
            arbiter.level_,
            age_s,
        )

    # -- the session clock ------------------------------------------------------------

    def _now(self) -> float:
        return self.clock.monotonic() - self.t0

    async def run(self) -> None:
        if self._await_listeners:
            # a resumed session: its events since the crash are due at once, and a
            # publisher not yet matched would send them to nobody
            await self.events.wait_matched(self.settings.start_timeout_s)
            self._await_listeners = False
        while True:
            await asyncio.sleep(self.clock.real_s(0.05))
            if self.session is None or self.arbiter is None or self.done:
                if self.done and self.settings.end_when_done:
                    return
                continue
            t = self._now()
            if t < 0:
                continue  # waiting for the station to listen
            # the next period waits for the ended one's decision (the arbiter's deadline
            # bounds the wait), so it starts at the level decided for it
            waiting = self.session.phase_ == "between" and self.arbiter.awaiting
            if waiting:
                self.session.wait(t)
            reason, self._end_request = self._end_request, None
            if reason:
                actions = self.session.stop(reason, t)
            else:
                actions = [] if waiting else self.session.step(t)
            for action in actions:
                if isinstance(action, EndSessionAction) and self.arbiter.awaiting:
                    self._ending = action  # the last period's decision first
                    continue
                await self._act(action)
            mono = self.clock.monotonic()
            for period, (_, due) in list(self._closing.items()):
                if mono >= due:
                    left = sum(1 for q in self._in_play.values() if q == period)
                    log.info(
                        "scenario bridge: period %d closed with %d ball(s) still in play",
                        period,
                        left,
                    )
                    self._close(period)
            self._apply(self.arbiter.tick(t))
            if self._ending is not None and not self.arbiter.awaiting:
                ending, self._ending = self._ending, None
                await self._act(ending)
            self._save_state()

    async def _act(self, action: Any) -> None:
        assert self.session is not None and self.arbiter is not None
        self._dirty = True
        if isinstance(action, StartPeriodAction):
            for period in list(self._closing):
                self._close(period)  # its balls are not waited for any longer
            self._running = action
            if action.kind == "task":
                self._counts[action.period] = {"balls": 0, "caught": 0, "placed": 0}
                for old in [k for k in self._counts if k < action.period - 3]:
                    del self._counts[old]
                for ball in [b for b, q in self._ball_period.items() if q < action.period - 3]:
                    del self._ball_period[ball]
                    self._in_play.pop(ball, None)
            # kept before it is told: a bridge started again never starts it twice
            self._save_state(force=True)
            self._send(
                p.StartPeriod(
                    period=action.period,
                    kind=action.kind,
                    duration_s=action.duration_s,
                    level=action.level,
                )
            )
            lo, hi = self.session.settings.levels
            self.events.put(
                m.PeriodStart(
                    period=action.period,
                    kind=action.kind,
                    difficulty=action.level,
                    duration_s=action.duration_s,
                    level_min=lo,
                    level_max=hi,
                    n_periods=self.session.settings.n_periods,
                )
            )
        elif isinstance(action, EndPeriodAction):
            decision = None
            if action.kind == "task":
                self._closing[action.period] = (
                    action,
                    self.clock.monotonic() + self.settings.close_grace_s,
                )
                decision = self.arbiter.period_ended(action.period, action.t_s)
            self._running = None
            # kept before it is told: a bridge started again never ends it twice, and
            # awaits its decision
            self._save_state(force=True)
            self._send(p.EndPeriod(period=action.period))
            self.events.put(
                m.PeriodEnd(period=action.period, kind=action.kind, difficulty=action.level)
            )
            if action.kind == "task":
                self._maybe_close(action.period)
                self._apply(decision)
        elif isinstance(action, AskAction):
            self._send(_ask(action.period, action.options))
        elif isinstance(action, EndSessionAction):
            for period in list(self._closing):
                self._close(period)
            self._end_reason = action.reason
            self._send(p.EndSession(reason=action.reason))
            self.done = True
            self._save_state(force=True)  # over: a bridge started again starts a new one
            log.info("scenario bridge: session %s ended (%s)", self.session_id, action.reason)

    def _count(self, period: int, what: str, n: int = 1) -> None:
        counts = self._counts.get(period)
        if counts is None:
            return  # a ball outside any task period the bridge ran (before the first one)
        counts[what] += n

    def _resolved(self, ball: int) -> None:
        period = self._in_play.pop(ball, None)
        if period is not None:
            self._maybe_close(period)

    def _maybe_close(self, period: int) -> None:
        """Publish an ended period's performance once none of its balls is in play."""
        if period in self._closing and period not in self._in_play.values():
            self._close(period)

    def _close(self, period: int) -> None:
        ended, _ = self._closing.pop(period)
        self._publish_performance(ended)

    def _publish_performance(self, action: EndPeriodAction) -> None:
        c = self._counts.get(action.period, {"balls": 0, "caught": 0, "placed": 0})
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
        now = self.clock.time_ns()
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
        self._save_state(force=True)  # before it is published: a decision is never made twice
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
        self._send(
            p.SetDifficulty(level=decision.level, source=decision.source, reason=decision.reason)
        )

    async def on_commands(self, cmd: m.DifficultyCommand) -> None:
        if forged(cmd.source):  # common.sources: the rule the gait robot follows too
            # the protocol controller lives in this bridge; a "protocol" command on the bus
            # is someone else's, dressed up as the bridge's own decision
            self.forged += 1
            self.bus.count_rejected(self.keys.command_difficulty(), "source protocol from the bus")
            if self.forged <= _MAX_LOGS:
                log.warning(
                    "scenario bridge: refused a difficulty command with source 'protocol' "
                    "from the bus (level %d, period %d, reason %r): the protocol's decisions "
                    "are this bridge's own",
                    cmd.level,
                    cmd.period,
                    cmd.reason[:80],
                )
            return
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
        frame = p.SetAssistance(mode=cmd.mode, enabled=cmd.enabled, params=dict(cmd.params))
        self._assist[cmd.mode] = frame
        self._send(frame)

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
            "frames_undelivered": str(self.undelivered),
            "frames_waiting": str(self.outbox.waiting if self.outbox is not None else 0),
            "games_dropped": str(self.games_dropped),
            "forged_refused": str(self.forged),
            "hello_refused": str(self.hello_refused),
            "answers_refused": str(self.answers_refused),
            "pointer_frames": str(self.pointer_frames),
            "pointer_samples": str(self.pointer.accepted_),
            "pointer_emitted": str(self.pointer.emitted_),
            "pointer_refused": ",".join(f"{k}:{v}" for k, v in self.pointer.refused_.items())
            or "0",
            # the browser → station clock mapping (pointer.py): browser t0 s, station T0 ns
            "pointer_clock": ""
            if self.pointer.offset is None
            else f"{self.pointer.offset[0]!r},{self.pointer.offset[1]}",
            "assistance_sent": str(self.assist_sent),
            "http_requests": str(self.http_requests),
            "origins_refused": str(self.origins_refused),
            "hosts_refused": str(self.hosts_refused),
        }
        if self.session is not None:
            out.update(
                period=str(self.session.period_),
                phase=self.session.phase_,
                level=str(self.session.level_),
                paused="true" if self.session.hold_ else "false",
            )
        if a is not None:
            out["ignored"] = ",".join(f"{k}:{v}" for k, v in a.ignored_.items() if v) or "0"
            out["rejected"] = ",".join(f"{k}:{v}" for k, v in a.rejected_.items() if v) or "0"
            out["clipped"] = str(a.clipped_)
        return out

    def control_set(self, name: str, value: str) -> None:
        if name == "session":
            self._session_set(value)
            return
        if name != "controller":
            raise ValueError(
                f"scenario_bridge has no runtime setting {name!r} (controller, session)"
            )
        if value not in ("protocol", "ada", "rl", "manual", "fixed"):
            raise ValueError("controller must be protocol, ada, rl, manual or fixed")
        if self.arbiter is None:
            self._pending_active = value
            return
        self._apply(self.arbiter.set_active(value))

    def _session_set(self, value: str) -> None:
        """The operator's ``session`` = ``pause`` (after the running period and its
        question, the next waits), ``resume``, or ``end`` (now: the running period closes, its
        decision is awaited as at a session's end, then the game is told)."""
        if value not in ("pause", "resume", "end"):
            raise ValueError("session must be pause, resume or end")
        if self.session is None or self.session.phase_ in ("idle", "done") or self.done:
            raise ValueError("no session is running")
        if value == "pause":
            self.session.pause()
        elif value == "resume":
            self.session.resume(max(0.0, self._now()))
        else:  # the run loop closes it: control_set cannot await the game's frames
            self._end_request = "ended by the operator"
        self._dirty = True
        log.info("scenario bridge: session %s by the operator (control/scenario_bridge)", value)

    async def stop(self) -> None:
        if self._starting is not None:
            self._starting.cancel()
        if self.ws is not None and not self.done:
            self._send(p.EndSession(reason="bridge stopping"))
        if self.outbox is not None:
            await self.outbox.flush(1.0)
        if self.console is not None:
            with contextlib.suppress(Exception):
                await self.console.aclose()
        if self.server is None:
            return  # it never listened
        self.server.close()
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self.server.wait_closed(), 1.0)


def _refusal(status: int, phrase: str, body: bytes) -> Response:
    headers = Headers({"Content-Type": "text/plain; charset=utf-8",
                       "Content-Length": str(len(body)), "Connection": "close"})  # fmt: skip
    return Response(status, phrase, headers, body)


def _ask(period: int, options: tuple[str, ...] | None) -> p.AskPreference:
    """The question for ``period``; ``options`` None (all three) sends the frame as before."""
    return p.AskPreference(
        period=period,
        options=None if options is None else list(options),  # type: ignore[arg-type]
    )


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _finite(x: float) -> float:
    return float(x) if math.isfinite(x) else 0.0


def _none_if_nan(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
