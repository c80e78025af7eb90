"""The game page driven as a person would: its state (``window.mimicsGame``), bounded waits,
real pointer input (W3C pointer actions, which chromedriver dispatches as mouse events)."""

from __future__ import annotations

import time
from typing import Any

__all__ = ["_pointer", "_state", "_wait", "catch_and_place"]


def _state(browser: Any) -> dict[str, Any]:
    return browser.execute_script(
        "const g = window.mimicsGame; return g && {connected: g.connected, session: g.session,"
        " level: g.level, period: g.period, phase: g.phase, balls: g.balls, counts: g.counts,"
        " fps: g.fps, errors: g.errors, question: g.question, sent: g.sent,"
        " reconnects: g.reconnects};"
    )


def _wait(browser: Any, what: str, pred: Any, timeout: float = 8.0) -> dict[str, Any]:
    """Poll the page's state (bounded) until ``pred`` holds."""
    deadline = time.monotonic() + timeout
    st: dict[str, Any] = {}
    while time.monotonic() < deadline:
        st = _state(browser) or {}
        if st and pred(st):
            return st
        time.sleep(0.02)
    raise AssertionError(f"{what}: not within {timeout} s; the page: {st}")


def _pointer(browser: Any, steps: list[tuple[str, float, float]]) -> None:
    """Real pointer input: ``("move"|"down"|"up", x, y)`` in CSS pixels of the viewport."""
    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    ab = ActionBuilder(browser, duration=30)
    for kind, x, y in steps:
        ab.pointer_action.move_to_location(int(x), int(y))
        if kind == "down":
            ab.pointer_action.pointer_down()
        elif kind == "up":
            ab.pointer_action.pointer_up()
    ab.perform()


def _rolling(s: dict[str, Any]) -> bool:
    return s["phase"] == "task" and any(b["state"] == "rolling" for b in s["balls"])


def catch_and_place(browser: Any, timeout: float = 8.0) -> bool:
    """Catch the next rolling ball just ahead of it and carry it to its basket; False when
    none rolled within ``timeout`` or the catch failed (the ball got past)."""
    try:
        st = _wait(browser, "a ball rolls", _rolling, timeout)
    except AssertionError:
        return False
    ball = next(b for b in st["balls"] if b["state"] == "rolling")
    ahead = browser.execute_script("return window.mimicsGame.toClient(arguments[0], 0.27);",
                                   ball["x"])  # fmt: skip
    caught = st["counts"]["caught"]
    _pointer(browser, [("move", ahead[0], ahead[1]), ("down", ahead[0], ahead[1])])
    try:
        st = _wait(browser, "caught", lambda s: s["counts"]["caught"] > caught, 6)
    except AssertionError:
        _pointer(browser, [("up", ahead[0], ahead[1])])
        return False
    carried = next(b for b in st["balls"] if b["state"] == "carried")
    bx, by = carried["basketClientX"], carried["basketClientY"]
    _pointer(browser, [("move", (ahead[0] + bx) / 2, (ahead[1] + by) / 2), ("up", bx, by)])
    return True
