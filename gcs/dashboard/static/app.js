// LoCUS dashboard page. It draws what the ground station pushes over /ws and sends the
// operator's actions back; it computes no mission state of its own. One library, Leaflet
// (vendored in static/vendor/leaflet, served by the ground station: no CDN), for the map.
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
    setBasemap(msg.tiles);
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
    for (const id of ["pause", "resume", "abort", "kill", "play", "speed", "scrubber", "go"]) $(id).disabled = true;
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
// Go: the operator's take-off decision (pre-flight). With fewer vehicles ready than
// expected it asks a second time, and says so to the ground station ("fewer": true).
function goAction() {
  const pf = (store.state && store.state.preflight) || {};
  const ready = (pf.vehicles || []).filter((v) => v.ready).length;
  if (pf.fewer_than_expected) {
    pendingConfirm = () => send("go", { fewer: true });
    $("confirm-text").textContent = `Only ${ready} of ${pf.expected} expected vehicles are ready. ` +
      `Take off with ${ready}?`;
    $("confirm").hidden = false;
    return;
  }
  send("go", { fewer: false });
}
$("go").addEventListener("click", goAction);
let pendingConfirm = null;

function setControls() {
  const replay = store.static.mode === "replay";
  document.querySelectorAll(".live-only").forEach((el) => (el.hidden = replay));
  $("replay-bar").hidden = !replay;
  const can = store.hello ? store.hello.can_act : false;
  for (const id of ["pause", "resume", "abort", "kill", "play", "speed", "scrubber", "go"]) $(id).disabled = !can;
  // live: mission time; replay: a flight of ours counts from its mission start too (its
  // journal says when), any other log from its first record; the scrubber moves that clock
  const clock = store.static.clock || {};
  const fromLog = replay && clock.label !== "mission start";
  $("clock-label").textContent = fromLog ? "T+ (from the log's start)" : "T+ (from mission start)";
  $("clock-label").parentElement.title = replay ? `replay time: seconds since ${clock.text || "the log's first record"}` +
    "; UTC beside it" : "mission time: seconds since the mission start, the origin of every event time, " +
    "of --fail/--cut times and of the replay of this flight";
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
  fitted = "";
  setBasemap(null);
}

function renderState() {
  const s = store.state;
  const h = s.headline || {};
  $("clock").textContent = s.t_s === null || s.t_s === undefined ? "not started" : `${s.t_s.toFixed(1)} s`;
  $("utc").textContent = Number.isFinite(s.unix_s) ? new Date(s.unix_s * 1000).toISOString().slice(11, 19) + " UTC" : "–";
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
    // the scrubber runs on the page's clock: from the log's first record (below 0 for a
    // flight of ours, whose clock counts from its mission start) to the log's end
    const lo = Number.isFinite(r.start_s) ? r.start_s : 0, hi = Number.isFinite(r.end_s) ? r.end_s : r.duration_s;
    sc.min = String(Math.floor(lo * 10) / 10); // on the 0.1 s step: whole tenths stay reachable
    sc.max = String(hi);
    if (!scrubbing) sc.value = String(r.t_s);
    $("replay-time").textContent = `${r.t_s.toFixed(1)} s / ${hi.toFixed(1)} s`;
    if (Number($("speed").value) !== r.speed && document.activeElement !== $("speed")) {
      const opt = [...$("speed").options].find((o) => Number(o.value) === r.speed);
      if (opt) $("speed").value = opt.value;
    }
  }
  renderTable(vs);
  renderAlarms(s.alarms || []);
  renderKill(s.kill);
  renderPreflight(s);
  markDirty();
}

// ------------------------------------------------------------------ alarms
// Each alarm (lost vehicle, its own failsafe, low battery, GCS link in trouble) has an id
// from the ground station; its banner stays until this page's operator acknowledges it, and
// a new one sounds a tone (Web Audio: no sound file).
const acked = new Set();
const shownAlarms = new Set();
store.beeps = 0;
let audio = null;
function beep() {
  store.beeps++;
  try {
    audio = audio || new (window.AudioContext || window.webkitAudioContext)();
    if (audio.state === "suspended") audio.resume();
    const t = audio.currentTime;
    for (const [k, f] of [[0, 880], [1, 660], [2, 880]]) {
      const o = audio.createOscillator(), g = audio.createGain();
      o.type = "square"; o.frequency.value = f;
      g.gain.setValueAtTime(0.0001, t + k * 0.22); g.gain.exponentialRampToValueAtTime(0.2, t + k * 0.22 + 0.02);
      g.gain.exponentialRampToValueAtTime(0.0001, t + k * 0.22 + 0.2);
      o.connect(g).connect(audio.destination); o.start(t + k * 0.22); o.stop(t + k * 0.22 + 0.21);
    }
  } catch (err) { /* no audio device: the banner still shows */ }
}
const seenAlarms = new Map(); // id -> alarm: kept until acknowledged, even once the condition clears
function renderAlarms(alarms) {
  for (const a of alarms) seenAlarms.set(a.id, a);
  const open = [...seenAlarms.values()].filter((a) => !acked.has(a.id));
  let fresh = false;
  for (const a of open) if (!shownAlarms.has(a.id)) { shownAlarms.add(a.id); fresh = true; }
  if (fresh) beep();
  const box = $("alarms");
  const html = open.map((a) => `<div class="alarm" data-id="${a.id}" data-kind="${a.kind}">` +
    `<strong>ALARM</strong> <span class="t">${a.t_s === null ? "" : "T+" + a.t_s.toFixed(1) + " s"}</span> ` +
    `<span class="text"></span><button type="button" class="ack">Acknowledge</button></div>`).join("");
  if (box.dataset.html === html) return;
  box.dataset.html = html; box.innerHTML = html;
  box.querySelectorAll(".alarm").forEach((el, k) => {
    el.querySelector(".text").textContent = open[k].text;
    el.querySelector(".ack").addEventListener("click", () => { acked.add(el.dataset.id); renderAlarms([]); });
  });
}
function renderKill(kill) {
  const el = $("kill-banner");
  if (!kill) { el.hidden = true; return; }
  const per = Object.entries(kill.vehicles || {}).map(([s, r]) => `${s}: ${r}`).join(", ");
  el.textContent = `Swarm disarmed by the operator (kill) at T+${fmt(kill.t_s, 1)} s. ${per}`;
  el.hidden = false;
}

// ------------------------------------------------------------------ pre-flight
function renderPreflight(s) {
  const pf = s.preflight;
  const box = $("preflight");
  const live = store.static.mode !== "replay";
  $("go-controls").hidden = !(live && pf && pf.awaiting_go);
  if (!pf) { box.hidden = true; return; }
  box.hidden = false;
  const vs = pf.vehicles || [];
  const ready = vs.filter((v) => v.ready).length;
  $("preflight-summary").textContent = `: ${ready} of ${pf.expected === null || pf.expected === undefined ? vs.length : pf.expected} ready` +
    (pf.fewer_than_expected && pf.awaiting_go ? " (fewer than expected)" : "") + (pf.awaiting_go ? ": waiting for the operator's go" : "");
  $("go").textContent = pf.fewer_than_expected ? `Go with ${ready} of ${pf.expected}…` : "Go: take off";
  $("preflight-failure").hidden = !pf.failure;
  $("preflight-failure").textContent = pf.failure ? `pre-flight failed: ${pf.failure}` : "";
  const esc = (t) => String(t).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
  const html = vs.map((v) => {
    const checks = Object.entries(v.checks || {}).map(([k, r]) =>
      `<span class="check ${r === "ok" ? "ok" : "bad"}">${esc(k)}${r === "ok" ? " ✓" : ": " + esc(r)}</span>`).join(" ");
    return `<tr data-sysid="${v.sysid}" class="${v.ready ? "ready" : "not-ready"}"><td>${v.sysid}</td>` +
      `<td>${v.ready ? "ready" : "not ready"}</td><td>${fmt(v.waiting_s, 0)}</td><td class="left">${checks}</td>` +
      `<td class="left">${(v.autopilot_says || []).map(esc).join("<br>")}</td></tr>`;
  }).join("");
  const body = document.querySelector("#preflight-table tbody");
  if (body.dataset.html !== html) { body.innerHTML = html; body.dataset.html = html; }
}

let sortKey = "sysid";
let sortAsc = true;
document.querySelectorAll("#vehicles th").forEach((th) => th.addEventListener("click", () => {
  const k = th.dataset.key;
  if (sortKey === k) sortAsc = !sortAsc; else { sortKey = k; sortAsc = true; }
  renderTable((store.state && store.state.vehicles) || []);
}));

// GPS_FIX_TYPE names, then "/" and the satellites in view
const FIX = ["no GPS", "no fix", "2D", "3D", "DGPS", "RTK float", "RTK fixed", "static", "PPP"];
function gps(v) {
  if (v.gps_fix === undefined || v.gps_fix === null) return "–";
  return `${FIX[v.gps_fix] || v.gps_fix}` + (v.sats === undefined || v.sats === null ? "" : `/${v.sats}`);
}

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
      v.armed === undefined || v.armed === null ? "–" : v.armed ? "yes" : "no", fmt(v.alt_m ?? v.z, 1),
      fmt(v.speed_m_s, 1), gps(v), fmt(v.battery_v, 1), fmt(v.battery, 0), fmt(v.age, 1), fmt(v.co2, 1)];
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
    if (e.x !== null && e.x !== undefined) centreOn(e.x, e.y);
    if (store.static.mode === "replay" && store.hello && store.hello.can_act) send("seek", { t_s: e.t_s });
  });
  const list = $("events");
  const atEnd = list.scrollTop + list.clientHeight >= list.scrollHeight - 4;
  list.appendChild(li);
  if (atEnd) list.scrollTop = list.scrollHeight; // follow the newest unless the operator scrolled up
}

// ------------------------------------------------------------------ map
// Leaflet (vendored, static/vendor/leaflet) owns the view: pan, zoom, the basemap tiles the
// ground station serves (--tiles) and the scale. Everything of the flight is drawn on one
// canvas over it, in the survey's local east/north metres, through an affine transform
// taken from Leaflet once per frame (around the view's centre: Web Mercator is linear to
// centimetres over a survey's extent).
const overlay = $("overlay");
const ctx = overlay.getContext("2d");
const view = { cx: 0, cy: 0, scale: 2, auto: true, touched: false }; // scale: canvas px per metre
window.dashboardView = view;
let dirty = true;
const markDirty = () => { dirty = true; };
const perf = { draws: 0, total_ms: 0, max_ms: 0, last_ms: 0 }; // the page's own cost (bench, tests)
window.dashboardPerf = perf;

const lmap = L.map("map", {
  zoomSnap: 0, zoomDelta: 0.5, wheelPxPerZoomLevel: 90, zoomAnimation: false, fadeAnimation: false,
  markerZoomAnimation: false, inertia: false, maxZoom: 24, minZoom: 2, attributionControl: true,
}).setView([0, 0], 17);
lmap.attributionControl.setPrefix("Leaflet");
L.control.scale({ imperial: false, position: "bottomright" }).addTo(lmap);
window.dashboardMap = lmap;
let basemap = null;
let programmatic = false; // a move of ours (fit, centring), not the operator's
function moveMap(fn) { programmatic = true; try { fn(); } finally { programmatic = false; } markDirty(); }

let wantedTiles = null;
// The tile layer is added once the map knows where it is (the survey's origin, or the
// tile set's bounds): not before, or it would ask for tiles at 0°, 0°.
function setBasemap(tiles) {
  if (tiles) wantedTiles = tiles;
  tiles = wantedTiles;
  if (basemap || !tiles) return;
  const b = tiles.bounds;
  if (!store.static.origin) {
    if (!b) return;
    moveMap(() => lmap.setView([(b[1] + b[3]) / 2, (b[0] + b[2]) / 2], tiles.max_zoom, { animate: false }));
  } else if (!fitted) {
    moveMap(() => lmap.setView(toLatLon(0, 0), lmap.getZoom(), { animate: false }));
  }
  basemap = L.tileLayer(tiles.url, {
    minNativeZoom: tiles.min_zoom, maxNativeZoom: tiles.max_zoom, maxZoom: 24,
    attribution: tiles.attribution || tiles.name, keepBuffer: 2, updateWhenZooming: false,
  }).addTo(lmap);
  basemap.on("tileload", () => { store.tilesLoaded = (store.tilesLoaded || 0) + 1; });
  document.body.classList.add("has-basemap");
  markDirty();
}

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

// the local frame's origin (the static doc's), or the equator until the survey has one
const origin = () => store.static.origin || { lat_deg: 0, lon_deg: 0 };
function radii() {
  const o = origin(), a = 6378137.0, e2 = 6.69437999014e-3, phi = o.lat_deg * Math.PI / 180;
  const w = 1 - e2 * Math.sin(phi) ** 2;
  return [a * (1 - e2) / w ** 1.5, (a / Math.sqrt(w)) * Math.cos(phi)]; // metres per radian north, east
}
// Local east/north metres to WGS-84 latitude/longitude around the survey's origin
// (the ellipsoid's radii of curvature at the origin: centimetres over a survey's extent).
function toLatLon(x, y) {
  const o = origin(), [m, n] = radii();
  return [o.lat_deg + (y / m) * 180 / Math.PI, o.lon_deg + (x / n) * 180 / Math.PI];
}
function toLocal(lat, lon) {
  const o = origin(), [m, n] = radii();
  return [(lon - o.lon_deg) * Math.PI / 180 * n, (lat - o.lat_deg) * Math.PI / 180 * m];
}

let P = { cx: 0, cy: 0, x0: 0, y0: 0, ex: 1, ey: 0, nx: 0, ny: -1 }; // metres -> canvas px
function project() {
  const dpr = window.devicePixelRatio || 1;
  const c = lmap.getCenter(), [cx, cy] = toLocal(c.lat, c.lng);
  const p0 = lmap.latLngToContainerPoint(toLatLon(cx, cy));
  const pe = lmap.latLngToContainerPoint(toLatLon(cx + 100, cy));
  const pn = lmap.latLngToContainerPoint(toLatLon(cx, cy + 100));
  P = { cx, cy, x0: p0.x * dpr, y0: p0.y * dpr, ex: (pe.x - p0.x) * dpr / 100, ey: (pe.y - p0.y) * dpr / 100,
    nx: (pn.x - p0.x) * dpr / 100, ny: (pn.y - p0.y) * dpr / 100 };
  view.scale = Math.hypot(P.ex, P.ey);
}
function toPx(x, y) { const dx = x - P.cx, dy = y - P.cy; return [P.x0 + dx * P.ex + dy * P.nx, P.y0 + dx * P.ey + dy * P.ny]; }
// the page point (CSS px in the map's box) where local (x, y) is drawn: for the tests
window.dashboardPoint = (x, y) => { const d = window.devicePixelRatio || 1, [a, b] = toPx(x, y); return [a / d, b / d]; };
function toM(px, py) {
  const det = P.ex * P.ny - P.nx * P.ey, u = px - P.x0, v = py - P.y0;
  return [P.cx + (u * P.ny - v * P.nx) / det, P.cy + (v * P.ex - u * P.ey) / det];
}

function contentBounds() {
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  const add = (x, y) => {
    if (x === null || y === null || !Number.isFinite(x) || !Number.isFinite(y)) return;
    if (x < x0) x0 = x; if (x > x1) x1 = x; if (y < y0) y0 = y; if (y > y1) y1 = y;
  };
  const s = store.state;
  if (s) {
    for (const v of s.vehicles || []) add(v.x, v.y);
    for (const tr of Object.values(s.trails || {})) for (const [x, y] of tr) add(x, y);
    for (const [x, y] of s.spiral || []) add(x, y);
  }
  for (const r of store.samples) add(r[2], r[3]);
  const truth = store.static.truth;
  if (truth && truth.max_xy_m) add(truth.max_xy_m[0], truth.max_xy_m[1]);
  if (truth && truth.source_xy_m) add(truth.source_xy_m[0], truth.source_xy_m[1]);
  if (x0 === Infinity) return null;
  return [x0, x1, y0, y1];
}

let fitted = "";
function fitView(force = false) {
  const b = contentBounds();
  if (!b) return;
  let [x0, x1, y0, y1] = b;
  const mx = (x0 + x1) / 2, my = (y0 + y1) / 2, w = Math.max(x1 - x0, 20) * 0.625, h = Math.max(y1 - y0, 20) * 0.625;
  [x0, x1, y0, y1] = [mx - w, mx + w, my - h, my + h];
  if (!force && fitted && fitsNow(b)) return; // refit only when the swarm leaves the view or shrinks in it:
  fitted = "yes";                               // each refit makes Leaflet move its tiles
  perf.fits = (perf.fits || 0) + 1;
  moveMap(() => lmap.fitBounds([toLatLon(x0, y0), toLatLon(x1, y1)], { animate: false, padding: [0, 0] }));
  [view.cx, view.cy] = [mx, my];
}

function fitsNow([x0, x1, y0, y1]) {
  project();
  const W = overlay.width, H = overlay.height;
  const [ax, ay] = toPx(x0, y1), [bx, by] = toPx(x1, y0);
  const inside = ax >= 0.04 * W && bx <= 0.96 * W && ay >= 0.04 * H && by <= 0.96 * H;
  return inside && (bx - ax > 0.45 * W || by - ay > 0.45 * H);
}

function centreOn(x, y) {
  view.cx = x; view.cy = y; view.auto = false; view.touched = true;
  moveMap(() => lmap.setView(toLatLon(x, y), lmap.getZoom(), { animate: false }));
}

function resize() {
  const r = overlay.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  overlay.width = Math.max(1, Math.round(r.width * dpr)); overlay.height = Math.max(1, Math.round(r.height * dpr));
  const sr = $("series").getBoundingClientRect();
  $("series").width = Math.max(1, Math.round(sr.width * dpr)); $("series").height = Math.max(1, Math.round(sr.height * dpr));
  lmap.invalidateSize({ animate: false });
  fitted = "";
  markDirty();
}
window.addEventListener("resize", resize);
lmap.on("movestart zoomstart", () => { if (!programmatic) { view.auto = false; view.touched = true; } });
lmap.on("move zoom resize viewreset", markDirty);
lmap.on("moveend", () => { if (!programmatic) { const c = lmap.getCenter(); [view.cx, view.cy] = toLocal(c.lat, c.lng); } });
lmap.on("mousemove", (e) => {
  const [x, y] = toLocal(e.latlng.lat, e.latlng.lng);
  $("cursor").textContent = `E ${x.toFixed(1)} m  N ${y.toFixed(1)} m` +
    (store.static.origin ? `   ${e.latlng.lat.toFixed(6)}°, ${e.latlng.lng.toFixed(6)}°` : "");
});
$("fit").addEventListener("click", () => { view.auto = true; view.touched = false; fitView(true); markDirty(); });

function niceLength(m) {
  const p = 10 ** Math.floor(Math.log10(m));
  for (const k of [5, 2, 1]) if (k * p <= m) return k * p;
  return p;
}

function drawMap() {
  const t0 = performance.now();
  const W = overlay.width, H = overlay.height, dpr = window.devicePixelRatio || 1;
  if (view.auto) fitView();
  project();
  ctx.clearRect(0, 0, W, H);
  if (!basemap) drawGrid(W, H, dpr);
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
  const ms = performance.now() - t0;
  perf.draws++; perf.total_ms += ms; perf.last_ms = ms; perf.max_ms = Math.max(perf.max_ms, ms);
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
