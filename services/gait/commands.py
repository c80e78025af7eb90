"""Who may set the gait robot's setpoints, and with what outcome: a pure core.

:class:`CommandGate` takes a :class:`~common.messages.GaitCommand`'s source and setpoints
(NaN: unchanged), screens the source by the station's one rule
(:func:`common.sources.screen`: ``protocol`` from the bus forged, a non-active source
ignored) and hands what passes to the Lokomat core's safety
(:meth:`services.gait.lokomat.SimulatedLokomat.command`: a value beyond a limit refused,
nothing applied; a step beyond the step limit clipped and named). :meth:`CommandGate.manual`
is the operator's set through ``control/gait``: no source to screen, the same safety.
:meth:`CommandGate.level` is the ``level`` controller's: the bridge's difficulty level
(a :class:`~common.gait_levels.GaitLevel`) reached in steps each within the step limits —
the bridge's arbitration already bounds how far a level moves per decision
(``max_step``), so a level is one decision however many robot steps it takes.
Counts of every outcome are kept for ``control/gait``. Pure: no zenoh, no asyncio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from common.gait_levels import GaitLevel
from common.sources import ACTIVE_SOURCES, SOURCES, check_source, screen
from services.gait.lokomat import Command, SimulatedLokomat

__all__ = ["GAIT_CONTROLLERS", "CommandGate", "GaitController", "Outcome"]

#: who is in charge of the robot: a source on ``command/gait`` (common/sources.py), no one
#: (``fixed``) or ``level``: the bridge's difficulty level, read from ``game/events``
GaitController = Literal["protocol", "ada", "rl", "manual", "fixed", "level"]
GAIT_CONTROLLERS: tuple[str, ...] = (*ACTIVE_SOURCES, "level")

Result = Literal["applied", "limited", "refused", "forged", "ignored", "unchanged"]


@dataclass(frozen=True, slots=True)
class Outcome:
    """What became of a command: ``result``, the setpoints now in force, why (refusals)."""

    result: Result
    command: Command
    error: str = ""


def _given(x: float) -> float | None:
    return None if isinstance(x, float) and math.isnan(x) else x


class CommandGate:
    """See the module docstring. ``active_`` is the source in charge (or ``fixed``)."""

    def __init__(self, lokomat: SimulatedLokomat, active: str = "protocol") -> None:
        check_source(active, GAIT_CONTROLLERS, "active")
        self.lokomat = lokomat
        self.active_ = active
        self.counts_: dict[str, int] = dict.fromkeys(
            ("applied", "limited", "refused", "forged", "ignored", "unchanged"), 0
        )
        self.ignored_: dict[str, int] = dict.fromkeys(SOURCES, 0)
        self.last_: Outcome | None = None

    def set_active(self, source: str) -> None:
        check_source(source, GAIT_CONTROLLERS, "active")
        self.active_ = source

    def offer(self, source: str, speed_kmh: float, guidance: float, bws: float) -> Outcome:
        """A command from the bus by ``source``."""
        check_source(source, SOURCES, "source")
        verdict = screen(source, self.active_)
        if verdict != "apply":
            if verdict == "ignored":
                self.ignored_[source] += 1
            return self._count(Outcome(verdict, self.lokomat.setpoint))
        return self._apply(speed_kmh, guidance, bws)

    def protocol(self, speed_kmh: float) -> Outcome:
        """The session's own move (the shell's, from the player's answer; never from the
        bus): applied only while ``protocol`` is active."""
        if self.active_ != "protocol":
            return self._count(Outcome("ignored", self.lokomat.setpoint))
        return self._apply(speed_kmh, math.nan, math.nan)

    def level(self, spec: GaitLevel) -> Outcome:
        """The ``level`` controller's move to ``spec`` (read from the bridge's events, never
        a command on the bus): applied only while ``level`` is active; in steps within the
        step limits (so also under ``step_policy = "refuse"``), each through the safety."""
        if self.active_ != "level":
            return self._count(Outcome("ignored", self.lokomat.setpoint))
        return self._reach(speed_kmh=spec.speed_kmh, guidance=spec.guidance, bws=spec.bws)

    def resume(self, speed_kmh: float) -> Outcome:
        """Walk again at ``speed_kmh`` after a rest stood the belt (the service's own move for
        any controller but ``level``, which sets its own), in allowed steps like :meth:`level`."""
        return self._reach(speed_kmh=speed_kmh)

    def _reach(self, **target: float) -> Outcome:
        try:
            return self._count(Outcome("applied", self.lokomat.reach(**target)))
        except ValueError as exc:  # a setting beyond the robot's limits: nothing more
            return self._count(Outcome("refused", self.lokomat.setpoint, str(exc)))

    def manual(
        self, *, speed_kmh: float = math.nan, guidance: float = math.nan, bws: float = math.nan
    ) -> Outcome:
        """The operator's set (``control/gait``): the same safety, whoever is active."""
        return self._apply(speed_kmh, guidance, bws)

    def _apply(self, speed_kmh: float, guidance: float, bws: float) -> Outcome:
        asked = {"speed_kmh": _given(speed_kmh), "guidance": _given(guidance), "bws": _given(bws)}
        if all(v is None for v in asked.values()):
            return self._count(Outcome("unchanged", self.lokomat.setpoint))
        try:
            cmd = self.lokomat.command(**asked)
        except ValueError as exc:
            return self._count(Outcome("refused", self.lokomat.setpoint, str(exc)))
        return self._count(Outcome("limited" if cmd.limited else "applied", cmd))

    def _count(self, out: Outcome) -> Outcome:
        self.counts_[out.result] += 1
        self.last_ = out
        return out
