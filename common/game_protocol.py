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

Two frames were added within version 1, both optional for a game: :class:`Pointer`
(game → bridge: the player's pointer as a device) and :class:`Assistance` (bridge →
game: what the haptic assistance pulls towards), which the bridge sends only on a
connection that has sent a ``pointer`` frame, so a game that never sends one never
sees it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

__all__ = [
    "ANSWER_OPTIONS",
    "BRIDGE_FRAMES",
    "GAME_FRAMES",
    "MAX_POINTER_SAMPLES",
    "PROTOCOL_VERSION",
    "Answer",
    "AskPreference",
    "Assistance",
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
    "Pointer",
    "ProtocolError",
    "SetAssistance",
    "SetDifficulty",
    "StartPeriod",
    "Welcome",
    "check_answer_options",
    "decode_bridge",
    "decode_game",
    "encode",
    "json_schema",
]

PROTOCOL_VERSION = 1

Seconds = Annotated[float, msgspec.Meta(ge=0)]
Level = Annotated[int, msgspec.Meta(ge=0, le=1000)]

Preference = Literal["harder", "same", "easier"]
#: Every answer the question may offer; a session offers all three unless its settings
#: leave out "same" (the data-collection protocol asked only "harder or easier?").
ANSWER_OPTIONS: tuple[Preference, Preference, Preference] = ("harder", "same", "easier")


def check_answer_options(options: object, name: str = "options") -> tuple[str, ...]:
    """``options`` as a tuple, or a ValueError naming ``name``.

    A question always offers "harder" and "easier" (without them the answer says
    nothing about the direction); "same" is the only one that may be left out.
    """
    if isinstance(options, str) or not isinstance(options, tuple | list):
        raise ValueError(f"{name} must be a list of answers, got {options!r}")
    unknown = [o for o in options if o not in ANSWER_OPTIONS]
    if unknown:
        raise ValueError(f"{name}: {unknown!r} not among {list(ANSWER_OPTIONS)}")
    if len(set(options)) != len(options):
        raise ValueError(f"{name} must not repeat an answer, got {list(options)!r}")
    if "harder" not in options or "easier" not in options:
        raise ValueError(f"{name} must contain 'harder' and 'easier', got {list(options)!r}")
    return tuple(options)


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


#: the most samples one pointer frame may carry: ~0.5 s of a 120 Hz display, ten times the
#: ~50 ms batch a game sends, so a page that was throttled for a moment still gets through
MAX_POINTER_SAMPLES = 64


class Pointer(_Frame, tag="pointer"):
    """The player's pointer, ``[t, x, y]`` per browser frame, batched (~every 50 ms).

    ``t`` is the game's clock in seconds (the clock of the other frames' ``t``), ``x``
    and ``y`` the pointer on the table in metres (``common.ball_game.TaskGeometry``: x
    lateral, y away from the patient). The bridge resamples the samples onto
    ``raw/pointer`` (``services/scenario_bridge/pointer.py``). A game need not send it.
    """

    samples: Annotated[
        list[tuple[float, float, float]], msgspec.Meta(max_length=MAX_POINTER_SAMPLES)
    ]


GameFrame = Hello | BallSpawned | BallCaught | BallPlaced | BallMissed | Answer | Pointer
GAME_FRAMES: tuple[type, ...] = (
    Hello, BallSpawned, BallCaught, BallPlaced, BallMissed, Answer, Pointer,
)  # fmt: skip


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


# what the schema can say of the options; the check itself is check_answer_options
_Options = Annotated[
    list[Preference],
    msgspec.Meta(
        min_length=2,
        max_length=3,
        extra_json_schema={
            "uniqueItems": True,
            "allOf": [{"contains": {"const": "harder"}}, {"contains": {"const": "easier"}}],
        },
    ),
]


# omit_defaults: without options the frame is exactly the one games knew before the field
class AskPreference(_Frame, tag="ask_preference", omit_defaults=True):
    """Ask the subject: should it be harder or easier? Answered by :class:`Answer`.

    ``options`` are the answers the game may offer: "harder" and "easier", and
    "same" unless left out; null or absent means all three. An :class:`Answer`
    outside them is refused (``error`` ``invalid``).
    """

    period: int
    options: _Options | None = None

    def __post_init__(self) -> None:
        if self.options is not None:
            check_answer_options(self.options)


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


class Assistance(_Frame, tag="assistance"):
    """The haptic assistance now (``haptics/assistance``), for the game to draw.

    ``t`` is the game's clock (the pointer's clock mapping inverted; null when the
    bridge has no mapping). ``target`` is the basket the assistance pulls towards
    (its index in ``TaskGeometry.baskets``, -1: none decided), ``target_x`` and
    ``target_y`` its position on the table in metres (null without a target), and
    ``probability`` how sure the intention filter is (null: no candidates). ``force``
    is the pull's magnitude now, ``force_max`` its clamp (N); ``stale`` says the
    assistance is fading out. Sent at most ``assistance_rate`` times a second, and
    only on a connection that has sent a ``pointer`` frame.
    """

    t: float | None = None
    mode: str = ""
    force: float = 0.0
    force_max: float = 0.0
    stiffness: float = 0.0
    stale: bool = False
    target: int = -1
    target_x: float | None = None
    target_y: float | None = None
    probability: float | None = None


BridgeFrame = (
    Welcome | SetDifficulty | StartPeriod | EndPeriod | AskPreference | SetAssistance
    | EndSession | Error | Assistance
)  # fmt: skip
BRIDGE_FRAMES: tuple[type, ...] = (
    Welcome, SetDifficulty, StartPeriod, EndPeriod, AskPreference, SetAssistance,
    EndSession, Error, Assistance,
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
    except RecursionError:
        # msgspec's decoder recurses per nesting level; a hostile `{"a":{"a":…` must get
        # an error frame like any other bad frame, not close the connection
        raise ProtocolError("malformed", "frame nested too deeply") from None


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
