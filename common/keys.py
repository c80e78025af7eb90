"""Every key expression, built in one place (DESIGN §3).

Keys are ``<prefix>/<station>/<relative>``. The relative part must match one of
:data:`KEY_TABLE`'s patterns, and each pattern carries exactly one message type,
so a typo raises here instead of becoming a silent new stream.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from common import messages as m

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True, slots=True)
class KeyPattern:
    """One row of the key table: ``raw/{device}`` → :class:`SampleChunk`."""

    pattern: str
    message: Any  # a Message class or a union; None for liveliness tokens
    delivery: str  # "stream" (DROP, newest wins) | "event" (BLOCK) | "query" | "token"
    doc: str

    @property
    def regex(self) -> re.Pattern[str]:
        return re.compile(
            "^"
            + re.sub(r"\\\{\w+\\\}", r"[A-Za-z0-9][A-Za-z0-9_.-]*", re.escape(self.pattern))
            + "$"
        )


KEY_TABLE: tuple[KeyPattern, ...] = (
    KeyPattern("raw/{device}", m.SampleChunk, "stream", "chunks of ~10–50 ms; seq per publisher"),
    KeyPattern("info/{device}", m.StreamInfo, "query", "channel names, units, rate (queryable)"),
    KeyPattern("features/hr_model", m.FeatureVector, "event", "predicted HR, residual; period"),
    KeyPattern("features/{family}", m.FeatureVector, "event", "window: rest, period or sliding"),
    KeyPattern("haptics/trial", m.TrialParameters, "event", "per trial; -1: period aggregate"),
    KeyPattern("haptics/assistance", m.AssistanceState, "stream", "stiffness, completion time"),
    KeyPattern("state/compact", m.CompactState, "event", "the numbers the RL agent needs"),
    KeyPattern("state/fuzzy", m.FuzzyState, "event", "arousal, valence, effort (Mamdani)"),
    KeyPattern("state/{estimator}", m.UserState, "event", "lda, kalda, fusion, …"),
    KeyPattern("command/difficulty", m.DifficultyCommand, "event", "carries its source"),
    KeyPattern("command/assistance", m.AssistanceCommand, "event", "assistance modes on/off"),
    KeyPattern("command/gait", m.GaitCommand, "event", "speed, guidance, BWS; its source"),
    KeyPattern("game/events", m.GameEvent, "event", "spawn, catch, place, miss, periods, …"),
    KeyPattern("sim/subject", m.SubjectLatent, "stream", "the virtual subject (simulation only)"),
    KeyPattern("control/{service}", m.ControlRequest, "query", "get/set runtime settings"),
    KeyPattern("stats/{service}", m.ServiceStats, "query", "per-key figures for mimics status"),
    KeyPattern("health/{service}", None, "token", "liveliness token while alive"),
)


def template_expr(template: str) -> str:
    """A key template as a key expression: each ``{name}`` becomes ``*`` (``raw/{device}``
    → ``raw/*``); a template that is one placeholder (the recorder's ``{keys}``) is ``**``."""
    if re.fullmatch(r"\{\w+\}", template):
        return "**"
    return re.sub(r"\{\w+\}", "*", template)


def lookup(relative: str) -> KeyPattern:
    """The table row a relative key belongs to; ``ValueError`` if none."""
    for row in KEY_TABLE:  # state/compact and state/fuzzy precede state/{estimator}
        if row.regex.match(relative):
            return row
    known = ", ".join(r.pattern for r in KEY_TABLE)
    raise ValueError(f"unknown key {relative!r}; known keys: {known}")


def check_name(name: str, what: str = "name") -> str:
    if not _NAME.match(name):
        raise ValueError(
            f"{what} {name!r} must be letters, digits, '_', '-' or '.', not starting with a symbol"
        )
    return name


@dataclass(frozen=True, slots=True)
class Keys:
    """The key space of one station: ``Keys("mimics", "s1").raw("physio")``."""

    prefix: str = "mimics"
    station: str = "s1"

    def __post_init__(self) -> None:
        for part in self.prefix.split("/"):
            check_name(part, "prefix part")
        check_name(self.station, "station")

    @property
    def root(self) -> str:
        return f"{self.prefix}/{self.station}"

    def key(self, relative: str) -> str:
        """Full key of a relative key, checked against the key table."""
        lookup(relative)
        return f"{self.root}/{relative}"

    def all(self) -> str:
        """Everything of this station: ``<prefix>/<station>/**``."""
        return f"{self.root}/**"

    def everything(self) -> str:
        """Everything of every station: ``<prefix>/**``."""
        return f"{self.prefix}/**"

    def relative(self, key: str) -> str:
        """The relative part of a full key of this station."""
        head = self.root + "/"
        if not key.startswith(head):
            raise ValueError(f"{key!r} is not under {head!r}")
        return key[len(head) :]

    def raw(self, device: str) -> str:
        return f"{self.root}/raw/{check_name(device, 'device')}"

    def info(self, device: str) -> str:
        return f"{self.root}/info/{check_name(device, 'device')}"

    def features(self, family: str) -> str:
        return f"{self.root}/features/{check_name(family, 'family')}"

    def haptics_trial(self) -> str:
        return f"{self.root}/haptics/trial"

    def haptics_assistance(self) -> str:
        return f"{self.root}/haptics/assistance"

    def state(self, estimator: str) -> str:
        return f"{self.root}/state/{check_name(estimator, 'estimator')}"

    def state_compact(self) -> str:
        return f"{self.root}/state/compact"

    def state_fuzzy(self) -> str:
        return f"{self.root}/state/fuzzy"

    def command_difficulty(self) -> str:
        return f"{self.root}/command/difficulty"

    def command_assistance(self) -> str:
        return f"{self.root}/command/assistance"

    def command_gait(self) -> str:
        return f"{self.root}/command/gait"

    def game_events(self) -> str:
        return f"{self.root}/game/events"

    def sim_subject(self) -> str:
        return f"{self.root}/sim/subject"

    def control(self, service: str) -> str:
        return f"{self.root}/control/{check_name(service, 'service')}"

    def stats(self, service: str) -> str:
        return f"{self.root}/stats/{check_name(service, 'service')}"

    def health(self, service: str) -> str:
        return f"{self.root}/health/{check_name(service, 'service')}"

    def health_all(self, *, every_station: bool = False) -> str:
        """Key expression of every health token of this station (or of every station)."""
        return f"{self.prefix}/*/health/*" if every_station else f"{self.root}/health/*"


def message_type_for(key: str) -> Any:
    """The message type of a full key ``<prefix…>/<station>/<relative>``, or None.

    The prefix may have several parts, so every split is tried from the shortest
    relative part upwards.
    """
    parts = key.split("/")
    for i in range(len(parts) - 1, 0, -1):
        relative = "/".join(parts[i:])
        try:
            return lookup(relative).message
        except ValueError:
            continue
    return None
