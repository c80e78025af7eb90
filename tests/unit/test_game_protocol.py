"""The game's wire (``common/game_protocol.py``): the question's options, and PROTOCOL.md's
schema, which must be the one the Structs generate."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import game_protocol as p

PROTOCOL_MD = Path(__file__).parents[2] / "services" / "scenario_bridge" / "PROTOCOL.md"


def test_ask_preference_without_options_is_the_frame_games_knew() -> None:
    # an old game decodes exactly these bytes, so they must not gain an "options": null
    assert p.encode(p.AskPreference(period=3)) == '{"type":"ask_preference","period":3}'
    old = p.decode_bridge('{"type":"ask_preference","period":3}')
    assert old == p.AskPreference(period=3) and old.options is None  # type: ignore[union-attr]
    assert p.decode_bridge('{"type":"ask_preference","period":3,"options":null}') == old


@pytest.mark.parametrize(
    "options", [["harder", "easier"], ["easier", "harder"], ["harder", "same", "easier"]]
)  # fmt: skip
def test_ask_preference_options_round_trip(options: list[str]) -> None:
    frame = p.AskPreference(period=2, options=options)  # type: ignore[arg-type]
    text = p.encode(frame)
    assert json.loads(text) == {"type": "ask_preference", "period": 2, "options": options}
    assert p.decode_bridge(text) == frame


@pytest.mark.parametrize(
    ("options", "why"),
    [
        (["harder"], "of length >= 2"),
        (["harder", "same"], "must contain 'harder' and 'easier'"),
        (["harder", "easier", "harder"], "must not repeat"),
        (["harder", "easier", "maybe"], "Invalid enum value 'maybe'"),
        ("harder", "Expected `array | null`"),
    ],
)
def test_bad_options_are_refused_on_decode(options: object, why: str) -> None:
    text = json.dumps({"type": "ask_preference", "period": 1, "options": options})
    with pytest.raises(p.ProtocolError, match=re.escape(why)) as exc:
        p.decode_bridge(text)
    assert exc.value.code == "invalid"


def test_protocol_md_schema_is_the_generated_one() -> None:
    """PROTOCOL.md says its schema is generated from the Structs: it must not drift."""
    text = PROTOCOL_MD.read_text()
    _, _, tail = text.partition("## JSON Schema")
    block = re.search(r"```json\n(.*?)\n```", tail, re.DOTALL)
    assert block is not None, "no JSON block after '## JSON Schema'"
    assert json.loads(block.group(1)) == p.json_schema(), (
        "regenerate the schema in PROTOCOL.md with the command it gives"
    )
    ask = p.json_schema()["$defs"]["AskPreference"]
    assert "options" in ask["properties"] and ask["required"] == ["type", "period"]


@pytest.mark.parametrize(
    "data",
    [
        '{"a":' * 5000,
        "[" * 100_000,
        '{"type":"hello","protocol":1,"game":"g","levels":' + "[" * 5000 + "]" * 5000 + "}",
        b"\xff\xfe" + b"{" * 10,
    ],
    ids=["nested-objects", "nested-arrays", "nested-field", "not-utf8"],
)
def test_hostile_frames_are_protocol_errors(data: str | bytes) -> None:
    with pytest.raises(p.ProtocolError) as caught:
        p.decode_game(data)
    assert caught.value.code in ("malformed", "invalid")


@given(st.binary(max_size=512) | st.text(max_size=256))
@settings(max_examples=300, deadline=None)
def test_fuzz_garbage_frames_raise_only_protocol_errors(data: bytes | str) -> None:
    try:
        p.decode_game(data)
    except p.ProtocolError as exc:
        assert exc.code in ("malformed", "invalid", "unknown_type")


_VALID = p.encode(p.BallPlaced(ball=3, t=1.5, success=True, error_m=0.01))


@given(st.integers(0, len(_VALID) - 1), st.sampled_from('{}[]":,0a\\'), st.booleans())
@settings(max_examples=300, deadline=None)
def test_fuzz_mutated_frames_raise_only_protocol_errors(at: int, char: str, insert: bool) -> None:
    data = _VALID[:at] + char + _VALID[at + (0 if insert else 1) :]
    try:
        frame = p.decode_game(data)
    except p.ProtocolError:
        return
    assert isinstance(frame, p.GAME_FRAMES)
