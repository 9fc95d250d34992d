// magman live view: draws snapshots streamed by the server (Server-Sent Events),
// or plays a recording fetched from /recording.  No dependencies, no build step.
// What is drawn is also kept in window.magmanView, so that a test can read the page's state.
"use strict";

const TRAIL_S = 1.5, TRACE_S = 10;
const view = window.magmanView = {
  layout: null, last: null, updates: 0, fps: 0, errors: [],
  drawn: { balls: [], coilFill: [] }, history: [],
};
const $ = (id) => document.getElementById(id);
const bowl = $("bowl"), ctx = bowl.getContext("2d");
const TRACES = [
  { key: "x", label: "x [mm]", f: (b) => b.est && 1e3 * b.est[0], g: (b) => b.true && 1e3 * b.true[0] },
  { key: "y", label: "y [mm]", f: (b) => b.est && 1e3 * b.est[1], g: (b) => b.true && 1e3 * b.true[1] },
  { key: "v", label: "speed [m/s]", f: (b) => b.est && Math.hypot(b.est[2], b.est[3]) },
  { key: "F", label: "|F desired| [mN]", f: (b) => b.force && 1e3 * Math.hypot(b.force[0], b.force[1]) },
];
const BALL_COLOURS = ["#1f77b4", "#2ca02c", "#9467bd", "#8c564b"];
let scale = 1, half = 0;

function setupTraces() {
  const div = $("traces"); div.innerHTML = "";
  for (const tr of TRACES) {
    const c = document.createElement("canvas"); c.width = 420; c.height = 80; c.id = "trace-" + tr.key;
    div.appendChild(c); tr.canvas = c;
  }
}

function onLayout(layout) {
  view.layout = layout; view.history = [];
  half = layout.rim_radius_m * 1.08; scale = bowl.width / (2 * half);
  $("title").textContent = `${layout.mode}: ${layout.scenario} (${layout.model}, seed ${layout.seed})`;
  const sel = $("scenario"); sel.innerHTML = "";
  for (const name of layout.scenarios || []) {
    const o = document.createElement("option"); o.textContent = name;
    if (name === layout.scenario) o.selected = true; sel.appendChild(o);
  }
  sel.hidden = !(layout.scenarios || []).length;
  const live = layout.mode !== "replay";
  $("live-controls").hidden = !live; $("replay-controls").hidden = live;
  for (const [id, name] of [["btn-off", "all_off"], ["btn-drive", "all_off"], ["btn-stop", "stop"]])
    $(id).disabled = !(layout.controls || []).includes(name);
  setupTraces();
}

const px = (x, y) => [bowl.width / 2 + x * scale, bowl.height / 2 - y * scale];

function coilColour(u) {
  // white -> orange -> red, the legend's ramp
  const a = Math.max(0, Math.min(1, u));
  const mix = (c0, c1, s) => c0.map((v, i) => Math.round(v + (c1[i] - v) * s));
  const c = a < 0.5 ? mix([240, 240, 240], [245, 176, 65], a / 0.5) : mix([245, 176, 65], [192, 57, 43], (a - 0.5) / 0.5);
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

function drawBowl(s) {
  const L = view.layout; if (!L) return;
  ctx.clearRect(0, 0, bowl.width, bowl.height);
  ctx.lineWidth = 1;
  for (const [r, style] of [[L.rim_radius_m, "#999"], [L.flat_radius_m, "#bbb"]]) {
    const [cx, cy] = px(0, 0);
    ctx.beginPath(); ctx.arc(cx, cy, r * scale, 0, 2 * Math.PI); ctx.strokeStyle = style; ctx.stroke();
  }
  const fills = [];
  L.coils.forEach(([x, y], k) => {
    const [cx, cy] = px(x, y), u = s ? s.u[k] || 0 : 0, fill = coilColour(u);
    fills.push(fill);
    ctx.beginPath(); ctx.arc(cx, cy, L.coil_radius_m * scale * 0.92, 0, 2 * Math.PI);
    ctx.fillStyle = fill; ctx.fill(); ctx.strokeStyle = "#888"; ctx.stroke();
  });
  view.drawn.coilFill = fills;
  if (!s) return;
  // trails
  const since = s.t - TRAIL_S, hist = view.history.filter((h) => h.t >= since);
  s.balls.forEach((b, i) => {
    const col = BALL_COLOURS[i % BALL_COLOURS.length];
    for (const [key, dash] of [["true", []], ["est", [4, 3]]]) {
      ctx.beginPath(); ctx.setLineDash(dash); ctx.strokeStyle = col; let first = true;
      for (const h of hist) { const p = h.balls[i] && h.balls[i][key]; if (!p) continue;
        const [cx, cy] = px(p[0], p[1]); if (first) ctx.moveTo(cx, cy); else ctx.lineTo(cx, cy); first = false; }
      ctx.stroke(); ctx.setLineDash([]);
    }
  });
  const drawn = [];
  const rb = Math.max(3, L.ball_radius_m * scale);
  s.balls.forEach((b, i) => {
    const col = BALL_COLOURS[i % BALL_COLOURS.length], d = {};
    if (b.true) { const [cx, cy] = px(b.true[0], b.true[1]); d.true_px = [cx, cy];
      ctx.beginPath(); ctx.arc(cx, cy, rb, 0, 2 * Math.PI); ctx.fillStyle = col; ctx.globalAlpha = 0.45; ctx.fill(); ctx.globalAlpha = 1; }
    if (b.est) { const [cx, cy] = px(b.est[0], b.est[1]); d.est_px = [cx, cy];
      ctx.beginPath(); ctx.arc(cx, cy, rb, 0, 2 * Math.PI); ctx.strokeStyle = col; ctx.lineWidth = 2; ctx.stroke(); ctx.lineWidth = 1;
      if (b.force) { ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(cx + b.force[0] * 1500, cy - b.force[1] * 1500); ctx.strokeStyle = "#000"; ctx.stroke(); } }
    if (b.meas) { const [cx, cy] = px(b.meas[0], b.meas[1]); d.meas_px = [cx, cy];
      ctx.beginPath(); ctx.moveTo(cx - 5, cy - 5); ctx.lineTo(cx + 5, cy + 5); ctx.moveTo(cx + 5, cy - 5); ctx.lineTo(cx - 5, cy + 5); ctx.strokeStyle = "#000"; ctx.stroke(); }
    if (b.ref) { const [cx, cy] = px(b.ref[0], b.ref[1]); d.ref_px = [cx, cy];
      ctx.beginPath(); ctx.moveTo(cx, cy - 6); ctx.lineTo(cx + 6, cy); ctx.lineTo(cx, cy + 6); ctx.lineTo(cx - 6, cy); ctx.closePath(); ctx.strokeStyle = "#d35400"; ctx.stroke(); }
    drawn.push(d);
  });
  view.drawn.balls = drawn;
  if (s.all_off) { ctx.fillStyle = "#c0392b"; ctx.font = "bold 16px system-ui"; ctx.fillText("ALL COILS OFF", 10, 22); }
}

function drawTraces(s) {
  if (!s) return;
  const t0 = s.t - TRACE_S, hist = view.history.filter((h) => h.t >= t0);
  for (const tr of TRACES) {
    const c = tr.canvas; if (!c) continue; const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    const series = [];
    s.balls.forEach((_, i) => { for (const fn of [tr.f, tr.g]) { if (!fn) continue;
      series.push({ i, dash: fn === tr.g, pts: hist.map((h) => [h.t, h.balls[i] ? fn(h.balls[i]) : null]).filter((p) => p[1] != null && isFinite(p[1])) }); } });
    let lo = Infinity, hi = -Infinity;
    for (const sr of series) for (const p of sr.pts) { lo = Math.min(lo, p[1]); hi = Math.max(hi, p[1]); }
    if (!isFinite(lo)) { lo = 0; hi = 1; } if (hi - lo < 1e-9) { hi += 1; lo -= 1; }
    const X = (t) => 40 + (t - t0) / TRACE_S * (c.width - 45), Y = (v) => c.height - 12 - (v - lo) / (hi - lo) * (c.height - 20);
    g.fillStyle = "#444"; g.font = "10px system-ui";
    g.fillText(tr.label, 42, 10); g.fillText(hi.toFixed(1), 2, 12); g.fillText(lo.toFixed(1), 2, c.height - 12);
    for (const sr of series) { g.beginPath(); g.setLineDash(sr.dash ? [3, 3] : []);
      g.strokeStyle = BALL_COLOURS[sr.i % BALL_COLOURS.length];
      sr.pts.forEach((p, k) => (k ? g.lineTo(X(p[0]), Y(p[1])) : g.moveTo(X(p[0]), Y(p[1])))); g.stroke(); }
    g.setLineDash([]);
  }
}

function fmt(v, unit, digits) { return v == null || !isFinite(v) ? "–" : (+v).toFixed(digits) + " " + unit; }

function drawHealth(s) {
  const h = (s && s.health) || {};
  const rows = [
    ["tick", s ? s.tick : "–"], ["time", fmt(s && s.t, "s", 2)],
    ["tick rate", fmt(h.tick_rate_hz, "Hz", 1)],
    ["deadline misses", h.deadline_miss_frac == null ? "–" : (100 * h.deadline_miss_frac).toFixed(2) + " %", h.deadline_miss_frac > 0.01],
    ["step latency p99", fmt(h.step_latency_p99_s && 1e3 * h.step_latency_p99_s, "ms", 3)],
    ["frame age", fmt(h.frame_age_s && 1e3 * h.frame_age_s, "ms", 1)],
    ["frames lost", h.frames_lost == null ? "–" : h.frames_lost],
    ["faults", s && s.faults.length ? s.faults.join(", ") : "none", s && s.faults.length],
    ["coils", s && s.all_off ? "ALL OFF" : "driven", s && s.all_off],
    ["page updates", `${view.updates} (${view.fps.toFixed(1)} /s)`],
  ];
  const known = new Set(["tick_rate_hz", "deadline_miss_frac", "step_latency_p99_s", "frame_age_s",
    "frames_lost", "latency_hist", "latency_edges_s"]);
  for (const [k, v] of Object.entries(h))
    if (!known.has(k) && (typeof v === "number" || typeof v === "string")) rows.push([k.replace(/_/g, " "), v]);
  $("health-table").innerHTML = rows.map(([k, v, bad]) => `<tr><td>${k}</td><td class="v${bad ? " bad" : ""}">${v}</td></tr>`).join("");
  const c = $("hist"), g = c.getContext("2d"); g.clearRect(0, 0, c.width, c.height);
  const bins = h.latency_hist || [], edges = h.latency_edges_s || [];
  const top = Math.max(1, ...bins);
  g.fillStyle = "#444"; g.font = "10px system-ui"; g.fillText("step latency histogram", 2, 10);
  const w = (c.width - 10) / Math.max(1, bins.length);
  bins.forEach((n, k) => { const hh = (n / top) * (c.height - 28);
    g.fillStyle = "#2e86c1"; g.fillRect(5 + k * w, c.height - 14 - hh, w - 1, hh); });
  if (edges.length) { g.fillStyle = "#444"; g.fillText("0", 4, c.height - 3);
    g.fillText((1e3 * edges[edges.length - 1]).toFixed(2) + " ms", c.width - 50, c.height - 3); }
}

function drawFrame(s) {
  if (!s || !s.frame) return;
  $("camera").hidden = false; const img = $("frame"); img.src = s.frame;
  const ov = $("frame-overlay"), [w, h] = s.frame_size || [640, 480];
  ov.width = 320; ov.height = 320 * h / w; const g = ov.getContext("2d"); g.clearRect(0, 0, ov.width, ov.height);
  const k = 320 / w; g.strokeStyle = "#0f0"; g.lineWidth = 2;
  for (const d of s.detections_px || []) { if (!d) continue; g.beginPath(); g.arc(d[0] * k, d[1] * k, 8, 0, 2 * Math.PI); g.stroke(); }
}

let pending = null, lastTimes = [];
function show(s) { pending = s; requestAnimationFrame(render); }
function render() {
  const s = pending; if (!s) return; pending = null;
  view.last = s; view.history.push(s);
  const keep = s.t - TRACE_S; while (view.history.length && view.history[0].t < keep) view.history.shift();
  view.updates += 1; const now = performance.now(); lastTimes.push(now);
  while (lastTimes.length && lastTimes[0] < now - 2000) lastTimes.shift();
  view.fps = lastTimes.length > 1 ? 1000 * (lastTimes.length - 1) / (lastTimes[lastTimes.length - 1] - lastTimes[0]) : 0;
  $("clock").textContent = `t = ${s.t.toFixed(2)} s`;
  drawBowl(s); drawTraces(s); drawHealth(s); drawFrame(s);
}

async function control(action, extra) {
  await fetch("/control", { method: "POST", headers: { "Content-Type": "application/json" },
    body: JSON.stringify(Object.assign({ action }, extra || {})) });
}
$("btn-off").onclick = () => control("all_off");
$("btn-drive").onclick = () => control("drive");
$("btn-stop").onclick = () => control("stop");
$("scenario").onchange = (e) => control("scenario", { name: e.target.value });

// Replay: the whole recording is fetched once and played here, so scrubbing is instant.
const replay = { snaps: [], i: 0, t: 0, playing: true };
async function startReplay() {
  const rec = await (await fetch("/recording")).json();
  onLayout(rec.layout); replay.snaps = rec.snapshots;
  replay.t = replay.snaps.length ? replay.snaps[0].t : 0;
  const sl = $("slider"), n = replay.snaps.length;
  sl.max = String(Math.max(0, n - 1));
  sl.oninput = () => { replay.i = +sl.value; replay.t = replay.snaps[replay.i].t; seek(false); };
  $("btn-play").onclick = () => {
    if (!replay.playing && replay.i >= n - 1) { replay.i = 0; replay.t = replay.snaps[0].t; seek(false); }
    replay.playing = !replay.playing; $("btn-play").textContent = replay.playing ? "Pause" : "Play";
  };
  let wall = performance.now();
  const tick = () => {
    const now = performance.now(), dt = (now - wall) / 1000 * +$("speed").value; wall = now;
    if (replay.playing && n) {
      replay.t += dt; let j = replay.i;
      while (j + 1 < n && replay.snaps[j + 1].t <= replay.t) j++;
      if (j !== replay.i) {
        for (let k = replay.i + 1; k < j; k++) view.history.push(replay.snaps[k]);
        replay.i = j; sl.value = String(j); seek(true);
      }
      if (replay.i >= n - 1) { replay.playing = false; $("btn-play").textContent = "Play"; }
    }
    setTimeout(tick, 33);
  };
  seek(false); tick();
}
function seek(forward) {
  const s = replay.snaps[replay.i]; if (!s) return;
  if (!forward) view.history = replay.snaps.slice(Math.max(0, replay.i - 300), replay.i);
  show(s);
}

window.addEventListener("error", (e) => view.errors.push(String(e.message)));
if (new URLSearchParams(location.search).get("mode") === "replay") {
  startReplay();
} else {
  const es = new EventSource("/events");
  es.addEventListener("layout", (e) => {
    const L = JSON.parse(e.data);
    if (L.mode === "replay") { es.close(); startReplay(); return; }
    if (!view.layout || JSON.stringify(view.layout) !== e.data) onLayout(L);
  });
  es.onmessage = (e) => show(JSON.parse(e.data));
}
