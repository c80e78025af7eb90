"""The experiment protocol as a pure state machine driven by time (no zenoh, no asyncio).

A session is a rest baseline (period 0, ``rest_s`` long, skipped when 0), then
``n_periods`` task periods of ``period_s``. At the end of each task period the
subject is asked "harder or easier?"; the next period starts when the answer
arrives or ``answer_timeout_s`` after the question, whichever comes first. After
the last task period's answer (or its timeout) the session ends.

The shell calls :meth:`ExperimentSession.step` with its clock and turns the
returned actions into frames and bus events; it passes answers to
:meth:`~ExperimentSession.on_answer` and applied difficulty decisions to
:meth:`~ExperimentSession.set_level`. The session never changes the level on its
own: the arbiter (``arbitration.py``) owns that, so one set of safety rules
applies whoever the controller is.

The protocol's own controller (``protocol`` mode, as in the data-collection
protocol of ``services/offline/simulate_dataset.py``): after an answer, the
proposed next level (:attr:`~ExperimentSession.proposed_level_`) is 1 or 2 levels
(equally likely) in the answered direction, clipped to the game's levels. There is
no "stay": a "same" answer picks the direction at random (50/50) so that the
protocol keeps exploring, as the dataset protocol does. The proposal is made on
every accepted answer whatever the active controller; the shell offers it to the
arbiter as source ``protocol`` and the arbiter ignores it unless ``protocol`` is
active, so the shell does not branch on the mode. A timed-out question leaves the
answer missing (``None`` in :attr:`~ExperimentSession.answers_`) and makes no
proposal: the arbiter's deadline then holds the difficulty.

The answers the question offers are a setting (``answer_options``): all three, or
only "harder" and "easier" as in the data-collection protocol. An answer outside
them is refused (:class:`AnswerRefused`) whatever the phase, because it is the
game that is wrong, not the timing; the question stays open for a valid answer.

The random draws for period ``k`` come from a generator seeded with
``(seed, k)``, so they depend on neither the timing nor earlier draws, and a
session restored from :meth:`~ExperimentSession.snapshot` continues exactly as the
original would have.

An operator may **pause** the session (:meth:`~ExperimentSession.pause`): the period that
runs plays to its end and its question is asked as usual, but the next period does not
start until :meth:`~ExperimentSession.resume`, and then for its full length (a rest ends
into the same wait). The hold is part of the snapshot.

Times are seconds on the shell's clock (one clock for the whole session, e.g. the
station's monotonic clock of :mod:`common.clock`: a game that reconnects does not
reset it). When
``step`` is called late, the transitions it missed are all returned at once,
stamped with the times they were due, so the timeline does not depend on how
often ``step`` runs.
"""

from __future__ import annotations

import math
import secrets
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from common.ball_game import GAME_LEVELS
from common.game_protocol import ANSWER_OPTIONS, check_answer_options

__all__ = [
    "ANSWERS",
    "Action",
    "AnswerRefused",
    "AskAction",
    "EndPeriodAction",
    "EndSessionAction",
    "ExperimentSession",
    "Phase",
    "SessionSettings",
    "StartPeriodAction",
]

ANSWERS: tuple[str, ...] = ("harder", "easier", "same")


class AnswerRefused(ValueError):
    """An answer the session's question does not offer (the shell answers ``invalid``)."""


#: ``idle`` before the first step, ``rest``/``task`` during a period, ``asking`` while
#: waiting for the preference answer, ``between`` once answered and the next period
#: is due, ``done`` after the session ended.
Phase = Literal["idle", "rest", "task", "asking", "between", "done"]

_SNAPSHOT_VERSION = 1


def _check_number(name: str, value: object, *, positive: bool) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be {'positive' if positive else '>= 0'}, got {value!r}")


def _check_int(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer, got {value!r}")


def check_levels(levels: object) -> tuple[int, int]:
    """``levels`` as ``(lo, hi)`` integers with ``0 <= lo <= hi``, or a ValueError."""
    if not isinstance(levels, tuple | list) or len(levels) != 2:
        raise ValueError(f"levels must be a pair (lo, hi), got {levels!r}")
    lo, hi = levels
    _check_int("levels[0]", lo)
    _check_int("levels[1]", hi)
    if not 0 <= lo <= hi:
        raise ValueError(f"levels must satisfy 0 <= lo <= hi, got {levels!r}")
    return int(lo), int(hi)


@dataclass(frozen=True, slots=True)
class SessionSettings:
    """The protocol's timing and levels.

    ``levels`` are the game's (from its Hello). ``seed=None`` draws one at random
    when the session is made (kept in ``seed_`` and in snapshots). ``answer_options``
    are the answers the question offers: "harder" and "easier", and "same" unless
    left out.
    """

    rest_s: float = 120.0
    n_periods: int = 6
    period_s: float = 120.0
    answer_timeout_s: float = 15.0
    levels: tuple[int, int] = GAME_LEVELS
    start_level: int = 4
    seed: int | None = None
    answer_options: tuple[str, ...] = ANSWER_OPTIONS

    def __post_init__(self) -> None:
        _check_number("rest_s", self.rest_s, positive=False)
        _check_number("period_s", self.period_s, positive=True)
        _check_number("answer_timeout_s", self.answer_timeout_s, positive=True)
        _check_int("n_periods", self.n_periods)
        if self.n_periods < 1:
            raise ValueError(f"n_periods must be >= 1, got {self.n_periods}")
        lo, hi = check_levels(self.levels)
        object.__setattr__(self, "levels", (lo, hi))
        _check_int("start_level", self.start_level)
        if not lo <= self.start_level <= hi:
            raise ValueError(f"start_level must be in [{lo}, {hi}], got {self.start_level}")
        if self.seed is not None:
            _check_int("seed", self.seed)
            if self.seed < 0:
                raise ValueError(f"seed must be >= 0, got {self.seed}")
        options = check_answer_options(self.answer_options, "answer_options")
        object.__setattr__(self, "answer_options", options)


# -- actions: what the shell must do (frames to the game, events on the bus) ----------


@dataclass(frozen=True, slots=True)
class StartPeriodAction:
    period: int
    kind: Literal["rest", "task"]
    duration_s: float
    level: int
    t_s: float = 0.0  # when it was due (shell clock)


@dataclass(frozen=True, slots=True)
class EndPeriodAction:
    period: int
    kind: Literal["rest", "task"]
    level: int
    t_s: float = 0.0


@dataclass(frozen=True, slots=True)
class AskAction:
    period: int
    t_s: float = 0.0
    options: tuple[str, ...] | None = None  # None: all three (ExperimentSession.ask_options)


@dataclass(frozen=True, slots=True)
class EndSessionAction:
    reason: str
    t_s: float = 0.0


Action = StartPeriodAction | EndPeriodAction | AskAction | EndSessionAction


class ExperimentSession:
    """The protocol's state; see the module docstring.

    Attributes (read-only for the shell): ``phase_``, ``period_`` (the current or
    last period, -1 before the start), ``level_`` (the level in force),
    ``proposed_level_`` (the protocol controller's next level after the last
    accepted answer, ``None`` before or when the answer timed out), ``answers_``
    (one per task period so far, ``None`` when missing), ``seed_``, ``hold_`` (paused: the
    next period waits for :meth:`resume`).
    """

    def __init__(self, settings: SessionSettings) -> None:
        self.settings = settings
        self.seed_: int = settings.seed if settings.seed is not None else secrets.randbits(63)
        self.phase_: Phase = "idle"
        self.period_: int = -1
        self.level_: int = settings.start_level
        self.proposed_level_: int | None = None
        self.answers_: list[str | None] = []
        self.hold_: bool = False
        # when the current phase began (period start, question, or answer)
        self._t_mark: float = 0.0

    # -- driving ---------------------------------------------------------------------

    def step(self, t_s: float) -> list[Action]:
        """Every transition due by ``t_s``; the first call starts the session."""
        _check_number("t_s", t_s, positive=False)
        s = self.settings
        actions: list[Action] = []
        if self.phase_ == "idle":
            if s.rest_s > 0:
                actions.append(self._start(0, "rest", t_s))
            else:
                actions.append(self._start(1, "task", t_s))
        while True:
            if self.phase_ == "rest" and t_s >= self._t_mark + s.rest_s:
                t_end = self._t_mark + s.rest_s
                actions.append(EndPeriodAction(0, "rest", self.level_, t_end))
                if self.hold_:  # paused: the first task period waits for resume
                    self.phase_, self._t_mark = "between", t_end
                else:
                    actions.append(self._start(1, "task", t_end))
            elif self.phase_ == "task" and t_s >= self._t_mark + s.period_s:
                t_end = self._t_mark + s.period_s
                actions.append(EndPeriodAction(self.period_, "task", self.level_, t_end))
                actions.append(AskAction(self.period_, t_end, self.ask_options))
                self.phase_ = "asking"
                self.proposed_level_ = None
                self._t_mark = t_end
            elif self.phase_ == "asking" and t_s >= self._t_mark + s.answer_timeout_s:
                # missing answer: recorded as None, no protocol move
                self.answers_.append(None)
                t_out = self._t_mark + s.answer_timeout_s
                if self.hold_:
                    self.phase_, self._t_mark = "between", t_out
                else:
                    actions.extend(self._next(t_out))
            elif self.phase_ == "between" and not self.hold_ and t_s >= self._t_mark:
                actions.extend(self._next(self._t_mark))
            else:
                return actions

    @property
    def ask_options(self) -> tuple[str, ...] | None:
        """The options to send with the question; None when all three are offered, so a
        game that predates ``AskPreference.options`` gets the frame it knows."""
        options = self.settings.answer_options
        return None if set(options) == set(ANSWER_OPTIONS) else options

    def on_answer(self, period: int, answer: str, t_s: float) -> bool:
        """Take the answer for ``period``; ``False`` (ignored) unless it is the one awaited.

        A late answer (after the timeout), a second answer, or one for another
        period is ignored rather than refused: the game may resend after a
        reconnect, and that must not break the session. An answer the question
        does not offer raises :class:`AnswerRefused` and changes nothing, so the
        question stays open.
        """
        if answer not in ANSWERS:
            raise ValueError(f"answer must be one of {ANSWERS}, got {answer!r}")
        offered = self.settings.answer_options
        if answer not in offered:
            raise AnswerRefused(
                f"answer {answer!r} is not offered: the options are {', '.join(offered)}"
            )
        _check_number("t_s", t_s, positive=False)
        if self.phase_ != "asking" or period != self.period_:
            return False
        if t_s > self._t_mark + self.settings.answer_timeout_s:
            return False
        self.answers_.append(answer)
        self.proposed_level_ = self._propose(period, answer)
        self.phase_ = "between"
        # the answer may be stamped before the shell's last step: never go back in time
        self._t_mark = max(t_s, self._t_mark)
        return True

    def set_level(self, level: int) -> None:
        """The level the arbiter applied; the next period starts at it."""
        _check_int("level", level)
        lo, hi = self.settings.levels
        if not lo <= level <= hi:
            raise ValueError(f"level must be in [{lo}, {hi}], got {level}")
        self.level_ = int(level)

    def wait(self, t_s: float) -> None:
        """Between periods: the next one starts no earlier than ``t_s``.

        The shell calls it while the ended period's decision is awaited, so that the next
        period starts at the level decided for it, for its full length.
        """
        _check_number("t_s", t_s, positive=False)
        if self.phase_ == "between":
            self._t_mark = max(self._t_mark, t_s)

    def pause(self) -> None:
        """Hold the session after the running period (and its question): the next one waits
        for :meth:`resume`. ``ValueError`` when no session runs (idle or done)."""
        if self.phase_ in ("idle", "done"):
            raise ValueError(f"no session is running (it is {self.phase_})")
        self.hold_ = True

    def resume(self, t_s: float) -> None:
        """End a hold: a period waiting for it starts at ``t_s`` (or when its decision is in),
        for its full length; harmless when not paused."""
        _check_number("t_s", t_s, positive=False)
        self.hold_ = False
        if self.phase_ == "between":
            self._t_mark = max(self._t_mark, t_s)

    def stop(self, reason: str, t_s: float) -> list[Action]:
        """End the session now (operator, game gone for good): close the period, end."""
        if self.phase_ == "done":
            return []
        actions: list[Action] = []
        if self.phase_ in ("rest", "task"):
            actions.append(EndPeriodAction(self.period_, self.phase_, self.level_, t_s))
        self.phase_ = "done"
        self._t_mark = t_s
        actions.append(EndSessionAction(reason, t_s))
        return actions

    def remaining_s(self, t_s: float) -> float:
        """Seconds left in the current period (0 outside one): for a game that reconnects."""
        if self.phase_ == "rest":
            return max(0.0, self._t_mark + self.settings.rest_s - t_s)
        if self.phase_ == "task":
            return max(0.0, self._t_mark + self.settings.period_s - t_s)
        return 0.0

    # -- resume ----------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """The whole state as a plain (JSON-able) dict, for :meth:`restore`."""
        settings = asdict(self.settings)
        settings["levels"] = list(self.settings.levels)
        settings["answer_options"] = list(self.settings.answer_options)
        return {
            "version": _SNAPSHOT_VERSION,
            "settings": settings,
            "seed": self.seed_,
            "phase": self.phase_,
            "period": self.period_,
            "level": self.level_,
            "proposed_level": self.proposed_level_,
            "answers": list(self.answers_),
            "t_mark": self._t_mark,
            "hold": self.hold_,
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Continue from ``snapshot``; it must come from a session with the same settings.

        The seed may differ only when this session's settings left it to chance.
        """
        try:
            if snapshot["version"] != _SNAPSHOT_VERSION:
                raise ValueError(f"snapshot version {snapshot['version']!r} is not supported")
            theirs = dict(snapshot["settings"])
            ours = asdict(self.settings)
            theirs["levels"] = tuple(theirs["levels"])
            # a snapshot from before the setting offered all three
            theirs["answer_options"] = tuple(theirs.get("answer_options", ANSWER_OPTIONS))
            theirs.pop("seed")
            our_seed = ours.pop("seed")
            if theirs != ours:
                raise ValueError(f"snapshot settings {theirs} differ from {ours}")
            seed = int(snapshot["seed"])
            if our_seed is not None and seed != our_seed:
                raise ValueError(f"snapshot seed {seed} differs from {our_seed}")
            phase = snapshot["phase"]
            if phase not in ("idle", "rest", "task", "asking", "between", "done"):
                raise ValueError(f"unknown phase {phase!r}")
            answers = list(snapshot["answers"])
            if any(a is not None and a not in self.settings.answer_options for a in answers):
                raise ValueError(f"invalid answers {answers!r}")
            period, level = int(snapshot["period"]), int(snapshot["level"])
            proposed = snapshot["proposed_level"]
            t_mark = float(snapshot["t_mark"])
            hold = bool(snapshot.get("hold", False))  # a snapshot from before pausing
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a session snapshot: {exc!r}") from None
        lo, hi = self.settings.levels
        if not lo <= level <= hi or (proposed is not None and not lo <= int(proposed) <= hi):
            raise ValueError(f"snapshot levels outside [{lo}, {hi}]")
        self.seed_ = seed
        self.phase_ = phase
        self.period_ = period
        self.level_ = level
        self.proposed_level_ = None if proposed is None else int(proposed)
        self.answers_ = answers
        self._t_mark = t_mark
        self.hold_ = hold

    # -- internals -------------------------------------------------------------------

    def _start(self, period: int, kind: Literal["rest", "task"], t: float) -> StartPeriodAction:
        s = self.settings
        self.phase_ = kind
        self.period_ = period
        self._t_mark = t
        duration = s.rest_s if kind == "rest" else s.period_s
        return StartPeriodAction(period, kind, float(duration), self.level_, t)

    def _next(self, t: float) -> list[Action]:
        if self.period_ >= self.settings.n_periods:
            self.phase_ = "done"
            self._t_mark = t
            return [EndSessionAction("completed", t)]
        return [self._start(self.period_ + 1, "task", t)]

    def _propose(self, period: int, answer: str) -> int:
        rng = np.random.default_rng((self.seed_, period))
        if answer == "same":
            direction = 1 if rng.random() < 0.5 else -1
        else:
            direction = 1 if answer == "harder" else -1
        move = int(rng.integers(1, 3)) * direction
        lo, hi = self.settings.levels
        return min(hi, max(lo, self.level_ + move))
