"""The game protocol: JSON frames over WebSocket between the bridge and a game.

One msgspec Struct per frame; the schema is the documentation (``PROTOCOL.md`` is
generated around :func:`json_schema`). Every frame is a JSON object whose ``"type"``
names it; unknown fields are refused, so a typo is an error, not a silent default.
Times are the game's own clock in seconds (``t``); positions are metres in the
game's table frame.

Version :data:`PROTOCOL_VERSION`. A game opens with :class:`Hello`; the bridge
answers :class:`Welcome` (or :class:`Error` and closes, for another major version).
A malformed or unknown frame gets an :class:`Error` back and the connection stays
open.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

__all__ = [
    "BRIDGE_FRAMES",
    "GAME_FRAMES",
    "PROTOCOL_VERSION",
    "Answer",
    "AskPreference",
    "BallCaught",
    "BallMissed",
    "BallPlaced",
    "BallSpawned",
    "BridgeFrame",
    "EndPeriod",
    "EndSession",
    "Error",
    "GameFrame",
    "Hello",
    "ProtocolError",
    "SetAssistance",
    "SetDifficulty",
    "StartPeriod",
    "Welcome",
    "decode_bridge",
    "decode_game",
    "encode",
    "json_schema",
]

PROTOCOL_VERSION = 1

Seconds = Annotated[float, msgspec.Meta(ge=0)]
Level = Annotated[int, msgspec.Meta(ge=0, le=1000)]


class _Frame(msgspec.Struct, tag_field="type", forbid_unknown_fields=True, kw_only=True):
    pass


# -- game → bridge -------------------------------------------------------------------


class Hello(_Frame, tag="hello"):
    """First frame of a game: who it is, which protocol, which levels it has.

    ``session`` resumes an earlier session after a reconnect (the id from its
    :class:`Welcome`); empty for a new one. While a session runs, a ``hello``
    without its id is refused unless ``replace`` is true, which ends the running
    session and starts a new one.
    """

    game: str
    protocol: int
    levels: tuple[Level, Level]
    session: str = ""
    replace: bool = False


class BallSpawned(_Frame, tag="ball_spawned"):
    ball: int
    t: Seconds
    x: float
    speed: float
    level: Level


class BallCaught(_Frame, tag="ball_caught"):
    ball: int
    t: Seconds
    reaction_time_s: float | None = None  # s; null or absent: not measured


class BallPlaced(_Frame, tag="ball_placed"):
    ball: int
    t: Seconds
    success: bool
    error_m: float | None = None  # m from the basket centre; null or absent: not measured


class BallMissed(_Frame, tag="ball_missed"):
    ball: int
    t: Seconds


class Answer(_Frame, tag="answer"):
    """The subject's answer to :class:`AskPreference` for ``period``."""

    period: int
    answer: Literal["harder", "easier", "same"]


GameFrame = Hello | BallSpawned | BallCaught | BallPlaced | BallMissed | Answer
GAME_FRAMES: tuple[type, ...] = (Hello, BallSpawned, BallCaught, BallPlaced, BallMissed, Answer)


# -- bridge → game -------------------------------------------------------------------


class Welcome(_Frame, tag="welcome"):
    protocol: int
    session: str
    resumed: bool = False
    level: Level = 0  # the level to play now


class SetDifficulty(_Frame, tag="set_difficulty"):
    level: Level
    source: str = ""
    reason: str = ""


class StartPeriod(_Frame, tag="start_period"):
    period: int
    kind: Literal["rest", "task"]
    duration_s: Seconds
    level: Level


class EndPeriod(_Frame, tag="end_period"):
    period: int


class AskPreference(_Frame, tag="ask_preference"):
    """Ask the subject: should it be harder or easier? Answered by :class:`Answer`."""

    period: int


class SetAssistance(_Frame, tag="set_assistance"):
    mode: str
    enabled: bool
    params: dict[str, float] = {}


class EndSession(_Frame, tag="end_session"):
    reason: str = ""


class Error(_Frame, tag="error"):
    """A frame the bridge could not take; ``frame`` is (the start of) what it got."""

    code: Literal["malformed", "unknown_type", "invalid", "version", "state"]
    message: str
    frame: str = ""


BridgeFrame = (
    Welcome | SetDifficulty | StartPeriod | EndPeriod | AskPreference | SetAssistance
    | EndSession | Error
)  # fmt: skip
BRIDGE_FRAMES: tuple[type, ...] = (
    Welcome, SetDifficulty, StartPeriod, EndPeriod, AskPreference, SetAssistance,
    EndSession, Error,
)  # fmt: skip


class ProtocolError(ValueError):
    """A frame that cannot be decoded; ``code`` is the :class:`Error` code to answer."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


_game_decoder = msgspec.json.Decoder(GameFrame)
_bridge_decoder = msgspec.json.Decoder(BridgeFrame)
_encoder = msgspec.json.Encoder()


def encode(frame: _Frame) -> str:
    """A frame as JSON text (WebSocket text frames)."""
    return _encoder.encode(frame).decode()


def _decode(data: str | bytes, decoder: msgspec.json.Decoder[Any], side: str) -> Any:
    try:
        return decoder.decode(data)
    except msgspec.ValidationError as exc:
        text = str(exc)
        if "Invalid value" in text and "$.type" in text:
            raise ProtocolError("unknown_type", f"unknown {side} frame type: {text}") from None
        raise ProtocolError("invalid", text) from None
    except msgspec.DecodeError as exc:
        raise ProtocolError("malformed", f"not a JSON object: {exc}") from None


def decode_game(data: str | bytes) -> GameFrame:
    """A frame a game sent; :class:`ProtocolError` says why it is refused."""
    return _decode(data, _game_decoder, "game")  # type: ignore[no-any-return]


def decode_bridge(data: str | bytes) -> BridgeFrame:
    """A frame the bridge sent (for games written in Python, and the simulated game)."""
    return _decode(data, _bridge_decoder, "bridge")  # type: ignore[no-any-return]


def json_schema() -> dict[str, Any]:
    """JSON Schema of both directions (``game_to_bridge``, ``bridge_to_game``)."""
    (game, bridge), components = msgspec.json.schema_components(
        [GameFrame, BridgeFrame], ref_template="#/$defs/{name}"
    )
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"mimics game protocol, version {PROTOCOL_VERSION}",
        "$defs": components,
        "properties": {"game_to_bridge": game, "bridge_to_game": bridge},
    }
