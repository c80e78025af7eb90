"""The protocol a scripted game plays without a bridge (pure).

The simulated game in ``mode = "scripted"`` has no bridge to tell it when periods
start and end: this script does, as the bridge's own protocol would (DESIGN §1): a
rest baseline of ``rest_s`` (skipped when 0), then task periods of ``period_s``
through the levels of ``schedule`` (looping). :meth:`Script.frames` gives the bridge
frames due by a game time, for :meth:`~services.sim_game.game.SimGame.on_frame`. A
level set by hand (:meth:`Script.set_level`) holds from then on instead of the
schedule. A station of an amplifier and a robot expressing a scripted player shows a
realistic person from the first second without any game.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from common.game_protocol import EndPeriod, SetDifficulty, StartPeriod

__all__ = ["Script", "Step", "protocol_step"]


@dataclass(frozen=True, slots=True)
class Step:
    period: int
    resting: bool
    level: int


def protocol_step(t_s: float, *, rest_s: float, period_s: float, schedule: tuple[int, ...]) -> Step:
    """The protocol's state ``t_s`` seconds after the start.

    Period 0 is the rest baseline (``rest_s`` long, skipped when 0); periods 1, 2, …
    are task periods of ``period_s`` at ``schedule[(k - 1) % len(schedule)]``.
    """
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s must be positive, got {period_s}")
    if not schedule:
        raise ValueError("schedule must hold at least one level")
    if t_s < rest_s:
        return Step(period=0, resting=True, level=schedule[0])
    k = int((t_s - rest_s) // period_s)
    return Step(period=k + 1, resting=False, level=schedule[k % len(schedule)])


class Script:
    """Bridge frames for a game that runs its own protocol (see the module docstring)."""

    def __init__(self, *, rest_s: float, period_s: float, schedule: tuple[int, ...]) -> None:
        protocol_step(0.0, rest_s=rest_s, period_s=period_s, schedule=schedule)  # checks
        self.rest_s = float(rest_s)
        self.period_s = float(period_s)
        self.schedule = tuple(int(x) for x in schedule)
        self.period = -1
        self.resting = True
        self.manual: int | None = None  # a level set by hand overrides the schedule

    def frames(self, t_s: float) -> list[Any]:
        """The frames due by game time ``t_s``: an ended period's end, the next start."""
        step = protocol_step(t_s, rest_s=self.rest_s, period_s=self.period_s,
                             schedule=self.schedule)  # fmt: skip
        if step.period == self.period:
            return []
        out: list[Any] = []
        if self.period >= 0:
            out.append(EndPeriod(period=self.period))
        level = self.manual if self.manual is not None else step.level
        kind = "rest" if step.resting else "task"
        duration = self.rest_s if step.resting else self.period_s
        out.append(SetDifficulty(level=level, source="protocol", reason="scripted"))
        out.append(StartPeriod(period=step.period, kind=kind, duration_s=duration, level=level))
        self.period, self.resting = step.period, step.resting
        return out

    def set_level(self, level: int) -> list[Any]:
        """Hold ``level`` from now on; the frame that applies it at once."""
        self.manual = int(level)
        return [SetDifficulty(level=self.manual, source="manual", reason="set by hand")]
