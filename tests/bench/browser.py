"""The browser game in headless Chromium against a real bridge: frame rate, pointer latency, drops.

Run with ``make bench`` or ``.venv/bin/python tests/bench/browser.py [--quick] [--out FILE]``.

One headless Chromium (``tests/browser/conftest.py``: its flags, its driver, a fresh
profile), one real bridge on a real zenoh router (``tests/browser/bridge_thread.py``, clock
scale 1, one task period long enough for everything: a 1 s rest, then a 600 s period the
bench ends early), and a script the bench puts into every page before the page's own
(``Page.addScriptToEvaluateOnNewDocument``). That script

- records every animation frame's timestamp (its own ``requestAnimationFrame`` loop,
  registered before the game's, so it runs first in every frame the game draws);
- plays: a bot that moves the pointer every frame (``PointerEvent`` dispatched on the
  canvas; the game reads them as it reads a mouse), chases the rolling ball, presses on
  it, carries it round for 2.5 s and lets go over its basket, so that a ball is on the
  screen most of the time and ``ball_*`` frames flow as with a person;
- wraps ``WebSocket`` to note, per game connection, when it was made, opened, welcomed
  (and whether ``resumed``) and closed, and every ``pointer`` frame the page sends (its
  text and ``performance.now()`` at the send).

The bench also taps ``raw/pointer`` and ``game/events`` with raw zenoh callbacks on the
bridge thread's peer session (``time.time_ns()`` when zenoh hands the sample over: its
arrival on the bus, before any asyncio hop), and reads the bridge's control fields.

Figures
-------

**Frame rate.** From the page's animation-frame timestamps over the measuring window
(10 s, ``--quick`` 6 s) of a task period with the bot playing, the pointer stream and the
echo socket below running: mean = frames ÷ time, p5 = 5th percentile of the per-frame
rate (1 / frame interval), and frames longer than 1.5 intervals. The game's own 1 s
counter (``mimicsGame.fps``) is sampled every second alongside. Baseline: an empty canvas
page (a full-window canvas cleared every frame, nothing else) in the same browser, before
and after the game.

**Pointer → bus latency.** For every pointer sample ``[t, x, y]`` the page sent in the
window, ``t`` its frame time (``performance.now()/1000``), the bridge's grid times map
back to the page's clock through its control field ``pointer_clock`` = ``t0,T0``
(browser s, station ns: ``b = t0 + (T - T0)/1e9`` at scale 1, the exact inverse of what
the bridge applied). The chunk that contains a sample is the one whose span (after the
previous chunk's last grid point, up to its own last) holds ``t``: the chunk with the
first grid point at or after ``t``, i.e. the moment the uniform stream on the bus has
reached the sample's time (the bridge never extrapolates). **sample → bus** = that
chunk's arrival (bench clock) − ``timeOrigin + t`` (page clock) moved onto the bench
clock. Two parts are shown: **sample → frame sent** (page clock only: the wait for the
~50 ms batch) and **frame sent → its chunk** (the frame's own chunk: wire, the bridge's
handler, the resampler, zenoh and the router). When a sample is the last of its batch the
grid point after it needs the next batch, hence a tail of one more batch period.

*The clocks.* The page's wall clock is ``performance.timeOrigin + performance.now()``
(Chromium coarsens ``now()`` to 0.1 ms here, the page not being cross-origin isolated);
the bench's is ``time.time_ns()``, which is also the station clock at scale 1 (the
bridge stamps and maps on it). Their offset θ is measured, not assumed, NTP-style over a
WebSocket echo: the page sends a numbered message to a plain ``websockets`` echo server in
a thread of the bench (20 Hz, the pointer frames' size and pace), the server notes its
``time_ns()`` on receipt and answers; θ = server time − the midpoint of the page's send
and receive. Each exchange bounds its own error by half its round trip; θ is the median
over the 5 % fastest exchanges (at least 5), its error bound half the slowest round trip
of those plus the 0.1 ms of the page's timer (±0.35–0.95 ms in the runs so far; printed:
a bound, the real error is presumably much smaller, as the two directions of a loopback
WebSocket are alike). Every cross-clock figure is
uncertain by that bound; page-only and bench-only figures are not. The bridge's own
mapping is late by the first frame's trip (``pointer_clock``'s T0 is when that frame
*arrived*): printed as **mapping late by**, so that **arrival − grid time** (what a
consumer on the bus can compute alone) reads low by that much.

Baseline: the same echo's **one-way** page → Python server (cross-clock, so this is
≈ RTT/2 by θ's construction: read it with the RTT) and its **round trip** (page clock
only). Also the bridge's publisher stamp → arrival (one clock: the zenoh/router hop).

**A dropped connection.** In the same task period, alternating, ``--drops`` (6) times
each, at a random moment of a ball's cycle (1.2–5 s after the last resume):

- ``close``: the page closes its socket (``mimicsGame.drop()``, code 4000), as a flaky
  network or the browser would;
- ``reset``: the kernel aborts the page's TCP connection (``ss -K``, the browser's side:
  it sees an abort, the bridge a RST), as a broken path does. Without ``ss -K`` (not
  root, or a kernel without ``INET_DIAG_DESTROY``) this kind is skipped, said so.

(Chromium's DevTools offline emulation, ``Network.emulateNetworkConditions``, is no way
to drop it: tried on Chromium 156, an open WebSocket stays up and keeps sending.)

**resume** = the drop → the page's ``welcome`` with ``resumed=true`` (page clock; for
``reset`` the drop is the bench's time just before ``ss``, moved by θ, so its *noticed*
includes up to ``ss``'s own run, 5–15 ms, printed in the JSON as ``ss_ms``), split into
*noticed* (→ the close event), *backoff + connect* (→ the new socket's open; the page
waits 0.25 s before its first retry) and *hello* (→ the welcome). **data back** = the
drop → the first ``raw/pointer`` chunk of the new connection on the bus. Baseline: a
bare WebSocket open to the echo server (no bridge, no backoff). **ball frames lost** =
``ball_*`` frames the page produced between the drop and the new socket's open (its
counts then; the game sends only on an open socket and does not queue); checked against
the totals: page counts − ``game/events`` received. **grid missing / gap** = grid points
the bus never carried across the drop (a jump of ``first_sample``) and grid points
flagged ``gap`` near it; **frames w/o sample** = animation frames from the drop to the
welcome whose sample never left the page; **sent, lost** = samples the page sent on the
old connection after the last one that made it into the grid (in flight when it broke);
**seq gaps** = ``raw/pointer`` messages missing on the bus (their ``seq``).

Nothing is asserted. Every process the bench starts ends with it: Chromium and its
driver (``quit``), the router and the bridge (in-process, ``BridgeThread.stop``), the echo
thread; a watchdog (``--timeout``, 300 s) ends a run that hangs, through the same clean-up.

Figures (2026-12-18, the 2-core VM)
-----------------------------------

The last full run (71 s; load 1.2–1.6, another engineer's browser station test running
alongside); the ranges are over five full runs that day (48–71 s each: the drops' random
waits are ~30 s of it; ``--quick`` ~30 s):

=================================================  ======================================
frame rate, game, mean / p5 fps                    60.0 / 59.5 (p5 59.5–59.9 over the runs)
frame rate, empty canvas, mean / p5 fps            60.0 / 59.5–59.9, before and after
pointer sample → bus, p50 / p95 ms (600 samples)   37.8 / 69.4 (35.6–37.8 / 68.4–69.4)
- sample → frame sent (the page's batching)        18.2 / 50.5
- frame sent → its chunk on the bus                2.5 / 5.0 (p50 1.3–2.5)
- bridge publish → arrival (zenoh, router)         0.7 / 2.7
baseline: echo one-way / round trip, p50 ms        0.43 / 0.80 (0.37–0.75 / 0.70–2.15)
clock offset θ, ms                                 +0.09 ± 0.40 (−0.18…+0.09, ± 0.35–0.95)
each connection's mapping late by, p50 / max ms    0.42 / 3.65
resume, close, median / max ms (6 drops)           256 / 263 (every max ≤ 265)
resume, reset, median / max ms (6 drops)           263 / 264 (one of the 30: 347 ms)
- backoff + connect, median ms                     253–255 (the 250 ms retry)
- hello → welcome, median ms                       0.8–1.2
baseline: a bare WebSocket open, p50 ms            2.8–3.7 (the echo server)
data back on raw/pointer after the drop, ms        261–340 (430 with the 347 ms resume)
ball frames lost                                   0 of 45 (6 in the 60 drops of 5 runs)
frames without a sample, per drop                  15–16 (19 with the 347 ms resume)
raw/pointer seq gaps                               0
=================================================  ======================================

The 347 ms resume: the page noticed the abort 58 ms late (the machine busy with another
test's browser) and sent 2 samples into the dead socket meanwhile.

Reading them:

- Headless Chromium paces its frames at 60 Hz and the game keeps that pace: no frame
  over 16.8 ms in any run, the same as the empty canvas. This says the page's own work
  per frame fits (software canvas, ``--disable-gpu``); it says nothing of a real display.
- The pointer's latency is the batching: ~50 ms batches (3, sometimes 4, frames) make
  ~17 ms median of waiting in the page, and a sample after its batch's last grid point
  waits for the next batch (the p95 ≈ one batch + a frame). The wire, the bridge, the
  resampler and zenoh add ~2 ms (the echo baseline ~0.5 ms of it).
- A drop costs the page's first retry (0.25 s) and nothing else of note: the socket's
  close is seen in ~1 ms (close) or within ``ss``'s own run (reset), the new connection
  and hello take a few ms, the session is resumed every time. The pointer stream has a
  ~16-frame hole. It shows in one of two ways: when the page held samples taken before
  the drop (``held over`` 1–3: it sends them with its first batch after the welcome), the
  resampler interpolates across the hole and flags ~12 grid points ``gap`` (data back
  ~270 ms); when it held none, a new segment starts (``first_sample`` jumps by ~16 grid
  points) and its first grid point waits for a second sample (data back ~330 ms). No
  sample sent on a connection was lost but for the one slow abort above.
- Ball frames the page made while offline were lost (it did not queue them): about one
  in ten drops of 0.26 s, in the runs above. Since then the page keeps them in an outbox
  and sends them after the resume (``game.js: sendGame``), so the "ball lost" column now
  counts frames made while offline, held rather than lost: in a run of 10 + 10 drops after
  the change (2026-12-18) the page made 70 ball frames and all 70 reached ``game/events``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import machine, median, table, write_json

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common import messages as m  # noqa: E402
from tests.browser import conftest as harness  # noqa: E402
from tests.browser.bridge_thread import BridgeThread  # noqa: E402

# the whole bench runs in one task period at scale 1 (station s = wall s)
SETTINGS = {
    "rest_s": 1.0,
    "n_periods": 1,
    "period_s": 600.0,
    "answer_timeout_s": 60.0,
    "deadline_s": 60.0,
    "seed": 7,
}
ECHO_BYTES = 150  # about a pointer frame of three samples
# connected at least this long before the next drop, plus a random share of one ball cycle
# (interval_s at the start level, 4): a resume restarts the page's spawn timer, so a fixed
# wait would drop at the same moment of the game every time (the same ball frame lost)
SETTLE_S = 1.2
JITTER_S = 3.8
BALL_FRAMES = ("spawned", "caught", "placed", "missed")

# Runs in every document of the tab before its own scripts (CDP). No eval: the game's
# page forbids it (its CSP), and nothing here needs it.
INJECT = r"""
(() => {
  if (window.__bench) return;
  const B = (window.__bench = {
    raf: [], frames: [], conns: [], drops: [], echo: [], echoSent: {}, ballSent: 0,
    bot: true, botErrors: 0, botError: "", frozen: false,
  });
  const counts = () => (window.mimicsGame ? window.mimicsGame.counts : null);
  const OrigWS = window.WebSocket;
  const send = OrigWS.prototype.send;
  OrigWS.prototype.send = function (data) {
    if (this.__conn !== undefined && B.frozen) return undefined; // the end: nothing more goes
    if (this.__conn !== undefined && typeof data === "string") {
      const now = performance.now();
      if (data.startsWith('{"type":"pointer"')) B.frames.push([this.__conn, now, data]);
      else if (data.startsWith('{"type":"ball_')) B.ballSent += 1;
    }
    return send.call(this, data);
  };
  // the game's sockets (it makes them with `new WebSocket`); the bench's own use OrigWS
  class GameSocket extends OrigWS {
    constructor(url, protocols) {
      super(url, protocols);
      const c = { created: performance.now(), open: null, close: null, code: null,
        welcome: null, resumed: null, session: null, atOpen: null };
      this.__conn = B.conns.length;
      B.conns.push(c);
      this.addEventListener("open", () => { c.open = performance.now(); c.atOpen = counts(); });
      this.addEventListener("close", (e) => { c.close = performance.now(); c.code = e.code; });
      this.addEventListener("message", (e) => {
        if (c.welcome !== null || typeof e.data !== "string") return;
        if (!e.data.includes('"welcome"')) return;
        const f = JSON.parse(e.data);
        if (f.type !== "welcome") return;
        c.welcome = performance.now();
        c.resumed = f.resumed;
        c.session = f.session;
      });
    }
  }
  window.WebSocket = GameSocket;

  // the player: table metres, moved every frame, shown to the game as pointer events
  const P = { x: 0, y: 0.3, down: false, t: 0, carryUntil: 0 };
  const CARRY_S = 2.5;
  const toward = (tx, ty, speed, dt) => {
    const dx = tx - P.x, dy = ty - P.y, d = Math.hypot(dx, dy), step = speed * dt;
    if (d <= step) { P.x = tx; P.y = ty; return 0; }
    P.x += (dx / d) * step;
    P.y += (dy / d) * step;
    return d - step;
  };
  const bot = (t, balls, g) => {
    const canvas = document.getElementById("table");
    if (!canvas) return;
    const dt = P.t ? Math.min(0.05, t - P.t) : 0;
    P.t = t;
    const carried = balls.find((b) => b.state === "carried");
    const rolling = balls.find((b) => b.state === "rolling");
    let type = "pointermove";
    if (carried) {
      if (!P.carryUntil) P.carryUntil = t + CARRY_S;
      const [bx, by] = g.toTable(carried.basketClientX, carried.basketClientY);
      if (t < P.carryUntil) {
        const a = 2 * Math.PI * 0.6 * t; // a slow loop above the basket
        toward(bx + 0.07 * Math.cos(a), by + 0.14 + 0.05 * Math.sin(a), 0.5, dt);
      } else if (toward(bx, by, 0.8, dt) < 0.005) {
        type = "pointerup";
        P.down = false;
        P.carryUntil = 0;
      }
    } else if (rolling) {
      P.carryUntil = 0;
      const left = toward(rolling.x, rolling.y, 1.5, dt);
      if (!P.down && left < 0.02) { type = "pointerdown"; P.down = true; }
    } else {
      P.carryUntil = 0;
      if (P.down) { type = "pointerup"; P.down = false; }
      const a = 2 * Math.PI * 0.5 * t;
      toward(0.08 * Math.cos(a), 0.32 + 0.05 * Math.sin(a), 0.6, dt);
    }
    const [cx, cy] = g.toClient(P.x, P.y);
    canvas.dispatchEvent(new PointerEvent(type, { clientX: cx, clientY: cy,
      buttons: P.down ? 1 : 0, pointerId: 1, pointerType: "mouse", isPrimary: true,
      bubbles: true }));
  };
  const frame = (ts) => {
    const g = window.mimicsGame;
    let n = -1;
    if (g && g.spec) {
      const balls = g.balls;
      n = balls.length;
      if (B.bot) {
        try { bot(performance.now() / 1000, balls, g); }
        catch (e) { B.botErrors += 1; B.botError = String(e); }
      }
    }
    B.raf.push(ts, n);
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);

  B.drop = () => { B.drops.push([performance.now(), counts()]); window.mimicsGame.drop(); };
  B.startEcho = (url, size) => {
    const ws = new OrigWS(url);
    const pad = "x".repeat(size);
    let seq = 0;
    ws.onmessage = (e) => { B.echo.push([performance.now(), e.data]); };
    ws.onopen = () => {
      B.echoTimer = setInterval(() => {
        B.echoSent[seq] = performance.now();
        ws.send(`${seq} ${pad}`);
        seq += 1;
      }, 50);
    };
    B.echoWs = ws;
  };
  B.stopEcho = () => { clearInterval(B.echoTimer); if (B.echoWs) B.echoWs.close(); };
  B.openTimes = async (url, n) => {
    const out = [];
    for (let i = 0; i < n; i++) {
      const t0 = performance.now();
      const ws = new OrigWS(url);
      await new Promise((ok, fail) => { ws.onopen = ok; ws.onerror = () => fail("error"); });
      out.push(performance.now() - t0);
      const closed = new Promise((ok) => { ws.onclose = ok; });
      ws.close();
      await closed;
      // Chromium holds an endpoint ~10 ms after a close (WebSocketEndpointLockManager)
      await new Promise((ok) => setTimeout(ok, 50));
    }
    return out;
  };
})();
"""

EMPTY_PAGE = "data:text/html," + urllib.parse.quote(
    "<!doctype html><meta charset=utf-8><title>empty canvas</title>"
    "<style>html,body{margin:0;height:100%;overflow:hidden}canvas{display:block}</style>"
    "<canvas id=c></canvas><script>const c=document.getElementById('c'),"
    "x=c.getContext('2d');c.width=innerWidth;c.height=innerHeight;"
    "function f(){x.clearRect(0,0,c.width,c.height);requestAnimationFrame(f)}"
    "requestAnimationFrame(f)</script>"
)

STATE_JS = (
    "const g = window.mimicsGame, B = window.__bench; return g && {connected: g.connected,"
    " session: g.session, phase: g.phase, balls: g.balls.length, counts: g.counts,"
    " fps: g.fps, reconnects: g.reconnects, now: performance.now(),"
    " conns: B.conns.length, last: B.conns[B.conns.length - 1] || null};"
)


class Watchdog(BaseException):
    """The run overran ``--timeout``: raised in the main thread, cleaned up by finally."""


# -- the echo server (the latency baseline and the clock offset) ---------------------------


class Echo:
    """A plain ``websockets`` echo server on its own loop and thread: ``seq time_ns``."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.port = 0
        self.server: Any = None

    def start(self) -> Echo:
        self.thread.start()
        asyncio.run_coroutine_threadsafe(self._start(), self.loop).result(10)
        return self

    async def _start(self) -> None:
        from websockets.asyncio.server import serve

        self.server = await serve(self._echo, "127.0.0.1", 0)
        self.port = int(next(iter(self.server.sockets)).getsockname()[1])

    async def _echo(self, ws: Any) -> None:
        with contextlib.suppress(Exception):
            async for msg in ws:
                now = time.time_ns()  # first thing: the receipt, as the bridge's handler
                await ws.send(f"{str(msg).split(' ', 1)[0]} {now}")

    def stop(self) -> None:
        async def close() -> None:
            if self.server is not None:
                self.server.close()
                await self.server.wait_closed()

        try:
            asyncio.run_coroutine_threadsafe(close(), self.loop).result(10)
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(5)


# -- the bus, tapped ----------------------------------------------------------------------


class Tap:
    """A raw zenoh callback subscriber: ``(time.time_ns() on arrival, payload)``."""

    def __init__(self, session: Any, key: str) -> None:
        self.got: list[tuple[int, bytes]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: Any) -> None:
        now = time.time_ns()
        payload = sample.payload.to_bytes()
        with self._lock:
            self.got.append((now, payload))

    def snapshot(self) -> list[tuple[int, bytes]]:
        with self._lock:
            return list(self.got)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()


def pct(values: Any, q: float) -> float:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else float("nan")


def dist(values: Any) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"n": 0, "p50": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {
        "n": int(a.size),
        "mean": float(a.mean()),
        "p5": float(np.percentile(a, 5)),
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


# -- frame rate ---------------------------------------------------------------------------


def fps_stats(raf: list[float], t0: float, t1: float) -> dict[str, Any]:
    """Animation frames (flat ``[ts, balls, ts, balls, ...]``) with ``t0 <= ts <= t1``."""
    a = np.asarray(raf, dtype=float).reshape(-1, 2)
    a = a[(a[:, 0] >= t0) & (a[:, 0] <= t1)]
    ts, balls = a[:, 0], a[:, 1]
    if ts.size < 3:
        return {"frames": int(ts.size)}
    dt = np.diff(ts)
    rate = 1000.0 / dt
    med = float(np.median(dt))
    return {
        "frames": int(ts.size),
        "seconds": float((ts[-1] - ts[0]) / 1000.0),
        "mean_fps": float((ts.size - 1) * 1000.0 / (ts[-1] - ts[0])),
        "p5_fps": float(np.percentile(rate, 5)),
        "median_interval_ms": med,
        "p95_interval_ms": float(np.percentile(dt, 95)),
        "max_interval_ms": float(dt.max()),
        "long_frames": int((dt > 1.5 * med).sum()),
        "with_balls": float((balls > 0).mean()) if (balls >= 0).all() else None,
    }


def measure_empty(driver: Any, seconds: float) -> dict[str, Any]:
    driver.get(EMPTY_PAGE)
    time.sleep(1.0)  # the first frames of a page are its own start-up
    t0 = driver.execute_script("return performance.now();")
    time.sleep(seconds)
    t1 = driver.execute_script("return performance.now();")
    raf = driver.execute_script("return window.__bench.raf;")
    return fps_stats(raf, t0, t1)


# -- clock offset and latency ---------------------------------------------------------------


def clock_offset(echo: list[list[Any]], sent: dict[str, float], origin_ns: int) -> dict[str, Any]:
    """θ (ms) = bench clock − page wall clock, from the echo (module docstring)."""
    rows = []
    for t_recv, text in echo:
        seq, ns = str(text).split(" ")
        t_send = sent.get(seq)
        if t_send is None:
            continue
        server_ms = (int(ns) - origin_ns) / 1e6  # bench clock, ms after the page's origin
        rows.append((float(t_send), float(t_recv), server_ms))
    a = np.asarray(rows, dtype=float)
    rtt = a[:, 1] - a[:, 0]
    theta_i = a[:, 2] - (a[:, 0] + a[:, 1]) / 2
    fast = rtt <= np.sort(rtt)[max(5, rtt.size // 20) - 1]  # the 5 % fastest, at least 5
    theta = float(np.median(theta_i[fast]))
    return {
        "theta_ms": theta,
        "bound_ms": float(rtt[fast].max() / 2 + 0.1),
        "n": int(a.shape[0]),
        "rtt_ms": dist(rtt),
        # page send -> server receipt, on the bench clock through θ (≈ RTT/2 by θ's making)
        "one_way_ms": dist(a[:, 2] - theta - a[:, 0]),
    }


def parse_clock(text: str) -> tuple[float, int] | None:
    if not text:
        return None
    t0, big_t0 = text.split(",")
    return float(t0), int(big_t0)


def decode_chunks(got: list[tuple[int, bytes]]) -> list[tuple[int, m.SampleChunk]]:
    out = []
    for arrival, payload in got:
        with contextlib.suppress(m.MessageRejected):
            out.append((arrival, m.decode(payload, m.SampleChunk)))
    out.sort(key=lambda c: c[1].seq)
    return out


def grid(chunks: list[tuple[int, m.SampleChunk]]) -> dict[str, np.ndarray]:
    """Every grid point on the bus: station ns, x, y, gap, arrival ns, chunk index."""
    g_ns, xs, ys, gaps, arr, idx = [], [], [], [], [], []
    for k, (arrival, c) in enumerate(chunks):
        d = c.data.to_numpy()
        n = d.shape[0]
        g_ns.append(c.t0_ns + np.round(np.arange(n) * 1e9 / c.rate).astype(np.int64))
        xs.append(d[:, 0])
        ys.append(d[:, 1])
        gaps.append(d[:, 2])
        arr.append(np.full(n, arrival, dtype=np.int64))
        idx.append(np.full(n, k))
    cat = np.concatenate
    return dict(
        g_ns=cat(g_ns), x=cat(xs), y=cat(ys), gap=cat(gaps), arrival=cat(arr), chunk=cat(idx)
    )


def page_samples(frames: list[list[Any]], conn: int) -> dict[str, np.ndarray]:
    """The samples the page sent on connection ``conn``: t s, x, y, sent ms, frame index."""
    rows = []
    for k, (c, sent, text) in enumerate(frames):
        if c != conn:
            continue
        for t, x, y in json.loads(text)["samples"]:
            rows.append((t, x, y, sent, k))
    a = np.asarray(rows, dtype=float).reshape(-1, 5)
    return dict(t=a[:, 0], x=a[:, 1], y=a[:, 2], sent=a[:, 3], frame=a[:, 4].astype(int))


def latency(
    page: dict[str, Any],
    chunks: list[tuple[int, m.SampleChunk]],
    mapping: tuple[float, int],
    conn: int,
    theta: float,
    w0: float,
    w1: float,
) -> dict[str, Any]:
    """Pointer sample → bus, for the samples with frame time in [w0, w1] (page ms)."""
    origin_ns = page["origin_ns"]
    t0, big_t0 = mapping
    s = page_samples(page["frames"], conn)
    g = grid(chunks)
    # every grid point on the page's clock (s), and its chunk's arrival (page ms via θ)
    b = t0 + (g["g_ns"] - big_t0) / 1e9
    arrival_ms = (g["arrival"] - origin_ns) / 1e6 - theta
    keep = (s["t"] * 1000 >= w0) & (s["t"] * 1000 <= w1)
    t = s["t"][keep]
    cover = np.searchsorted(b, t, side="left")  # the first grid point at or after t
    ok = (cover > 0) & (cover < b.size)
    t, cover = t[ok], cover[ok]
    total = arrival_ms[cover] - t * 1000
    batching = s["sent"][keep][ok] - t * 1000
    # the chunk each frame produced: grid points after the previous frame's last sample,
    # up to its own last; frame sent -> that chunk's arrival
    frame_ids = np.unique(s["frame"][keep])
    wire = []
    for f in frame_ids:
        in_f = s["frame"] == f
        last = s["t"][in_f].max()
        before = s["t"][s["frame"] < f]
        prev = before.max() if before.size else -np.inf
        pts = np.nonzero((b > prev) & (b <= last))[0]
        if pts.size:
            wire.append(arrival_ms[pts].min() - s["sent"][in_f][0])
    # the grid against the samples: linear interpolation at every grid time in the window
    inw = (b * 1000 >= w0) & (b * 1000 <= w1) & (b > s["t"].min()) & (b < s["t"].max())
    err_x = np.interp(b[inw], s["t"], s["x"]) - g["x"][inw]
    err_y = np.interp(b[inw], s["t"], s["y"]) - g["y"][inw]
    # the bridge's own view: arrival − the sample's station time through the mapping
    station_ms = (big_t0 - origin_ns) / 1e6 + (t - t0) * 1000  # bench clock, ms
    own_view = (g["arrival"][cover] - origin_ns) / 1e6 - station_ms
    late = (big_t0 - origin_ns) / 1e6 - (t0 * 1000 + theta)
    hop = []
    for arrival, c in chunks:
        if w0 <= (arrival - origin_ns) / 1e6 - theta <= w1:
            hop.append((arrival - c.t_ns) / 1e6)
    gap_w = g["gap"][(b * 1000 >= w0) & (b * 1000 <= w1)]
    return {
        "samples": int(t.size),
        "sample_to_bus_ms": dist(total),
        "sample_to_sent_ms": dist(batching),
        "sent_to_chunk_ms": dist(wire),
        "arrival_minus_grid_time_ms": dist(own_view),
        "mapping_late_ms": float(late),
        "publish_to_arrival_ms": dist(hop),
        "grid_points": int(gap_w.size),
        "gap_flagged": int((gap_w > 0).sum()),
        "interp_max_err_um": float(max(np.abs(err_x).max(), np.abs(err_y).max()) * 1e6)
        if err_x.size
        else float("nan"),
    }


# -- drops ----------------------------------------------------------------------------------


def kill_socket(port: int) -> int:
    """Abort the page's TCP connection to ``port`` (its side); how many sockets it hit."""
    out = subprocess.run(
        ["ss", "-K", "-t", "dst", "127.0.0.1", "dport", "=", f":{port}"],
        capture_output=True,
        text=True,
        timeout=5,
        check=False,
    )
    if out.returncode != 0:
        return 0
    return sum(1 for line in out.stdout.splitlines() if f":{port}" in line)


def can_kill() -> str:
    """Why ``ss -K`` cannot abort sockets here ("" when it can)."""
    import socket

    if shutil.which("ss") is None:
        return "no ss"
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        cli = socket.create_connection(("127.0.0.1", port))
        peer, _ = srv.accept()
        try:
            if kill_socket(port) < 1:
                return "ss -K aborted nothing (not root, or no INET_DIAG_DESTROY)"
        finally:
            cli.close()
            peer.close()
    return ""


def wait_state(driver: Any, what: str, pred: Any, timeout: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    st: dict[str, Any] = {}
    while time.monotonic() < deadline:
        st = driver.execute_script(STATE_JS) or {}
        if st and pred(st):
            return st
        time.sleep(0.02)
    raise RuntimeError(f"{what}: not within {timeout} s; the page: {st}")


def n_frames(counts: dict[str, int] | None) -> int:
    return sum(int(counts[k]) for k in BALL_FRAMES) if counts else 0


def analyse_drop(
    d: dict[str, Any],
    page: dict[str, Any],
    chunks: list[tuple[int, m.SampleChunk]],
    theta: float,
) -> dict[str, Any]:
    """One drop's figures (page ms throughout; bus arrivals moved by θ)."""
    origin_ns = page["origin_ns"]
    conns = page["conns"]
    old, new = d["conn_before"], d["conn_after"]
    c_old, c_new = conns[old], conns[new] if new is not None else None
    t_drop = d["t_drop"]
    out: dict[str, Any] = {"kind": d["kind"], "killed": d.get("killed"), "ss_ms": d.get("ss_ms")}
    if d["mapping"] is not None:  # the old connection's clock mapping, late by its first trip
        out["mapping_late_ms"] = (d["mapping"][1] - origin_ns) / 1e6 - (
            d["mapping"][0] * 1000 + theta
        )
    if c_new is None or c_new["welcome"] is None:
        out["failed"] = "not resumed"
        return out
    out.update(
        resume_ms=c_new["welcome"] - t_drop,
        noticed_ms=(c_old["close"] - t_drop) if c_old["close"] is not None else None,
        backoff_connect_ms=(c_new["open"] - c_old["close"]) if c_old["close"] else None,
        hello_ms=c_new["welcome"] - c_new["open"],
        close_code=c_old["code"],
        resumed=bool(c_new["resumed"]),
        same_session=c_new["session"] == d["session"],
        ball_frames_lost=n_frames(c_new["atOpen"]) - n_frames(d["counts"]),
    )
    arrivals = [((a - origin_ns) / 1e6 - theta, c) for a, c in chunks]
    before = [(a, c) for a, c in arrivals if a < c_new["open"]]
    after = [(a, c) for a, c in arrivals if a >= c_new["open"]]
    if before and after:
        pc = before[-1][1]
        na, nc = after[0]
        out["data_back_ms"] = na - t_drop
        out["grid_missing"] = int(nc.first_sample - (pc.first_sample + pc.data.shape[0]))
        near = [c for a, c in arrivals if t_drop - 200 <= a <= c_new["welcome"] + 300]
        out["grid_gap"] = int(sum(int((c.data.to_numpy()[:, 2] > 0).sum()) for c in near))
        # sent on the old connection after its last sample the grid took: lost in flight
        if d["mapping"] is not None:
            t0, big_t0 = d["mapping"]
            _, last_c = before[-1]
            last_g = last_c.t0_ns + round((last_c.data.shape[0] - 1) * 1e9 / last_c.rate)
            last_b = t0 + (last_g - big_t0) / 1e9
            s_old = page_samples(page["frames"], old)
            out["sent_lost"] = int((s_old["t"] > last_b + 1.0 / last_c.rate).sum())
    # animation frames from the drop to the welcome whose sample never left the page
    raf = np.asarray(page["raf"], dtype=float).reshape(-1, 2)[:, 0]
    sent_t = np.concatenate([page_samples(page["frames"], k)["t"] for k in (old, new)]) * 1000
    k0, k1 = np.searchsorted(raf, [t_drop, c_new["welcome"]])
    missing = 0
    for k in range(max(0, k0 - 1), min(raf.size - 1, k1 + 1)):
        lo, hi = raf[k], raf[k + 1]
        if hi < t_drop or lo > c_new["welcome"]:
            continue
        if not ((sent_t >= lo) & (sent_t < hi)).any():
            missing += 1
    out["frames_without_sample"] = missing
    s_new = page_samples(page["frames"], new)
    out["held_over"] = int((s_new["t"] * 1000 < c_new["open"]).sum())
    return out


# -- the run --------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> dict[str, Any]:
    why = harness.missing()
    if why:
        print(f"skipped: {why}")
        return {"skipped": why}
    kill_why = can_kill()
    kinds = ["close", "reset"] if not kill_why else ["close"]
    if kill_why:
        print(f"  reset drops skipped: {kill_why}")
    window = 6.0 if args.quick else 10.0
    empty_s = 5.0 if args.quick else 6.0
    drops_each = args.drops if args.drops is not None else (2 if args.quick else 6)

    started = time.monotonic()
    profile = Path(tempfile.mkdtemp(prefix="mimics-bench-chromium-"))
    bridge = echo = driver = None
    taps: list[Tap] = []
    res: dict[str, Any] = {"machine": machine(("eclipse-zenoh", "selenium", "websockets"))}
    try:
        bridge = BridgeThread(scale=1.0, **SETTINGS).start()
        echo = Echo().start()
        assert bridge.bus is not None
        k = bridge.keys
        pointer_tap = Tap(bridge.bus.session, k.raw("pointer"))
        events_tap = Tap(bridge.bus.session, k.game_events())
        taps += [pointer_tap, events_tap]
        # (the session starts once game/events has a subscriber: the tap is one)
        driver = harness.start_chromium(profile)
        driver.set_script_timeout(30)
        res["chromium"] = driver.capabilities.get("browserVersion", "")
        driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": INJECT})
        port = int(bridge.url.rsplit(":", 1)[1])

        print(f"empty canvas, {empty_s:.0f} s ...", flush=True)
        empty_before = measure_empty(driver, empty_s)

        print("the game: waiting for a ball in a task period ...", flush=True)
        driver.get(f"{bridge.url}/game")
        wait_state(driver, "welcomed", lambda s: s["connected"] and s["session"], 15)
        wait_state(
            driver,
            "a task period with a ball",
            lambda s: s["phase"] == "task" and s["balls"] > 0,
            15,
        )
        time.sleep(1.0)
        clock_before = bridge.call(bridge.control)["pointer_clock"]
        driver.execute_script(
            "window.__bench.startEcho(arguments[0], arguments[1]);",
            f"ws://127.0.0.1:{echo.port}/echo",
            ECHO_BYTES,
        )
        time.sleep(0.5)
        print(f"measuring {window:.0f} s: frame rate, pointer latency, echo ...", flush=True)
        w0 = driver.execute_script("return performance.now();")
        game_fps = []
        end = time.monotonic() + window
        while time.monotonic() < end:
            time.sleep(min(1.0, max(0.0, end - time.monotonic())))
            game_fps.append(float(driver.execute_script("return window.mimicsGame.fps;")))
        w1 = driver.execute_script("return performance.now();")
        time.sleep(0.3)  # the window's last batch onto the bus
        driver.execute_script("window.__bench.stopEcho();")
        ctl = bridge.call(bridge.control)
        opens = driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "window.__bench.openTimes(arguments[0], arguments[1])"
            ".then(done, (e) => done(String(e)));",
            f"ws://127.0.0.1:{echo.port}/open",
            10,
        )

        print(f"drops: {drops_each} x {', '.join(kinds)} ...", flush=True)
        drops: list[dict[str, Any]] = []
        rng = random.Random(1)
        for i in range(drops_each * len(kinds)):
            kind = kinds[i % len(kinds)]
            settle_ms = (SETTLE_S + JITTER_S * rng.random()) * 1000
            st = wait_state(
                driver,
                "steady",
                lambda s, wait=settle_ms: (
                    s["connected"]
                    and s["last"]
                    and s["last"]["welcome"] is not None
                    and s["now"] - s["last"]["welcome"] >= wait
                ),
                15,
            )
            c = bridge.call(bridge.control)
            d: dict[str, Any] = {
                "kind": kind,
                "conn_before": st["conns"] - 1,
                "session": st["session"],
                "mapping": parse_clock(c["pointer_clock"]),
                "conn_after": None,
            }
            if kind == "close":
                driver.execute_script("window.__bench.drop();")
                t_drop, counts = driver.execute_script(
                    "const d = window.__bench.drops; return d[d.length - 1];"
                )
            else:
                counts = driver.execute_script("return window.mimicsGame.counts;")
                d["t_drop_ns"] = time.time_ns()
                d["killed"] = kill_socket(port)
                d["ss_ms"] = (time.time_ns() - d["t_drop_ns"]) / 1e6
                t_drop = None
            d["t_drop"], d["counts"] = t_drop, counts
            try:
                st = wait_state(
                    driver,
                    "resumed",
                    lambda s, n=d["conn_before"]: (
                        s["conns"] > n + 1 and s["last"]["welcome"] is not None
                    ),
                    10,
                )
                d["conn_after"] = st["conns"] - 1
            except RuntimeError as exc:
                print(f"  ! drop {i + 1} ({kind}): {exc}", file=sys.stderr, flush=True)
            drops.append(d)
        time.sleep(1.0)

        # frozen: the game's frames stop going out (the page goes on, sending nothing), so
        # the page's counts now and game/events after a moment cover the same frames
        page = driver.execute_script(
            "const B = window.__bench; B.frozen = true;"
            " return {raf: B.raf, frames: B.frames, conns: B.conns, echo: B.echo,"
            " echoSent: B.echoSent, ballSent: B.ballSent, origin:"
            " performance.timeOrigin, botErrors: B.botErrors, botError: B.botError,"
            " counts: window.mimicsGame.counts, sent: window.mimicsGame.sent,"
            " errors: window.mimicsGame.errors};"
        )
        time.sleep(0.5)
        ctl_end = bridge.call(bridge.control)
        events_got = events_tap.snapshot()
        print(f"empty canvas again, {empty_s:.0f} s ...", flush=True)
        empty_after = measure_empty(driver, empty_s)
    finally:
        for tap in taps:
            tap.close()
        if driver is not None:
            with contextlib.suppress(Exception):
                driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
        if echo is not None:
            with contextlib.suppress(Exception):
                echo.stop()
        if bridge is not None:
            bridge.stop()

    # -- the figures ---------------------------------------------------------------------
    # the origin in whole ns, so that every cross-clock difference is of small numbers
    page["origin_ns"] = round(page["origin"] * 1e6)
    off = clock_offset(page["echo"], page["echoSent"], page["origin_ns"])
    theta = off["theta_ms"]
    chunks = decode_chunks(pointer_tap.snapshot())
    conn = len([c for c in page["conns"] if c["created"] < w0]) - 1
    mapping = parse_clock(clock_before)
    lat = (
        latency(page, chunks, mapping, conn, theta, w0, w1)
        if mapping is not None and clock_before == ctl["pointer_clock"]
        else {"failed": f"the clock mapping changed: {clock_before} -> {ctl['pointer_clock']}"}
    )
    for d in drops:
        if d["t_drop"] is None:
            d["t_drop"] = (d["t_drop_ns"] - page["origin_ns"]) / 1e6 - theta
    per_drop = [analyse_drop(d, page, chunks, theta) for d in drops]
    events: dict[str, int] = {}
    for _, payload in events_got:
        with contextlib.suppress(m.MessageRejected):
            name = type(m.decode(payload)).__name__
            events[name] = events.get(name, 0) + 1
    seqs = [c.seq for _, c in chunks]
    counts = page["counts"]
    res.update(
        date=time.strftime("%Y-%m-%d"),
        mode="quick" if args.quick else "full",
        setup=dict(
            settings=SETTINGS,
            window_s=window,
            empty_s=empty_s,
            drops_each=drops_each,
            kinds=kinds,
            reset_skipped=kill_why or None,
            flags=list(harness.CHROMIUM_FLAGS),
            echo_bytes=ECHO_BYTES,
        ),
        fps=dict(
            empty_before=empty_before,
            game=fps_stats(page["raf"], w0, w1),
            game_counter=dist(game_fps),
            empty_after=empty_after,
        ),
        clock=off,
        latency=lat,
        echo_open_ms=dist(opens) if isinstance(opens, list) else {"failed": str(opens)},
        drops=per_drop,
        totals=dict(
            page_ball_frames={k: int(counts[k]) for k in BALL_FRAMES},
            page_ball_frames_sent=int(page["ballSent"]),
            bus_events=events,
            bus_ball_frames=sum(events.get(n, 0) for n in ("Spawn", "Catch", "Place", "Miss")),
            pointer_chunks=len(chunks),
            pointer_seq_gaps=int(sum(max(0, b - a - 1) for a, b in itertools.pairwise(seqs))),
            page_pointer=page["sent"],
            bridge=ctl_end,
            page_errors=page["errors"],
            bot_errors=page["botErrors"],
            bot_error=page["botError"],
        ),
        seconds=time.monotonic() - started,
        loadavg_at_end=[round(x, 2) for x in os.getloadavg()],
    )
    return res


# -- the report -------------------------------------------------------------------------------


def f1(v: Any, nd: int = 1) -> str:
    return "–" if v is None or v != v else f"{v:.{nd}f}"


def report(res: dict[str, Any]) -> str:
    lines = []
    fps = res["fps"]
    rows = []
    for name, key in (
        ("empty canvas (before)", "empty_before"),
        ("game, task period", "game"),
        ("empty canvas (after)", "empty_after"),
    ):
        f = fps[key]
        balls_share = "–" if f.get("with_balls") is None else f"{100 * f['with_balls']:.0f} %"
        rows.append(
            [
                name,
                str(f.get("frames", 0)),
                f1(f.get("mean_fps")),
                f1(f.get("p5_fps")),
                f1(f.get("p95_interval_ms")),
                f1(f.get("max_interval_ms")),
                str(f.get("long_frames", "–")),
                balls_share,
            ]
        )
    gc = fps["game_counter"]
    lines.append("frame rate (requestAnimationFrame timestamps)")
    lines.append(
        table(
            [
                "page",
                "frames",
                "mean fps",
                "p5 fps",
                "p95 interval ms",
                "max ms",
                "long",
                "ball on screen",
            ],
            rows,
        )
    )
    lines.append(
        f"the game's own counter (mimicsGame.fps, every 1 s): mean {f1(gc.get('mean'))}, "
        f"min {f1(gc.get('p5'))} (p5), n {gc['n']}"
    )
    c = res["clock"]
    lat = res["latency"]
    lines.append("")
    lines.append(
        f"clocks: bench - page (timeOrigin + now) = {c['theta_ms']:+.3f} ms "
        f"± {c['bound_ms']:.2f} ms (echo, {c['n']} exchanges)"
    )
    if "failed" in lat:
        lines.append(f"pointer latency: {lat['failed']}")
    else:
        rows = []
        for name, key in (
            ("sample -> bus (chunk containing it)", "sample_to_bus_ms"),
            ("  sample -> its frame sent (page)", "sample_to_sent_ms"),
            ("  frame sent -> its chunk on the bus", "sent_to_chunk_ms"),
            ("arrival - grid time (bridge's mapping)", "arrival_minus_grid_time_ms"),
            ("bridge publish -> arrival (zenoh)", "publish_to_arrival_ms"),
        ):
            dd = lat[key]
            rows.append([name, str(dd["n"]), f1(dd["p50"], 2), f1(dd["p95"], 2), f1(dd["max"], 2)])
        e1, e2 = c["one_way_ms"], c["rtt_ms"]
        rows.append(
            [
                "baseline: echo one-way page -> server",
                str(e1["n"]),
                f1(e1["p50"], 2),
                f1(e1["p95"], 2),
                f1(e1["max"], 2),
            ]
        )
        rows.append(
            [
                "baseline: echo round trip (page)",
                str(e2["n"]),
                f1(e2["p50"], 2),
                f1(e2["p95"], 2),
                f1(e2["max"], 2),
            ]
        )
        lines.append("pointer -> raw/pointer, clock scale 1")
        lines.append(table(["ms", "n", "p50", "p95", "max"], rows))
        lines.append(
            f"mapping late by {lat['mapping_late_ms']:.2f} ms; grid vs samples max "
            f"|err| {lat['interp_max_err_um']:.2f} µm; gap-flagged "
            f"{lat['gap_flagged']}/{lat['grid_points']} grid points in the window"
        )
    lines.append("")
    lines.append("a dropped connection, mid task period")
    rows = []
    eo = res["echo_open_ms"]
    for kind in res["setup"]["kinds"]:
        ds = [d for d in res["drops"] if d["kind"] == kind and "failed" not in d]
        failed = sum(1 for d in res["drops"] if d["kind"] == kind and "failed" in d)

        def mm(key: str, ds: list[dict[str, Any]] = ds, nd: int = 0) -> str:
            v = [d[key] for d in ds if d.get(key) is not None]
            return f"{f1(median(v), nd)} / {f1(max(v), nd)}" if v else "–"

        rows.append(
            [
                f"{kind} ({len(ds)} ok, {failed} failed)",
                mm("resume_ms"),
                mm("noticed_ms", nd=1),
                mm("backoff_connect_ms"),
                mm("hello_ms", nd=1),
                mm("data_back_ms"),
                mm("ball_frames_lost"),
                mm("grid_missing"),
                mm("grid_gap"),
                mm("frames_without_sample"),
                mm("held_over"),
                mm("sent_lost"),
            ]
        )
    lines.append(
        table(
            [
                "kind (median / max)",
                "resume ms",
                "noticed",
                "backoff+connect",
                "hello",
                "data back",
                "ball lost",
                "grid missing",
                "gap",
                "frames w/o",
                "held over",
                "sent lost",
            ],
            rows,
        )
    )
    ok = [d for d in res["drops"] if "failed" not in d]
    same = all(d["resumed"] and d["same_session"] for d in ok)
    lines.append(
        f"all resumed with the same session: {same}"
        f"; baseline: a bare WebSocket open to the echo server p50 {f1(eo.get('p50'), 2)}"
        f" ms, max {f1(eo.get('max'), 2)} ms"
    )
    late = [d["mapping_late_ms"] for d in ok if d.get("mapping_late_ms") is not None]
    if late:
        lines.append(
            f"each connection's clock mapping late by p50 {median(late):.2f} ms, max "
            f"{max(late):.2f} ms ({len(late)} connections)"
        )
    t = res["totals"]
    lost = sum(d.get("ball_frames_lost", 0) for d in ok)
    lines.append(
        f"ball frames: page produced {sum(t['page_ball_frames'].values())} "
        f"({t['page_ball_frames']}), sent {t['page_ball_frames_sent']}, on game/events "
        f"{t['bus_ball_frames']}; lost in the drops {lost}"
    )
    lines.append(
        f"raw/pointer: {t['pointer_chunks']} chunks, seq gaps {t['pointer_seq_gaps']}; "
        f"page errors {t['page_errors']}, bot errors {t['bot_errors']}"
    )
    lines.append(f"took {res['seconds']:.0f} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default="bench-results/browser.json", help="JSON results file")
    ap.add_argument("--quick", action="store_true", help="a short smoke run (~35 s)")
    ap.add_argument("--drops", type=int, default=None, help="drops of each kind (6; quick 2)")
    ap.add_argument("--timeout", type=float, default=300.0, help="end a hung run after this, s")
    args = ap.parse_args(argv)

    def overrun(_sig: int, _frame: Any) -> None:
        raise Watchdog(f"the bench overran {args.timeout:.0f} s")

    signal.signal(signal.SIGALRM, overrun)
    signal.alarm(int(args.timeout))
    try:
        print("the browser game in headless Chromium against a real bridge", flush=True)
        res = run(args)
    finally:
        signal.alarm(0)
    if "skipped" not in res:
        print(report(res))
    write_json(args.out, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
