// threadgauge operator station: plain JS, no build step. State over SSE (/api/events), the
// live frame pulled from /api/frame when the previous one is drawn (one in flight, newest
// wins), commands as POSTs under /api/ (docs/api.md).
"use strict";
const $ = (id) => document.getElementById(id);
let state = null;
let lastSeq = null;
let lastFrame = null;
let frameBusy = false;
let shownResult = null;
let liveRuns = null;

function fmt(v, d) { return (v === null || v === undefined || Number.isNaN(v)) ? "-" : Number(v).toFixed(d); }

// ---- units: the API is in mm (taper mm/m); the page shows the configured units ----
// inch: lengths in in (one more decimal than in mm), taper in in/in on diameter as API 5B
// states it and its tolerances (62.5 mm/m = 0.0625 in/in), residuals in µin.
const UNITS = {
  mm: { len: "mm", k: 1, extra: 0, rate: "mm/m", rk: 1, rd: 4, small: "\u00b5m", sk: 1 },
  inch: { len: "in", k: 1 / 25.4, extra: 1, rate: "in/in", rk: 1e-3, rd: 5, small: "\u00b5in", sk: 1 / 0.0254 },
};
function units() { return UNITS[state && state.units === "inch" ? "inch" : "mm"]; }
function isRate(element) { return String(element).startsWith("taper"); }
// A length in mm as the page shows it: number only (d: decimals in mm).
function lenNum(mm, d) { const u = units(); return (mm === null || mm === undefined) ? "-" : fmt(mm * u.k, d + u.extra); }
// A length in mm with its unit.
function len(mm, d) { return lenNum(mm, d) + " " + units().len; }
// A taper in mm/m, number only, and with its unit.
function rateNum(mmPerM) { const u = units(); return (mmPerM === null || mmPerM === undefined) ? "-" : fmt(mmPerM * u.rk, u.rd); }
function rate(mmPerM) { return rateNum(mmPerM) + " " + units().rate; }
// A store element's value (mm, or mm/m for taper), number only; and its unit.
function elNum(element, v) { return isRate(element) ? rateNum(v) : lenNum(v, 4); }
function unitFor(element) { return isRate(element) ? units().rate : units().len; }
// Free text from the server with lengths in mm ("z 35.30 mm", "12.0-37.4 mm", "+0.120 mm"):
// the lengths converted, each with one more decimal than it had.
function convText(t) {
  const u = units();
  if (u.k === 1) return String(t);
  const conv = (x) => { const m = /\.(\d+)/.exec(x); const d = (m ? m[1].length : 0) + u.extra; const v = Number(x) * u.k; return (x.startsWith("+") && v >= 0 ? "+" : "") + v.toFixed(d); };
  return String(t).replace(/([+-]?\d+(?:\.\d+)?)(?:(\s*(?:-|\.\.|to)\s*)([+-]?\d+(?:\.\d+)?))?\s?mm\b(?!\/)/g,
    (m, a, sep, b) => conv(a) + (b !== undefined ? sep + conv(b) : "") + " " + u.len);
}
function applyUnitLabels() {
  for (const e of document.querySelectorAll(".unit-len")) e.textContent = units().len;
}
function esc(s) { return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c])); }

function showError(msg) {
  const e = $("error");
  if (!msg) { e.hidden = true; e.textContent = ""; return; }
  e.hidden = false; e.textContent = msg;
}

async function api(method, path, body, engineer) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const tok = $("eng-token").value;
  if (engineer && tok) headers["Authorization"] = "Bearer " + tok;
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  let doc = null;
  const text = await r.text();
  try { doc = text ? JSON.parse(text) : null; } catch (_) { doc = null; }
  if (!r.ok) {
    const msg = (doc && doc.error) ? doc.error : (r.status + " " + text);
    throw new Error(msg);
  }
  return doc;
}

function setChip(id, bad, warn) {
  const c = $(id);
  c.classList.toggle("bad", !!bad);
  c.classList.toggle("warn", !bad && !!warn);
}

function renderState(s) {
  state = s;
  // A new live run numbers its frames from 0 again: ask for its newest, not after the old one.
  if (liveRuns !== null && s.live.runs !== liveRuns) lastSeq = null;
  liveRuns = s.live.runs;
  $("mode").textContent = s.mode;
  setChip("mode-chip", s.mode === "error", s.mode === "idle");
  const l = s.laser;
  const on = l.on === true ? "ON" : (l.on === false ? "OFF" : "?");
  const how = l.mode === "strobe" ? " (strobed)" : (l.mode === "off" ? " (switched off)" : "");
  $("laser-state").textContent = on + how + (l.latched ? ", LATCHED: " + l.latched : "");
  setChip("laser-chip", !!l.latched, false);
  $("interlock").textContent = l.interlock_open === null || l.interlock_open === undefined ? "-" : (l.interlock_open ? "OPEN" : "closed");
  setChip("interlock-chip", l.interlock_open === true, false);
  $("temperature").textContent = l.temperature_c === null || l.temperature_c === undefined ? "-" : fmt(l.temperature_c, 1) + " °C";
  const a = s.live.accounting;
  $("fps").textContent = fmt(a.fps, 1);
  $("drops").textContent = a.dropped + a.lost_before_acquisition;
  setChip("drops-chip", false, a.dropped + a.lost_before_acquisition > 0);
  $("drops-detail").textContent =
    "acquired " + a.acquired + ", processed " + a.processed + "; dropped: channel full " + a.dropped_channel_full +
    ", late " + a.dropped_late + ", before acquisition " + a.lost_before_acquisition + ", results " + a.results_dropped +
    ", laser off " + s.live.laser_off_dropped + "; camera errors " + a.camera_errors +
    "; latency " + fmt(s.live.latency_p50_us === null ? null : s.live.latency_p50_us / 1000, 1) + " ms median, " +
    fmt(s.live.latency_p99_us === null ? null : s.live.latency_p99_us / 1000, 1) + " ms p99";
  $("exposure").textContent = s.exposure_us ? fmt(s.exposure_us, 0) + " µs" : "camera's";
  if (s.live.last_frame !== null && s.live.last_frame !== undefined) $("frame-seq").textContent = s.live.last_frame;
  const st = s.stage;
  applyUnitLabels();
  $("stage-pos").textContent = (st.position_mm === null || st.position_mm === undefined ? "not homed" : len(st.position_mm, 3)) +
    (st.state ? " (" + st.state + ")" : "") +
    (st.soft_limits_mm ? ", limits " + lenNum(st.soft_limits_mm[0], 1) + " .. " + len(st.soft_limits_mm[1], 1) : "") +
    (st.error ? " ERROR: " + st.error : "");
  if (s.error) showError(s.error); else if ($("error").dataset.sticky !== "1") showError(null);
  renderAdmission(s.admission);
  renderJob(s.job);
  if (s.result && (!shownResult || shownResult.capture_dir !== s.result.capture_dir)) {
    renderResult(s.result);
  }
}

function renderAdmission(a) {
  const rows = [];
  const c = a.calibration;
  rows.push(["calibration", a.calibration_id ? a.calibration_id.slice(0, 12) : "-"]);
  rows.push(["registered", c ? "yes, approved by " + esc(c.approved_by) : "NO"]);
  rows.push(["valid until", c ? esc(c.valid_until) : "-"]);
  const v = a.verification;
  rows.push(["last verification", v ? esc(v.at) + " " + (v.pass ? "pass" : "FAIL") + " (" + esc(v.standard_serial) + ")" : "none"]);
  rows.push(["verification due", a.verification_due ? esc(a.verification_due) : "-"]);
  rows.push(["inspection", a.blocked ? "BLOCKED" : "allowed"]);
  $("adm-table").innerHTML = rows.map((r) => "<tr><th>" + r[0] + "</th><td>" + r[1] + "</td></tr>").join("");
  const b = $("blocked");
  if (a.blocked) {
    b.hidden = false;
    b.textContent = "Inspection blocked: " + a.reasons.join("; ");
  } else { b.hidden = true; }
  $("override-wrap").hidden = !(a.blocked && $("eng-token").value);
  const running = state && state.job && (state.job.phase === "scanning" || state.job.phase === "recording");
  $("start").disabled = running || (a.blocked && !($("eng-token").value && $("override").value.trim()));
}

function renderJob(j) {
  if (!j) { $("job").hidden = true; $("stop").hidden = true; return; }
  $("job").hidden = false;
  const running = j.phase === "scanning" || j.phase === "recording";
  $("stop").hidden = !running;
  const pct = j.positions_planned ? Math.round(100 * j.positions_done / j.positions_planned) : 0;
  $("job-bar").style.width = pct + "%";
  let t = j.phase + ": " + j.pipe_number + " " + j.end + ", positions done " + j.positions_done + " of " + j.positions_planned +
    "; " + j.frames + " frames, " + j.frames_rejected + " rejected (no measurement), " + j.frames_retaken + " retaken" +
    (j.positions_retaken ? " at " + j.positions_retaken + " position" + (j.positions_retaken > 1 ? "s" : "") : "");
  if (j.moving_to_mm !== null && j.moving_to_mm !== undefined) t += "; moving to " + len(j.moving_to_mm, 2);
  if (j.positions_failed && j.positions_failed.length) {
    t += "; NOT MEASURED after the retakes: " + j.positions_failed.map((p) => "z " + len(p.z_mm, 2) + " (" + p.measured + " of " + p.wanted + " frames, " + p.tries + " tries)").join(", ");
  }
  if (j.error) t += "; " + convText(j.error);
  $("job-progress").textContent = t;
}

function limits(e) { return (e.lower === null && e.upper === null) ? "no limit" : elNum(e.element, e.lower) + " .. " + elNum(e.element, e.upper) + " " + unitFor(e.element); }

function renderResult(r) {
  shownResult = r;
  $("result").hidden = false;
  const box = $("verdict-box");
  box.className = r.verdict;
  $("verdict").textContent = r.verdict.toUpperCase();
  $("verdict-symbol").textContent = r.verdict === "pass" ? "\u2714" : (r.verdict === "fail" ? "\u2716" : "?");
  $("result-who").textContent = "pipe " + r.pipe_number + ", " + r.end + ", " + r.thread + ", operator " + r.operator +
    (r.id ? ", inspection " + r.id.slice(0, 8) : "") + (r.store_note ? " (store: " + r.store_note + ")" : "") +
    (r.stopped ? "; stopped: " + convText(r.stopped) : "");
  const pf = r.positions_failed || [];
  $("result-scan").textContent = "scan: " + (r.frames_rejected || 0) + " frames rejected, " + (r.frames_retaken || 0) + " retaken" +
    (pf.length ? "; INCOMPLETE, not measured after the retakes at " + pf.map((p) => "z " + len(p.z_mm, 2)).join(", ") : "; every position measured");
  $("result-notes").innerHTML = r.notes.map((n) => "<li>" + esc(convText(n)) + "</li>").join("");
  const f = r.failing;
  $("failing").innerHTML = f.length === 0 ? "" :
    "<tr><th>failing element</th><th>value</th><th>limits</th><th>z</th></tr>" + f.slice(0, 12).map((e) =>
      "<tr class='fail'><td>\u2716 " + esc(e.element) + "</td><td class='num'>" + elNum(e.element, e.value) + " " + unitFor(e.element) + "</td><td class='num'>" +
      limits(e) + "</td><td class='num'>" + (e.z_mm ? lenNum(e.z_mm[0], 1) + "-" + len(e.z_mm[1], 1) : "") + "</td></tr>").join("") +
    (f.length > 12 ? "<tr><td colspan=4>and " + (f.length - 12) + " more</td></tr>" : "");
  $("result-elements").innerHTML = "<tr><th>element</th><th>value</th><th>limits</th><th></th></tr>" + r.elements.map((e) =>
    "<tr class='" + (e.pass === false ? "fail" : "") + "'><td>" + esc(e.element) + "</td><td class='num'>" + elNum(e.element, e.value) + " " + unitFor(e.element) +
    (e.uncertainty ? " \u00b1 " + elNum(e.element, e.uncertainty) : "") + "</td><td class='num'>" + limits(e) + "</td><td>" +
    (e.pass === true ? "pass" : (e.pass === false ? "\u2716 FAIL" : "")) + "</td></tr>").join("");
  const link = $("report-link");
  if (r.report_url) { link.href = r.report_url; link.hidden = false; link.textContent = "Report of inspection " + r.id.slice(0, 8); }
  else { link.hidden = true; }
  $("disp-status").textContent = "";
  $("disp-by").value = $("disp-by").value || r.operator;
  loadHistory();
}

// ---- live view ----
function drawFrame(d) {
  const cv = $("live-img");
  const img = new Image();
  img.onload = () => {
    cv.width = d.size[0]; cv.height = d.size[1];
    const g = cv.getContext("2d");
    g.drawImage(img, 0, 0);
    const k = d.size[0] / d.sensor[0];
    if ($("show-regions").checked && state) {
      g.lineWidth = 1; g.strokeStyle = "rgba(120,190,255,0.55)"; g.setLineDash([3, 4]);
      g.font = "11px sans-serif"; g.fillStyle = "rgba(150,210,255,0.9)";
      for (const r of state.regions) {
        g.strokeRect(r.x * k + 0.5, r.y * k + 0.5, r.width * k - 1, r.height * k - 1);
        g.fillText((r.view ? "R" : "L") + r.face, r.x * k + 4, r.y * k + 13);
      }
      g.setLineDash([]);
    }
    if ($("show-lines").checked) {
      g.lineWidth = 1.5; g.strokeStyle = "rgba(255,230,0,0.95)";
      for (const l of d.lines) {
        g.beginPath();
        l.points.forEach((p, i) => (i ? g.lineTo(p[0], p[1]) : g.moveTo(p[0], p[1])));
        g.stroke();
      }
    }
    $("frame-seq").textContent = d.seq;
    lastSeq = d.seq;
    frameBusy = false;
    setTimeout(nextFrame, 0);
  };
  img.onerror = () => { frameBusy = false; setTimeout(nextFrame, 500); };
  img.src = d.jpeg;
  drawHistogram(d);
  drawMeasurement(d);
}

// Tick values of an axis from lo to hi: steps of 1, 2 or 5 times a power of ten, about n.
function ticks(lo, hi, n) {
  const span = hi - lo;
  if (!(span > 0) || !Number.isFinite(span)) return { step: 1, values: [lo], decimals: 0 };
  const raw = span / n, p = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((m) => m * p).find((s) => s >= raw) || 10 * p;
  const values = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) values.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return { step, values, decimals: Math.max(0, -Math.floor(Math.log10(step) + 1e-9)) };
}

// Axes of a chart: frame, tick marks and values, axis labels; the axes also written to the
// canvas's data-axes (what a test reads: the labels and tick values).
function drawAxes(g, cv, box, xr, yr, xLabel, yLabel) {
  const xt = ticks(xr[0], xr[1], Math.max(2, Math.floor(box.w / 45)));
  const yt = ticks(yr[0], yr[1], Math.max(2, Math.floor(box.h / 24)));
  const X = (v) => box.x + box.w * (v - xr[0]) / ((xr[1] - xr[0]) || 1);
  const Y = (v) => box.y + box.h * (1 - (v - yr[0]) / ((yr[1] - yr[0]) || 1));
  g.save();
  g.strokeStyle = "#d0d0d0"; g.lineWidth = 1;
  for (const v of xt.values) { g.beginPath(); g.moveTo(Math.round(X(v)) + 0.5, box.y); g.lineTo(Math.round(X(v)) + 0.5, box.y + box.h); g.stroke(); }
  for (const v of yt.values) { g.beginPath(); g.moveTo(box.x, Math.round(Y(v)) + 0.5); g.lineTo(box.x + box.w, Math.round(Y(v)) + 0.5); g.stroke(); }
  g.strokeStyle = "#333"; g.strokeRect(box.x + 0.5, box.y + 0.5, box.w, box.h);
  g.fillStyle = "#222"; g.font = "11px sans-serif";
  g.textAlign = "center"; g.textBaseline = "top";
  for (const v of xt.values) {
    const x = X(v); g.beginPath(); g.moveTo(x, box.y + box.h); g.lineTo(x, box.y + box.h + 4); g.stroke();
    g.fillText(v.toFixed(xt.decimals), x, box.y + box.h + 5);
  }
  g.textAlign = "right"; g.textBaseline = "middle";
  for (const v of yt.values) {
    const y = Y(v); g.beginPath(); g.moveTo(box.x - 4, y); g.lineTo(box.x, y); g.stroke();
    g.fillText(v.toFixed(yt.decimals), box.x - 6, y);
  }
  g.font = "bold 12px sans-serif"; g.textAlign = "center"; g.textBaseline = "bottom";
  g.fillText(xLabel, box.x + box.w / 2, cv.height - 1);
  g.translate(11, box.y + box.h / 2); g.rotate(-Math.PI / 2); g.textBaseline = "middle";
  g.fillText(yLabel, 0, 0);
  g.restore();
  cv.dataset.axes = JSON.stringify({
    x: { label: xLabel, ticks: xt.values.map((v) => v.toFixed(xt.decimals)) },
    y: { label: yLabel, ticks: yt.values.map((v) => v.toFixed(yt.decimals)) },
  });
  return { X, Y };
}

function drawHistogram(d) {
  const cv = $("histogram"), g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  const h = d.histogram, n = h.length;
  const peak = Math.max(1, ...h);
  const top = Math.ceil(Math.log10(1 + peak));
  const box = { x: 48, y: 8, w: cv.width - 58, h: cv.height - 42 };
  const { X, Y } = drawAxes(g, cv, box, [0, 256], [0, top], "intensity, 8-bit DN (red: saturated, 255)", "log\u2081\u2080 count");
  for (let i = 0; i < n; i++) {
    const v = Math.log10(1 + h[i]);
    g.fillStyle = i === n - 1 && h[i] > 0 ? "#b00020" : "#555";
    const x0 = X(i * 256 / n), x1 = X((i + 1) * 256 / n);
    g.fillRect(x0, Y(v), Math.max(1, x1 - x0 - 1), Y(0) - Y(v));
  }
  const sat = d.saturated_fraction * 100;
  $("saturation").textContent = sat > 0.05 ? "\u26A0 SATURATED " + sat.toFixed(2) + " % of pixels" : "saturated " + sat.toFixed(2) + " %";
  $("saturation").style.fontWeight = sat > 0.05 ? "700" : "400";
}

function drawMeasurement(d) {
  const r = d.report;
  if (r) {
    const m = r.margins, u = r.uncertainty || {};
    const row = (name, el, v, uu, mm) =>
      "<tr class='" + (mm && !mm.pass ? "fail" : "") + "'><td>" + name + "</td><td class='num'>" + elNum(el, v) + " " + unitFor(el) + "</td><td class='num'>\u00b1 " + elNum(el, uu) +
      "</td><td>" + (mm ? (mm.pass ? "pass" : "\u2716 FAIL") : "") + "</td></tr>";
    $("figures").innerHTML = "<table><tr><th>frame " + d.seq + "</th><th>value</th><th>u (1\u03c3)</th><th>verdict</th></tr>" +
      row("pitch", "pitch", r.pitch_mm, u.pitch_mm, m && m.lead) +
      row("thread height", "thread_height", r.thread_height_mm, u.thread_height_mm, m && m.height) +
      row("taper", "taper", r.taper_mm_per_m, u.taper_mm_per_m, m && m.taper) +
      "<tr><td>frame verdict</td><td colspan=3><b>" + esc(r.verdict.toUpperCase()) + "</b>, " + r.teeth + " teeth, " + fmt(r.timing_us.total / 1000, 1) + " ms</td></tr></table>";
  } else {
    $("figures").innerHTML = "<div class='small'>frame " + d.seq + ": no measurement (laser " + esc(d.laser) + ")</div>";
  }
  for (const p of d.profiles) drawProfile(p);
}

function drawProfile(p) {
  const cv = $("profile-" + p.face);
  if (!cv) return;
  const g = cv.getContext("2d");
  const u = units();
  g.clearRect(0, 0, cv.width, cv.height);
  g.fillStyle = "#222"; g.font = "bold 12px sans-serif"; g.textAlign = "left"; g.textBaseline = "alphabetic";
  g.fillText("face " + p.face + (p.pitch_mm ? "" : ": not fitted"), 4, 13);
  if (p.pitch_mm) {
    g.font = "12px sans-serif";
    g.fillText("pitch " + len(p.pitch_mm, 4) + ", height " + len(p.thread_height_mm, 3) +
      ", rms " + fmt(p.rms_um * u.sk, u.extra ? 0 : 1) + " " + u.small, 4, 28);
  }
  // z and r in the page's units.
  const pts = p.points.map((q) => [q[0] * u.k, q[1] * u.k]);
  const fit = p.fit.map((q) => [q[0] * u.k, q[1] * u.k]);
  const all = pts.concat(fit);
  const box = { x: 58, y: 36, w: cv.width - 68, h: cv.height - 72 };
  if (all.length < 2) {
    drawAxes(g, cv, box, [0, 1], [0, 1], "z along the probe axis (" + u.len + ")", "radius r (" + u.len + ")");
    return;
  }
  let z0 = Infinity, z1 = -Infinity, r0 = Infinity, r1 = -Infinity;
  for (const q of all) { z0 = Math.min(z0, q[0]); z1 = Math.max(z1, q[0]); r0 = Math.min(r0, q[1]); r1 = Math.max(r1, q[1]); }
  const pad = 0.1 * (r1 - r0 || u.k);
  r0 -= pad; r1 += pad;
  const { X, Y } = drawAxes(g, cv, box, [z0, z1], [r0, r1], "z along the probe axis (" + u.len + ")", "radius r (" + u.len + ")");
  g.fillStyle = "#444";
  for (const q of pts) g.fillRect(X(q[0]) - 1, Y(q[1]) - 1, 2, 2);
  if (fit.length) {
    g.strokeStyle = "#0050a0"; g.lineWidth = 1.5; g.beginPath();
    fit.forEach((q, i) => (i ? g.lineTo(X(q[0]), Y(q[1])) : g.moveTo(X(q[0]), Y(q[1]))));
    g.stroke();
  }
}

async function nextFrame() {
  if (frameBusy) return;
  if (document.hidden) { setTimeout(nextFrame, 500); return; }
  frameBusy = true;
  try {
    const r = await fetch("/api/frame" + (lastSeq === null ? "" : "?after=" + lastSeq), { cache: "no-store" });
    if (r.status === 204) { frameBusy = false; setTimeout(nextFrame, 300); return; }
    if (!r.ok) throw new Error("frame: " + r.status);
    lastFrame = await r.json();
    drawFrame(lastFrame);
  } catch (e) {
    frameBusy = false;
    setTimeout(nextFrame, 1000);
  }
}

// ---- events ----
function connect() {
  const es = new EventSource("/api/events");
  es.addEventListener("state", (ev) => { renderState(JSON.parse(ev.data)); $("conn").textContent = "up"; setChip("conn-chip", false, false); });
  es.addEventListener("frame", (ev) => { const f = JSON.parse(ev.data); $("fps").title = f.frames + " frames since start"; });
  es.onerror = () => { $("conn").textContent = "LOST, retrying"; setChip("conn-chip", true, false); };
}

// ---- workflow ----
$("start-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const body = { pipe_number: $("pipe").value, end: $("end").value, thread: $("thread").value, operator: $("operator").value };
  const ov = $("override").value.trim();
  if (ov) body.override_reason = ov;
  try {
    $("error").dataset.sticky = "0";
    await api("POST", "/api/inspections", body, !!ov);
    shownResult = null;
    $("result").hidden = true;
    showError(null);
  } catch (e) { $("error").dataset.sticky = "1"; showError(e.message); }
});
$("pipe").addEventListener("keydown", (ev) => {
  // A barcode scanner types the number and Enter into the focused field.
  if (ev.key === "Enter") {
    ev.preventDefault();
    if (!$("operator").value.trim()) $("operator").focus(); else $("start").click();
  }
});
document.addEventListener("keydown", (ev) => {
  // Scanned with nothing focused: the characters go to the pipe number.
  if (document.activeElement === document.body && ev.key.length === 1 && !ev.ctrlKey && !ev.altKey && !ev.metaKey) {
    $("pipe").focus();
  }
});
$("stop").addEventListener("click", () => api("POST", "/api/inspections/stop").catch((e) => showError(e.message)));
$("disp-save").addEventListener("click", async () => {
  if (!shownResult || !shownResult.id) { showError("no stored inspection to dispose"); return; }
  try {
    const d = await api("POST", "/api/inspections/" + shownResult.id + "/disposition", { disposition: $("disp-select").value, by: $("disp-by").value });
    $("disp-status").textContent = "disposition recorded: " + d.disposition + " by " + d.by + " at " + d.at;
    loadHistory();
  } catch (e) { $("disp-status").textContent = "\u26A0 " + e.message; }
});

// ---- history and SPC ----
async function loadHistory() {
  const q = new URLSearchParams();
  if ($("hist-joint").value.trim()) q.set("joint", $("hist-joint").value.trim());
  if ($("hist-verdict").value) q.set("verdict", $("hist-verdict").value);
  q.set("last", "20");
  try {
    const d = await api("GET", "/api/inspections?" + q.toString());
    const rows = d.inspections.slice().reverse();
    $("hist-table").innerHTML = "<tr><th>started</th><th>pipe</th><th>end</th><th>verdict</th><th>disposition</th><th></th></tr>" +
      rows.map((i) => "<tr class='" + (i.verdict === "fail" ? "fail" : "") + "'><td>" + esc(i.started_at.replace("T", " ").slice(0, 19)) + "</td><td>" + esc(i.joint.pipe_number) +
        "</td><td>" + esc(i.end) + "</td><td>" + (i.verdict === "fail" ? "\u2716 FAIL" : esc(i.verdict)) + "</td><td>" +
        (i.dispositions.length ? esc(i.dispositions[i.dispositions.length - 1].disposition) + " (" + esc(i.dispositions[i.dispositions.length - 1].by) + ")" : "-") +
        "</td><td><a target='_blank' href='/api/inspections/" + i.uuid + "/report'>report</a></td></tr>").join("");
  } catch (e) { $("hist-table").innerHTML = "<tr><td>" + esc(e.message) + "</td></tr>"; }
  loadSpc();
}
async function loadSpc() {
  const el = $("spc-element").value;
  const r = await fetch("/api/spc/" + el + "?last=30&units=" + (state && state.units === "inch" ? "inch" : "mm"));
  if (r.ok) { const t = await r.text(); $("spc-img").src = "data:image/svg+xml;base64," + btoa(unescape(encodeURIComponent(t))); $("spc-img").hidden = false; $("spc-msg").textContent = ""; }
  else { $("spc-img").hidden = true; try { $("spc-msg").textContent = (await r.json()).error; } catch (_) { $("spc-msg").textContent = "no chart"; } }
}
$("hist-go").addEventListener("click", loadHistory);
$("spc-element").addEventListener("change", loadSpc);

// ---- technician ----
function tech(p) { p.then((d) => { $("tech-msg").textContent = d && d.file ? "written: " + d.file : "done"; }).catch((e) => { $("tech-msg").textContent = "\u26A0 " + e.message; }); }
$("laser-on").addEventListener("click", () => tech(api("POST", "/api/laser", { mode: "on" })));
$("laser-off").addEventListener("click", () => tech(api("POST", "/api/laser", { mode: "off" })));
$("laser-strobe").addEventListener("click", () => tech(api("POST", "/api/laser", { mode: "strobe" })));
$("exposure-set").addEventListener("click", () => tech(api("POST", "/api/exposure", { exposure_us: Number($("exposure-input").value) })));
$("stage-home").addEventListener("click", () => tech(api("POST", "/api/stage/home")));
$("stage-move").addEventListener("click", () => tech(api("POST", "/api/stage/move", { z_mm: Number($("stage-z").value) / units().k })));
$("grab").addEventListener("click", () => tech(api("POST", "/api/grab")));
$("ver-add").addEventListener("click", () => tech(api("POST", "/api/verifications", { standard: $("ver-std").value, certificate: $("ver-cert").value, result: $("ver-result").value, by: $("operator").value || "engineer" }, true)));
$("cal-add").addEventListener("click", () => tech(api("POST", "/api/calibrations", { valid_days: Number($("cal-days").value), approved_by: $("operator").value || "engineer" }, true)));
$("eng-token").addEventListener("input", () => state && renderAdmission(state.admission));
$("override").addEventListener("input", () => state && renderAdmission(state.admission));

api("GET", "/api/state").then((s) => { renderState(s); loadHistory(); }).catch((e) => showError(e.message));
connect();
nextFrame();
