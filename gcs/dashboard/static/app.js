// LoCUS dashboard page. It draws what the ground station pushes over /ws and sends the
// operator's actions back; it computes no mission state of its own. No libraries.
"use strict";

const $ = (id) => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token") || "";

const store = {
  hello: null,        // can_act, actions, token_required
  static: {},         // mode, origin, fence, truth, sysids, algorithm
  state: null,        // the latest snapshot
  samples: [],        // [t, sysid, x, y, ppm]
  events: [],         // {t_s, kind, text, x, y, sysids}
  connected: false,
  ended: false,       // the server closed for good (the flight is over)
};
window.dashboard = store; // for the browser tests and the curious operator

// ------------------------------------------------------------------ WebSocket
let ws = null;
let nextId = 1;
let retryMs = 500;

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(`${scheme}://${location.host}/ws${token ? "?token=" + encodeURIComponent(token) : ""}`);
  ws.onopen = () => { store.connected = true; retryMs = 500; setStatus(); };
  ws.onclose = () => {
    store.connected = false; setStatus();
    if (store.ended) return; // the server said goodbye: nothing to reconnect to
    setTimeout(connect, retryMs); retryMs = Math.min(retryMs * 2, 5000);
  };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
}

function send(action, extra = {}) {
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  ws.send(JSON.stringify({ type: "action", id: nextId++, action, ...extra }));
}

function onMessage(msg) {
  if (msg.type === "hello") {
    store.hello = msg;
    $("readonly-note").hidden = msg.can_act;
    if (msg.warning) showResult(msg.warning, true);
    setControls();
  } else if (msg.type === "state") {
    if (msg.reset) {
      store.static = msg.static || {};
      store.samples = [];
      store.events = [];
      $("events").innerHTML = "";
      view.auto = view.auto || !view.touched;
      applyStatic();
    }
    store.samples.push(...msg.samples_add);
    for (const e of msg.events_add) addEvent(e);
    store.state = msg;
    renderState();
  } else if (msg.type === "result") {
    onResult(msg);
  } else if (msg.type === "bye") {
    store.ended = true;
    $("ended-note").textContent = `${msg.text}: the page shows the last state`;
    $("ended-note").hidden = false;
    for (const id of ["pause", "resume", "abort", "kill", "play", "speed", "scrubber"]) $(id).disabled = true;
  }
}

function setStatus() {
  const el = $("link-status");
  el.textContent = store.connected ? "live" : store.ended ? "ended" : "offline: reconnecting…";
  el.classList.toggle("online", store.connected);
}

// ------------------------------------------------------------------ controls
const CONFIRM = {
  abort: "Abort the survey? Every vehicle returns home (RTL).",
  kill: "KILL: disarm every vehicle now? Vehicles in the air will fall.",
};
let pendingConfirm = null;

function setControls() {
  const replay = store.static.mode === "replay";
  document.querySelectorAll(".live-only").forEach((el) => (el.hidden = replay));
  $("replay-bar").hidden = !replay;
  const can = store.hello ? store.hello.can_act : false;
  for (const id of ["pause", "resume", "abort", "kill", "play", "speed", "scrubber"]) $(id).disabled = !can;
  $("mode-badge").textContent = replay ? "replay" : store.static.mode === "live" ? "live flight" : "connecting…";
}

function action(name, extra = {}) {
  if (CONFIRM[name]) {
    pendingConfirm = () => send(name, { confirm: true, ...extra });
    $("confirm-text").textContent = CONFIRM[name];
    $("confirm").hidden = false;
    return;
  }
  send(name, extra);
}

function onResult(msg) {
  if (!msg.ok) { showResult(`${msg.action || "action"}: ${msg.error}`, true); return; }
  const per = Object.entries(msg.vehicles || {}).map(([s, r]) => `${s}: ${r}`).join(", ");
  showResult(`${msg.text || msg.action}${per ? " — " + per : ""}`, false);
}

function showResult(text, error) {
  const el = $("action-result");
  el.textContent = text;
  el.classList.toggle("error", error);
  el.hidden = false;
}

for (const name of ["pause", "resume", "abort", "kill"]) $(name).addEventListener("click", () => action(name));
$("confirm-yes").addEventListener("click", () => { $("confirm").hidden = true; if (pendingConfirm) pendingConfirm(); pendingConfirm = null; });
$("confirm-no").addEventListener("click", () => { $("confirm").hidden = true; pendingConfirm = null; showResult("cancelled", false); });
$("play").addEventListener("click", () => {
  const r = store.state && store.state.replay;
  send(r && r.playing ? "pause" : "play");
});
$("speed").addEventListener("change", (e) => send("speed", { speed: Number(e.target.value) }));
let scrubbing = false;
$("scrubber").addEventListener("input", (e) => { scrubbing = true; send("seek", { t_s: Number(e.target.value) }); });
$("scrubber").addEventListener("change", () => { scrubbing = false; });

// ------------------------------------------------------------------ headline, table, events
const fmt = (v, d = 1) => (v === null || v === undefined || Number.isNaN(v) ? "–" : typeof v === "number" ? v.toFixed(d) : String(v));

function applyStatic() {
  setControls();
}

function renderState() {
  const s = store.state;
  const h = s.headline || {};
  $("clock").textContent = s.t_s === null || s.t_s === undefined ? "–" : `${s.t_s.toFixed(1)} s`;
  $("phase").textContent = (h.phase || "–") + (s.paused ? " (paused)" : "");
  const vs = s.vehicles || [];
  $("vehicle-count").textContent = String(vs.length);
  $("lost-count").textContent = String(vs.filter((v) => v.lost).length);
  $("waypoints").textContent = fmt(h.waypoints, 0);
  $("heals").textContent = fmt(h.heals, 0);
  $("best").textContent = s.estimate ? `${s.estimate.ppm.toFixed(1)} ppm` : "–";
  if (s.replay) {
    const r = s.replay;
    $("play").textContent = r.playing ? "Pause" : "Play";
    const sc = $("scrubber");
    sc.max = String(r.duration_s);
    if (!scrubbing) sc.value = String(r.t_s);
    $("replay-time").textContent = `${r.t_s.toFixed(1)} s / ${r.duration_s.toFixed(1)} s`;
    if (Number($("speed").value) !== r.speed && document.activeElement !== $("speed")) {
      const opt = [...$("speed").options].find((o) => Number(o.value) === r.speed);
      if (opt) $("speed").value = opt.value;
    }
  }
  renderTable(vs);
  markDirty();
}

let sortKey = "sysid";
let sortAsc = true;
document.querySelectorAll("#vehicles th").forEach((th) => th.addEventListener("click", () => {
  const k = th.dataset.key;
  if (sortKey === k) sortAsc = !sortAsc; else { sortKey = k; sortAsc = true; }
  renderTable((store.state && store.state.vehicles) || []);
}));

function renderTable(vs) {
  document.querySelectorAll("#vehicles th").forEach((th) => {
    th.classList.toggle("sorted", th.dataset.key === sortKey);
    th.classList.toggle("asc", th.dataset.key === sortKey && sortAsc);
  });
  const rows = [...vs].sort((a, b) => {
    const x = a[sortKey], y = b[sortKey];
    if (x === y) return a.sysid - b.sysid;
    if (x === null || x === undefined) return 1;
    if (y === null || y === undefined) return -1;
    return (x < y ? -1 : 1) * (sortAsc ? 1 : -1);
  });
  const body = document.querySelector("#vehicles tbody");
  const html = rows.map((v) => {
    const cls = v.lost ? "lost" : v.link === "STALE" ? "stale" : "";
    const cells = [v.sysid, fmt(v.slot, 0), fmt(v.level, 0), fmt(v.parent, 0), fmt(v.heir, 0), v.mode || "–",
      v.armed === undefined ? "–" : v.armed ? "yes" : "no", fmt(v.battery, 0), fmt(v.age, 1), fmt(v.co2, 1)];
    return `<tr data-sysid="${v.sysid}" data-link="${v.link || ""}" class="${cls}">` +
      cells.map((c) => `<td>${c}</td>`).join("") + "</tr>";
  }).join("");
  if (body.dataset.html !== html) { body.innerHTML = html; body.dataset.html = html; }
}

function addEvent(e) {
  store.events.push(e);
  const li = document.createElement("li");
  li.dataset.kind = e.kind;
  li.dataset.t = String(e.t_s);
  li.innerHTML = `<span class="t">${e.t_s.toFixed(1)} s</span><span class="text"></span>`;
  li.querySelector(".text").textContent = e.text;
  li.addEventListener("click", () => {
    if (e.x !== null && e.x !== undefined) { view.cx = e.x; view.cy = e.y; view.auto = false; view.touched = true; markDirty(); }
    if (store.static.mode === "replay" && store.hello && store.hello.can_act) send("seek", { t_s: e.t_s });
  });
  const list = $("events");
  const atEnd = list.scrollTop + list.clientHeight >= list.scrollHeight - 4;
  list.appendChild(li);
  if (atEnd) list.scrollTop = list.scrollHeight; // follow the newest unless the operator scrolled up
}

// ------------------------------------------------------------------ map
const map = $("map");
const ctx = map.getContext("2d");
const view = { cx: 0, cy: 0, scale: 2, auto: true, touched: false }; // scale: px per metre
window.dashboardView = view;
let dirty = true;
const markDirty = () => { dirty = true; };

const VIRIDIS = [[68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
  [31, 158, 137], [53, 183, 121], [110, 206, 88], [181, 222, 43], [253, 231, 37]];
function colour(f) {
  f = Math.max(0, Math.min(1, f)) * (VIRIDIS.length - 1);
  const i = Math.min(Math.floor(f), VIRIDIS.length - 2), u = f - i;
  const c = VIRIDIS[i].map((a, k) => Math.round(a + (VIRIDIS[i + 1][k] - a) * u));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}
const LINK_COLOUR = { CONNECTED: "#3ecf6e", STALE: "#f2b33d", LOST: "#e5484d" };
const PALETTE = ["#4aa3ff", "#ff9f43", "#3ecf6e", "#e5484d", "#b48cff", "#ffd84a", "#4dd6d6", "#ff5ec4",
  "#9ccc65", "#f06292", "#90a4ae", "#ffb74d", "#7986cb", "#a1887f", "#4db6ac", "#dce775", "#ba68c8",
  "#e57373", "#64b5f6", "#81c784"];
const vehicleColour = (sid) => PALETTE[(sid - 1) % PALETTE.length];

function toPx(x, y) { return [map.width / 2 + (x - view.cx) * view.scale, map.height / 2 - (y - view.cy) * view.scale]; }
function toM(px, py) { return [view.cx + (px - map.width / 2) / view.scale, view.cy - (py - map.height / 2) / view.scale]; }

function contentBounds() {
  const xs = [], ys = [];
  const add = (x, y) => { if (x !== null && y !== null && Number.isFinite(x) && Number.isFinite(y)) { xs.push(x); ys.push(y); } };
  const s = store.state;
  if (s) {
    for (const v of s.vehicles || []) add(v.x, v.y);
    for (const tr of Object.values(s.trails || {})) for (const [x, y] of tr) add(x, y);
    for (const [x, y] of s.spiral || []) add(x, y);
  }
  for (const r of store.samples) add(r[2], r[3]);
  const truth = store.static.truth;
  if (truth && truth.max_xy_m) add(truth.max_xy_m[0], truth.max_xy_m[1]);
  if (!xs.length) return null;
  return [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
}

function fitView() {
  const b = contentBounds();
  if (!b) return;
  const [x0, x1, y0, y1] = b;
  view.cx = (x0 + x1) / 2; view.cy = (y0 + y1) / 2;
  const w = Math.max(x1 - x0, 20), hgt = Math.max(y1 - y0, 20);
  view.scale = Math.min(map.width / (w * 1.25), map.height / (hgt * 1.25));
}

function resize() {
  const r = map.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  map.width = Math.max(1, Math.round(r.width * dpr)); map.height = Math.max(1, Math.round(r.height * dpr));
  const sr = $("series").getBoundingClientRect();
  $("series").width = Math.max(1, Math.round(sr.width * dpr)); $("series").height = Math.max(1, Math.round(sr.height * dpr));
  markDirty();
}
window.addEventListener("resize", resize);

let drag = null;
map.addEventListener("mousedown", (e) => { drag = [e.offsetX, e.offsetY, view.cx, view.cy]; map.style.cursor = "grabbing"; });
window.addEventListener("mouseup", () => { drag = null; map.style.cursor = "grab"; });
map.addEventListener("mousemove", (e) => {
  const dpr = window.devicePixelRatio || 1;
  if (drag) {
    view.cx = drag[2] - (e.offsetX - drag[0]) * dpr / view.scale;
    view.cy = drag[3] + (e.offsetY - drag[1]) * dpr / view.scale;
    view.auto = false; view.touched = true; markDirty();
  }
  const [x, y] = toM(e.offsetX * dpr, e.offsetY * dpr);
  const ll = toLatLon(x, y);
  $("cursor").textContent = `E ${x.toFixed(1)} m  N ${y.toFixed(1)} m` + (ll ? `   ${ll[0].toFixed(6)}°, ${ll[1].toFixed(6)}°` : "");
});
map.addEventListener("wheel", (e) => {
  e.preventDefault();
  const dpr = window.devicePixelRatio || 1;
  const [mx, my] = toM(e.offsetX * dpr, e.offsetY * dpr);
  view.scale *= Math.exp(-e.deltaY * 0.0015);
  view.scale = Math.max(0.02, Math.min(view.scale, 200));
  const [nx, ny] = toM(e.offsetX * dpr, e.offsetY * dpr);
  view.cx += mx - nx; view.cy += my - ny;
  view.auto = false; view.touched = true; markDirty();
}, { passive: false });
$("fit").addEventListener("click", () => { view.auto = true; view.touched = false; markDirty(); });

// Local east/north metres to WGS-84 latitude/longitude around the survey's origin
// (the ellipsoid's radii of curvature at the origin: centimetres over a survey's extent).
function toLatLon(x, y) {
  const o = store.static.origin;
  if (!o) return null;
  const a = 6378137.0, e2 = 6.69437999014e-3, phi = o.lat_deg * Math.PI / 180;
  const w = 1 - e2 * Math.sin(phi) ** 2;
  const m = a * (1 - e2) / w ** 1.5, n = a / Math.sqrt(w);
  return [o.lat_deg + (y / m) * 180 / Math.PI, o.lon_deg + (x / (n * Math.cos(phi))) * 180 / Math.PI];
}

function niceLength(m) {
  const p = 10 ** Math.floor(Math.log10(m));
  for (const k of [5, 2, 1]) if (k * p <= m) return k * p;
  return p;
}

function drawMap() {
  const W = map.width, H = map.height, dpr = window.devicePixelRatio || 1;
  if (view.auto) fitView();
  ctx.fillStyle = "#0d1114"; ctx.fillRect(0, 0, W, H);
  drawGrid(W, H, dpr);
  const s = store.state || {};
  const st = store.static;
  // fence
  if (st.fence && st.fence.radius_m) {
    const [ox, oy] = toPx(0, 0);
    ctx.strokeStyle = "#e5484d"; ctx.setLineDash([8 * dpr, 6 * dpr]); ctx.lineWidth = 1.5 * dpr;
    ctx.beginPath(); ctx.arc(ox, oy, st.fence.radius_m * view.scale, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
  }
  // plume outline and true maximum (emulated flights)
  if (st.truth) {
    ctx.strokeStyle = "rgba(255, 94, 196, 0.7)"; ctx.lineWidth = 1.2 * dpr;
    for (const line of st.truth.outline_m || []) {
      ctx.beginPath();
      line.forEach(([x, y], i) => { const [px, py] = toPx(x, y); if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
      ctx.stroke();
    }
    if (st.truth.source_xy_m) marker(...toPx(...st.truth.source_xy_m), "◆", "#ff5ec4", 13 * dpr);
    if (st.truth.max_xy_m) marker(...toPx(...st.truth.max_xy_m), "✚", "#ff5ec4", 16 * dpr);
  }
  // CO2 samples
  const ppm = store.samples.map((r) => r[4]).filter(Number.isFinite);
  const lo = ppm.length ? Math.min(...ppm) : 0, hi = ppm.length ? Math.max(...ppm) : 1;
  for (const r of store.samples) {
    if (r[2] === null) continue;
    const [px, py] = toPx(r[2], r[3]);
    ctx.fillStyle = colour(hi > lo ? (r[4] - lo) / (hi - lo) : 0.5);
    ctx.beginPath(); ctx.arc(px, py, 3.2 * dpr, 0, 2 * Math.PI); ctx.fill();
  }
  drawLegend(lo, hi, ppm.length > 0);
  // spiral ahead and the current waypoint
  if ((s.spiral || []).length) {
    ctx.strokeStyle = "#4aa3ff"; ctx.setLineDash([2 * dpr, 4 * dpr]); ctx.lineWidth = 1.5 * dpr;
    ctx.beginPath();
    s.spiral.forEach(([x, y], i) => { const [px, py] = toPx(x, y); if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
    ctx.stroke(); ctx.setLineDash([]);
  }
  if (s.waypoint) {
    const [px, py] = toPx(...s.waypoint);
    ctx.strokeStyle = "#4aa3ff"; ctx.lineWidth = 2 * dpr;
    ctx.beginPath(); ctx.moveTo(px - 7 * dpr, py); ctx.lineTo(px + 7 * dpr, py); ctx.moveTo(px, py - 7 * dpr); ctx.lineTo(px, py + 7 * dpr); ctx.stroke();
  }
  // trails
  for (const [sid, tr] of Object.entries(s.trails || {})) {
    if (tr.length < 2) continue;
    ctx.strokeStyle = vehicleColour(Number(sid)); ctx.globalAlpha = 0.45; ctx.lineWidth = 1.2 * dpr;
    ctx.beginPath();
    tr.forEach(([x, y], i) => { const [px, py] = toPx(x, y); if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
    ctx.stroke(); ctx.globalAlpha = 1;
  }
  // formation: parent links and heir arrows
  const at = {};
  for (const v of s.vehicles || []) if (v.x !== null && v.x !== undefined) at[v.sysid] = v;
  for (const v of s.vehicles || []) {
    if (v.lost || !at[v.sysid]) continue;
    if (v.parent && at[v.parent]) {
      ctx.strokeStyle = "#7b8794"; ctx.lineWidth = 1.2 * dpr;
      const [a, b] = toPx(v.x, v.y), [c, d] = toPx(at[v.parent].x, at[v.parent].y);
      ctx.beginPath(); ctx.moveTo(a, b); ctx.lineTo(c, d); ctx.stroke();
    }
    if (v.heir && at[v.heir] && !at[v.heir].lost) arrow(at[v.heir], v, dpr);
    if (v.heir_to) arrow(v, { x: v.heir_to[0], y: v.heir_to[1] }, dpr); // replay: a heir on its way
  }
  // vehicles
  for (const v of s.vehicles || []) {
    if (!at[v.sysid]) continue;
    const [px, py] = toPx(v.x, v.y);
    drawVehicle(px, py, v, dpr);
  }
  // the running estimate of the maximum
  if (s.estimate) marker(...toPx(s.estimate.x, s.estimate.y), "★", "#ffd84a", 18 * dpr);
  drawScaleBar(W, H, dpr);
  drawNorth(W, H, dpr);
}

function drawGrid(W, H, dpr) {
  const step = niceLength(120 * dpr / view.scale);
  const [x0, y1] = toM(0, 0), [x1, y0] = toM(W, H);
  ctx.strokeStyle = "#1a2229"; ctx.lineWidth = 1;
  ctx.beginPath();
  for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) { const [px] = toPx(x, 0); ctx.moveTo(px, 0); ctx.lineTo(px, H); }
  for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) { const [, py] = toPx(0, y); ctx.moveTo(0, py); ctx.lineTo(W, py); }
  ctx.stroke();
}

function marker(px, py, glyph, colourText, size) {
  ctx.font = `${size}px sans-serif`; ctx.textAlign = "center"; ctx.textBaseline = "middle";
  ctx.fillStyle = colourText; ctx.fillText(glyph, px, py);
}

function arrow(from, to, dpr) {
  const [a, b] = toPx(from.x, from.y), [c, d] = toPx(to.x, to.y);
  const ang = Math.atan2(d - b, c - a), L = Math.hypot(c - a, d - b);
  if (L < 12 * dpr) return;
  const ex = c - Math.cos(ang) * 9 * dpr, ey = d - Math.sin(ang) * 9 * dpr;
  ctx.strokeStyle = "#ff9f43"; ctx.fillStyle = "#ff9f43"; ctx.lineWidth = 1.5 * dpr; ctx.setLineDash([5 * dpr, 4 * dpr]);
  ctx.beginPath(); ctx.moveTo(a, b); ctx.lineTo(ex, ey); ctx.stroke(); ctx.setLineDash([]);
  ctx.beginPath(); ctx.moveTo(ex, ey);
  ctx.lineTo(ex - Math.cos(ang - 0.45) * 7 * dpr, ey - Math.sin(ang - 0.45) * 7 * dpr);
  ctx.lineTo(ex - Math.cos(ang + 0.45) * 7 * dpr, ey - Math.sin(ang + 0.45) * 7 * dpr); ctx.closePath(); ctx.fill();
}

function drawVehicle(px, py, v, dpr) {
  const link = v.lost ? "LOST" : v.link || "CONNECTED";
  const c = LINK_COLOUR[link] || "#8a96a3";
  ctx.save(); ctx.translate(px, py);
  if (v.lost) {
    ctx.strokeStyle = c; ctx.lineWidth = 2.5 * dpr; const r = 6 * dpr;
    ctx.beginPath(); ctx.moveTo(-r, -r); ctx.lineTo(r, r); ctx.moveTo(r, -r); ctx.lineTo(-r, r); ctx.stroke();
  } else {
    ctx.rotate(((v.heading_deg || 0) * Math.PI) / 180); // heading: clockwise from north, canvas y is down
    ctx.fillStyle = c; ctx.strokeStyle = "#0d1114"; ctx.lineWidth = 1.5 * dpr;
    ctx.beginPath(); ctx.moveTo(0, -10 * dpr); ctx.lineTo(6.5 * dpr, 7 * dpr); ctx.lineTo(0, 3.5 * dpr); ctx.lineTo(-6.5 * dpr, 7 * dpr); ctx.closePath();
    ctx.fill(); ctx.stroke();
  }
  ctx.restore();
  ctx.font = `${11 * dpr}px sans-serif`; ctx.textAlign = "left"; ctx.textBaseline = "middle";
  ctx.fillStyle = "#dde3ea"; ctx.fillText(String(v.sysid), px + 9 * dpr, py - 9 * dpr);
}

function drawScaleBar(W, H, dpr) {
  const m = niceLength(140 * dpr / view.scale), px = m * view.scale;
  const x0 = W - px - 20 * dpr, y0 = H - 24 * dpr;
  ctx.strokeStyle = "#dde3ea"; ctx.lineWidth = 2 * dpr;
  ctx.beginPath(); ctx.moveTo(x0, y0 - 5 * dpr); ctx.lineTo(x0, y0); ctx.lineTo(x0 + px, y0); ctx.lineTo(x0 + px, y0 - 5 * dpr); ctx.stroke();
  ctx.fillStyle = "#dde3ea"; ctx.font = `${11 * dpr}px sans-serif`; ctx.textAlign = "center"; ctx.textBaseline = "bottom";
  ctx.fillText(m >= 1000 ? `${m / 1000} km` : `${m} m`, x0 + px / 2, y0 - 6 * dpr);
}

function drawNorth(W, H, dpr) {
  const x = W - 30 * dpr, y = H - 90 * dpr;
  ctx.fillStyle = "#dde3ea";
  ctx.beginPath(); ctx.moveTo(x, y - 18 * dpr); ctx.lineTo(x + 7 * dpr, y + 6 * dpr); ctx.lineTo(x, y); ctx.lineTo(x - 7 * dpr, y + 6 * dpr); ctx.closePath(); ctx.fill();
  ctx.font = `bold ${12 * dpr}px sans-serif`; ctx.textAlign = "center"; ctx.textBaseline = "bottom";
  ctx.fillText("N", x, y - 19 * dpr);
}

function drawLegend(lo, hi, have) {
  const bar = $("legend-bar"), c = bar.getContext("2d");
  for (let i = 0; i < bar.width; i++) { c.fillStyle = colour(i / (bar.width - 1)); c.fillRect(i, 0, 1, bar.height); }
  $("legend-min").textContent = have ? lo.toFixed(0) : "–";
  $("legend-max").textContent = have ? hi.toFixed(0) : "–";
}

// ------------------------------------------------------------------ CO2 time series
function drawSeries() {
  const cv = $("series"), c = cv.getContext("2d"), W = cv.width, H = cv.height, dpr = window.devicePixelRatio || 1;
  c.fillStyle = "#101418"; c.fillRect(0, 0, W, H);
  const rows = store.samples.filter((r) => Number.isFinite(r[4]));
  const padL = 46 * dpr, padB = 18 * dpr, padT = 8 * dpr, padR = 150 * dpr;
  c.fillStyle = "#8a96a3"; c.font = `${11 * dpr}px sans-serif`;
  if (!rows.length) { c.textAlign = "left"; c.fillText("CO2 per vehicle: no readings yet", padL, H / 2); return; }
  const t0 = Math.min(...rows.map((r) => r[0])), t1 = Math.max(...rows.map((r) => r[0]), t0 + 1);
  const lo = Math.min(...rows.map((r) => r[4])), hi = Math.max(...rows.map((r) => r[4]), lo + 1);
  const X = (t) => padL + ((t - t0) / (t1 - t0)) * (W - padL - padR);
  const Y = (v) => H - padB - ((v - lo) / (hi - lo)) * (H - padB - padT);
  c.strokeStyle = "#2a3440"; c.beginPath(); c.moveTo(padL, padT); c.lineTo(padL, H - padB); c.lineTo(W - padR, H - padB); c.stroke();
  c.textAlign = "right"; c.textBaseline = "middle";
  c.fillText(hi.toFixed(0), padL - 4 * dpr, Y(hi)); c.fillText(lo.toFixed(0), padL - 4 * dpr, Y(lo));
  c.textAlign = "center"; c.textBaseline = "top";
  c.fillText(`${t0.toFixed(0)} s`, X(t0), H - padB + 2 * dpr); c.fillText(`${t1.toFixed(0)} s`, X(t1), H - padB + 2 * dpr);
  const by = {};
  for (const r of rows) (by[r[1]] = by[r[1]] || []).push(r);
  let k = 0;
  for (const [sid, rs] of Object.entries(by)) {
    c.strokeStyle = vehicleColour(Number(sid)); c.lineWidth = 1.3 * dpr; c.beginPath();
    rs.forEach((r, i) => (i ? c.lineTo(X(r[0]), Y(r[4])) : c.moveTo(X(r[0]), Y(r[4]))));
    c.stroke();
    c.fillStyle = vehicleColour(Number(sid)); c.textAlign = "left"; c.textBaseline = "top";
    c.fillText(`vehicle ${sid}`, W - padR + 10 * dpr + (k % 2) * 70 * dpr, padT + Math.floor(k / 2) * 13 * dpr);
    k++;
  }
}

function frame() {
  if (dirty) { dirty = false; drawMap(); drawSeries(); }
  requestAnimationFrame(frame);
}

resize();
setStatus();
connect();
requestAnimationFrame(frame);
