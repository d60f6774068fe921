// labrig live view: reads /events (server-sent events) and draws the run's figure as SVG.
"use strict";
const NS = "http://www.w3.org/2000/svg";
const live = { messages: [], received: [], points: [], spec: null, run: null,
               started_ms: 0, plan: {}, measure: {}, campaign_done: 0, closed: false,
               stage: null };
window.labrigLive = live;
const $ = (id) => document.getElementById(id);

function el(name, attrs, parent) {
  const e = document.createElementNS(NS, name);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}

function niceTicks(lo, hi, log) {
  if (log) {
    const out = [];
    for (let e = Math.floor(Math.log10(lo)); e <= Math.ceil(Math.log10(hi)); e++)
      for (const m of [1, 2, 5]) { const v = m * Math.pow(10, e); if (v >= lo && v <= hi) out.push(v); }
    return out;
  }
  const span = hi - lo, raw = span / 6, p = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map((m) => m * p).find((s) => span / s <= 7);
  const out = [];
  for (let i = Math.ceil(lo / step); i * step <= hi + 1e-9 * span && out.length < 20; i++)
    out.push(+(i * step).toPrecision(12));
  return out;
}

function range(vals, log) {
  let v = vals.filter((x) => Number.isFinite(x) && (!log || x > 0));
  if (!v.length) return log ? [1, 10] : [0, 1];
  let lo = Math.min(...v), hi = Math.max(...v);
  if (log) return [lo / 1.3, hi * 1.3];
  const mag = Math.max(Math.abs(lo), Math.abs(hi));
  if (hi - lo <= 1e-9 * mag || hi === lo) { const d = mag ? 0.05 * mag : 1; lo -= d; hi += d; }
  const pad = 0.06 * (hi - lo);
  return [lo - pad, hi + pad];
}

function draw() {
  const svg = $("plot"), s = live.spec;
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  if (!s) return;
  const W = 620, H = 420, L = 70, R = 15, T = 28, B = 48;
  const pts = live.points.map((p) => {
    const sign = s.series ? (p.values[s.series] < 0 ? -1 : 1) : 1;
    return { raw_x: p.values[s.x], raw_y: p.values[s.y], sign: sign,
             x: p.values[s.x] * s.x_scale, y: sign * p.values[s.y] * s.y_scale, index: p.index };
  }).filter((p) => Number.isFinite(p.x) && Number.isFinite(p.y));
  const [x0, x1] = range(pts.map((p) => p.x), s.x_log), [y0, y1] = range(pts.map((p) => p.y), s.y_log);
  const fx = (x) => s.x_log ? Math.log(x / x0) / Math.log(x1 / x0) : (x - x0) / (x1 - x0);
  const fy = (y) => s.y_log ? Math.log(y / y0) / Math.log(y1 / y0) : (y - y0) / (y1 - y0);
  const X = (x) => L + fx(x) * (W - L - R), Y = (y) => H - B - fy(y) * (H - T - B);
  el("text", { x: L, y: 16 }, svg).textContent = s.title + (live.run ? "   (" + live.run + ")" : "");
  el("rect", { x: L, y: T, width: W - L - R, height: H - T - B, fill: "none", stroke: "#222" }, svg);
  for (const t of niceTicks(x0, x1, s.x_log)) {
    el("line", { x1: X(t), x2: X(t), y1: T, y2: H - B, stroke: "#d9d9d9" }, svg);
    const lab = el("text", { x: X(t), y: H - B + 15, "text-anchor": "middle" }, svg);
    lab.textContent = +t.toPrecision(4);
  }
  for (const t of niceTicks(y0, y1, s.y_log)) {
    el("line", { x1: L, x2: W - R, y1: Y(t), y2: Y(t), stroke: "#d9d9d9" }, svg);
    const lab = el("text", { x: L - 6, y: Y(t) + 4, "text-anchor": "end" }, svg);
    lab.textContent = +t.toPrecision(4);
  }
  el("text", { x: (L + W - R) / 2, y: H - 10, "text-anchor": "middle" }, svg).textContent = s.x_label;
  const yl = el("text", { x: 14, y: (T + H - B) / 2, "text-anchor": "middle",
                          transform: "rotate(-90 14 " + (T + H - B) / 2 + ")" }, svg);
  yl.textContent = s.y_label;
  const g = el("g", { id: "points" }, svg);
  for (const p of pts) {
    const color = p.sign < 0 ? "#b5332e" : "#1f4e9c";
    const attrs = { "class": "point", "data-index": p.index, "data-x": p.raw_x, "data-y": p.raw_y,
                    fill: color, stroke: color };
    if (p.sign < 0) Object.assign(attrs, { x: X(p.x) - 3.2, y: Y(p.y) - 3.2, width: 6.4, height: 6.4 });
    else Object.assign(attrs, { cx: X(p.x), cy: Y(p.y), r: 4 });
    el(p.sign < 0 ? "rect" : "circle", attrs, g);
  }
}

function fmt(v) {
  if (v === null || v === undefined) return "–";
  const a = Math.abs(v);
  return (a !== 0 && (a < 1e-3 || a >= 1e5)) ? v.toExponential(4) : (+v.toPrecision(6)).toString();
}

function readings(values) {
  const body = $("readings").tBodies[0];
  body.innerHTML = "";
  const groups = {};
  for (const c in live.units) (groups[live.instruments[c] || "derived"] ||= []).push(c);
  for (const inst of Object.keys(groups).sort((a, b) => (a === "derived") - (b === "derived") || a.localeCompare(b))) {
    const h = body.insertRow(); h.className = "inst"; h.insertCell().textContent = inst; h.insertCell();
    for (const c of groups[inst]) {
      const r = body.insertRow(); r.dataset.column = c;
      r.insertCell().textContent = c + (live.units[c] ? " (" + live.units[c] + ")" : "");
      const v = r.insertCell(); v.className = "v"; v.textContent = fmt(values ? values[c] : null);
    }
  }
}

function progress(done, total) {
  const elapsed = (performance.timeOrigin + performance.now() - live.started_ms) / 1000;
  $("progress").textContent = done + " / " + (total ?? "?");
  $("elapsed").textContent = elapsed.toFixed(1);
  $("eta").textContent = (total && done) ? (elapsed / done * (total - done)).toFixed(1) + " s" : "–";
  $("bar").style.width = (total ? Math.min(100, 100 * done / total) : 0) + "%";
  const ctotal = campaignTotal();
  if (ctotal) {
    $("campaign-box").style.display = "";
    const names = Object.keys(live.plan), k = names.indexOf(live.protocol) + 1;
    $("campaign").textContent = "protocol " + k + " of " + names.length + ", " +
      live.campaign_done + " / " + ctotal + " points";
    $("cbar").style.width = Math.min(100, 100 * live.campaign_done / ctotal) + "%";
  }
}

// points the campaign will measure: the plan, less what a resumed run already had, a run's
// undone rest once it ended, and every later protocol once one did not complete
function campaignTotal() {
  return Object.keys(live.plan).reduce((a, k) => a + (live.measure[k] ?? live.plan[k]), 0);
}

function campaignEnded(m) {
  const names = Object.keys(live.plan), k = names.indexOf(m.protocol);
  if (k < 0) return;
  live.measure[m.protocol] = live.points.length;
  if (m.status !== "complete") for (const later of names.slice(k + 1)) live.measure[later] = 0;
}

// the campaign's stages after its runs (fitting, report, done)
const STAGE_TEXT = { fitting: "fitting the model", report: "writing the report",
                     done: "campaign complete" };

function stage(m) {
  live.stage = m.stage;
  const st = $("status");
  st.className = m.stage === "done" ? "done" : "";
  st.textContent = (STAGE_TEXT[m.stage] || m.stage) + (m.detail ? " — " + m.detail : "");
  $("stage").textContent = m.stage;
}

function handle(m) {
  live.messages.push(m);
  const st = $("status");
  if (m.type === "hello") {
    live.plan = m.plan || {}; $("title").textContent = m.title + " live view";
    st.textContent = "waiting for a run…";
  } else if (m.type === "started") {
    if (m.plan && Object.keys(m.plan).length) live.plan = m.plan;
    Object.assign(live, { run: m.run, protocol: m.protocol, spec: m.spec, units: m.units,
                          instruments: m.instruments, points: [], started_ms: m.t_wall_s * 1000 });
    if (m.protocol in live.plan && m.total) live.measure[m.protocol] = m.total - m.index;
    $("stage").textContent = "measuring";
    $("protocol").textContent = m.protocol; $("run").textContent = "(" + m.run + ")";
    st.className = ""; st.textContent = "running";
    readings(null); progress(m.index, m.total); draw();
  } else if (m.type === "point") {
    live.received.push({ run: m.run, index: m.index, t_wall_s: m.t_wall_s,
                         received_s: (performance.timeOrigin + performance.now()) / 1000 });
    live.points.push(m); live.campaign_done += 1;
    readings(m.values); progress(m.index + 1, m.total); draw();
  } else if (m.type === "finished") {
    campaignEnded(m);
    progress(m.index, m.total);
    st.className = m.status === "complete" ? "done" : "bad";
    st.textContent = m.run + " " + m.status;
  } else if (m.type === "stage") {
    stage(m);
  } else if (m.type === "closed") {
    live.closed = true;
    st.textContent += " — finished; the live view has stopped";
  }
}

const source = new EventSource("events");
source.onmessage = (e) => handle(JSON.parse(e.data));
source.onerror = () => { if (live.closed) source.close(); };
setInterval(() => { if (live.run && $("status").textContent === "running")
  progress(live.points.length ? live.points[live.points.length - 1].index + 1 : 0,
           live.points.length ? live.points[live.points.length - 1].total : null); }, 500);
