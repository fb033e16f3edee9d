// passive-haptics dashboard: one WebSocket to the daemon's app endpoint (same host and port as
// this page), state at 30 Hz drawn on each animation frame. Plain JS, no build step, no CDN.
"use strict";

const RATE = 30;                 // Hz of state messages: enough for the eye
const TRAIL = 150;               // positions kept for the trail
const CHART_S = 5.0;             // s of force history
const MM_PER_N = 40;             // arrow scale: 0.4 N is 16 mm, visible in a 120 mm view
const $ = (id) => document.getElementById(id);

let ws = null, device = null, last = null, stateCount = 0, dirty = false;
const trail = [], hist = [];

function fmt(v, k = 1, d = 3) { return v === null || v === undefined ? "–" : (v * k).toFixed(d); }
function norm(v) { return v && v[0] !== null ? Math.hypot(v[0], v[1], v[2]) : null; }

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${proto}//${location.host}/ws${location.search}`);
  ws.onopen = () => { $("conn").textContent = "connected"; $("conn").className = "badge"; };
  ws.onclose = () => {
    $("conn").textContent = "disconnected"; $("conn").className = "badge off";
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") hello(msg);
    else if (msg.type === "state") state(msg);
    else if (msg.type === "stats") stats(msg);
    else if (msg.type === "error") showError(msg.message);
  };
}

function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }

function hello(msg) {
  device = msg.device;
  const fw = device.firmware.encoder ? device.firmware.encoder.join(".") : "?";
  $("device").textContent = `estimator ${device.estimator.kind} · ${device.encoder_bits}-bit encoders · ` +
    `firmware ${fw} · force limit ${device.force_limit.toFixed(1)} N`;
  send({ type: "subscribe", rate: RATE });
}

function state(msg) {
  last = msg; stateCount++; dirty = true;
  if (msg.x[0] !== null) { trail.push(msg.x); if (trail.length > TRAIL) trail.shift(); }
  hist.push([msg.t, msg.F_hat, msg.F_true || [null, null, null]]);
  while (hist.length && hist[0][0] < msg.t - CHART_S) hist.shift();
  if (hist.length && hist[hist.length - 1][0] < hist[0][0]) hist.length = 0;  // device time restarted
}

function stats(msg) {
  $("st-rate").textContent = msg.rate_hz === null ? "–" : msg.rate_hz.toFixed(0);
  $("st-compute").textContent = `${fmt(msg.compute_us.p50, 1, 1)} / ${fmt(msg.compute_us.p99, 1, 1)}`;
  $("st-jitter").textContent = fmt(msg.period_jitter_us.p99, 1, 1);
  $("st-over").textContent = `${msg.overruns} / ${msg.missed_frames}`;
  $("st-cycles").textContent = msg.total.cycles;
  $("mode").textContent = msg.mode;
}

function showError(text) {
  const box = $("errors");
  box.textContent = text;
  clearTimeout(showError.timer);
  showError.timer = setTimeout(() => { box.textContent = ""; }, 5000);
}

// ------------------------------------------------------------------ drawing
function viewMap(canvas, ax, ay) {
  const lo = device ? device.workspace.display_min : [-0.06, -0.06, 0.075];
  const hi = device ? device.workspace.display_max : [0.06, 0.06, 0.17];
  const span = Math.max(hi[ax] - lo[ax], hi[ay] - lo[ay]);
  const s = (canvas.width - 20) / span, cx = (lo[ax] + hi[ax]) / 2, cy = (lo[ay] + hi[ay]) / 2;
  return (p) => [canvas.width / 2 + (p[ax] - cx) * s, canvas.height / 2 - (p[ay] - cy) * s, s];
}

function arrow(g, m, p, f, color) {
  if (!f || f[0] === null) return;
  const [x0, y0, s] = m(p);
  const q = [p[0] + f[0] * MM_PER_N / 1000, p[1] + f[1] * MM_PER_N / 1000, p[2] + f[2] * MM_PER_N / 1000];
  const [x1, y1] = m(q);
  g.strokeStyle = color; g.lineWidth = 2;
  g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
  g.beginPath(); g.arc(x1, y1, 2.5, 0, 2 * Math.PI); g.fillStyle = color; g.fill();
}

function drawScene(g, m, ax, ay, scene) {
  g.strokeStyle = "#999"; g.lineWidth = 2; g.setLineDash([6, 4]);
  if (scene.type === "wall") {
    const p = scene.point, n = scene.normal;
    const t = [-n[ay], n[ax]];                     // in-plane direction along the wall's trace
    if (Math.hypot(t[0], t[1]) > 1e-9) {
      const a = p.slice(), b = p.slice();
      a[ax] -= t[0]; a[ay] -= t[1]; b[ax] += t[0]; b[ay] += t[1];
      const [x0, y0] = m(a), [x1, y1] = m(b);
      g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
    }
  } else if (scene.type === "sphere") {
    const [x, y, s] = m(scene.center);
    g.beginPath(); g.arc(x, y, scene.radius * s, 0, 2 * Math.PI); g.stroke();
  }
  g.setLineDash([]);
}

function drawView(id, ax, ay) {
  const c = $(id), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const m = viewMap(c, ax, ay);
  if (last && last.status && last.status.scene) drawScene(g, m, ax, ay, last.status.scene);
  g.strokeStyle = "#b8c4d8"; g.lineWidth = 1; g.beginPath();
  trail.forEach((p, i) => { const [x, y] = m(p); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
  g.stroke();
  if (!last || last.x[0] === null) return;
  const [x, y] = m(last.x);
  g.fillStyle = "#1d2330"; g.beginPath(); g.arc(x, y, 5, 0, 2 * Math.PI); g.fill();
  arrow(g, m, last.x, last.F_true, "#e08a00");
  arrow(g, m, last.x, last.F_hat, "#1f5fd1");
  arrow(g, m, last.x, last.F_rendered, "#8a2bd1");
}

function drawChart() {
  const c = $("chart"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  if (hist.length < 2) return;
  let top = 0.5;
  hist.forEach(([, a, b]) => [...a, ...b].forEach((v) => { if (v !== null) top = Math.max(top, Math.abs(v)); }));
  const t1 = hist[hist.length - 1][0], X = (t) => c.width - (t1 - t) / CHART_S * c.width;
  const Y = (v) => c.height / 2 - v / top * (c.height / 2 - 4);
  g.strokeStyle = "#ccd"; g.beginPath(); g.moveTo(0, c.height / 2); g.lineTo(c.width, c.height / 2); g.stroke();
  const colors = ["#c0392b", "#2e8b57", "#1f5fd1"];
  for (const [which, dash] of [[1, []], [2, [4, 3]]]) {
    for (let k = 0; k < 3; k++) {
      g.strokeStyle = colors[k]; g.setLineDash(dash); g.beginPath();
      let on = false;
      for (const h of hist) {
        const v = h[which][k];
        if (v === null) { on = false; continue; }
        if (on) g.lineTo(X(h[0]), Y(v)); else { g.moveTo(X(h[0]), Y(v)); on = true; }
      }
      g.stroke();
    }
  }
  g.setLineDash([]); g.fillStyle = "#556"; g.fillText(`±${top.toFixed(2)} N`, 4, 12);
}

function render() {
  requestAnimationFrame(render);
  if (!dirty || !last) return;
  dirty = false;
  const s = last.status || {};
  $("t").textContent = last.t.toFixed(3);
  $("mode").textContent = s.mode || "–";
  $("control").textContent = (s.control || "–") + (s.in_control ? " (this page)" : s.controlled ? " (another app)" : "");
  $("scene-now").textContent = s.scene ? s.scene.type : "–";
  for (const [key, id] of [["F_hat", "fhat"], ["F_true", "ftrue"], ["F_d", "fd"], ["F_rendered", "frend"]]) {
    const v = last[key] || [null, null, null];
    for (let k = 0; k < 3; k++) $(`${id}-${k}`).textContent = fmt(v[k]);
    $(`${id}-n`).textContent = fmt(norm(v));
  }
  for (let k = 0; k < 3; k++) {
    $(`x-${k}`).textContent = fmt(last.x[k], 1000, 2);
    $(`xd-${k}`).textContent = fmt(last.xdot[k], 1000, 1);
    const a = last.currents[k] || 0, full = device ? device.brake_max_current : 0.5;
    $(`cur-${k}`).textContent = (a * 1000).toFixed(1);
    $(`bar-${k}`).style.width = `${Math.min(100, a / full * 100)}%`;
  }
  $("st-states").textContent = stateCount;
  drawView("view-xy", 0, 1);
  drawView("view-xz", 0, 2);
  drawChart();
}

// ------------------------------------------------------------------ scene selector
function sceneFromForm() {
  const type = $("scene").value;
  const home = device ? device.workspace.home : [0, 0, 0.110];
  if (type === "wall") return { type, point: [0, 0, Number($("wall-z").value) / 1000], normal: [0, 0, 1] };
  if (type === "sphere") return { type, center: home, radius: Number($("sphere-r").value) / 1000,
                                  inside: $("sphere-in").checked };
  if (type === "viscous") return { type, b: Number($("visc-b").value) };
  return { type: "none" };
}

function showOpts() {
  for (const t of ["wall", "sphere", "viscous"]) $(`opt-${t}`).classList.toggle("on", $("scene").value === t);
}

function apply() { if ($("scene").value) send({ type: "set_scene", scene: sceneFromForm() }); }

$("scene").addEventListener("change", () => { showOpts(); apply(); });
$("apply").addEventListener("click", apply);
$("release").addEventListener("click", () => { send({ type: "release" }); $("scene").value = ""; showOpts(); });
connect();
requestAnimationFrame(render);
