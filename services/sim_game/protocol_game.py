"""What every simulated game does with the bridge's frames (pure, no network).

:class:`ProtocolGame` holds a game's session state (level, period, task or rest, the
assistance modes, the end) and answers the bridge's frames of protocol v1 the one way the
ball game (:class:`~services.sim_game.game.SimGame`) and the gait game
(:class:`~services.sim_game.gait_game.GaitGame`) both do; what happens in a task period is
theirs, through four hooks: :meth:`_start_task`, :meth:`_stop_task`, :meth:`_queue_answer`
and :meth:`_level_changed`, and :meth:`step` (playing to a game time).
"""

from __future__ import annotations

import logging
import math
from typing import Any

from common.game_protocol import (
    AskPreference,
    EndPeriod,
    EndSession,
    Error,
    SetAssistance,
    SetDifficulty,
    StartPeriod,
    Welcome,
)

__all__ = ["ProtocolGame"]

log = logging.getLogger("mimics.sim_game")


class ProtocolGame:
    """A game's session state and the bridge's frames (see the module docstring).

    Subclasses set ``levels``, ``answer_delay_s`` and call :meth:`_init_session` in their
    ``__init__``; they implement :meth:`step` and the hooks.
    """

    levels: tuple[int, int]
    answer_delay_s: float

    def _init_session(self) -> None:
        self.t = 0.0  # game time the game has been played to
        self.level = self.levels[0]
        self.period = -1
        self.kind: str = "rest"
        self.in_task = False
        self.task_end_s = math.inf
        self.ended = False
        self.end_reason = ""
        self.assistance: dict[str, tuple[bool, dict[str, float]]] = {}

    def step(self, t_s: float) -> list[Any]:
        raise NotImplementedError

    def on_frame(self, frame: Any, t_s: float) -> list[Any]:
        """Take a bridge frame at game time ``t_s``; the frames due up to then."""
        out = self.step(t_s)
        if self.ended:
            return out
        t = self.t
        if isinstance(frame, Welcome):
            if frame.level:
                self._set_level(frame.level, "welcome")
        elif isinstance(frame, SetDifficulty):
            self._set_level(frame.level, frame.source or "bridge")
        elif isinstance(frame, StartPeriod):
            self.period = frame.period
            self.kind = frame.kind
            self._set_level(frame.level, "start_period")
            if frame.kind == "task":
                self.in_task = True
                self.task_end_s = t + frame.duration_s if frame.duration_s > 0 else math.inf
                self._start_task(t)
            else:
                self._stop_task()
        elif isinstance(frame, EndPeriod):
            if frame.period == self.period:
                self._stop_task()
            else:
                log.warning("end_period %d, but period %d runs", frame.period, self.period)
        elif isinstance(frame, AskPreference):
            self._queue_answer(t + self.answer_delay_s,
                               {"period": frame.period, "options": frame.options})  # fmt: skip
            out.extend(self.step(t_s))  # a zero delay answers now
        elif isinstance(frame, SetAssistance):
            self.assistance[frame.mode] = (frame.enabled, dict(frame.params))
        elif isinstance(frame, EndSession):
            self.ended = True
            self.end_reason = frame.reason
            self._stop_task()
            self._end()
        elif isinstance(frame, Error):
            log.warning("bridge error %s: %s", frame.code, frame.message)
        else:
            raise TypeError(f"not a bridge frame: {type(frame).__name__}")
        return out

    def _set_level(self, level: int, source: str) -> None:
        lo, hi = self.levels
        lv = min(max(int(level), lo), hi)
        if lv != level:
            log.warning("level %d from %s is outside %d..%d: playing %d", level, source, lo, hi, lv)
        self.level = lv
        self._level_changed(lv)

    # -- the hooks ----------------------------------------------------------------------

    def _start_task(self, t: float) -> None:
        """A task period started at game time ``t`` (``in_task`` and ``task_end_s`` set)."""

    def _stop_task(self) -> None:
        """The task period is over (a rest, its end, the session's end)."""
        self.in_task = False
        self.task_end_s = math.inf

    def _queue_answer(self, t: float, data: dict[str, Any]) -> None:
        """Answer the question ``data`` (period, options) at game time ``t``."""
        raise NotImplementedError

    def _level_changed(self, level: int) -> None:
        """The level in force is now ``level``."""

    def _end(self) -> None:
        """The session ended: drop what is pending."""
