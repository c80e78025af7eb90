"""The scripted difficulty protocol the subject follows when no game is running.

Pure: given the time since start, which period it is, whether it is a rest, and
which level applies. A rest baseline first, then task periods through the levels
of ``schedule`` (looping), as the game's own protocol would (DESIGN §1).
"""

from __future__ import annotations

from dataclasses import dataclass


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
    if period_s <= 0:
        raise ValueError(f"period_s must be positive, got {period_s}")
    if not schedule:
        raise ValueError("schedule must hold at least one level")
    if t_s < rest_s:
        return Step(period=0, resting=True, level=schedule[0])
    k = int((t_s - rest_s) // period_s)
    return Step(period=k + 1, resting=False, level=schedule[k % len(schedule)])
