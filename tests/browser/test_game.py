"""The ball game in a real headless Chromium against a real bridge (clock scale 4).

A ball is caught and placed with real input events (W3C pointer actions, which
chromedriver dispatches as mouse events), the question is answered with a click, the
bridge's events show that it got the frames, a manual level change shows on the page,
the pointer streams onto ``raw/pointer``, and a dropped connection is resumed.
Screenshots go to ``test-artifacts/``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from common import messages as m
from tests.browser.bridge_thread import BridgeThread
from tests.browser.page import _pointer, _state, _wait

pytestmark = pytest.mark.browser

# station seconds at scale 4: the rest is 0.5 wall s, a task period 4 wall s; the page's
# balls roll on its own (real) clock, so a period must hold a spawn, a roll and a carry
SETTINGS = {
    "rest_s": 2.0,
    "n_periods": 3,
    "period_s": 18.0,
    "answer_timeout_s": 40.0,
    "deadline_s": 48.0,
    "close_grace_s": 4.0,
    "seed": 3,
}


@pytest.fixture(scope="module")
def station() -> Iterator[BridgeThread]:
    bridge = BridgeThread(scale=4.0, **SETTINGS)
    bridge.start()
    try:
        yield bridge
    finally:
        bridge.stop()


def test_a_person_catches_places_answers_and_sees_the_level_change(
    browser: Any, station: BridgeThread, artifacts: Path
) -> None:
    k = station.keys
    events = station.subscribe(k.game_events(), m.GameEvent)
    raw = station.subscribe(k.raw("pointer"), m.SampleChunk)
    browser.get(f"{station.url}/game")
    st = _wait(browser, "welcomed", lambda s: s["connected"] and s["session"])
    assert st["level"] == 4
    _pointer(browser, [("move", 500, 600)])  # the pointer enters the table
    st = _wait(browser, "a ball rolls", lambda s: s["phase"] == "task" and s["balls"])
    ball = st["balls"][0]
    # wait for it where it rolls: press just ahead of it on its path
    ahead = browser.execute_script(
        "return window.mimicsGame.toClient(arguments[0], 0.27);", ball["x"]
    )
    _pointer(browser, [("move", ahead[0], ahead[1]), ("down", ahead[0], ahead[1])])
    st = _wait(browser, "caught", lambda s: s["counts"]["caught"] >= 1, 6)
    carried = next(b for b in st["balls"] if b["state"] == "carried")
    browser.save_screenshot(str(artifacts / "game-carrying.png"))
    bx, by = carried["basketClientX"], carried["basketClientY"]
    _pointer(browser, [("move", (ahead[0] + bx) / 2, (ahead[1] + by) / 2), ("up", bx, by)])
    st = _wait(browser, "placed", lambda s: s["counts"]["placed"] >= 1, 4)
    assert st["counts"]["placedOk"] == 1, st
    st = _wait(browser, "asked", lambda s: s["question"] is not None, 8)
    assert st["question"]["options"] == ["harder", "same", "easier"]
    browser.save_screenshot(str(artifacts / "game-question.png"))
    browser.find_element("css selector", '#answers button[data-answer="harder"]').click()

    def has(kinds: set[type]) -> Any:
        return lambda evs: kinds <= {type(e) for e in evs}

    evs = station.collect(
        events, has({m.Spawn, m.Catch, m.Place, m.PreferenceAnswer, m.DifficultyApplied}), 6
    )
    place = next(e for e in evs if isinstance(e, m.Place))
    assert place.success and place.ball == ball["id"]
    answer = next(e for e in evs if isinstance(e, m.PreferenceAnswer))
    assert (answer.period, answer.answer) == (1, "harder")
    decided = next(e for e in evs if isinstance(e, m.DifficultyApplied))
    st = _wait(browser, "the protocol's level", lambda s: s["level"] == decided.level, 3)
    # the operator takes over: a manual command shows on the page at once
    station.call(lambda: station.control(controller="manual"))
    target = decided.level - 1 if decided.level > 1 else 2  # within max_step: not clipped
    station.publish(
        k.command_difficulty(),
        m.DifficultyCommand,
        m.DifficultyCommand(source="manual", level=target, period=-1, reason="operator"),
    )
    _wait(browser, "the operator's level", lambda s: s["level"] == target, 4)
    assert browser.find_element("id", "level").text == f"level {target}"
    browser.save_screenshot(str(artifacts / "game-level.png"))
    # the pointer went onto the bus, resampled
    chunks = station.collect(raw, lambda cs: sum(c.n_samples for c in cs) >= 30, 4)
    assert all(c.device == "pointer" and c.data.shape[1] == 3 for c in chunks)
    st = _state(browser)
    assert st["errors"] == [] and st["fps"] > 10, st


def test_a_dropped_connection_is_resumed_and_a_bridge_error_is_shown(
    browser: Any, station: BridgeThread, artifacts: Path
) -> None:
    before = _wait(browser, "connected", lambda s: s["connected"])
    browser.execute_script("window.mimicsGame.drop();")
    st = _wait(browser, "reconnected", lambda s: s["reconnects"] >= 1 and s["connected"], 5)
    assert st["session"] == before["session"], "resumed, not a new session"
    ctl = station.call(station.control)
    assert ctl["session"] == before["session"] and ctl["game"] == "connected"
    # an error frame from the bridge is shown, not swallowed: a second page is refused
    browser.switch_to.new_window("tab")
    try:
        browser.get(f"{station.url}/game")
        _wait(browser, "the refusal shown", lambda s: any("state" in e for e in s["errors"]), 5)
        text = browser.find_element("id", "errors").text
        assert "already connected" in text or "is running" in text
        browser.save_screenshot(str(artifacts / "game-error.png"))
    finally:
        browser.close()
        browser.switch_to.window(browser.window_handles[0])
