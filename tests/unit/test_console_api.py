"""The console API's pure parts: the token, the whitelist, the page's JSON."""

from __future__ import annotations

import json
import math

from common import messages as m
from common.bus import Reply
from services.scenario_bridge.console import (
    CONTROLS,
    ConsoleMemory,
    bridge_json,
    check_control,
    check_token,
    level_json,
    period_json,
    services_json,
    verdict_json,
)


def test_only_the_right_token_passes_and_an_empty_one_opens_nothing() -> None:
    """Right token only; missing, wrong, longer, or a console built with "" all refuse."""
    assert check_token("s3cret", "s3cret")
    for given in (None, "", "s3cre", "s3cret ", "S3CRET", "x" * 10_000, "s3cr\u00e9t"):
        assert not check_token(given, "s3cret"), given
    assert not check_token("", "") and not check_token("anything", "")


def test_the_whitelist_takes_its_names_and_values_only() -> None:
    """Controller values and session actions pass; everything else says what is allowed."""
    for name, values in CONTROLS.items():
        for value in values:
            assert check_control(name, value) == ""
    assert "controller must be one of" in check_control("controller", "evil")
    assert "name must be one of" in check_control("port", "1")
    assert "name must be one of" in check_control(None, "ada")
    assert check_control("controller", None) != ""
    assert check_control("session", "restart") != ""


def _start(period: int = 2, kind: str = "task", t_ns: int = 10**18) -> m.PeriodStart:
    return m.PeriodStart(period=period, kind=kind, difficulty=5, duration_s=20.0,
                         level_min=1, level_max=7, n_periods=6, t_ns=t_ns)  # fmt: skip


def test_period_json_counts_down_and_stops_at_the_end() -> None:
    """Time left is the duration less the time since the start; 0 once it has ended."""
    start = _start()
    assert period_json(None, None, 0) is None
    p = period_json(start, None, start.t_ns + 5 * 10**9)
    assert p is not None and p["running"] and p["left_s"] == 15.0 and p["n_periods"] == 6
    late = period_json(start, None, start.t_ns + 50 * 10**9)
    assert late is not None and late["left_s"] == 0.0
    end = m.PeriodEnd(period=2, kind="task", difficulty=5, t_ns=start.t_ns + 20 * 10**9)
    done = period_json(start, end, start.t_ns + 21 * 10**9)
    assert done is not None and not done["running"] and done["left_s"] == 0.0
    # an older period's end does not end the running one
    old = m.PeriodEnd(period=1, kind="task", difficulty=5, t_ns=start.t_ns - 1)
    again = period_json(start, old, start.t_ns)
    assert again is not None and again["running"]


def test_level_json_says_who_set_it() -> None:
    """The last decision's level and source; before one, the period's start level."""
    assert level_json(None, None)["level"] is None
    assert level_json(None, _start()) == {"level": 5, "previous": None, "source": "start",
                                          "reason": "", "held": False, "period": None}  # fmt: skip
    d = m.DifficultyApplied(period=1, level=6, previous=4, source="ada", reason="r" * 5000)
    lv = level_json(d, _start())
    assert (lv["level"], lv["previous"], lv["source"]) == (6, 4, "ada")
    assert len(lv["reason"]) == 300  # a bus client's long reason is cut


def test_verdict_json_has_no_nan() -> None:
    """JSON has no NaN: a missing confidence is null, so the page's JSON.parse never fails."""
    st = m.UserState(estimator="fusion", period=3, label="too_hard",
                     classes=["too_easy", "too_hard"], difficulty_delta=-1)  # fmt: skip
    v = verdict_json(st)
    assert v["confidence"] is None and v["label"] == "too_hard" and v["delta"] == -1
    json.dumps(v, allow_nan=False)
    st2 = m.UserState(estimator="fusion", period=3, label="too_easy",
                      classes=["too_easy", "too_hard"], confidence=0.8)  # fmt: skip
    assert math.isclose(verdict_json(st2)["confidence"], 0.8)


def test_bridge_json_from_a_reply_an_error_or_silence() -> None:
    """The control reply's fields; an error reply's text; no reply: says so."""
    reply = m.ControlReply(service="scenario_bridge", ok=True, settings={
        "controller": "rl", "game": "connected", "period": "2", "phase": "task",
        "level": "x"})  # fmt: skip
    b = bridge_json([Reply(key="k", message=reply)])
    assert b["ok"] and b["controller"] == "rl" and b["period"] == 2 and b["level"] is None
    assert bridge_json([Reply(key="k", error="boom")]) == {"ok": False, "error": "boom"}
    assert "did not answer" in bridge_json([])["error"]


def test_memory_keeps_the_last_values_bounded() -> None:
    """Answers are the last ten, estimators at most eight, balls per running period."""
    mem = ConsoleMemory()
    mem.on_event(_start(period=0, kind="rest"))
    mem.on_event(_start(period=1))
    for i in range(25):
        mem.on_event(m.PreferenceAnswer(period=i, answer="harder"))
    assert [a.period for a in mem.answers] == list(range(15, 25))
    for i in range(20):
        mem.on_state(m.UserState(estimator=f"e{i}", period=1, label="a", classes=["a"]))
    assert len(mem.verdicts) == 8
    mem.on_state(m.CompactState(period=1, names=[], values=[]))  # another type on state/*: ignored
    mem.on_event(m.Spawn(ball=1, period=1, difficulty=5))
    mem.on_event(m.Spawn(ball=2, period=0, difficulty=5))  # another period's ball
    mem.on_event(m.Catch(ball=1, period=1))
    mem.on_event(m.Place(ball=1, period=1, success=True))
    mem.on_alive("p/s1/health/haptics", True)
    mem.on_alive("p/s1/health/acquisition", True)
    mem.on_alive("p/s1/health/haptics", False)
    s = mem.state_json(_start().t_ns, {"ok": True}, 1.0)
    assert s["balls"] == {"spawned": 1, "caught": 1, "placed": 1, "missed": 0, "period": 1}
    assert s["services"] == ["acquisition"]
    json.dumps(s, allow_nan=False)
    # a new session (its rest) forgets the old one's answers and decision
    mem.on_event(m.DifficultyApplied(period=1, level=5, previous=4, source="protocol"))
    mem.on_event(_start(period=0, kind="rest"))
    assert not mem.answers and mem.applied is None


def test_services_json_names_the_services() -> None:
    assert services_json({"a/s1/health/x", "a/s1/health/b"}) == ["b", "x"]
