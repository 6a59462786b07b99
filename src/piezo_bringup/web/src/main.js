// The live view's page: connects to the node's Foxglove WebSocket server (the port comes from
// /config.json, served by the same node), subscribes to every view channel and plots them.
import { FoxgloveClient } from "@foxglove/ws-protocol";
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { addMessage, channelName, createState, lowerBound } from "./state.js";

const state = createState();
window.piezoView = state;

// Both names of the protocol: foxglove-sdk 0.30 speaks it as foxglove.sdk.v1 only.
const SUBPROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];
const LEVELS = ["OK", "WARN", "ERROR", "STALE"];
const params = new URLSearchParams(location.search);
/** Seconds of signal on the time plots (?window_s=0.2). */
const WINDOW_S = Math.max(0.001, Number(params.get("window_s")) || 0.1);
const textDecoder = new TextDecoder();
const $ = (id) => document.getElementById(id);

function plotWidth(el) {
  return Math.max(300, el.clientWidth - 10);
}

/** Seconds on the time axes count from the first sample the page saw (the graph's clock may be wall time). */
function sinceFirst(v) {
  return state.firstTime == null ? v : v - state.firstTime;
}

function timePlot(el, title, series, scales, axes) {
  const opts = {
    title, width: plotWidth(el), height: 240,
    scales: { x: { time: false }, ...scales },
    series: [{ label: "t [s]", value: (u, v) => (v == null ? "-" : sinceFirst(v).toFixed(6)) }, ...series],
    axes: [{ label: "t since the page's first sample [s]",
      values: (u, splits) => splits.map((v) => sinceFirst(v).toFixed(3)) }, ...axes],
    legend: { live: false },
  };
  return new uPlot(opts, [[], ...series.map(() => [])], el);
}

const position = timePlot($("position"), "Position", [
  { label: "desired [um]", stroke: "#1f77b4", spanGaps: true, scale: "um" },
  { label: "measured [um]", stroke: "#d62728", spanGaps: true, scale: "um" },
  { label: "error [um]", stroke: "#2ca02c", spanGaps: true, scale: "err" },
], { um: {}, err: {} }, [
  { scale: "um", label: "position [um]" },
  { scale: "err", side: 1, label: "error [um]", grid: { show: false } },
]);

const drive = timePlot($("drive"), "Drive and current against the drive limits", [
  { label: "drive", stroke: "#9467bd", spanGaps: true, scale: "drive" },
  { label: "current [A]", stroke: "#ff7f0e", spanGaps: true, scale: "A" },
  { label: "+ voltage limit [V]", stroke: "#9467bd", dash: [6, 4], scale: "drive", points: { show: false } },
  { label: "- voltage limit [V]", stroke: "#9467bd", dash: [6, 4], scale: "drive", points: { show: false } },
  { label: "+ current limit [A]", stroke: "#ff7f0e", dash: [6, 4], scale: "A", points: { show: false } },
  { label: "- current limit [A]", stroke: "#ff7f0e", dash: [6, 4], scale: "A", points: { show: false } },
], { drive: {}, A: {} }, [
  { scale: "drive", label: "drive" },
  { scale: "A", side: 1, label: "current [A]", grid: { show: false } },
]);

/** The WINDOW_S seconds of a series up to tEnd, as [t, value]. */
function windowOf(s, tEnd) {
  const from = lowerBound(s.t_s, tEnd - WINDOW_S);
  const to = lowerBound(s.t_s, tEnd + 0.5 / (s.sample_rate_hz || 1));
  return [s.t_s.slice(from, to), s.value.slice(from, to)];
}

/** The end of the time window: the newest measured point (measured comes last: desired and drive run ahead). */
function latestTime() {
  for (const name of ["measured", "drive", "desired"]) {
    const t = state.series[name].t_s;
    if (t.length) return t[t.length - 1];
  }
  return -Infinity;
}

function drawn(data, column) {
  let n = 0;
  for (const v of data[column]) if (v != null) n += 1;
  return n;
}

function drawPosition(tEnd) {
  const s = state.series;
  const data = uPlot.join([windowOf(s.desired, tEnd), windowOf(s.measured, tEnd), windowOf(s.error, tEnd)]);
  position.setData(data);
  state.drawn.desired = drawn(data, 1);
  state.drawn.measured = drawn(data, 2);
  state.drawn.error = drawn(data, 3);
}

function drawDrive(tEnd) {
  const s = state.series;
  const data = uPlot.join([windowOf(s.drive, tEnd), windowOf(s.current, tEnd)]);
  const limits = state.driveLimits;
  const n = data[0].length;
  const line = (v) => new Array(n).fill(v);
  const vLimit = limits && limits.drive_quantity === "voltage" ? limits.output_voltage_limit_v : null;
  const iLimit = limits ? limits.output_current_limit_a : null;
  data.push(line(vLimit), line(vLimit == null ? null : -vLimit), line(iLimit), line(iLimit == null ? null : -iLimit));
  const unit = s.drive.unit || (limits && limits.drive_unit) || "";
  // The drive's unit is the stream's (V, or C in the charge modes): its legend entry says which.
  for (const label of drive.root.querySelectorAll(".u-legend .u-label")) {
    if (unit && label.textContent.startsWith("drive")) label.textContent = `drive [${unit}]`;
  }
  drive.setData(data);
  state.drawn.drive = drawn(data, 1);
  state.drawn.current = drawn(data, 2);
}

/** The hysteresis loop: measured position against drive at the same samples (the paper's Fig. 4). */
function drawHysteresis(tEnd) {
  const canvas = $("hysteresis");
  const ratio = window.devicePixelRatio || 1;
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  canvas.width = w * ratio;
  canvas.height = h * ratio;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.clearRect(0, 0, w, h);
  const hy = state.hysteresis;
  const fs = state.series.measured.sample_rate_hz || 1;
  // Four windows of the loop: a few periods of a fast trajectory (hysteresis comes with measured).
  const from = lowerBound(hy.sample_index, (tEnd - 4 * WINDOW_S) * fs);
  const x = hy.drive.slice(from);
  const y = hy.measured_um.slice(from);
  state.drawn.hysteresis = x.length;
  const pad = { left: 60, right: 12, top: 12, bottom: 36 };
  ctx.font = "12px sans-serif";
  ctx.fillStyle = "#333";
  ctx.fillText(`drive [${hy.drive_unit || "?"}]`, w / 2 - 30, h - 6);
  ctx.save();
  ctx.translate(14, h / 2 + 40);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText("measured [um]", 0, 0);
  ctx.restore();
  if (x.length < 2) return;
  const range = (a) => {
    let lo = Infinity;
    let hi = -Infinity;
    for (const v of a) { if (v < lo) lo = v; if (v > hi) hi = v; }
    return hi > lo ? [lo, hi] : [lo - 1, hi + 1];
  };
  const [x0, x1] = range(x);
  const [y0, y1] = range(y);
  const px = (v) => pad.left + (v - x0) / (x1 - x0) * (w - pad.left - pad.right);
  const py = (v) => h - pad.bottom - (v - y0) / (y1 - y0) * (h - pad.top - pad.bottom);
  ctx.strokeStyle = "#999";
  ctx.strokeRect(pad.left, pad.top, w - pad.left - pad.right, h - pad.top - pad.bottom);
  ctx.fillText(x0.toPrecision(4), pad.left, h - pad.bottom + 14);
  ctx.fillText(x1.toPrecision(4), w - pad.right - 50, h - pad.bottom + 14);
  ctx.fillText(y1.toPrecision(4), 18, pad.top + 10);
  ctx.fillText(y0.toPrecision(4), 18, h - pad.bottom);
  ctx.strokeStyle = "#d62728";
  ctx.beginPath();
  ctx.moveTo(px(x[0]), py(y[0]));
  for (let k = 1; k < x.length; k++) ctx.lineTo(px(x[k]), py(y[k]));
  ctx.stroke();
}

/** A raster image in grey levels (white: highest), pixel for pixel scaled up, its height range beneath. */
function drawImage(direction) {
  const img = state.images[direction];
  if (!img) return;
  $("images").hidden = false;
  const canvas = $(`image_${direction}`);
  const picture = new ImageData(img.width, img.height);
  for (let k = 0; k < img.values.length; k++) {
    const v = img.values[k];
    if (Number.isNaN(v)) { picture.data.set([40, 60, 120, 255], 4 * k); continue; }   // no sample yet: blue
    const g = Math.round(255 * Math.min(1, Math.max(0, v)));
    picture.data.set([g, g, g, 255], 4 * k);
  }
  const pixels = document.createElement("canvas");
  pixels.width = img.width;
  pixels.height = img.height;
  pixels.getContext("2d").putImageData(picture, 0, 0);
  const side = Math.max(128, Math.min(canvas.clientWidth, 512));
  canvas.width = side;
  canvas.height = Math.round(side * img.height / img.width);
  const ctx = canvas.getContext("2d");
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(pixels, 0, 0, canvas.width, canvas.height);
  const nm = (v) => (1000 * v).toFixed(1);
  $(`image_${direction}_caption`).textContent = `${direction}: ${img.width} x ${img.height} pixels, x ` +
    `${img.xLowUm.toFixed(2)} .. ${img.xHighUm.toFixed(2)} um, height ${nm(img.heightMinUm)} .. ` +
    `${nm(img.heightMaxUm)} nm; ${img.pixelsFilled} pixels filled, up to sample ${img.lastSample}`;
  state.drawn[`image_${direction}`] = img.pixelsFilled;
}

function cell(row, text, cls) {
  const td = row.insertCell();
  td.textContent = text;
  if (cls) td.className = cls;
}

function drawTracking() {
  const r = state.tracking;
  const table = $("tracking");
  table.innerHTML = "";
  if (!r) { cell(table.insertRow(), "no tracking report yet"); return; }
  const f = (v, digits) => (v == null ? "-" : v.toFixed(digits));     // null: not finite at the node
  const rows = [
    ["rms error", `${f(r.rms_error_percent, 3)} % (${f(r.rms_error_um, 4)} um)`],
    ["max error", `${f(r.max_error_percent, 3)} % (${f(r.max_error_um, 4)} um)`],
    ["hysteresis width", `${f(r.hysteresis_width_percent, 3)} % (${f(r.hysteresis_width_um, 4)} um)`],
    ["range", `${f(r.range_um, 4)} um`],
    ["periods", `${r.periods}`],
    ["samples compared / missing", `${r.samples_compared} / ${r.samples_missing}`],
    ["from sample", `${r.first_sample} (${f(sinceFirst(r.first_sample / r.sample_rate), 3)} s on the time axes)`],
    ["reports received", `${state.trackingReports}`],
  ];
  for (const [k, v] of rows) { const row = table.insertRow(); cell(row, k); cell(row, v); }
}

function drawDiagnostics() {
  const d = state.diagnostics;
  const table = $("diagnostics");
  table.innerHTML = "";
  $("worst").textContent = d ? LEVELS[d.worst_level] || `${d.worst_level}` : "-";
  $("worst").className = d ? `level${d.worst_level}` : "";
  if (!d) return;
  for (const st of d.statuses) {
    const row = table.insertRow();
    cell(row, st.name);
    cell(row, LEVELS[st.level] || `${st.level}`, `level${st.level}`);
    cell(row, st.message);
  }
}

function drawStatus() {
  const counts = Object.entries(state.received).map(([k, v]) => `${k} ${v}`).join(", ");
  $("status").textContent = state.connected
    ? `connected to ${state.serverName} (${state.subprotocol}); messages: ${counts || "none yet"}`
    : `not connected ${state.error ? `(${state.error})` : ""}`;
}

function redraw() {
  const tEnd = latestTime();
  if (state.firstTime == null && Number.isFinite(tEnd)) state.firstTime = Math.floor(tEnd);
  if (Number.isFinite(tEnd)) {
    drawPosition(tEnd);
    drawDrive(tEnd);
    drawHysteresis(tEnd);
  }
  drawImage("trace");
  drawImage("retrace");
  drawTracking();
  drawDiagnostics();
  drawStatus();
  state.redraws += 1;
}

function connect(port) {
  const url = `ws://${location.hostname}:${port}`;
  const ws = new WebSocket(url, SUBPROTOCOLS);
  const client = new FoxgloveClient({ ws });
  const subscriptions = new Map();      // subscription id -> channel name
  client.on("open", () => { state.connected = true; state.subprotocol = ws.protocol; state.error = ""; });
  client.on("serverInfo", (info) => { state.serverName = info.name; });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      if (!ch.topic.includes("/view/") || ch.encoding !== "json") continue;
      const name = channelName(ch.topic);
      state.channels[name] = { id: ch.id, topic: ch.topic, schemaName: ch.schemaName };
      subscriptions.set(client.subscribe(ch.id), name);
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const name = subscriptions.get(subscriptionId);
    if (name === undefined) return;
    try {
      addMessage(state, name, textDecoder.decode(data));
    } catch (err) {
      state.decodeErrors += 1;
      state.error = `${name}: ${err}`;
    }
  });
  client.on("error", (err) => { state.error = `${err && err.message ? err.message : err}`; });
  client.on("close", () => {
    state.connected = false;
    setTimeout(() => connect(port), 1000);     // the graph may come back
  });
}

async function start() {
  const response = await fetch("config.json", { cache: "no-store" });
  state.config = await response.json();
  $("endpoint").textContent = `ws://${location.hostname}:${state.config.view_port} (${state.config.namespace})`;
  connect(state.config.view_port);
  setInterval(redraw, 100);
  window.addEventListener("resize", () => {
    position.setSize({ width: plotWidth($("position")), height: 240 });
    drive.setSize({ width: plotWidth($("drive")), height: 240 });
  });
}

start().catch((err) => { state.error = `${err}`; drawStatus(); });
