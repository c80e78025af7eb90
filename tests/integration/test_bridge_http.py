"""The bridge's port also speaks HTTP (the game page, its files, the console's API), and
the game's pointer becomes ``raw/pointer`` on the bus, with the gap flag on dropped frames."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator

import msgspec
import numpy as np
from websockets.asyncio.client import connect

from common import game_protocol as p
from common import messages as m
from common.ball_game import GAME_LEVELS, level_spec
from common.bus import Bus
from common.config import StationConfig
from common.keys import Keys
from common.service import run_service
from services.scenario_bridge.service import ScenarioBridge


async def _get(port: int, target: str, method: str = "GET") -> tuple[int, dict[str, str], bytes]:
    """One raw HTTP request, exactly as written (no client normalises the path)."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(f"{method} {target} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
    await writer.drain()
    async with asyncio.timeout(5):
        raw = await reader.read()  # the bridge closes after each answer
    writer.close()
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1]) if lines[0] else 0
    headers = {k.lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:])}
    return status, headers, body


@contextlib.asynccontextmanager
async def _bridge(
    bus: Bus, station: StationConfig, **settings: object
) -> AsyncIterator[tuple[Keys, int]]:
    config = msgspec.structs.replace(
        station, service={"scenario_bridge": {"port": 0, "wait_for": [], **settings}}
    )
    k = config.keys()
    watch = bus.watch_alive(k.health("scenario_bridge"))
    stop = asyncio.Event()
    runner = asyncio.create_task(
        run_service(ScenarioBridge, config, stop=stop, install_signals=False)
    )
    try:
        assert (await watch.next(15))[1] is True
        r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        yield k, int(r[0].message.settings["port"])
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_the_bridge_serves_the_game_its_files_and_nothing_else(
    bus: Bus, station: StationConfig
) -> None:
    async with _bridge(bus, station, console_token="s3cret") as (_k, port):
        for target in ("/", "/game", "/game?x=1"):
            status, headers, body = await _get(port, target)
            assert status == 200 and headers["content-type"].startswith("text/html")
            assert b"/static/game.js" in body and headers["cache-control"] == "no-store"
            assert "default-src 'self'" in headers["content-security-policy"]
        status, headers, body = await _get(port, "/static/game.js")
        assert status == 200 and headers["content-type"].startswith("text/javascript")
        assert b"window.mimicsGame" in body
        status, headers, _ = await _get(port, "/static/style.css")
        assert status == 200 and headers["content-type"].startswith("text/css")
        # the level table is Python's, generated on request
        status, headers, body = await _get(port, "/static/levels.json")
        assert status == 200 and headers["content-type"] == "application/json"
        table = json.loads(body)["table"]
        assert [row["speed_m_s"] for row in table] == [
            level_spec(lv).speed_m_s for lv in range(GAME_LEVELS[0], GAME_LEVELS[1] + 1)
        ]
        for hostile in (
            "/static/../service.py",
            "/static/%2e%2e/service.py",
            "/static/..%2fservice.py",
            "/static//etc/passwd",
            "/static/web/game.js",
            "/../../etc/passwd",
            "/static/",
            "/service.py",
            "/static/game.js/",
            "/static/GAME.JS",
            "/static/game.js%00.css",
            "/" + "a" * 3000,
        ):
            status, _, body = await _get(port, hostile)
            assert status in (404, 414), hostile
            assert b"import" not in body and b"root:" not in body, hostile
        # the console's API: never without its token
        for target in (
            "/api/state",
            "/api/state?token=wrong",
            "/api/control?name=controller&value=manual",
        ):
            status, _, _ = await _get(port, target)
            assert status in (403, 503), target
        status, _, _ = await _get(port, "/api/state?token=s3cret")
        assert status in (200, 503)
        # the WebSocket on the same port still works, at any path a game used
        async with connect(f"ws://127.0.0.1:{port}") as ws:
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            assert isinstance(p.decode_bridge(await asyncio.wait_for(ws.recv(), 5)), p.Welcome)


async def test_pointer_frames_become_raw_pointer_chunks_with_the_gap_flag(
    bus: Bus, station: StationConfig
) -> None:
    k = station.keys()
    raw = bus.subscribe(k.raw("pointer"), m.SampleChunk, delivery="fifo", maxlen=1000)
    async with _bridge(bus, station, pointer_rate=60.0) as (k, port):
        info = await bus.query(k.info("pointer"), m.StreamInfo, timeout=3)
        si = info[0].message
        assert (si.kind, si.channels, si.units, si.rate) == (
            "pointer",
            ["x", "y", "gap"],
            ["m", "m", "1"],
            60.0,
        )
        async with connect(f"ws://127.0.0.1:{port}") as ws:
            # before hello a pointer frame is refused like any other frame
            await ws.send(p.encode(p.Pointer(samples=[(0.0, 0.0, 0.2)])))
            err = p.decode_bridge(await asyncio.wait_for(ws.recv(), 5))
            assert isinstance(err, p.Error) and err.code == "state"
            await ws.send(p.encode(p.Hello(game="test", protocol=1, levels=(1, 7))))
            assert isinstance(p.decode_bridge(await asyncio.wait_for(ws.recv(), 5)), p.Welcome)
            # 0.9 s of a 60 fps page, in 50 ms batches, with frames 20..29 dropped; sent
            # faster than real time (the mapping is made at the first frame; samples may
            # be up to 10 s behind the station's now, not 1 s ahead)
            t = [5.0 + i / 60 for i in range(54) if not 20 <= i < 30]
            for i in range(0, len(t), 3):
                await ws.send(
                    p.encode(p.Pointer(samples=[(s, 0.1 * (s - 5.0), 0.3) for s in t[i : i + 3]]))
                )
            # a hostile batch: non-finite cannot be sent in JSON, but too many samples can
            await ws.send(json.dumps({"type": "pointer", "samples": [[7.0, 0, 0]] * 65}))
            err = p.decode_bridge(await asyncio.wait_for(ws.recv(), 5))
            assert isinstance(err, p.Error) and err.code == "invalid"
            # out of order: refused and counted, not published
            await ws.send(p.encode(p.Pointer(samples=[(5.1, 0.0, 0.3)])))
            rows: list[np.ndarray] = []
            firsts: list[int] = []
            async with asyncio.timeout(5):
                while sum(len(r) for r in rows) < 50:
                    chunk = await raw.next(5)
                    assert chunk.device == "pointer" and chunk.rate == 60.0
                    firsts.append(chunk.first_sample)
                    rows.append(chunk.data.to_numpy())
            data = np.concatenate(rows)
            assert firsts == sorted(firsts)
            gap = data[:, 2]
            assert gap.any() and gap.sum() < 10, "the dropped frames, and only they, flagged"
            assert not gap[:15].any() and not gap[-15:].any()
            # x = 0.1 (t - 5) is linear: interpolated exactly, across the hole too
            assert np.all(np.diff(data[:, 0]) > 0) and np.allclose(data[:, 1], 0.3)
            r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
            ctl = r[0].message.settings
            assert "out_of_order:1" in ctl["pointer_refused"]
            assert int(ctl["pointer_samples"]) == len(t) and ctl["pointer_clock"]
            # haptics' assistance comes back to this game (it sent its pointer)
            pub = bus.publisher(k.haptics_assistance(), m.AssistanceState, congestion="drop")
            assert await pub.wait_matched(5)
            state = m.AssistanceState(
                seq=0, t_ns=0, stiffness=120.0, completion_time=1.2, force=6.0,
                force_max=40.0, intent_target=1, intent_probability=0.8,
            )  # fmt: skip
            async with asyncio.timeout(5):
                while True:
                    pub.put(state)
                    with contextlib.suppress(TimeoutError):
                        frame = p.decode_bridge(await asyncio.wait_for(ws.recv(), 0.2))
                        if isinstance(frame, p.Assistance):
                            break
            assert (frame.target, frame.force, frame.force_max) == (1, 6.0, 40.0)
            assert (frame.target_x, frame.target_y) == (0.25, 0.10)
            assert frame.probability == 0.8 and frame.t is not None


async def test_a_page_of_another_origin_cannot_open_the_game(
    bus: Bus, station: StationConfig
) -> None:
    """A browser sends its page's Origin with the WebSocket handshake: another site's page is
    refused (403, counted) before any frame, the bridge's own page and a listed origin play,
    and a native game (no Origin) plays as before."""
    async with _bridge(bus, station, allowed_origins=["https://games.lab.example"]) as (k, port):
        url = f"ws://127.0.0.1:{port}"
        hello = p.encode(p.Hello(game="test", protocol=1, levels=(1, 7), replace=True))
        for origin in (f"http://127.0.0.1:{port}", "https://games.lab.example", None):
            extra = {} if origin is None else {"origin": origin}
            async with connect(url, **extra) as ws:  # type: ignore[arg-type]
                await ws.send(hello)
                assert isinstance(p.decode_bridge(await ws.recv()), p.Welcome), origin
        for origin in ("https://evil.example", f"http://127.0.0.1:{port + 1}", "null"):
            try:
                async with connect(url, origin=origin):  # type: ignore[arg-type]
                    raise AssertionError(f"{origin} was let in")
            except Exception as exc:  # the handshake is refused: no frame was exchanged
                assert "403" in str(exc), (origin, exc)
        r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        assert r[0].message.settings["origins_refused"] == "3"


async def test_a_rebound_host_name_and_another_sites_request_are_refused(
    bus: Bus, station: StationConfig
) -> None:
    """DNS rebinding: a hostile page whose own name now resolves to the bridge sends its own
    name as Host and Origin: every request for a name that is not the bridge's is refused
    (421), its WebSocket too; ``allowed_hosts`` names another one. A console call another
    site's page makes (an ``<img>`` with a leaked token) is refused by Sec-Fetch-Site."""
    async with _bridge(bus, station, allowed_hosts=["bed1.lab"]) as (k, port):
        async def get(host: str, target: str = "/game", extra: str = "") -> int:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(f"GET {target} HTTP/1.1\r\nHost: {host}\r\n{extra}\r\n".encode())
            await writer.drain()
            async with asyncio.timeout(5):
                raw = await reader.read()
            writer.close()
            return int(raw.split(b" ", 2)[1])

        assert await get(f"evil.example:{port}") == 421
        assert await get(f"127.0.0.1:{port}") == 200
        assert await get(f"bed1.lab:{port}") == 200  # allowed_hosts
        assert await get(f"localhost:{port + 1}") == 421  # another port: another site
        api = "/api/state?token=whatever"
        assert await get(f"127.0.0.1:{port}", api, "Sec-Fetch-Site: cross-site\r\n") == 403
        upgrade = ("Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
                   "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n")  # fmt: skip
        rebound = f"Origin: http://evil.example:{port}\r\n"
        assert await get(f"evil.example:{port}", "/", upgrade + rebound) == 421
        r = await bus.query(k.control("scenario_bridge"), m.ControlReply, timeout=3)
        assert int(r[0].message.settings["hosts_refused"]) >= 2
