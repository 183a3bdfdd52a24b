// The live dashboard: /stream (server-sent events) into ring buffers, drawn with uPlot at
// most every 100 ms; /stats and /model polled every 2 s. Nothing here can slow the daemon:
// the stream's rate is the server's, and a slow page only drops frames of its own.
"use strict";

const WINDOW_POINTS = 400;               // 20 s at the stream's 20 Hz
const BANDS = ["0–3 Hz", "3–8 Hz", "8–15 Hz", "15–20 Hz"];
const BAND_COLOURS = ["#1f77b4", "#2ca02c", "#ff7f0e", "#d62728"];
const REASONS = ["ReasonStaleInput", "ReasonInputE2EError", "ReasonDegraded",
                 "ReasonModelSwapping", "ReasonSaturated", "ReasonWarmingUp",
                 "ReasonInputOutOfRange"];

const state = { updates: 0, draws: 0, last: null };
window.hilDashboard = state;             // read by the browser test

function ring(n) { return { data: [], n, push(v) { this.data.push(v); if (this.data.length > this.n) this.data.shift(); } }; }
const t = ring(WINDOW_POINTS);
const energy = Array.from({ length: 12 }, () => ring(WINDOW_POINTS));
const accel = Array.from({ length: 3 }, () => ring(WINDOW_POINTS));
const gate = ring(WINDOW_POINTS);

function width(el) { return Math.max(300, el.clientWidth - 4); }

function linePlot(id, title, series, yLabel, height = 170) {
  const el = document.getElementById(id);
  const opts = {
    width: width(el), height, legend: { live: false },
    scales: { x: { time: false } },
    axes: [{ label: "t since start (s)" }, { label: yLabel }],
    series: [{ label: "t" }, ...series],
  };
  const data = [[], ...series.map(() => [])];
  return new uPlot(opts, data, el);
}

const modePlots = ["heave", "pitch", "roll"].map((mode) => linePlot(
  `plot-${mode}`, mode, BANDS.map((b, i) => ({ label: b, stroke: BAND_COLOURS[i], width: 1.5 })),
  "dB"));
const inputPlot = linePlot("plot-input", "input", ["x", "y", "z"].map((a, i) => ({
  label: `a_${a}`, stroke: ["#8c564b", "#9467bd", "#17becf"][i], width: 1 })), "m/s²");
const gatePlot = linePlot("plot-gate", "gate", [{ label: "gate g", stroke: "#444", width: 1.5 }], "g");
gatePlot.setScale("y", { min: 0, max: 1 });

const latencyEl = document.getElementById("plot-latency");
const latencyPlot = new uPlot({
  width: width(latencyEl), height: 170, legend: { live: false },
  scales: { x: { time: false, distr: 3 } },
  axes: [{ label: "latency (ms, log)" }, { label: "cycles" }],
  series: [{ label: "ms" }, { label: "cycles", stroke: "#1f77b4", fill: "rgba(31,119,180,0.3)",
           paths: uPlot.paths.bars({ size: [0.9, 40] }) }],
}, [[], []], latencyEl);

const scoreEl = document.getElementById("plot-score");
const CHANNEL_LABELS = ["H0-3", "H3-8", "H8-15", "H15-20", "P0-3", "P3-8", "P8-15", "P15-20",
                        "R0-3", "R3-8", "R8-15", "R15-20"];
const scorePlot = new uPlot({
  width: width(scoreEl), height: 170, legend: { live: false },
  scales: { x: { time: false }, y: { range: [-1, 1] } },
  axes: [{ label: "channel", values: (u, ticks) => ticks.map((t) => CHANNEL_LABELS[t] ?? "") },
         { label: "R" }],
  series: [{ label: "channel" },
           { label: "active", stroke: "#2ca02c", fill: "rgba(44,160,44,0.3)",
             paths: uPlot.paths.bars({ size: [0.4, 20], align: -1 }) },
           { label: "shadow", stroke: "#9467bd", fill: "rgba(148,103,189,0.3)",
             paths: uPlot.paths.bars({ size: [0.4, 20], align: 1 }) }],
}, [[], [], []], scoreEl);

let dirty = false;
function draw() {
  if (!dirty) return;
  dirty = false;
  const x = t.data;
  modePlots.forEach((p, m) => p.setData([x, ...[0, 1, 2, 3].map((b) => energy[m * 4 + b].data)]));
  inputPlot.setData([x, accel[0].data, accel[1].data, accel[2].data]);
  gatePlot.setData([x, gate.data], false);
  gatePlot.setScale("x", { min: x[0], max: x[x.length - 1] });
  state.draws += 1;
}
setInterval(draw, 100);

function text(id, value) { document.getElementById(id).textContent = value; }

function onCycle(msg) {
  state.updates += 1;
  state.last = msg;
  if (msg.t_s === null) return;
  t.push(msg.t_s);
  for (let i = 0; i < 12; i++) energy[i].push(msg.energy_db ? msg.energy_db[i] : null);
  for (let i = 0; i < 3; i++) accel[i].push(msg.accel_mps2 ? msg.accel_mps2[i] : null);
  gate.push(msg.gate);
  dirty = true;
  const chip = document.getElementById("state");
  chip.textContent = msg.valid ? "valid" : "invalid";
  chip.className = "chip " + (msg.valid ? "ok" : "bad");
  text("cycles", msg.cycles);
  text("missed", msg.missed_cycles);
  text("e2e", msg.end_to_end_p99_ms == null ? "–" : `${msg.end_to_end_p99_ms.toFixed(2)} ms`);
  text("speed", msg.speed_mps == null ? "–" : `${(msg.speed_mps * 3.6).toFixed(1)} km/h`);
  text("model", `${msg.model} (0x${msg.model_version.toString(16).toUpperCase()})`);
  const reasons = document.getElementById("reasons");
  reasons.replaceChildren(...REASONS.map((r) => {
    const el = document.createElement("span");
    el.className = "chip" + (msg.reasons.includes(r) ? " on" : "");
    el.textContent = r.replace("Reason", "");
    return el;
  }));
}

function connect() {
  const source = new EventSource("/stream");
  source.onmessage = (ev) => onCycle(JSON.parse(ev.data));
  source.onerror = () => { text("state", "reconnecting…"); };
}
connect();

async function pollStats() {
  try {
    const stats = await (await fetch("/stats")).json();
    const bins = stats.latency_since_start.end_to_end.histogram || [];
    const mid = bins.map((b) => 1e3 * Math.sqrt(Math.max(b.ge_s, 1e-7) * b.le_s));
    latencyPlot.setData([mid, bins.map((b) => b.count)]);
    const score = stats.online_score;
    if (score && score.pearson_r) {
      const shadow = stats.online_score_shadow;
      const shadowR = shadow && shadow.pearson_r ? Object.values(shadow.pearson_r)
                                                 : CHANNEL_LABELS.map(() => null);
      scorePlot.setData([CHANNEL_LABELS.map((_, i) => i), Object.values(score.pearson_r), shadowR]);
    }
    const drift = document.getElementById("drift");
    drift.textContent = !score || score.drift === null ? `scoring (${score ? score.pairs : 0} pairs)`
      : score.drift ? `DRIFT: mean R ${score.mean_r.toFixed(2)} < ${score.drift_min_r}` : `mean R ${score.mean_r.toFixed(2)}`;
    drift.className = "chip" + (score && score.drift ? " bad" : score && score.drift === false ? " ok" : "");
    state.stats = stats;
  } catch (e) { /* the next poll tries again */ }
  try {
    const model = await (await fetch("/model")).json();
    const a = model.active;
    const sh = model.shadow;
    const shadowText = sh ? `${sh.sha256.slice(0, 12)}: ${sh.runs} runs, p99 ${sh.latency_ms.p99_s == null ? "–" : sh.latency_ms.p99_s.toFixed(3)} ms`
                          : "none";
    const rows = [["version", `0x${a.version.toString(16).toUpperCase()}`], ["sha256", a.sha256.slice(0, 16) + "…"],
                  ["source", a.source], ["loaded", new Date(a.loaded_at_unix_s * 1000).toLocaleString()],
                  ["parameters", a.parameters ?? "–"], ["previous", model.previous ? model.previous.sha256.slice(0, 12) : "none"],
                  ["shadow", shadowText], ["swaps", model.swaps]];
    document.getElementById("model-card").replaceChildren(...rows.flatMap(([k, v]) => {
      const dt = document.createElement("dt"); dt.textContent = k;
      const dd = document.createElement("dd"); dd.textContent = v;
      return [dt, dd];
    }));
    state.model = model;
  } catch (e) { /* idem */ }
}
pollStats();
setInterval(pollStats, 2000);

function authHeaders(form) {
  const token = form.elements.token.value;
  return token ? { Authorization: `Bearer ${token}` } : {};
}

document.getElementById("upload").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const form = ev.target;
  const body = new FormData();
  body.append("card", form.elements.card.files[0]);
  body.append("onnx", form.elements.onnx.files[0]);
  const resp = await fetch("/model", { method: "POST", body, headers: authHeaders(form) });
  const out = await resp.json();
  text("upload-result", resp.ok ? `accepted ${out.accepted.sha256.slice(0, 12)}: active from the next cycle`
                                 : `refused (${resp.status}): ${out.detail}`);
  pollStats();
});

document.getElementById("rollback").addEventListener("click", async () => {
  const form = document.getElementById("upload");
  const resp = await fetch("/model/rollback", { method: "POST", headers: authHeaders(form) });
  const out = await resp.json();
  text("upload-result", resp.ok ? `rolling back to ${out.accepted.sha256.slice(0, 12)}`
                                 : `refused (${resp.status}): ${out.detail}`);
  pollStats();
});
