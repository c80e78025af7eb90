"""The bridge's HTTP routing core (``services/scenario_bridge/http.py``): the whitelist, 404,
content types, no path from a request on the filesystem, and the one level table."""

from __future__ import annotations

import json

import pytest

from common.ball_game import GAME_LEVELS, TaskGeometry, level_spec
from services.scenario_bridge import http
from services.scenario_bridge.http import ApiCall, HttpReply


@pytest.mark.parametrize(
    ("target", "ctype", "needle"),
    [
        ("/", "text/html", b"/static/game.js"),
        ("/game", "text/html", b"/static/game.js"),
        ("/game?token=x", "text/html", b"<canvas"),
        ("/static/game.js", "text/javascript", b"window.mimicsGame"),
        ("/static/style.css", "text/css", b"canvas"),
        ("/static/levels.json", "application/json", b'"table"'),
    ],
)
def test_whitelisted_files_are_served_with_their_content_type(
    target: str, ctype: str, needle: bytes
) -> None:
    reply = http.route("GET", target)
    assert isinstance(reply, HttpReply) and reply.status == 200
    assert reply.content_type.startswith(ctype) and needle in reply.body
    headers = dict(reply.all_headers())
    assert headers["Cache-Control"] == "no-store" and headers["X-Content-Type-Options"] == "nosniff"


@pytest.mark.parametrize(
    "target",
    [
        "/static/../service.py", "/static/%2e%2e/service.py", "/static/..%2Fhttp.py",
        "/static/./game.js", "/static//game.js", "/static/game.js/", "/static/Game.js",
        "/static/http.py", "/static/", "/static", "/web/game.js", "/game.html",
        "/static/C:\\windows", "/../etc/passwd", "//etc/passwd", "/favicon.ico",
        "/static/game.js\x00", "/console/../service.py",
    ],
)  # fmt: skip
def test_anything_off_the_whitelist_is_404(target: str) -> None:
    reply = http.route("GET", target)
    assert isinstance(reply, HttpReply) and reply.status == 404, target


def test_only_get_and_bounded_targets() -> None:
    post = http.route("POST", "/game")
    assert isinstance(post, HttpReply) and post.status == 405
    long = http.route("GET", "/" + "a" * (http.MAX_TARGET + 1))
    assert isinstance(long, HttpReply) and long.status == 414


def test_the_api_is_delegated_with_its_query() -> None:
    call = http.route("GET", "/api/control?name=controller&value=ada&token=t&value=rl")
    assert call == ApiCall("/api/control", {"name": "controller", "value": "rl", "token": "t"})
    flood = http.route("GET", "/api/state?" + "&".join(f"a{i}=1" for i in range(100)))
    assert isinstance(flood, HttpReply) and flood.status == 400


def test_no_name_on_disk_comes_from_a_request() -> None:
    """Every file the router can read is a constant of the module."""
    names = set(http.PAGES.values()) | {f for f, _ in http.STATIC.values()}
    assert all("/" not in n and "\\" not in n and not n.startswith(".") for n in names)
    for n in names - {"console.html", "console.js", "console.css"}:  # helper C's, shipped apart
        assert (http.WEB_DIR / n).is_file(), n


def test_the_page_reads_pythons_level_table_and_has_none_of_its_own() -> None:
    doc = json.loads(http.levels_json())
    lo, hi = GAME_LEVELS
    assert doc["levels"] == [lo, hi] and len(doc["table"]) == hi - lo + 1
    for row in doc["table"]:
        s = level_spec(row["level"])
        assert (row["speed_m_s"], row["radius_m"], row["half_range_m"], row["interval_s"]) == (
            s.speed_m_s, s.radius_m, s.half_range_m, s.interval_s
        )  # fmt: skip
    g = TaskGeometry()
    assert doc["geometry"]["baskets"] == [[b[0], b[1]] for b in g.baskets]
    assert doc["geometry"]["y_far"] == g.y_far and doc["geometry"]["y_catch"] == g.y_catch
    js = (http.WEB_DIR / "game.js").read_text()
    assert "/static/levels.json" in js
    # the page takes speed, size, spread and interval from the table it fetched
    for field in ("speed_m_s", "radius_m", "half_range_m", "interval_s"):
        assert f"sp.{field}" in js, field
