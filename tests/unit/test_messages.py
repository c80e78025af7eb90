"""Messages: every type round trips, the decoder rejects garbage with one error only."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import messages as m

ARR = m.NDArray.from_numpy(np.arange(12, dtype=np.float32).reshape(6, 2))


def examples() -> list[m.Message]:
    """One valid instance of every message type, with non-default envelope values."""
    env = {"seq": 7, "t_ns": 1_700_000_000_123_456_789}
    return [
        m.StreamInfo(
            **env,
            device="physio",
            kind="physio",
            source="sim",
            rate=256.0,
            channels=["ECG", "EDA"],
            units=["mV", "uS"],
        ),
        m.SampleChunk(**env, device="physio", t0_ns=5, rate=256.0, first_sample=512, data=ARR),
        m.FeatureVector(
            **env,
            family="physio",
            window="period",
            t_start_ns=1,
            t_end_ns=2,
            names=["hr", "sdnn"],
            values=[71.5, math.nan],
            valid=[True, False],
            flags=["", "too_few_beats"],
            period=3,
        ),
        m.TrialParameters(
            **env,
            trial=4,
            period=1,
            t_start_ns=0,
            t_end_ns=9,
            success=True,
            names=["path_length"],
            values=[0.42],
        ),
        m.AssistanceState(**env, stiffness=120.0, completion_time=3.2, force=4.0, force_max=20.0),
        m.UserState(
            **env,
            estimator="lda",
            period=2,
            label="optimal",
            classes=["under", "optimal", "over"],
            probabilities=[0.1, 0.8, 0.1],
            difficulty_delta=1,
            confidence=0.8,
        ),
        m.CompactState(**env, period=2, names=["challenge"], values=[0.3]),
        m.FuzzyState(
            **env,
            period=2,
            arousal=0.6,
            valence=-0.2,
            arousal_valid=True,
            valence_valid=True,
            names=["scl_change_pct", "force_change_pct"],
            values=[25.0, math.nan],
            valid=[True, False],
            reason="missing haptic",
        ),
        m.DifficultyCommand(**env, source="rl", level=5, period=2, reason="q"),
        m.AssistanceCommand(
            **env, source="therapist", mode="guidance", enabled=True, params={"k": 1.5}
        ),
        m.GaitCommand(**env, source="ada", speed_kmh=1.5, guidance=math.nan, period=2),
        m.PeriodStart(**env, period=1, kind="task", difficulty=3, duration_s=60.0),
        m.PeriodEnd(**env, period=1, kind="task", difficulty=3),
        m.Spawn(**env, ball=10, period=1, difficulty=3, speed=0.4, x=0.1),
        m.Catch(**env, ball=10, period=1, reaction_time_s=0.5),
        m.Place(**env, ball=10, period=1, success=False, error_m=0.05),
        m.Miss(**env, ball=11, period=1),
        m.PreferenceAnswer(**env, period=1, answer="harder"),
        m.DifficultyApplied(**env, period=2, level=5, previous=3, source="rl", held=False),
        m.SubjectLatent(
            **env,
            subject="s",
            population="healthy",
            difficulty=3.0,
            skill=4.0,
            challenge=-1.0,
            arousal=0.3,
            valence=0.2,
            effort=0.5,
            fatigue=0.1,
            p_catch=0.8,
            p_place=0.7,
            heart_rate_bpm=75.0,
            hrv_scale=1.0,
            lf_hf_ratio=1.5,
            scl_us=5.0,
            scr_rate_per_min=2.0,
            scr_amplitude_us=0.3,
            resp_rate_bpm=15.0,
            resp_depth=1.0,
            skin_temp_c=33.0,
        ),
        m.ControlRequest(**env, set={"active": "rl"}),
        m.ControlReply(**env, service="bridge", ok=True, settings={"active": "rl"}),
        m.ServiceStats(
            **env,
            service="x",
            pid=1,
            host="h",
            started_ns=3,
            keys=[m.KeyStats(key="a/b", direction="in", messages=3, gaps=1)],
        ),
    ]


def _same(a: m.Message, b: m.Message) -> bool:
    # NaN != NaN, so compare the wire bytes of the re-encoded message instead
    return m.encode(a) == m.encode(b)


def test_examples_cover_every_message_type() -> None:
    """The round-trip test below really exercises every type in the union."""
    assert {type(x) for x in examples()} == set(m.ALL_MESSAGES)


@pytest.mark.parametrize("msg", examples(), ids=lambda x: type(x).__name__)
def test_round_trip(msg: m.Message) -> None:
    """Every message decodes to an equal message of the same type, envelope included."""
    out = m.decode(m.encode(msg))
    assert type(out) is type(msg)
    assert (out.seq, out.t_ns) == (7, 1_700_000_000_123_456_789)
    assert _same(out, msg)
    assert m.peek_header(m.encode(msg)) == (type(msg).__name__, 7, 1_700_000_000_123_456_789)


def test_ndarray_view_is_zero_copy_and_exact() -> None:
    """to_numpy gives back the same values, dtype and shape, without copying."""
    a = np.random.default_rng(0).normal(size=(32, 4)).astype(np.float32)
    nd = m.NDArray.from_numpy(a)
    view = nd.to_numpy()
    assert view.dtype == np.float32 and view.shape == (32, 4)
    np.testing.assert_array_equal(view, a)
    assert not view.flags.writeable  # a view of the bytes, not a copy


def test_ndarray_big_endian_is_converted() -> None:
    """Big-endian input is stored little-endian with the same values."""
    a = np.arange(4, dtype=">i4")
    nd = m.NDArray.from_numpy(a)
    assert nd.dtype == "<i4"
    np.testing.assert_array_equal(nd.to_numpy(), [0, 1, 2, 3])


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b"", "empty"),
        (b"\xc1", "reserved msgpack byte"),
        (msgspec.msgpack.encode(["NoSuchTag", 0, 0]), "unknown tag"),
        (msgspec.msgpack.encode(["Miss", 0, 0, "one", 2]), "wrong field type"),
        (msgspec.msgpack.encode(["Miss", 0, 0]), "missing required fields"),
        (msgspec.msgpack.encode(["Miss", 0, 2**64 - 1, 1, 1]), "t_ns beyond int64"),
        (msgspec.msgpack.encode(["Miss", -1, 0, 1, 1]), "negative seq"),
        (
            msgspec.msgpack.encode(
                ["SampleChunk", 0, 0, "d", 0, 256.0, 0, ["<f4", [4, 2], b"\x00" * 3]]
            ),
            "array bytes do not match shape",
        ),
        (
            msgspec.msgpack.encode(
                ["SampleChunk", 0, 0, "d", 0, 256.0, 0, ["object", [1, 1], b"\x00" * 8]]
            ),
            "dtype not allowed",
        ),
        (
            msgspec.msgpack.encode(["StreamInfo", 0, 0, "d", "physio", "sim", -1.0, [], []]),
            "negative rate",
        ),
        (
            msgspec.msgpack.encode(["UserState", 0, 0, "lda", 1, "bogus", ["a", "b"]]),
            "label not among classes",
        ),
        (
            msgspec.msgpack.encode(
                ["FeatureVector", 0, 0, "physio", "period", 0, 1, ["hr"], [float("nan")], [True]]
            ),
            "NaN flagged valid",
        ),
    ],
)
def test_invalid_payloads_are_rejected(payload: bytes, why: str) -> None:
    """Malformed or semantically invalid payloads raise MessageRejected, nothing else."""
    with pytest.raises(m.MessageRejected):
        m.decode(payload)


def test_wrong_type_for_key_is_rejected() -> None:
    """A valid message of another type than the key carries is a rejection."""
    with pytest.raises(m.MessageRejected, match="expected"):
        m.decode(m.encode(m.Miss(ball=1, period=1)), m.SampleChunk)
    assert isinstance(m.decode(m.encode(m.Miss(ball=1, period=1)), m.GameEvent), m.Miss)


def test_old_payload_without_new_trailing_fields_still_decodes() -> None:
    """A payload from before a defaulted field was added decodes with the default."""
    full = msgspec.msgpack.decode(
        m.encode(m.DifficultyApplied(period=1, level=2, previous=1, source="rl"))
    )
    old = full[:-2]  # drop `held` and `reason`, as an older publisher would
    out = m.decode(msgspec.msgpack.encode(old))
    assert out.held is False and out.reason == ""


def test_json_schema_lists_every_message() -> None:
    """`mimics schema` output names every message, serialises, and describes arrays."""
    schema = m.json_schema()
    text = json.dumps(schema, allow_nan=False)  # strict JSON: no NaN defaults
    for cls in m.ALL_MESSAGES:
        assert cls.__name__ in schema["$defs"], cls.__name__
    assert schema["$defs"]["SampleChunk"]["type"] == "array"
    assert "prefixItems" in schema["$defs"]["SampleChunk"]
    assert json.loads(text) == schema


VALID = [m.encode(x) for x in examples()]


@settings(max_examples=600, deadline=None)
@given(st.binary(max_size=512))
def test_fuzz_random_bytes_raise_only_rejection(data: bytes) -> None:
    """Random bytes either decode to a message or raise MessageRejected — never another error."""
    try:
        out = m.decode(data)
    except m.MessageRejected:
        return
    assert isinstance(out, m.ALL_MESSAGES)


@settings(max_examples=1500, deadline=None)
@given(
    st.sampled_from(VALID),
    st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=6),
    st.integers(0, 64),
)
def test_fuzz_mutated_valid_payloads_raise_only_rejection(
    payload: bytes, flips: list[tuple[int, int]], cut: int
) -> None:
    """Valid payloads with bytes changed and tails cut decode or raise MessageRejected only."""
    buf = bytearray(payload)
    for pos, val in flips:
        buf[pos % len(buf)] = val
    if cut:
        del buf[-min(cut, len(buf) - 1) :]
    try:
        out = m.decode(bytes(buf))
    except m.MessageRejected:
        return
    assert isinstance(out, m.ALL_MESSAGES)
    # whatever decodes must be internally consistent enough to re-encode and use
    m.decode(m.encode(out))
    if isinstance(out, m.SampleChunk):
        assert out.data.to_numpy().shape == out.data.shape


def test_peek_header_on_garbage_is_none() -> None:
    """peek_header never raises: unreadable bytes give None."""
    assert m.peek_header(b"\xff\x00garbage") is None
    assert m.peek_header(b"") is None
