"""Every message that travels on the bus: the schema is the documentation.

Wire format: msgpack arrays (``array_like=True``) whose first element is the
message's tag (its class name), then the envelope ``seq`` and ``t_ns``, then the
message's own fields in declaration order. Changing a message is changing a
protocol: add fields *with defaults* at the end only, so that older payloads still
decode.

One decoder (:func:`decode`) reads every message; anything it cannot read raises
:class:`MessageRejected` and nothing else, so a shell can count and log the
rejection and carry on.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

__all__ = [
    "ALL_MESSAGES",
    "AnyMessage",
    "AssistanceCommand",
    "AssistanceState",
    "Catch",
    "CompactState",
    "ControlReply",
    "ControlRequest",
    "DifficultyApplied",
    "DifficultyCommand",
    "FeatureVector",
    "GaitCommand",
    "GameEvent",
    "KeyStats",
    "Message",
    "MessageRejected",
    "Miss",
    "NDArray",
    "PeriodEnd",
    "PeriodStart",
    "Place",
    "PreferenceAnswer",
    "SampleChunk",
    "ServiceStats",
    "Spawn",
    "StreamInfo",
    "SubjectLatent",
    "TrialParameters",
    "UserState",
    "decode",
    "encode",
    "json_schema",
    "peek_header",
]


#: ns since the Unix epoch (or a count): never negative, always fits an int64, so
#: numpy, rerun and other languages can hold it. Out of range is a rejection.
Nanos = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
Count = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]


class MessageRejected(ValueError):
    """A payload that is not a valid message (or not the expected one)."""


# ---------------------------------------------------------------------------
# Arrays
# ---------------------------------------------------------------------------

#: dtypes allowed on the wire: little-endian numbers only, so any client can read them.
WIRE_DTYPES: frozenset[str] = frozenset(
    {"<f4", "<f8", "<i2", "<i4", "<i8", "<u2", "<u4", "|u1", "|i1", "|b1"}
)


_ITEMSIZE: dict[str, int] = {dt: np.dtype(dt).itemsize for dt in WIRE_DTYPES}


class NDArray(msgspec.Struct, array_like=True, frozen=True, gc=False):
    """An n-dimensional array: ``dtype`` (numpy string, little-endian), ``shape``, raw ``data``.

    Sample chunks are ``(n_samples, n_channels)``. :meth:`to_numpy` is a zero-copy,
    read-only view of ``data``.
    """

    dtype: str
    shape: tuple[int, ...]
    data: bytes

    def __post_init__(self) -> None:
        # runs on every decode: a dict lookup and a loop, no numpy call (1.9 -> 0.4 us)
        expected = _ITEMSIZE.get(self.dtype)
        if expected is None:
            raise ValueError(f"dtype {self.dtype!r} is not one of {sorted(WIRE_DTYPES)}")
        for n in self.shape:
            if n < 0:
                raise ValueError(f"negative dimension in shape {self.shape}")
            expected *= n
        if len(self.data) != expected:
            raise ValueError(
                f"data holds {len(self.data)} bytes, shape {self.shape} of {self.dtype} "
                f"needs {expected}"
            )

    @classmethod
    def from_numpy(cls, array: np.ndarray) -> NDArray:
        """Wrap a numpy array (converted to little-endian and C order if needed)."""
        a = np.asarray(array)
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        a = np.ascontiguousarray(a, dtype=dt)
        return cls(dtype=a.dtype.str, shape=tuple(int(n) for n in a.shape), data=a.tobytes())

    def to_numpy(self) -> np.ndarray:
        """A read-only view of the data with its dtype and shape."""
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype)).reshape(self.shape)


# ---------------------------------------------------------------------------
# Envelope
# ---------------------------------------------------------------------------


class Message(msgspec.Struct, array_like=True, kw_only=True, tag=True, gc=False):
    """The envelope every message carries.

    ``seq`` counts from 0 per publisher and key (a gap means loss); ``t_ns`` is the
    publisher's clock in ns since the Unix epoch. The bus stamps both on publish.
    """

    seq: Count = 0
    t_ns: Nanos = 0


def _check_same_length(owner: str, **columns: list[Any]) -> None:
    lengths = {name: len(col) for name, col in columns.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"{owner}: columns differ in length {lengths}")


# ---------------------------------------------------------------------------
# Streams of samples
# ---------------------------------------------------------------------------


class StreamInfo(Message, kw_only=True):
    """What a sample stream holds; served as a queryable on ``info/<device>``.

    ``version`` changes whenever the rate or the channels change, and every
    :class:`SampleChunk` carries it, so a consumer knows when to reset.
    """

    device: str
    kind: str  # "physio" | "haptic" | …
    source: str  # "sim" | "lsl" | "file" | "replay"
    rate: float  # Hz, nominal
    channels: list[str]
    units: list[str]
    dtype: str = "<f4"
    version: int = 0

    def __post_init__(self) -> None:
        if not (self.rate > 0 and math.isfinite(self.rate)):
            raise ValueError(f"rate must be a positive number of Hz, got {self.rate}")
        _check_same_length("StreamInfo", channels=self.channels, units=self.units)


class SampleChunk(Message, kw_only=True):
    """A block of consecutive samples, ``data`` shaped ``(n_samples, n_channels)``.

    ``t0_ns`` is the time of the first sample (publisher clock, corrected for
    device clock offset where known); sample ``i`` is at ``t0_ns + i / rate``.
    ``first_sample`` is the index of the first sample since the stream started, so
    lost chunks can be measured in samples, not only in messages.
    """

    device: str
    t0_ns: Nanos
    rate: float
    first_sample: Count
    data: NDArray
    info_version: int = 0

    def __post_init__(self) -> None:
        if not (self.rate > 0 and math.isfinite(self.rate)):
            raise ValueError(f"rate must be a positive number of Hz, got {self.rate}")
        if len(self.data.shape) != 2:
            raise ValueError(f"data must be (n_samples, n_channels), got shape {self.data.shape}")

    @property
    def n_samples(self) -> int:
        return self.data.shape[0]

    def times_ns(self) -> np.ndarray:
        """Sample times in ns, shape ``(n_samples,)``."""
        return self.t0_ns + np.round(np.arange(self.n_samples) * (1e9 / self.rate)).astype(np.int64)


# ---------------------------------------------------------------------------
# Features and the estimates made from them
# ---------------------------------------------------------------------------

Window = Literal["rest", "period", "sliding"]


class FeatureVector(Message, kw_only=True):
    """One family of features over one window.

    ``values[i]`` is NaN whenever ``valid[i]`` is false, and ``flags[i]`` then says
    why (``too_few_beats``, ``window_too_short``, ``lead_off``, ``saturation``, …).
    ``period`` is the game's period index for ``rest``/``period`` windows, -1 for
    ``sliding``.
    """

    family: str  # "physio" | "haptic" | "performance"
    window: Window
    t_start_ns: Nanos
    t_end_ns: Nanos
    names: list[str]
    values: list[float]
    valid: list[bool]
    flags: list[str] = []
    period: int = -1

    def __post_init__(self) -> None:
        _check_same_length("FeatureVector", names=self.names, values=self.values, valid=self.valid)
        if self.flags and len(self.flags) != len(self.names):
            raise ValueError("FeatureVector: flags must be empty or one per feature")
        if self.t_end_ns < self.t_start_ns:
            raise ValueError("FeatureVector: window ends before it starts")
        for name, value, ok in zip(self.names, self.values, self.valid, strict=True):
            if ok and not math.isfinite(value):
                raise ValueError(f"FeatureVector: {name} is flagged valid but is {value}")

    def as_dict(self, *, valid_only: bool = True) -> dict[str, float]:
        return {
            n: v
            for n, v, ok in zip(self.names, self.values, self.valid, strict=True)
            if ok or not valid_only
        }


class TrialParameters(Message, kw_only=True):
    """Haptic parameters of one pick-and-place trial (``names``/``values``, NaN if invalid).

    ``trial = -1`` is a period's aggregate (catching and placing efficiency, the means
    of the trial parameters), published at its ``PeriodEnd``.

    ``intent_*``: the movement intention of the trial's transport
    (``services/haptics/intention.py``), baskets as indices into the table's baskets
    (``TaskGeometry.baskets``, left first); -1, NaN and None when there is none (no
    transport, a period aggregate, a recording from before).
    """

    trial: int
    period: int
    t_start_ns: Nanos
    t_end_ns: Nanos
    success: bool
    names: list[str]
    values: list[float]
    intent_target: int = -1  # the basket decided on when the hand reached one (-1: none)
    intent_probability: float = math.nan  # the filter's top probability then
    intent_lead_ms: float = math.nan  # ms before reaching since the decision was that basket
    intent_reached: int = -1  # the basket the hand reached first (-1: none)
    intent_correct: bool | None = None  # intent_target == intent_reached; None: none reached
    flags: list[str] = []  # empty, or one per name: why its value is NaN ("," joined)

    def __post_init__(self) -> None:
        _check_same_length("TrialParameters", names=self.names, values=self.values)
        if self.flags and len(self.flags) != len(self.names):
            raise ValueError("TrialParameters: flags must be empty or one per name")


class AssistanceState(Message, kw_only=True):
    """The adaptive haptic assistance: current stiffness, completion time, force."""

    stiffness: float  # N/m
    completion_time: float  # s, the reference's duration for the current kind of movement
    force: float  # N, magnitude of the assistance force now
    force_max: float  # N, the configured clamp
    mode: str = "adaptive"
    stale: bool = False  # robot stream stale or invalid: force fading or faded to zero
    intent_target: int = -1  # the candidate (basket) the intention filter has decided on
    intent_probability: float = math.nan  # its top probability (NaN: no candidates now)


class UserState(Message, kw_only=True):
    """An estimator's verdict on the user for one period (or a sliding window).

    ``label`` is one of ``classes``; ``probabilities`` align with ``classes`` (empty
    for estimators without probabilities). ``difficulty_delta`` is the change the
    estimator recommends (levels, within ±2). Effort/arousal/valence are NaN when
    the estimator does not produce them. ``decision`` is the classifier's decision
    value (its sign picks the class), ``votes`` the weighted votes ``kᵢCᵢ`` of a
    weighted-vote fusion, one per name in ``vote_names``; ``reason`` says why a
    state is ``unknown`` (missing families, invalid features). An adaptive estimator
    says how far it has adapted to this person in this session: ``updates`` (answers
    learnt from), ``answered`` (verdicts compared with the person's answer) and
    ``agreement`` (the share of those that agreed; NaN before the first).
    """

    estimator: str
    period: int
    label: str
    classes: list[str]
    probabilities: list[float] = []
    difficulty_delta: int = 0
    confidence: float = math.nan
    effort: float = math.nan
    arousal: float = math.nan
    valence: float = math.nan
    decision: float = math.nan
    votes: list[float] = []
    vote_names: list[str] = []
    reason: str = ""
    updates: int = 0
    answered: int = 0
    agreement: float = math.nan

    def __post_init__(self) -> None:
        if len(self.votes) != len(self.vote_names):
            raise ValueError("UserState: votes and vote_names must align")
        if self.label not in self.classes:
            raise ValueError(f"UserState: label {self.label!r} not in classes {self.classes}")
        if self.probabilities and len(self.probabilities) != len(self.classes):
            raise ValueError("UserState: probabilities must be empty or one per class")


class CompactState(Message, kw_only=True):
    """The few numbers the RL agent observes (names and values aligned)."""

    period: int
    names: list[str]
    values: list[float]

    def __post_init__(self) -> None:
        _check_same_length("CompactState", names=self.names, values=self.values)


class FuzzyState(Message, kw_only=True):
    """Arousal, valence and effort of one task period by Mamdani fuzzy inference.

    ``arousal`` and ``effort`` lie in [0, 1], ``valence`` in [-1, 1]
    (``services/state_estimator/fuzzy.py``). Each is NaN, its ``*_valid`` False, when any
    of its inputs is missing or invalid (no rest baseline; no robot, so no effort): never
    a guess. ``names``/``values``/``valid`` are the inputs, relative to the person's
    reference (NaN where invalid); ``reason`` says what was missing.
    """

    period: int
    arousal: float = math.nan
    valence: float = math.nan
    effort: float = math.nan
    arousal_valid: bool = False
    valence_valid: bool = False
    effort_valid: bool = False
    names: list[str] = []
    values: list[float] = []
    valid: list[bool] = []
    reason: str = ""

    def __post_init__(self) -> None:
        _check_same_length("FuzzyState", names=self.names, values=self.values, valid=self.valid)
        for name, lo in (("arousal", 0.0), ("valence", -1.0), ("effort", 0.0)):
            value, ok = getattr(self, name), getattr(self, f"{name}_valid")
            if ok and not lo <= value <= 1.0:
                raise ValueError(f"FuzzyState: {name} {value} is valid but outside [{lo}, 1]")
            if not ok and not math.isnan(value):
                raise ValueError(f"FuzzyState: {name} is invalid but {value}, not NaN")


# ---------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------

ControllerSource = Literal["protocol", "ada", "rl", "manual"]


class DifficultyCommand(Message, kw_only=True):
    """A controller's decision: go to ``level``. The bridge applies only the active source."""

    source: ControllerSource
    level: int
    period: int = -1
    reason: str = ""


class AssistanceCommand(Message, kw_only=True):
    """Switch one assistance mode on or off (with optional numeric parameters)."""

    source: str
    mode: str
    enabled: bool
    params: dict[str, float] = {}


class GaitCommand(Message, kw_only=True):
    """A controller's gait setpoints for the gait robot: belt speed (km/h), guidance force
    and body-weight support (fractions, 0.6 = 60 %). NaN leaves a setpoint unchanged. The
    gait service applies only the active ``source`` (and refuses ``protocol`` from the bus),
    through the robot's safety: beyond a limit refused, beyond a step clipped, ramped."""

    source: ControllerSource
    speed_kmh: float = math.nan
    guidance: float = math.nan
    bws: float = math.nan
    period: int = -1
    reason: str = ""


# ---------------------------------------------------------------------------
# Game events (all on game/events)
# ---------------------------------------------------------------------------

PeriodKind = Literal["rest", "task"]


class PeriodStart(Message, kw_only=True):
    """A period begins. The bridge also announces the session it belongs to: the game's
    levels and the number of task periods (0 from a bridge that does not say), so the
    controllers follow the running session instead of settings that must agree by hand."""

    period: int
    kind: PeriodKind
    difficulty: int
    duration_s: float
    level_min: int = 0
    level_max: int = 0
    n_periods: int = 0

    def __post_init__(self) -> None:
        announced = (self.level_min, self.level_max) != (0, 0)
        if announced and not self.level_min < self.level_max:
            raise ValueError(
                f"PeriodStart: levels must be low < high, got {self.level_min}..{self.level_max}"
            )
        if self.n_periods < 0:
            raise ValueError(f"PeriodStart: n_periods must be >= 0, got {self.n_periods}")

    @property
    def levels(self) -> tuple[int, int] | None:
        """The session's ``(lowest, highest)`` level, or None when not announced."""
        if (self.level_min, self.level_max) == (0, 0):
            return None
        return (self.level_min, self.level_max)


class PeriodEnd(Message, kw_only=True):
    period: int
    kind: PeriodKind
    difficulty: int


class Spawn(Message, kw_only=True):
    ball: int
    period: int
    difficulty: int
    speed: float = math.nan
    x: float = math.nan


class Catch(Message, kw_only=True):
    ball: int
    period: int
    reaction_time_s: float = math.nan


class Place(Message, kw_only=True):
    ball: int
    period: int
    success: bool
    error_m: float = math.nan


class Miss(Message, kw_only=True):
    ball: int
    period: int


class PreferenceAnswer(Message, kw_only=True):
    """The player's answer to "should it be harder or easier?".

    ``options`` are the answers the question offered (empty: all three); without
    "same", "harder" means only "not easier", which the estimators need to know."""

    period: int
    answer: Literal["harder", "easier", "same"]
    options: list[Literal["harder", "easier", "same"]] = []


class DifficultyApplied(Message, kw_only=True):
    """What the bridge did with the difficulty; ``held`` when the controller was silent."""

    period: int
    level: int
    previous: int
    source: str
    held: bool = False
    reason: str = ""


GameEvent = (
    PeriodStart | PeriodEnd | Spawn | Catch | Place | Miss | PreferenceAnswer | DifficultyApplied
)


# ---------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------


class SubjectLatent(Message, kw_only=True):
    """The virtual subject's latent state and what its devices should express.

    ``challenge`` is how far the difficulty is above (+) or below (−) what the
    subject can do now, in difficulty levels; ``arousal``, ``effort``, ``fatigue``
    lie in [0, 1], ``valence`` in [−1, 1]. The ``*_now`` fields are the physiology
    the simulated amplifier should produce at this instant.
    """

    subject: str
    population: str
    difficulty: float
    skill: float
    challenge: float
    arousal: float
    valence: float
    effort: float
    fatigue: float
    p_catch: float
    p_place: float
    heart_rate_bpm: float
    hrv_scale: float  # multiplies resting heart-rate variability; falls with stress
    lf_hf_ratio: float
    scl_us: float
    scr_rate_per_min: float
    scr_amplitude_us: float
    resp_rate_bpm: float
    resp_depth: float  # relative tidal volume, 1 = resting
    skin_temp_c: float
    impairment: float = 0.0
    sim_time_s: float = 0.0
    band: float = math.nan  # the person's optimal-challenge half-band, levels (the truth)
    model: str = ""  # the member of the family of simulated people it was drawn from
    # what its answers to "harder or easier?" follow: the challenge averaged over about the
    # last minute of play (tau 60 s), in the units of ``challenge``, and its lapse rate
    # (the walker answers answer_distribution(recent_challenge, 1, answer_noise)); NaN:
    # not sent (a recording from before the fields)
    recent_challenge: float = math.nan
    answer_noise: float = math.nan


# ---------------------------------------------------------------------------
# Runtime: control and statistics
# ---------------------------------------------------------------------------


class ControlRequest(Message, kw_only=True):
    """Sent as the payload of a query on ``control/<service>``; empty ``set`` = just get."""

    set: dict[str, str] = {}


class ControlReply(Message, kw_only=True):
    service: str
    ok: bool
    settings: dict[str, str] = {}
    error: str = ""


class KeyStats(msgspec.Struct, array_like=True, kw_only=True, gc=False):
    """Figures for one key as seen by one service."""

    key: str
    direction: Literal["in", "out"]
    messages: int = 0  # delivered to the service (in) or published (out)
    rejected: int = 0  # undecodable or of the wrong type
    gaps: int = 0  # missing according to seq before they reached us: lost on the way
    dropped: int = 0  # dropped by this service's own bounded buffer (not in gaps)
    staleness_s: float = math.nan  # since the last message, NaN if none yet
    last_seq: int = -1
    # seq jumps too large to be loss (> MAX_SEQ_JUMP: a corrupt or hostile header), not
    # counted as gaps; counting starts afresh from the new seq
    jumps: int = 0


class ServiceStats(Message, kw_only=True):
    """A service's figures, served on ``stats/<service>`` for ``mimics status``."""

    service: str
    pid: int
    host: str
    started_ns: Nanos
    keys: list[KeyStats] = []


# ---------------------------------------------------------------------------
# One union, one decoder
# ---------------------------------------------------------------------------

AnyMessage = (
    StreamInfo
    | SampleChunk
    | FeatureVector
    | TrialParameters
    | AssistanceState
    | UserState
    | CompactState
    | FuzzyState
    | DifficultyCommand
    | AssistanceCommand
    | GaitCommand
    | PeriodStart
    | PeriodEnd
    | Spawn
    | Catch
    | Place
    | Miss
    | PreferenceAnswer
    | DifficultyApplied
    | SubjectLatent
    | ControlRequest
    | ControlReply
    | ServiceStats
)

ALL_MESSAGES: tuple[type[Message], ...] = AnyMessage.__args__  # type: ignore[attr-defined]
BY_TAG: dict[str, type[Message]] = {cls.__name__: cls for cls in ALL_MESSAGES}

_encoder = msgspec.msgpack.Encoder()
_decoder: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(AnyMessage)


class _Header(msgspec.Struct, array_like=True):
    """The first three elements of every payload; the rest is skipped unread."""

    tag: str
    seq: int
    t_ns: int


_header_decoder = msgspec.msgpack.Decoder(_Header)
_REJECTABLE: tuple[type[BaseException], ...] = (
    msgspec.DecodeError,
    msgspec.ValidationError,
    ValueError,
    TypeError,
    OverflowError,
)


def encode(message: Message) -> bytes:
    """The wire bytes of a message."""
    return _encoder.encode(message)


def decode(payload: bytes | bytearray | memoryview, expected: Any = None) -> Any:
    """Decode any message; with ``expected`` (a class or a union), insist on that type.

    Raises :class:`MessageRejected` (and nothing else) for undecodable payloads,
    unknown tags, invalid fields and messages of an unexpected type.
    """
    try:
        message = _decoder.decode(payload)
    except _REJECTABLE as exc:
        raise MessageRejected(f"undecodable payload ({len(payload)} B): {exc}") from None
    except RecursionError:
        raise MessageRejected("payload nested too deeply") from None
    if expected is not None and not isinstance(message, expected):
        raise MessageRejected(f"expected {_type_name(expected)}, got {type(message).__name__}")
    return message


def peek_header(payload: bytes | bytearray | memoryview) -> tuple[str, int, int] | None:
    """``(tag, seq, t_ns)`` of a payload without decoding its body, or None if unreadable."""
    try:
        h = _header_decoder.decode(payload)
    except (*_REJECTABLE, RecursionError):
        return None
    return h.tag, h.seq, h.t_ns


def _type_name(tp: Any) -> str:
    args = getattr(tp, "__args__", None)
    if args:
        return " | ".join(a.__name__ for a in args)
    return getattr(tp, "__name__", str(tp))


def json_schema(types: tuple[type[Message], ...] = ALL_MESSAGES) -> dict[str, Any]:
    """JSON Schema of the given messages (default: all), for clients in other languages.

    Each message is an array: ``[tag, seq, t_ns, field, …]`` in the order listed.
    """
    schemas, components = msgspec.json.schema_components(types, ref_template="#/$defs/{name}")
    return _plain_json(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "mimics messages (msgpack arrays, first element = tag)",
            "anyOf": schemas,
            "$defs": components,
        }
    )


def _plain_json(value: Any) -> Any:
    # strict JSON: tuples become lists and NaN defaults become null
    return msgspec.json.decode(msgspec.json.encode(value))


def schema_of(cls: type[Message]) -> dict[str, Any]:
    """JSON Schema of one message type (as stored with its MCAP channel)."""
    schema = msgspec.json.schema(cls, ref_template="#/$defs/{name}")
    schema.setdefault("$schema", "https://json-schema.org/draft/2020-12/schema")
    return _plain_json(schema)
