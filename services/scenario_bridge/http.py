"""HTTP on the bridge's port: which request gets which page, as a pure core.

The bridge's WebSocket server answers plain HTTP GETs too (``service.py`` calls
:func:`route` from websockets' ``process_request`` hook): the game page, the console
page, their static files, and the console's API (``/api/...``, answered by
``console.ConsoleApi``; :func:`route` only says so, with :class:`ApiCall`).

========================  =============================================================
``/``, ``/game``          ``web/game.html``: the ball game (``game.js``)
``/console``              ``web/console.html``: the therapist's console
``/static/<name>``        one of :data:`STATIC` (a fixed whitelist), or ``levels.json``,
                          generated from ``common.ball_game`` on each request (the
                          game's level table and table geometry: one source, Python's)
``/api/<...>``            :class:`ApiCall` (the shell awaits the console's API)
anything else             404; a method other than GET 405; a target over
                          :data:`MAX_TARGET` characters 414
========================  =============================================================

A file's name on disk is always one of the constants below, never text from the
request, so no path from a request reaches the filesystem (``..``, ``%2e%2e``,
absolute paths and backslashes are simply not in the whitelist). Every answer says
``Cache-Control: no-store`` (a page must never run an old ``game.js`` against a new
bridge) and ``X-Content-Type-Options: nosniff``; the game page also carries a
Content-Security-Policy that allows only this origin.

**Who may open the game's WebSocket** (:func:`origin_allowed`): a browser always sends the
page's ``Origin`` with a WebSocket handshake, so a page of another site open in the patient's
browser could otherwise play (or hijack) the session; a native game (Unity, the simulated
game) sends none. Allowed: no ``Origin``, the bridge's own origin (the page it served:
``Origin`` ``http(s)://`` + the request's ``Host``), and the origins of the setting
``allowed_origins``; any other is refused with 403 before the handshake. "The request's
``Host``" must also be one of the bridge's own names (:func:`bridge_hosts`: its bind address,
the loopback names, the machine's names and the setting ``allowed_hosts``), for every request
(421 otherwise): a hostile page whose own name was made to resolve to the bridge (DNS
rebinding) sends its own name as ``Host`` and ``Origin``. ``/api`` refuses a request another
site's page made (``Sec-Fetch-Site``: :func:`cross_site`), the token notwithstanding.

No zenoh, no asyncio (the shell does the awaiting).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

from common import game_protocol as p
from common.ball_game import GAME_LEVELS, TaskGeometry, level_spec

__all__ = [
    "MAX_TARGET",
    "PAGES",
    "STATIC",
    "WEB_DIR",
    "ApiCall",
    "HttpReply",
    "bridge_hosts",
    "cross_site",
    "host_allowed",
    "levels_json",
    "origin_allowed",
    "route",
]

WEB_DIR = Path(__file__).parent / "web"
MAX_TARGET = 2048  # characters of path and query; a console URL is ~100
MAX_QUERY_FIELDS = 16

_HTML = "text/html; charset=utf-8"
_JS = "text/javascript; charset=utf-8"
_CSS = "text/css; charset=utf-8"
_JSON = "application/json"
_TEXT = "text/plain; charset=utf-8"

#: the pages: request path → file in web/
PAGES: dict[str, str] = {"/": "game.html", "/game": "game.html", "/console": "console.html"}
#: the static files: name after /static/ → (file in web/, content type)
STATIC: dict[str, tuple[str, str]] = {
    "game.js": ("game.js", _JS),
    "style.css": ("style.css", _CSS),
    "console.js": ("console.js", _JS),
    "console.css": ("console.css", _CSS),
}
_TYPES = {".html": _HTML, ".js": _JS, ".css": _CSS}
# only this origin: the page's own scripts and styles, its WebSocket back to the bridge
_GAME_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self' ws: wss:; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)

_CONSOLE_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)


@dataclass(frozen=True, slots=True)
class HttpReply:
    """What to answer: status, content type, body, extra headers."""

    status: int
    content_type: str
    body: bytes
    headers: tuple[tuple[str, str], ...] = ()

    def all_headers(self) -> list[tuple[str, str]]:
        """Every header to send (the shell adds Content-Length and Connection)."""
        return [
            ("Content-Type", self.content_type),
            ("Cache-Control", "no-store"),
            ("X-Content-Type-Options", "nosniff"),
            ("Referrer-Policy", "no-referrer"),
            *self.headers,
        ]


@dataclass(frozen=True, slots=True)
class ApiCall:
    """A console API request: the path (``/api/...``) and its query (last value wins)."""

    path: str
    query: dict[str, str] = field(default_factory=dict)


def _plain(status: int, text: str) -> HttpReply:
    return HttpReply(status, _TEXT, (text + "\n").encode())


def levels_json(
    levels: tuple[int, int] = GAME_LEVELS, geometry: TaskGeometry | None = None
) -> bytes:
    """The game's level table (``level_spec``) and table geometry, as the page reads them."""
    g = geometry or TaskGeometry()
    lo, hi = levels
    doc = {
        "protocol": p.PROTOCOL_VERSION,
        "levels": [lo, hi],
        "table": [
            {
                "level": s.level,
                "speed_m_s": s.speed_m_s,
                "radius_m": s.radius_m,
                "half_range_m": s.half_range_m,
                "interval_s": s.interval_s,
            }
            for s in (level_spec(lv, levels) for lv in range(lo, hi + 1))
        ],
        "geometry": {
            "y_far": g.y_far,
            "y_centre": g.y_centre,
            "y_catch": g.y_catch,
            "catch_radius": g.catch_radius,
            "baskets": [[b[0], b[1]] for b in g.baskets],
            "basket_radius": g.basket_radius,
            "home": [g.home[0], g.home[1]],
            "carry_timeout_s": g.carry_timeout_s,
            "iti_s": g.iti_s,
            "first_spawn_s": g.first_spawn_s,
        },
        "pointer": {"batch_s": 0.05, "max_samples": p.MAX_POINTER_SAMPLES},
    }
    return json.dumps(doc).encode()


def _file(name: str, content_type: str, extra: tuple[tuple[str, str], ...] = ()) -> HttpReply:
    try:
        body = (WEB_DIR / name).read_bytes()
    except OSError:  # a whitelisted file not shipped (yet): absent, not an error page
        return _plain(404, "not found")
    return HttpReply(200, content_type, body, extra)


def route(method: str, target: str) -> HttpReply | ApiCall:
    """The answer to ``method target`` (target: path and query, as in the request line)."""
    if method != "GET":
        return HttpReply(405, _TEXT, b"only GET\n", (("Allow", "GET"),))
    if len(target) > MAX_TARGET:
        return _plain(414, "request target too long")
    try:
        parts = urlsplit(target)
    except ValueError:
        return _plain(400, "bad request target")
    path = parts.path
    if path.startswith("/api/"):
        try:
            pairs = parse_qsl(parts.query, keep_blank_values=True, max_num_fields=MAX_QUERY_FIELDS)
        except ValueError:
            return _plain(400, "too many query fields")
        return ApiCall(path=path, query=dict(pairs))
    page = PAGES.get(path)
    if page is not None:
        csp = _GAME_CSP if page == "game.html" else _CONSOLE_CSP
        return _file(page, _TYPES[".html"], (("Content-Security-Policy", csp),))
    if path.startswith("/static/"):
        name = path[len("/static/") :]
        if name == "levels.json":
            return HttpReply(200, _JSON, levels_json())
        entry = STATIC.get(name)
        if entry is not None:
            return _file(*entry)
    return _plain(404, "not found")


def bridge_hosts(names: tuple[str, ...], port: int) -> frozenset[str]:
    """The ``host:port`` names the bridge answers to: ``names`` (the bind address, the
    machine's names, ``allowed_hosts``) and the loopback ones, lower case; IPv6 bracketed."""
    out = {"127.0.0.1", "localhost", "[::1]"}
    for n in names:
        n = n.strip().lower().rstrip(".")
        if n and n not in ("0.0.0.0", "::"):
            out.add(f"[{n}]" if ":" in n and not n.startswith("[") else n)
    # a Host without a port is a client that left the port out (a browser never does, at a
    # port other than 80): the name is what rebinding fakes, and the name is checked
    return frozenset({*(f"{n}:{port}" for n in out), *out})


def host_allowed(host: str | None, hosts: frozenset[str]) -> bool:
    """Is the request's ``Host`` one of the bridge's own names? A page whose name was made to
    point at the bridge (DNS rebinding) sends its own name, which is not."""
    return host is not None and host.strip().lower() in hosts


def origin_allowed(
    origin: str | None, host: str | None, allowed: tuple[str, ...] = (),
    hosts: frozenset[str] | None = None,
) -> bool:  # fmt: skip
    """May a WebSocket handshake with this ``Origin`` (None: not sent) and ``Host`` play?
    See the module docstring. With ``hosts`` (:func:`bridge_hosts`), the bridge's own page
    is one served under one of the bridge's own names, not any name that resolves to it."""
    if origin is None:
        return True  # not a browser: a native game
    origin = origin.strip().rstrip("/").lower()
    if origin in {a.strip().rstrip("/").lower() for a in allowed}:
        return True
    parts = urlsplit(origin)
    if parts.scheme not in ("http", "https") or not host or parts.path or parts.query:
        return False
    if hosts is not None and parts.netloc not in hosts:
        return False
    return parts.netloc == host.strip().lower()


def cross_site(fetch_site: str | None) -> bool:
    """A browser's request that another site's page made (``Sec-Fetch-Site``): refused on
    ``/api`` (a GET with a side effect must not be reachable by an ``<img>`` elsewhere)."""
    return fetch_site is not None and fetch_site.strip().lower() not in ("same-origin", "none")
