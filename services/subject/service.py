"""The virtual subject as a service: publishes ``sim/subject`` for simulated devices.

It follows the game: ``DifficultyApplied`` sets the difficulty and ``PeriodStart``
says whether it is a rest. Until the first game event arrives it follows a
scripted protocol (rest baseline, then a staircase of levels), so the station
shows a realistic person from the first second even without a game.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Annotated, Literal

import msgspec

from common import messages as m
from common.service import Input, Output, Service
from common.sim import SubjectParams, SubjectPublisher, VirtualSubject
from services.subject.protocol import protocol_step

log = logging.getLogger("mimics.subject")


class SubjectSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.subject]``: who the subject is and what it does without a game."""

    population: Literal["healthy", "subacute_stroke", "chronic_stroke"] = "healthy"
    seed: int = 0
    rate_hz: Annotated[float, msgspec.Meta(gt=0, le=1000)] = 10.0
    levels: tuple[int, int] = (1, 10)
    rest_s: Annotated[float, msgspec.Meta(ge=0)] = 30.0
    period_s: Annotated[float, msgspec.Meta(gt=0)] = 30.0
    schedule: Annotated[tuple[int, ...], msgspec.Meta(min_length=1)] = (2, 4, 6, 8, 10, 5)

    def __post_init__(self) -> None:
        # msgspec turns these into ConfigErrors naming the field: exit 2, one line
        lo, hi = self.levels
        if not lo < hi:
            raise ValueError(f"levels must be (lowest, highest), got {self.levels}")
        outside = [x for x in self.schedule if not lo <= x <= hi]
        if outside:
            raise ValueError(f"schedule levels {outside} are outside levels {self.levels}")


class SubjectService(Service):
    """The virtual subject (simulation only): follows the game, publishes its latent state."""

    name = "subject"
    Settings = SubjectSettings

    events = Input("game/events", m.GameEvent, delivery="fifo")
    subject = Output("sim/subject", m.SubjectLatent)

    async def start(self) -> None:
        s: SubjectSettings = self.settings
        params = SubjectParams.sample(s.population, seed=s.seed)
        self.model = VirtualSubject(params, levels=s.levels)
        self.model.set_difficulty(s.schedule[0])
        self.model.set_resting(True)
        self.driver = SubjectPublisher(None, self.model, rate_hz=s.rate_hz)
        self.following_game = False
        self.period = 0

    async def on_events(self, event: m.GameEvent) -> None:
        if not self.following_game:
            self.following_game = True
            log.info("%s: following the game's events from now on", self.instance)
        if isinstance(event, m.DifficultyApplied):
            self.model.set_difficulty(self._clip(event.level))
        elif isinstance(event, m.PeriodStart):
            self.period = event.period
            self.model.set_resting(event.kind == "rest")
            self.model.set_difficulty(self._clip(event.difficulty))

    def _clip(self, level: int) -> int:
        lo, hi = self.model.levels
        return min(max(level, lo), hi)

    async def run(self) -> None:
        s: SubjectSettings = self.settings
        start = time.monotonic()
        period_ns = int(1e9 / s.rate_hz)
        next_ns = time.monotonic_ns()
        while True:
            if not self.following_game:
                step = protocol_step(
                    time.monotonic() - start,
                    rest_s=s.rest_s,
                    period_s=s.period_s,
                    schedule=s.schedule,
                )
                self.period = step.period
                self.model.set_resting(step.resting)
                self.model.set_difficulty(self._clip(step.level))
            msg = self.driver.tick(time.monotonic_ns())
            if msg is not None:
                self.subject.put(msg)
            # sleep to the next slot of a fixed grid, so publication does not drift
            next_ns += period_ns
            await asyncio.sleep(max(0.0, (next_ns - time.monotonic_ns()) / 1e9))

    def control_get(self) -> dict[str, str]:
        return {
            "population": self.settings.population,
            "difficulty": f"{self.model.difficulty:g}",
            "resting": str(self.model.resting).lower(),
            "following_game": str(self.following_game).lower(),
            "period": str(self.period),
        }

    def control_set(self, name: str, value: str) -> None:
        if name != "difficulty":
            super().control_set(name, value)
        try:
            level = int(value)
        except ValueError:
            raise ValueError(f"difficulty must be an integer level, not {value!r}") from None
        self.following_game = True  # a manual level overrides the scripted protocol
        self.model.set_difficulty(self._clip(level))
