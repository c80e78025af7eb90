"""Controller arbitration and difficulty safety, in one place (pure: no zenoh, no asyncio).

Several controllers may publish :class:`~common.messages.DifficultyCommand`
(``protocol``, ``ada``, ``rl``, ``manual``); only the *active* one is applied, and
whatever it asks goes through the same rules:

* the level is clipped to the game's ``levels`` and to ``±max_step`` levels from
  the level in force (counted in ``clipped_``), so no controller, however wrong,
  can jump the subject across the range;
* a decision belongs to a period: :meth:`Arbiter.period_ended` opens that period's
  window, and the first command for it from the active source within
  ``deadline_s`` is applied. Later commands for the same period are ignored and
  counted (``rejected_["duplicate"]``): a controller that changes its mind, or a
  resent command, must not move the level twice in one break. A command that comes
  after the deadline is ``rejected_["late"]``; one for a period whose window is not
  open (not ended yet, or an earlier one) is ``rejected_["no_window"]``;
* when the deadline passes without a command, :meth:`Arbiter.tick` returns a
  *held* decision (same level, ``held=True``) so the record says the controller
  was silent rather than leaving a gap; the held decision is the period's decision;
* commands from a non-active source are ignored and counted per source
  (``ignored_``): running several controllers side by side is normal.

Modes: ``fixed`` applies no command and decides ``fixed_level`` at every period
end (when switched to at run time it gets there by at most ``max_step`` per
period, the same safety rule); ``manual`` takes commands from source ``manual``
like any controller, and also takes ``period=-1`` commands at any time (the
operator's override, still clipped), which do not count as a period's decision.

The shell emits :class:`~common.messages.DifficultyApplied` for every returned
:class:`Decision` and tells the session (``session.set_level``). In ``protocol``
mode, ``deadline_s`` should exceed the session's ``answer_timeout_s``, or the
difficulty can be held before the subject has answered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.ball_game import GAME_LEVELS
from common.sources import ACTIVE_SOURCES, SOURCES, ActiveSource
from common.sources import check_source as _check_source
from services.scenario_bridge.session import check_levels

__all__ = ["SOURCES", "ActiveSource", "Arbiter", "ArbitrationSettings", "Decision"]


@dataclass(frozen=True, slots=True)
class ArbitrationSettings:
    """Which controller is active and the safety limits.

    ``start_level`` is the level in force before the first decision (the session's
    start level); in ``fixed`` mode the arbiter starts at ``fixed_level`` instead.
    """

    active: ActiveSource = "protocol"
    levels: tuple[int, int] = GAME_LEVELS
    max_step: int = 2
    deadline_s: float = 20.0
    fixed_level: int = 4
    start_level: int = 4

    def __post_init__(self) -> None:
        _check_source(self.active, ACTIVE_SOURCES, "active")
        lo, hi = check_levels(self.levels)
        object.__setattr__(self, "levels", (lo, hi))
        if isinstance(self.max_step, bool) or not isinstance(self.max_step, int):
            raise ValueError(f"max_step must be an integer, got {self.max_step!r}")
        if self.max_step < 1:
            raise ValueError(f"max_step must be >= 1, got {self.max_step}")
        d = self.deadline_s
        if isinstance(d, bool) or not isinstance(d, int | float) or not math.isfinite(d) or d <= 0:
            raise ValueError(f"deadline_s must be a positive number, got {d!r}")
        for name in ("fixed_level", "start_level"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True, slots=True)
class Decision:
    """A level to apply (``DifficultyApplied``); ``held`` when the controller was silent."""

    level: int
    previous: int
    source: str
    reason: str
    held: bool = False
    period: int = -1


class Arbiter:
    """See the module docstring. ``level_`` is the level in force, ``active_`` the source."""

    def __init__(self, settings: ArbitrationSettings) -> None:
        self.settings = settings
        self.active_: str = settings.active
        fixed = settings.active == "fixed"
        self.level_: int = settings.fixed_level if fixed else settings.start_level
        self.ignored_: dict[str, int] = dict.fromkeys(SOURCES, 0)
        self.rejected_: dict[str, int] = {"duplicate": 0, "late": 0, "no_window": 0}
        self.clipped_: int = 0
        self._window: int | None = None  # the period whose decision is awaited or made
        self._deadline: float = math.inf
        self._decided: bool = True

    @property
    def awaiting(self) -> bool:
        """A period's decision window is open and not yet decided."""
        return self._window is not None and not self._decided

    def set_active(self, source: str) -> Decision | None:
        """Switch controller at run time; an open window passes to the new one.

        Switching to ``fixed`` while a decision is awaited decides it at once.
        """
        _check_source(source, ACTIVE_SOURCES, "source")
        self.active_ = source
        if source == "fixed" and self._window is not None and not self._decided:
            return self._fixed(self._window)
        return None

    def period_ended(self, period: int, t_s: float) -> Decision | None:
        """Open ``period``'s decision window (until ``t_s + deadline_s``).

        Returns the decision at once in ``fixed`` mode, ``None`` otherwise. A window
        still undecided is closed without a decision (the caller should have ticked).
        """
        if isinstance(period, bool) or not isinstance(period, int) or period < 0:
            raise ValueError(f"period must be an integer >= 0, got {period!r}")
        self._window = period
        self._deadline = t_s + self.settings.deadline_s
        self._decided = False
        if self.active_ == "fixed":
            return self._fixed(period)
        return None

    def offer(
        self, command_source: str, level: int, period: int, t_s: float, reason: str = ""
    ) -> Decision | None:
        """A controller's command; the decision to apply, or ``None`` when it is not applied."""
        _check_source(command_source, SOURCES, "command_source")
        if isinstance(level, bool) or not isinstance(level, int):
            raise ValueError(f"level must be an integer, got {level!r}")
        if command_source != self.active_:
            self.ignored_[command_source] += 1
            return None
        if period < 0:
            if command_source != "manual":
                self.rejected_["no_window"] += 1
                return None
            return self._apply(command_source, level, -1, reason)
        if period != self._window:
            self.rejected_["no_window"] += 1
            return None
        if self._decided:
            self.rejected_["duplicate"] += 1
            return None
        if t_s > self._deadline:
            # tick() will hold this period; the command is too late to count
            self.rejected_["late"] += 1
            return None
        self._decided = True
        return self._apply(command_source, level, period, reason)

    def tick(self, t_s: float) -> Decision | None:
        """The held decision once the open window's deadline has passed, else ``None``."""
        if self._window is None or self._decided or t_s <= self._deadline:
            return None
        self._decided = True
        return Decision(
            level=self.level_,
            previous=self.level_,
            source=self.active_,
            reason=f"deadline: no command from {self.active_}",
            held=True,
            period=self._window,
        )

    def snapshot(self) -> dict[str, object]:
        """The arbiter's state as a plain (JSON-able) dict, for :meth:`restore`."""
        return {
            "active": self.active_,
            "level": self.level_,
            "window": self._window,
            "deadline": None if math.isinf(self._deadline) else self._deadline,
            "decided": self._decided,
            "ignored": dict(self.ignored_),
            "rejected": dict(self.rejected_),
            "clipped": self.clipped_,
        }

    def restore(self, snapshot: dict[str, object]) -> None:
        """Continue from ``snapshot`` (of an arbiter with the same settings)."""
        try:
            active = str(snapshot["active"])
            _check_source(active, ACTIVE_SOURCES, "active")
            level = int(snapshot["level"])  # type: ignore[call-overload]
            lo, hi = self.settings.levels
            if not lo <= level <= hi:
                raise ValueError(f"level {level} outside {lo}..{hi}")
            window = snapshot["window"]
            deadline = snapshot["deadline"]
            self._window = None if window is None else int(window)  # type: ignore[call-overload]
            self._deadline = math.inf if deadline is None else float(deadline)  # type: ignore[arg-type]
            self._decided = bool(snapshot["decided"])
            self.active_, self.level_ = active, level
            self.ignored_.update({str(k): int(v) for k, v in dict(snapshot["ignored"]).items()})  # type: ignore[call-overload]
            self.rejected_.update({str(k): int(v) for k, v in dict(snapshot["rejected"]).items()})  # type: ignore[call-overload]
            self.clipped_ = int(snapshot["clipped"])  # type: ignore[call-overload]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not an arbiter snapshot: {exc}") from None

    # -- internals -------------------------------------------------------------------

    def _clip(self, level: int) -> int:
        lo, hi = self.settings.levels
        step = self.settings.max_step
        return min(hi, max(lo, self.level_ - step, min(self.level_ + step, level)))

    def _apply(self, source: str, level: int, period: int, reason: str) -> Decision:
        clipped = self._clip(level)
        if clipped != level:
            self.clipped_ += 1
            note = f"clipped from {level}"
            reason = f"{reason} ({note})" if reason else note
        previous, self.level_ = self.level_, clipped
        return Decision(clipped, previous, source, reason, held=False, period=period)

    def _fixed(self, period: int) -> Decision:
        self._decided = True
        target = self.settings.fixed_level
        level = self._clip(target)
        previous, self.level_ = self.level_, level
        if level == previous:
            return Decision(level, previous, "fixed", f"fixed: level {target}", True, period)
        return Decision(level, previous, "fixed", f"fixed: towards level {target}", False, period)
