// The therapist's console: polls /api/state every second, sets controls through /api/control.
// Plain ES module, no build step. Every text from the station goes in with textContent: a
// reason or an error is a bus client's string, never markup.

const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);

let last = null; // the last /api/state body
let fetchedAt = 0; // performance.now() when it arrived
let busy = false; // a control set in flight: buttons disabled, no double taps

function api(path, params) {
  const q = new URLSearchParams({ ...params, token });
  return fetch(`${path}?${q}`, { cache: "no-store" }).then(async (r) => {
    let body = {};
    try {
      body = await r.json();
    } catch (_) {
      body = { error: `HTTP ${r.status}` };
    }
    return { status: r.status, body };
  });
}

function showError(text) {
  const el = $("error");
  el.textContent = text || "";
  el.hidden = !text;
}

function setText(id, text) {
  const el = $(id);
  if (el.textContent !== text) el.textContent = text;
}

function list(id, items, empty) {
  const ul = $(id);
  ul.replaceChildren();
  if (!items.length) {
    const li = document.createElement("li");
    li.className = "muted";
    li.textContent = empty;
    ul.append(li);
    return;
  }
  for (const text of items) {
    const li = document.createElement("li");
    li.textContent = text;
    ul.append(li);
  }
}

function fmtLeft(s) {
  if (s == null) return "—";
  const t = Math.max(0, Math.ceil(s));
  return `${Math.floor(t / 60)}:${String(t % 60).padStart(2, "0")} left`;
}

function leftNow() {
  const p = last && last.period;
  if (!p || !p.running || last.bridge.paused) return p ? p.left_s : null;
  const gone = ((performance.now() - fetchedAt) / 1000) * (last.clock_scale || 1);
  return Math.max(0, p.left_s - gone);
}

function render(s) {
  const b = s.bridge || {};
  const link = $("link");
  link.dataset.ok = String(!!b.ok);
  link.textContent = b.ok ? "bridge: connected" : `bridge: ${b.error || "no answer"}`;
  const p = s.period;
  if (p) {
    const of = p.kind === "task" && p.n_periods ? ` of ${p.n_periods}` : "";
    setText("period", p.kind === "rest" ? "rest" : `${p.period}${of}`);
  } else {
    setText("period", b.period != null ? String(b.period) : "—");
  }
  let phase = b.phase || (p ? (p.running ? p.kind : "between periods") : "no session yet");
  if (b.paused) phase += " (paused: the next period waits)";
  setText("phase", phase);
  const balls = s.balls || {};
  setText("balls", p && p.kind === "task"
    ? `balls ${balls.spawned}: caught ${balls.caught}, placed ${balls.placed}, missed ${balls.missed}`
    : "");
  const lv = s.level || {};
  setText("level", lv.level != null ? String(lv.level) : b.level != null ? String(b.level) : "—");
  setText("source", lv.held ? `${lv.source} (held)` : lv.source || "—");
  setText("reason", lv.reason || "");
  list("verdicts", (s.verdicts || []).map((v) => {
    const conf = v.confidence == null ? "" : ` · confidence ${Math.round(v.confidence * 100)}%`;
    return `${v.estimator}, period ${v.period}: ${v.label.replaceAll("_", " ")}${conf}`;
  }), "no verdict yet");
  list("answers", (s.answers || []).slice().reverse().map((a) => `period ${a.period}: ${a.answer}`),
    "no answer yet");
  setText("controller", b.controller || "—");
  for (const btn of document.querySelectorAll("[data-controller]")) {
    btn.setAttribute("aria-pressed", String(btn.dataset.controller === b.controller));
  }
  setText("game", b.game ? `game ${b.game}` : "");
  const svc = $("services");
  svc.replaceChildren(...(s.services || []).map((name) => {
    const li = document.createElement("li");
    li.textContent = name;
    return li;
  }));
}

function tick() {
  setText("left", fmtLeft(leftNow()));
}

async function poll() {
  try {
    const { status, body } = await api("/api/state", {});
    if (status === 200) {
      last = body;
      fetchedAt = performance.now();
      render(body);
      document.body.dataset.ready = "true";
    } else {
      showError(body.error || `HTTP ${status}`);
    }
  } catch (e) {
    $("link").dataset.ok = "false";
    $("link").textContent = "station unreachable";
  }
  setTimeout(poll, 1000);
}

async function setControl(name, value) {
  if (busy) return;
  busy = true;
  for (const b of document.querySelectorAll("button")) b.disabled = true;
  try {
    const { status, body } = await api("/api/control", { name, value });
    if (status === 200) {
      showError("");
      if (last && body.bridge) {
        last.bridge = body.bridge;
        render(last);
      }
    } else {
      // the bridge's own refusal, shown as it said it
      showError(`${name} = ${value} refused: ${body.error || `HTTP ${status}`}`);
    }
  } catch (e) {
    showError(`${name} = ${value}: the station did not answer`);
  } finally {
    busy = false;
    for (const b of document.querySelectorAll("button")) b.disabled = false;
  }
}

for (const btn of document.querySelectorAll("[data-controller]")) {
  btn.addEventListener("click", () => setControl("controller", btn.dataset.controller));
}
for (const btn of document.querySelectorAll("[data-session]")) {
  btn.addEventListener("click", () => setControl("session", btn.dataset.session));
}
$("end").addEventListener("click", () => { $("confirm").hidden = false; });
$("confirm-no").addEventListener("click", () => { $("confirm").hidden = true; });
$("confirm-yes").addEventListener("click", () => {
  $("confirm").hidden = true;
  setControl("session", "end");
});

if (!token) showError("no token: open the console with the address the station printed (…/console?token=…)");
setInterval(tick, 250);
poll();
