// The page's decoded state: what arrived on each view channel, kept in plain arrays so that a test
// (or a person in the console) reads exactly what is plotted: window.piezoView.

/** The series channels (one message per block, min/max decimated by the node). */
export const SERIES = ["desired", "measured", "error", "drive", "current"];

/** Points kept per series (20 s of signal at the node's default 2000 points/s: in batch, desired and
 * drive run up to 512 blocks, 8 s, ahead of measured). Up to a quarter more is held before the oldest
 * go, so that the arrays are shifted once per many messages, not on each. */
export const MAX_POINTS = 40000;
const SLACK = 1.25;

/** Messages remembered per series (the block each came from: where the node's stream jumped). */
const MAX_MESSAGES = 4000;

function emptySeries() {
  return { quantity: "", unit: "", sample_rate_hz: 0, bin_samples: 0, sample_index: [], t_s: [], value: [],
    messages: [] };
}

export function createState() {
  const series = {};
  for (const name of SERIES) series[name] = emptySeries();
  return {
    connected: false, subprotocol: "", serverName: "", config: null, error: "",
    channels: {}, received: {}, decodeErrors: 0,
    series,
    hysteresis: { drive_unit: "", sample_index: [], drive: [], measured_um: [] },
    driveLimits: null, tracking: null, trackingReports: 0, diagnostics: null,
    images: { trace: null, retrace: null },
    drawn: {}, redraws: 0, firstTime: null,
  };
}

/** The channel's short name: "/piezo/view/measured" -> "measured". */
export function channelName(topic) {
  const at = topic.lastIndexOf("/view/");
  return at >= 0 ? topic.slice(at + "/view/".length) : topic;
}

function trimFront(arrays, count) {
  for (const a of arrays) a.splice(0, count);
}

/** One decoded series message into its series (points appended, the oldest beyond MAX_POINTS dropped). */
export function addSeries(state, name, msg) {
  const s = state.series[name];
  s.quantity = msg.quantity;
  s.unit = msg.unit;
  s.sample_rate_hz = msg.sample_rate_hz;
  s.bin_samples = msg.bin_samples;
  const n = msg.sample_index.length;
  for (let k = 0; k < n; k++) {
    s.sample_index.push(msg.sample_index[k]);
    s.t_s.push(msg.t_s[k]);
    s.value.push(msg.value[k]);     // null where the node had no finite value
  }
  s.messages.push({ first_sample: msg.first_sample, block_samples: msg.block_samples, points: n });
  // Drop whole messages from the front, so that each remembered message still has all its points.
  const total = s.sample_index.length;
  if (total <= MAX_POINTS * SLACK && s.messages.length <= MAX_MESSAGES * SLACK) return;
  let excess = 0;
  let drop = 0;
  while ((total - excess > MAX_POINTS || s.messages.length - drop > MAX_MESSAGES) && drop < s.messages.length - 1) {
    excess += s.messages[drop].points;
    drop += 1;
  }
  if (drop) {
    s.messages.splice(0, drop);
    trimFront([s.sample_index, s.t_s, s.value], excess);
  }
}

export function addHysteresis(state, msg) {
  const h = state.hysteresis;
  h.drive_unit = msg.drive_unit;
  for (let k = 0; k < msg.sample_index.length; k++) {
    h.sample_index.push(msg.sample_index[k]);
    h.drive.push(msg.drive[k]);
    h.measured_um.push(msg.measured_um[k]);
  }
  const excess = h.sample_index.length - MAX_POINTS;
  if (h.sample_index.length > MAX_POINTS * SLACK) trimFront([h.sample_index, h.drive, h.measured_um], excess);
}

/** The pixels of a raster image message (foxglove.RawImage, 32FC1 in base64): brightness 0..1, row 0 the top line. */
export function decodeImage(msg) {
  const bytes = Uint8Array.from(atob(msg.data), (c) => c.charCodeAt(0));
  const values = new Float32Array(bytes.buffer, 0, msg.width * msg.height);
  return {
    width: msg.width, height: msg.height, values: Array.from(values),
    heightMinUm: msg.height_min_um, heightMaxUm: msg.height_max_um, lastSample: msg.last_sample,
    pixelsFilled: msg.pixels_filled, xLowUm: msg.x_low_um, xHighUm: msg.x_high_um,
  };
}

/** A message of any view channel, decoded from its JSON bytes, into the state. */
export function addMessage(state, name, text) {
  const msg = JSON.parse(text);
  state.received[name] = (state.received[name] || 0) + 1;
  if (SERIES.includes(name)) addSeries(state, name, msg);
  else if (name === "hysteresis") addHysteresis(state, msg);
  else if (name === "drive_limits") state.driveLimits = msg;
  else if (name === "tracking") { state.tracking = msg; state.trackingReports += 1; }
  else if (name === "diagnostics") state.diagnostics = msg;
  else if (name.startsWith("image_")) state.images[name.slice("image_".length)] = decodeImage(msg);
  return msg;
}

/** Index of the first element of the sorted array `a` that is >= x. */
export function lowerBound(a, x) {
  let lo = 0;
  let hi = a.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (a[mid] < x) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}
