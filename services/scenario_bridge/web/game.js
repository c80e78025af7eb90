// The ball-catching game in a browser: game protocol v1 to the scenario bridge over a
// WebSocket on the page's own origin (services/scenario_bridge/PROTOCOL.md).
//
// Balls roll in from the far edge of the table at the level's speed and size (the table
// comes from /static/levels.json, generated from common/ball_game.py: level_spec, so there
// is one source); the player presses on a ball to catch it, carries it and lets go over
// the lit basket. The pointer streams to the station as `pointer` frames (~every 50 ms);
// the haptic assistance comes back as `assistance` frames and is drawn as a pull towards
// its target. window.mimicsGame is a read-only view of the state, for tests.

const GAME = "mimics-browser-game";
const PROTOCOL = 1;
const BATCH_S = 0.05; // the pointer's batch period (PROTOCOL.md: pointer)
const RECONNECT_MIN_S = 0.25;
const RECONNECT_MAX_S = 5.0;
const MAX_ERRORS_SHOWN = 4;

const $ = (id) => document.getElementById(id);
const canvas = $("table");
const ctx = canvas.getContext("2d");
const now = () => performance.now() / 1000; // the game's clock: every frame's t

const S = {
  spec: null, // levels.json
  ws: null,
  connected: false,
  welcomed: false,
  session: sessionStorage.getItem("mimics.session") || "",
  level: 0,
  period: -1,
  phase: "connecting", // connecting | waiting | rest | task | between | asking | ended
  periodEnds: 0, // game time the running period ends
  balls: [], // {id, x, y, r, speed, state: rolling|carried, basket, spawnT, catchT}
  nextBall: 1,
  nextSpawn: Infinity,
  counts: { spawned: 0, caught: 0, placed: 0, placedOk: 0, missed: 0, answers: 0 },
  question: null, // {period, options}
  errors: [],
  assistance: null,
  pointer: null, // {x, y, down} in table metres
  samples: [],
  lastBatch: 0,
  sent: { pointerFrames: 0, pointerSamples: 0, frames: 0, resent: 0, dropped: 0 },
  outbox: [], // ball frames waiting for the connection (sendGame)
  reconnects: 0,
  backoff: RECONNECT_MIN_S,
  fps: 0,
  frames: 0,
  fpsT: 0,
  lastT: 0,
  endedReason: "",
  levelShownUntil: 0,
};

// -- the table on the screen ------------------------------------------------------------

const VIEW = { xMin: -0.42, xMax: 0.42, yMin: -0.03, yMax: 0.66 };
let px = 1; // pixels per metre
let ox = 0; // canvas px of x = 0
let oy = 0; // canvas px of y = 0

function resize() {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = Math.round(innerWidth * dpr);
  canvas.height = Math.round(innerHeight * dpr);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  px = Math.min(innerWidth / (VIEW.xMax - VIEW.xMin), innerHeight / (VIEW.yMax - VIEW.yMin));
  ox = innerWidth / 2;
  oy = innerHeight / 2 + ((VIEW.yMax + VIEW.yMin) / 2) * px;
}

const toClient = (x, y) => [ox + x * px, oy - y * px];
const toTable = (cx, cy) => [(cx - ox) / px, (oy - cy) / px];

// -- the wire -----------------------------------------------------------------------------

function send(frame) {
  if (!S.ws || S.ws.readyState !== WebSocket.OPEN) return false;
  S.ws.send(JSON.stringify(frame));
  S.sent.frames += 1;
  return true;
}

// The game's ball frames are the session's data: one produced while the connection is down
// (or not yet welcomed) waits here and goes out after the bridge resumes the session, in
// order, as the simulated game does; bounded, the oldest dropped and counted. A new session
// (not a resume) starts without the old one's frames.
const OUTBOX_MAX = 500;
function sendGame(frame) {
  if (S.welcomed && S.outbox.length === 0 && send(frame)) return;
  S.outbox.push(frame);
  if (S.outbox.length > OUTBOX_MAX) {
    S.outbox.shift();
    S.sent.dropped += 1;
  }
}
function flushOutbox() {
  while (S.outbox.length && S.welcomed && send(S.outbox[0])) {
    S.outbox.shift();
    S.sent.resent += 1;
  }
}

function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/`;
  const ws = new WebSocket(url);
  S.ws = ws;
  setStatus("connecting…", "");
  ws.onopen = () => {
    S.connected = true;
    S.backoff = RECONNECT_MIN_S;
    hello(false);
  };
  ws.onmessage = (ev) => {
    let frame;
    try {
      frame = JSON.parse(ev.data);
    } catch {
      showError("the bridge sent a frame that is not JSON");
      return;
    }
    onFrame(frame);
  };
  ws.onclose = () => {
    if (S.ws !== ws) return;
    S.connected = false;
    S.welcomed = false;
    S.ws = null;
    if (S.phase === "ended") {
      setStatus("session over", "");
      return;
    }
    setStatus(`disconnected: reconnecting in ${S.backoff.toFixed(1)} s`, "bad");
    const wait = S.backoff;
    S.backoff = Math.min(RECONNECT_MAX_S, S.backoff * 2);
    setTimeout(() => {
      S.reconnects += 1;
      connect();
    }, wait * 1000);
  };
}

function hello(replace) {
  const [lo, hi] = S.spec.levels;
  const frame = { type: "hello", game: GAME, protocol: PROTOCOL, levels: [lo, hi], session: S.session };
  if (replace) frame.replace = true;
  send(frame);
}

function onFrame(f) {
  switch (f.type) {
    case "welcome":
      S.welcomed = true;
      if (f.session !== S.session) {
        S.nextBall = 1; // ids are unique in a session: a new session counts afresh
        S.balls = [];
      } else {
        S.nextBall = Math.max(S.nextBall, Number(sessionStorage.getItem("mimics.nextBall") || 1));
      }
      if (f.resumed) flushOutbox();
      else S.outbox = [];
      S.session = f.session;
      sessionStorage.setItem("mimics.session", f.session);
      setLevel(f.level, false);
      if (!f.resumed) setPhase("waiting");
      $("replace").hidden = true;
      setStatus(f.resumed ? "connected (resumed)" : "connected", "ok");
      break;
    case "start_period": {
      // a resume sends the running period again: its balls keep their schedule
      const again = f.period === S.period && S.phase === (f.kind === "rest" ? "rest" : "task");
      S.period = f.period;
      S.periodEnds = now() + f.duration_s;
      setLevel(f.level, false);
      closeQuestion();
      setPhase(f.kind === "rest" ? "rest" : "task");
      if (f.kind === "task" && !(again && Number.isFinite(S.nextSpawn))) {
        S.nextSpawn = now() + S.spec.geometry.first_spawn_s;
      }
      break;
    }
    case "end_period":
      if (f.period === S.period) setPhase("between");
      S.nextSpawn = Infinity;
      break;
    case "ask_preference":
      ask(f.period, f.options || ["harder", "same", "easier"]);
      break;
    case "set_difficulty":
      setLevel(f.level, true);
      break;
    case "set_assistance":
      break; // modes are the robot's; the pull is drawn from `assistance` frames
    case "assistance":
      S.assistance = { ...f, at: now() };
      break;
    case "end_session":
      S.endedReason = f.reason || "";
      setPhase("ended");
      closeQuestion();
      break;
    case "error":
      showError(`${f.code}: ${f.message}`);
      if (f.code === "state" && /is running/.test(f.message)) $("replace").hidden = false;
      break;
    default:
      showError(`unknown frame from the bridge: ${String(f.type).slice(0, 40)}`);
  }
}

// -- the session's state on the page -----------------------------------------------------

function setPhase(phase) {
  S.phase = phase;
  $("rest").hidden = phase !== "rest";
  $("ended").hidden = phase !== "ended";
  $("ended-reason").textContent = S.endedReason;
  const label = { rest: "rest", task: `round ${S.period}`, between: "round over", asking: "question",
    waiting: "get ready", ended: "over", connecting: "–" }[phase];
  $("period").textContent = label || phase;
  if (phase === "ended") sessionStorage.removeItem("mimics.session");
}

function setLevel(level, announce) {
  const changed = level !== S.level;
  S.level = level;
  $("level").textContent = `level ${level}`;
  if (announce && changed) {
    const b = $("banner");
    b.textContent = `Level ${level}`;
    b.hidden = false;
    S.levelShownUntil = now() + 2.0;
  }
}

function setStatus(text, cls) {
  const el = $("status");
  el.textContent = text;
  el.className = `pill ${cls}`;
}

function showError(text) {
  S.errors.push({ t: now(), text });
  if (S.errors.length > 20) S.errors.shift();
  const box = $("errors");
  const div = document.createElement("div");
  div.className = "error";
  div.textContent = text; // text, never HTML: the bridge echoes what it refused
  box.appendChild(div);
  while (box.children.length > MAX_ERRORS_SHOWN) box.removeChild(box.firstChild);
  setTimeout(() => div.remove(), 15000);
}

function ask(period, options) {
  S.question = { period, options: [...options] };
  setPhase("asking");
  for (const b of document.querySelectorAll("#answers button")) {
    b.hidden = !options.includes(b.dataset.answer);
  }
  $("question").hidden = false;
}

function closeQuestion() {
  S.question = null;
  $("question").hidden = true;
}

for (const b of document.querySelectorAll("#answers button")) {
  b.addEventListener("click", () => {
    if (!S.question) return;
    if (send({ type: "answer", period: S.question.period, answer: b.dataset.answer })) {
      S.counts.answers += 1;
      closeQuestion();
      setPhase("between");
    }
  });
}
$("replace-button").addEventListener("click", () => {
  S.session = "";
  hello(true);
});

// -- balls --------------------------------------------------------------------------------

function spec() {
  const t = S.spec.table;
  return t.find((s) => s.level === S.level) || t[Math.min(t.length - 1, Math.max(0, S.level - S.spec.levels[0]))];
}

function spawn(t) {
  const sp = spec();
  const g = S.spec.geometry;
  const x = (Math.random() * 2 - 1) * sp.half_range_m;
  const ball = {
    id: S.nextBall++, x, y: g.y_far, r: sp.radius_m, speed: sp.speed_m_s, state: "rolling",
    basket: Math.floor(Math.random() * g.baskets.length), spawnT: t, catchT: 0,
  };
  sessionStorage.setItem("mimics.nextBall", String(S.nextBall));
  S.balls.push(ball);
  S.counts.spawned += 1;
  sendGame({ type: "ball_spawned", ball: ball.id, t, x, speed: ball.speed, level: S.level });
  S.nextSpawn = t + sp.interval_s;
}

function resolve(ball) {
  S.balls = S.balls.filter((b) => b !== ball);
}

function step(t, dt) {
  const g = S.spec.geometry;
  if (S.phase === "task" && t >= S.nextSpawn && !S.balls.some((b) => b.state === "rolling")) {
    spawn(t);
  }
  for (const ball of [...S.balls]) {
    if (ball.state === "rolling") {
      ball.y -= ball.speed * dt;
      const p = S.pointer;
      if (p && p.down && Math.hypot(p.x - ball.x, p.y - ball.y) <= g.catch_radius + ball.r) {
        ball.state = "carried";
        ball.catchT = t;
        S.counts.caught += 1;
        sendGame({ type: "ball_caught", ball: ball.id, t, reaction_time_s: t - ball.spawnT });
      } else if (ball.y < g.y_catch - g.catch_radius) {
        S.counts.missed += 1;
        sendGame({ type: "ball_missed", ball: ball.id, t });
        resolve(ball);
      }
    } else if (ball.state === "carried") {
      if (S.pointer) {
        ball.x = S.pointer.x;
        ball.y = S.pointer.y;
      }
      if (t - ball.catchT > g.carry_timeout_s) place(ball, t);
    }
  }
}

function place(ball, t) {
  const g = S.spec.geometry;
  const [bx, by] = g.baskets[ball.basket];
  const err = Math.hypot(ball.x - bx, ball.y - by);
  const success = err <= g.basket_radius;
  S.counts.placed += 1;
  if (success) S.counts.placedOk += 1;
  $("score").textContent = `${S.counts.placedOk} placed`;
  sendGame({ type: "ball_placed", ball: ball.id, t, success, error_m: err });
  resolve(ball);
}

// -- the pointer --------------------------------------------------------------------------

function onPointer(ev) {
  const [x, y] = toTable(ev.clientX, ev.clientY);
  const down = ev.type === "pointerup" || ev.type === "pointercancel" ? false
    : ev.type === "pointerdown" ? true : (S.pointer ? S.pointer.down : false) || ev.buttons > 0;
  S.pointer = { x, y, down };
  if (!down) {
    const carried = S.balls.find((b) => b.state === "carried");
    if (carried) {
      carried.x = x;
      carried.y = y;
      place(carried, now());
    }
  }
}
for (const type of ["pointerdown", "pointermove", "pointerup", "pointercancel"]) {
  canvas.addEventListener(type, onPointer);
}
canvas.addEventListener("pointerdown", (ev) => canvas.setPointerCapture?.(ev.pointerId));

function samplePointer(t) {
  if (!S.pointer || !S.welcomed) return;
  S.samples.push([t, round(S.pointer.x), round(S.pointer.y)]);
  const max = S.spec.pointer.max_samples;
  if (t - S.lastBatch >= BATCH_S || S.samples.length >= max) {
    const batch = S.samples.splice(0, max);
    S.samples = [];
    if (send({ type: "pointer", samples: batch })) {
      S.sent.pointerFrames += 1;
      S.sent.pointerSamples += batch.length;
    } else {
      S.samples = batch.slice(-max); // not sent: the newest go with the next batch
    }
    S.lastBatch = t;
  }
}
const round = (v) => Math.round(v * 1e5) / 1e5; // 10 µm: finer than any pointer

// -- drawing ------------------------------------------------------------------------------

function circle(x, y, r, fill, stroke) {
  const [cx, cy] = toClient(x, y);
  ctx.beginPath();
  ctx.arc(cx, cy, Math.max(2, r * px), 0, 2 * Math.PI);
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 3; ctx.stroke(); }
}

function draw(t) {
  const g = S.spec.geometry;
  ctx.clearRect(0, 0, innerWidth, innerHeight);
  const [x0, y0] = toClient(-0.4, g.y_far + 0.04);
  const [x1, y1] = toClient(0.4, -0.01);
  ctx.fillStyle = "#2e5e3e";
  ctx.fillRect(x0, y0, x1 - x0, y1 - y0);
  ctx.strokeStyle = "rgba(255,255,255,0.25)";
  ctx.setLineDash([8, 8]);
  for (const yl of [g.y_catch]) {
    const [a, b] = [toClient(-0.4, yl), toClient(0.4, yl)];
    ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
  }
  ctx.setLineDash([]);
  const carried = S.balls.find((b) => b.state === "carried");
  const lit = carried ? carried.basket : (S.balls[0] ? S.balls[0].basket : -1);
  g.baskets.forEach(([bx, by], i) => {
    circle(bx, by, g.basket_radius, i === lit ? "rgba(245,183,0,0.35)" : "rgba(0,0,0,0.25)",
      i === lit ? "#f5b700" : "rgba(255,255,255,0.3)");
  });
  drawAssistance(t, carried);
  for (const b of S.balls) circle(b.x, b.y, b.r, b.state === "carried" ? "#ffd9a0" : "#f08a24", "#fff");
  if (S.pointer) circle(S.pointer.x, S.pointer.y, 0.008, S.pointer.down ? "#fff" : null, "#fff");
  if (S.phase === "task" || S.phase === "rest") {
    const left = Math.max(0, S.periodEnds - t);
    $("rest-left").textContent = `${Math.ceil(left)} s`;
  }
  if (S.levelShownUntil && t > S.levelShownUntil) {
    $("banner").hidden = true;
    S.levelShownUntil = 0;
  }
}

function drawAssistance(t, carried) {
  const a = S.assistance;
  if (!a || t - a.at > 1.0 || a.target_x === null || a.target_y === null) return;
  const from = carried || S.pointer;
  if (!from) return;
  const share = a.force_max > 0 ? Math.min(1, a.force / a.force_max) : 0;
  const [fx, fy] = toClient(from.x, from.y);
  const [tx, ty] = toClient(a.target_x, a.target_y);
  ctx.save();
  ctx.strokeStyle = a.stale ? "rgba(200,200,200,0.5)" : `rgba(120,200,255,${0.3 + 0.7 * share})`;
  ctx.lineWidth = 2 + 8 * share;
  if (a.stale) ctx.setLineDash([6, 6]);
  ctx.beginPath(); ctx.moveTo(fx, fy); ctx.lineTo(tx, ty); ctx.stroke();
  ctx.restore();
}

function frame() {
  const t = now();
  const dt = Math.min(0.1, Math.max(0, t - (S.lastT || t)));
  S.lastT = t;
  S.frames += 1;
  if (t - S.fpsT >= 1.0) {
    S.fps = S.frames / (t - S.fpsT);
    S.frames = 0;
    S.fpsT = t;
  }
  if (S.spec) {
    step(t, dt);
    samplePointer(t);
    draw(t);
  }
  requestAnimationFrame(frame);
}

// -- the read-only view for tests ---------------------------------------------------------

window.mimicsGame = Object.freeze({
  get connected() { return S.connected && S.welcomed; },
  get session() { return S.session; },
  get level() { return S.level; },
  get period() { return S.period; },
  get phase() { return S.phase; },
  get fps() { return S.fps; },
  get reconnects() { return S.reconnects; },
  get question() { return S.question ? { ...S.question, options: [...S.question.options] } : null; },
  get counts() { return { ...S.counts }; },
  get sent() { return { ...S.sent }; },
  get errors() { return S.errors.map((e) => e.text); },
  get assistance() { return S.assistance ? { ...S.assistance } : null; },
  get spec() { return S.spec ? spec() : null; },
  get balls() {
    return S.balls.map((b) => {
      const [cx, cy] = toClient(b.x, b.y);
      const [bx, by] = toClient(...S.spec.geometry.baskets[b.basket]);
      return { id: b.id, x: b.x, y: b.y, r: b.r, speed: b.speed, state: b.state,
        basket: b.basket, clientX: cx, clientY: cy, basketClientX: bx, basketClientY: by };
    });
  },
  toClient: (x, y) => toClient(x, y),
  toTable: (cx, cy) => toTable(cx, cy),
  // a dropped connection, as a flaky network would drop it (the page reconnects itself)
  drop: () => { if (S.ws) S.ws.close(4000, "dropped"); },
});

// -- start --------------------------------------------------------------------------------

async function main() {
  resize();
  addEventListener("resize", resize);
  const r = await fetch("/static/levels.json", { cache: "no-store" });
  S.spec = await r.json();
  S.level = S.spec.levels[0];
  requestAnimationFrame(frame);
  connect();
}

main().catch((e) => showError(`the game could not start: ${e}`));
