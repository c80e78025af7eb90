"""The therapist's console API: the station's state as JSON, and a few controls.

A shell (it listens on the bus and asks it): the bridge's HTTP hook calls
:meth:`ConsoleApi.handle` for every ``/api/...`` GET. What the page shows is built by
the pure functions below (``*_json``, :func:`check_token`, :func:`check_control`),
which the unit tests call without a bus.

- ``/api/state?token=T``: which services are alive (their health tokens), the running
  period and its time left, the level and who set it (the last ``DifficultyApplied``),
  each estimator's last verdict (``state/<estimator>``), the player's last answers, the
  period's balls, and the bridge's own ``control/scenario_bridge`` reply (the active
  controller, the game, the phase). Events are kept from the construction on, bounded;
  the control reply is asked for on each request, with a short timeout.
- ``/api/control?token=T&name=N&value=V``: one whitelisted setting, set through
  ``control/scenario_bridge`` exactly as any bus client would; what the bridge refuses
  comes back as 400 with its message.

A wrong or missing token is 403 and nothing is done (compared in constant time). A token
of "" opens nothing: the console is then closed, not open to all.
"""

from __future__ import annotations

import asyncio
import collections
import collections.abc
import contextlib
import hmac
import json
import logging
import math
from typing import Any

from common import messages as m
from common.bus import Bus
from common.clock import StationClock
from common.keys import Keys

log = logging.getLogger("mimics.scenario_bridge.console")

__all__ = [
    "CONSOLE_TOKEN_ENV",
    "CONTROLS",
    "ConsoleApi",
    "ConsoleMemory",
    "answers_json",
    "bridge_json",
    "check_control",
    "check_token",
    "level_json",
    "period_json",
    "services_json",
    "verdict_json",
]

#: the environment variable `mimics up --game browser` hands the console's token to the
#: bridge in (a command line is readable by every local user)
CONSOLE_TOKEN_ENV = "MIMICS_CONSOLE_TOKEN"

JSON = "application/json"
BRIDGE = "scenario_bridge"
#: what the console may set on control/scenario_bridge, and the values each may take;
#: ``session`` (pause / resume / end) is the bridge's to implement: until it does, the
#: bridge refuses it and the page shows its error
CONTROLS: dict[str, tuple[str, ...]] = {
    "controller": ("protocol", "ada", "rl", "manual", "fixed"),
    "session": ("pause", "resume", "end"),
}
MAX_ANSWERS = 10
MAX_ESTIMATORS = 8  # distinct state/<estimator> kept: a flood of new names cannot grow memory
MAX_TEXT = 300  # characters of a reason or an error passed on to the page
_TOKEN_MAX = 256


# -- pure: checks ------------------------------------------------------------------------


def check_token(given: str | None, expected: str) -> bool:
    """True only for the right token; constant time in its content, never for ""."""
    if not expected or not given or len(given) > _TOKEN_MAX:
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), expected.encode("utf-8"))


def check_control(name: str | None, value: str | None) -> str:
    """Why ``name = value`` may not be set from the console ("" when it may)."""
    if not name or name not in CONTROLS:
        return f"name must be one of {', '.join(CONTROLS)}"
    allowed = CONTROLS[name]
    if value not in allowed:
        return f"{name} must be one of {', '.join(allowed)}"
    return ""


# -- pure: the page's JSON ---------------------------------------------------------------


def _num(x: float) -> float | None:
    """JSON has no NaN: a missing number is null."""
    return float(x) if math.isfinite(x) else None


def _text(s: str) -> str:
    return s[:MAX_TEXT]


def services_json(alive_keys: set[str] | list[str]) -> list[str]:
    """The live services' names, sorted, from their health-token keys."""
    return sorted({k.rsplit("/", 1)[-1] for k in alive_keys})


def period_json(
    start: m.PeriodStart | None, end: m.PeriodEnd | None, now_ns: int
) -> dict[str, Any] | None:
    """The last period seen: running or ended, its time left (station seconds)."""
    if start is None:
        return None
    running = end is None or end.period != start.period or end.t_ns < start.t_ns
    elapsed = max(0.0, (now_ns - start.t_ns) / 1e9)
    return {
        "period": start.period,
        "kind": start.kind,
        "level": start.difficulty,
        "duration_s": start.duration_s,
        "n_periods": start.n_periods,
        "running": running,
        "elapsed_s": round(elapsed, 3),
        "left_s": round(max(0.0, start.duration_s - elapsed), 3) if running else 0.0,
    }


def level_json(applied: m.DifficultyApplied | None, start: m.PeriodStart | None) -> dict[str, Any]:
    """The level in force and who set it: the last decision, else the period's start level."""
    if applied is None:
        level = start.difficulty if start is not None else None
        return {"level": level, "previous": None, "source": "start", "reason": "", "held": False,
                "period": None}  # fmt: skip
    return {
        "level": applied.level,
        "previous": applied.previous,
        "source": applied.source,
        "reason": _text(applied.reason),
        "held": applied.held,
        "period": applied.period,
    }


def verdict_json(state: m.UserState) -> dict[str, Any]:
    """One estimator's last verdict."""
    return {
        "estimator": state.estimator,
        "period": state.period,
        "label": state.label,
        "confidence": _num(state.confidence),
        "delta": state.difficulty_delta,
        "reason": _text(state.reason),
        "agreement": _num(state.agreement),
    }


def answers_json(answers: collections.abc.Iterable[m.PreferenceAnswer]) -> list[dict[str, Any]]:
    """The player's last answers, newest last."""
    return [{"period": a.period, "answer": a.answer} for a in answers]


def bridge_json(replies: list[Any]) -> dict[str, Any]:
    """The bridge's control reply (``Reply`` list from ``bus.query``) for the page."""
    for r in replies:
        reply = r.message
        if isinstance(reply, m.ControlReply):
            st = reply.settings
            return {
                "ok": True,
                "controller": st.get("controller", ""),
                "game": st.get("game", ""),
                "session": st.get("session", ""),
                "phase": st.get("phase", ""),
                "period": _int_or_none(st.get("period")),
                "level": _int_or_none(st.get("level")),
                "paused": st.get("paused", "") == "true",
                "error": "",
            }
    errors = [r.error for r in replies if r.error]
    return {"ok": False, "error": _text(errors[0] if errors else "the bridge did not answer")}


def _int_or_none(s: str | None) -> int | None:
    try:
        return int(s) if s is not None else None
    except ValueError:
        return None


class ConsoleMemory:
    """The last events and verdicts, bounded (pure: fed by :class:`ConsoleApi`)."""

    def __init__(self) -> None:
        self.start: m.PeriodStart | None = None
        self.end: m.PeriodEnd | None = None
        self.applied: m.DifficultyApplied | None = None
        self.answers: collections.deque[m.PreferenceAnswer] = collections.deque(maxlen=MAX_ANSWERS)
        self.verdicts: dict[str, m.UserState] = {}
        self.balls = {"spawned": 0, "caught": 0, "placed": 0, "missed": 0}
        self.alive: set[str] = set()

    def on_event(self, ev: Any) -> None:
        if isinstance(ev, m.PeriodStart):
            if ev.period == 0 and (self.start is None or self.start.period > 0):
                self.answers.clear()  # a new session
                self.applied = None
            self.start, self.end = ev, None
            self.balls = dict.fromkeys(self.balls, 0)
        elif isinstance(ev, m.PeriodEnd):
            self.end = ev
        elif isinstance(ev, m.DifficultyApplied):
            self.applied = ev
        elif isinstance(ev, m.PreferenceAnswer):
            self.answers.append(ev)
        elif self.start is not None and getattr(ev, "period", None) == self.start.period:
            if isinstance(ev, m.Spawn):
                self.balls["spawned"] += 1
            elif isinstance(ev, m.Catch):
                self.balls["caught"] += 1
            elif isinstance(ev, m.Place) and ev.success:
                self.balls["placed"] += 1
            elif isinstance(ev, m.Miss):
                self.balls["missed"] += 1

    def on_state(self, state: Any) -> None:
        if not isinstance(state, m.UserState):
            return  # state/compact and state/fuzzy share the key space
        if state.estimator in self.verdicts or len(self.verdicts) < MAX_ESTIMATORS:
            self.verdicts[state.estimator] = state

    def on_alive(self, key: str, alive: bool) -> None:
        if alive:
            self.alive.add(key)
        else:
            self.alive.discard(key)

    def state_json(self, now_ns: int, bridge: dict[str, Any], scale: float) -> dict[str, Any]:
        """Everything the page shows, as one JSON-able dict."""
        period = period_json(self.start, self.end, now_ns)
        return {
            "t_ns": now_ns,
            "clock_scale": scale,
            "services": services_json(self.alive),
            "bridge": bridge,
            "period": period,
            "level": level_json(self.applied, self.start),
            "verdicts": [verdict_json(v) for _, v in sorted(self.verdicts.items())],
            "answers": answers_json(self.answers),
            "balls": dict(self.balls, period=self.start.period if self.start else None),
            "controls": {k: list(v) for k, v in CONTROLS.items()},
        }


def _reply(status: int, body: dict[str, Any]) -> tuple[int, str, bytes]:
    return status, JSON, json.dumps(body, allow_nan=False).encode()


# -- the shell ---------------------------------------------------------------------------


class ConsoleApi:
    """The console's ``/api/...`` endpoints over the station's bus (module docstring).

    Construct it inside the running event loop (it subscribes at once); :meth:`aclose`
    ends its listeners (closing the bus does too).
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        token: str,
        *,
        clock: StationClock | None = None,
        control_timeout_s: float = 1.0,
    ) -> None:
        self.bus, self.keys, self._token = bus, keys, token
        self.clock = clock or StationClock()
        self.control_timeout_s = control_timeout_s
        self.memory = ConsoleMemory()
        self.refused = 0  # requests refused for their token
        events = bus.subscribe(keys.game_events(), m.GameEvent)
        states = bus.subscribe(f"{keys.root}/state/*", m.UserState | m.CompactState | m.FuzzyState)
        alive = bus.watch_alive(keys.health_all())
        self._closeables: list[Any] = [events, states, alive]
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._follow(events, self.memory.on_event), name="console events"),
            loop.create_task(self._follow(states, self.memory.on_state), name="console states"),
            loop.create_task(self._follow_alive(alive), name="console health"),
        ]

    @staticmethod
    async def _follow(sub: Any, on: Any) -> None:
        async for msg in sub:
            on(msg)

    async def _follow_alive(self, watch: Any) -> None:
        async for key, alive in watch:
            self.memory.on_alive(key, alive)

    async def aclose(self) -> None:
        for thing in self._closeables:
            with contextlib.suppress(Exception):
                thing.close()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def _control(self, sets: dict[str, str] | None = None) -> list[Any]:
        try:
            return await self.bus.query(
                self.keys.control(BRIDGE),
                m.ControlReply,
                payload=m.ControlRequest(set=sets or {}),
                timeout=self.control_timeout_s,
            )
        except TimeoutError:
            return []

    async def handle(self, path: str, query: dict[str, str]) -> tuple[int, str, bytes]:
        """``(status, content type, body)`` for one ``/api/...`` GET."""
        if not check_token(query.get("token"), self._token):
            self.refused += 1
            if self.refused <= 20:
                log.warning("console: refused %s (wrong or missing token)", path[:80])
            return _reply(403, {"error": "a wrong or missing token"})
        if path == "/api/state":
            bridge = bridge_json(await self._control())
            body = self.memory.state_json(self.clock.time_ns(), bridge, self.clock.scale)
            return _reply(200, body)
        if path == "/api/control":
            name, value = query.get("name"), query.get("value")
            why = check_control(name, value)
            if why:
                return _reply(400, {"error": why})
            assert name is not None and value is not None
            replies = await self._control({name: value})
            reply = next((r.message for r in replies if r.message is not None), None)
            if reply is None:
                return _reply(504, bridge_json(replies))
            if not reply.ok:
                return _reply(400, {"error": _text(reply.error), "bridge": bridge_json(replies)})
            log.info("console: %s = %s", name, value)
            return _reply(200, {"ok": True, "bridge": bridge_json(replies)})
        return _reply(404, {"error": "no such console endpoint"})
