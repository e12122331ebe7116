// darkhole_ros dashboard page: draws the frames the server sends over /ws (see frames.py).
// Everything it shows is also kept in window.dashboard, so that a test reads the page's own state.
"use strict";

const state = {
  mode: null, layout: null, connected: false,
  episodes: new Map(),  // index -> {index, seed, controller, snr, finished, points: Map(step -> [contrast, stamp])}
  current: null,        // index of the episode shown in the header (live: the newest; replay: the selected)
  selected: null,       // replay: {episode, step, stamp}
  image: null, dm: null, estimate: null,  // the frames drawn last: {stamp, values, ...}
  drawn: [],            // every image drawn: {stamp, darkHoleMean}
  latencies: [],        // [ms from the image's stamp, ms from its reception by the node] per image drawn
  nodes: [], warnings: [], notes: [], notice: null,
};
window.dashboard = state;

const $ = (id) => document.getElementById(id);
const decoder = new TextDecoder();
let socket = null;
let pending = {};      // kind -> binary frame received, not drawn yet
let missing = {};      // panel -> text shown instead of a frame

// ------------------------------------------------------------------ colour maps
// viridis (polynomial fit by Matt Zucker, CC0), sampled into a 256-entry table
const VIRIDIS = (() => {
  const c = [[0.2777, 0.0054, 0.3341], [0.1051, 1.4046, 1.3846], [-0.3309, 0.2148, 0.0951],
    [-4.6342, -5.7991, -19.3324], [6.2283, 14.1799, 56.6906], [4.7764, -13.7451, -65.3530],
    [-5.4355, 4.6459, 26.3124]];
  const table = [];
  for (let i = 0; i < 256; i++) {
    const t = i / 255;
    table.push([0, 1, 2].map((k) => {
      let v = c[6][k];
      for (let j = 5; j >= 0; j--) v = c[j][k] + t * v;
      return Math.round(255 * Math.min(1, Math.max(0, v)));
    }));
  }
  return table;
})();
const viridis = (t) => VIRIDIS[Math.round(255 * Math.min(1, Math.max(0, t)))];
// blue - white - red for signed values, t in [-1, 1]
function diverging(t) {
  t = Math.min(1, Math.max(-1, t));
  const [end, w] = t < 0 ? [[33, 102, 172], -t] : [[178, 24, 43], t];
  return end.map((e) => Math.round(255 + (e - 255) * w));
}

// ------------------------------------------------------------------ panels
const PLOT = {x: 44, y: 8, size: 240};  // square plot area in a 340 x 300 canvas

// a focal-plane map: values [y, x] row-major, coloured by colour(value), with the colour bar ``bar``
function focalPanel(canvas, values, colour, bar, labels) {
  const ctx = canvas.getContext("2d");
  const L = state.layout, n = L.size;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const raster = new ImageData(n, n);
  for (let row = 0; row < n; row++) {
    for (let col = 0; col < n; col++) {
      const rgb = colour(values[row * n + col]);
      const at = 4 * ((n - 1 - row) * n + col);  // row 0 is y = -extent: at the bottom
      raster.data.set([rgb[0], rgb[1], rgb[2], 255], at);
    }
  }
  const off = document.createElement("canvas");
  off.width = off.height = n;
  off.getContext("2d").putImageData(raster, 0, 0);
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(off, PLOT.x, PLOT.y, PLOT.size, PLOT.size);
  const toX = (x) => PLOT.x + (x + L.extent) / (2 * L.extent) * PLOT.size;
  const toY = (y) => PLOT.y + PLOT.size - (y + L.extent) / (2 * L.extent) * PLOT.size;
  ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.5;
  ctx.beginPath();
  for (const [x0, y0, x1, y1] of L.outline) { ctx.moveTo(toX(x0), toY(y0)); ctx.lineTo(toX(x1), toY(y1)); }
  ctx.stroke();
  ctx.fillStyle = "#1d2330"; ctx.strokeStyle = "#1d2330"; ctx.lineWidth = 1; ctx.font = "11px system-ui";
  const step = L.extent > 6 ? 4 : 2;
  for (let v = -Math.floor(L.extent / step) * step; v <= L.extent; v += step) {
    ctx.textAlign = "center"; ctx.fillText(String(v), toX(v), PLOT.y + PLOT.size + 14);
    ctx.textAlign = "right"; ctx.fillText(String(v), PLOT.x - 4, toY(v) + 4);
  }
  ctx.textAlign = "center"; ctx.fillText("x [λ/D]", PLOT.x + PLOT.size / 2, PLOT.y + PLOT.size + 28);
  ctx.save(); ctx.translate(12, PLOT.y + PLOT.size / 2); ctx.rotate(-Math.PI / 2);
  ctx.fillText("y [λ/D]", 0, 0); ctx.restore();
  colourBar(ctx, bar, labels);
}

// colour bars: "log" (the log-contrast range of the layout) or "diverging" (-1 .. 1 of the panel's limit)
const BARS = {
  log: () => { const [lo, hi] = state.layout.log_range; return [logColour(lo, hi), [10 ** lo, 10 ** hi]]; },
  diverging: () => [diverging, [-1, 1]],
};
const colourBars = new Map();  // bar -> canvas, drawn once: a frame only copies it
function colourBar(ctx, name, labels) {
  const x = PLOT.x + PLOT.size + 10, h = PLOT.size, key = `${name}:${state.layout.log_range}`;
  if (!colourBars.has(key)) {
    const [colour, range] = BARS[name]();
    const bar = new ImageData(1, h);
    for (let i = 0; i < h; i++) {
      const rgb = colour(range[0] + (range[1] - range[0]) * (1 - i / (h - 1)));
      bar.data.set([rgb[0], rgb[1], rgb[2], 255], 4 * i);
    }
    const canvas = document.createElement("canvas");
    canvas.width = 1; canvas.height = h;
    canvas.getContext("2d").putImageData(bar, 0, 0);
    colourBars.set(key, canvas);
  }
  ctx.drawImage(colourBars.get(key), x, PLOT.y, 12, h);
  ctx.fillStyle = "#1d2330"; ctx.textAlign = "left";
  ctx.fillText(labels[1], x + 15, PLOT.y + 8);
  ctx.fillText(labels[0], x + 15, PLOT.y + h);
}

function logColour(lo, hi) {
  return (v) => viridis(((v > 0 ? Math.log10(v) : lo) - lo) / (hi - lo));
}

function drawImage() {
  const frame = state.image, [lo, hi] = state.layout.log_range;
  focalPanel($("image"), frame.values, logColour(lo, hi), "log", [`1e${lo}`, `1e${hi}`]);
  $("image-caption").textContent = `stamp ${frame.stamp}: dark-hole mean ${frame.darkHoleMean.toExponential(3)}` +
    (frame.step !== undefined ? ` (step ${frame.step})` : "");
}

function drawEstimate() {
  const frame = state.estimate, n = state.layout.size, part = $("estimate-part").value;
  const re = frame.values.subarray(0, n * n), im = frame.values.subarray(n * n);
  const values = new Float64Array(n * n);
  for (let i = 0; i < n * n; i++) {
    values[i] = part === "intensity" ? re[i] * re[i] + im[i] * im[i] : part === "real" ? re[i] : im[i];
  }
  if (part === "intensity") {
    const [lo, hi] = state.layout.log_range;
    focalPanel($("estimate"), values, logColour(lo, hi), "log", [`1e${lo}`, `1e${hi}`]);
  } else {
    let limit = 0;
    for (const v of values) limit = Math.max(limit, Math.abs(v));
    limit = limit || 1;
    focalPanel($("estimate"), values, (v) => diverging(v / limit), "diverging",
      [(-limit).toExponential(1), limit.toExponential(1)]);
  }
  $("estimate-caption").textContent = `stamp ${frame.stamp} (sqrt(contrast); 0 outside the dark hole)`;
}

function drawDm() {
  const frame = state.dm, L = state.layout, canvas = $("dm"), ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const cell = PLOT.size / L.grid;
  let limit = 1;
  for (const v of frame.values) limit = Math.max(limit, Math.abs(v));
  const saturated = new Set(frame.saturated);
  ctx.font = "9px system-ui"; ctx.textAlign = "center";
  for (let row = 0; row < L.grid; row++) {
    for (let col = 0; col < L.grid; col++) {
      const x = PLOT.x + col * cell, y = PLOT.y + (L.grid - 1 - row) * cell;
      ctx.fillStyle = "#e0e0e0"; ctx.fillRect(x + 1, y + 1, cell - 2, cell - 2);
    }
  }
  L.actuators.forEach(([row, col], index) => {
    const x = PLOT.x + col * cell, y = PLOT.y + (L.grid - 1 - row) * cell, v = frame.values[index];
    const rgb = diverging(v / limit);
    ctx.fillStyle = `rgb(${rgb[0]},${rgb[1]},${rgb[2]})`; ctx.fillRect(x + 1, y + 1, cell - 2, cell - 2);
    if (saturated.has(index)) {
      ctx.strokeStyle = "#000"; ctx.lineWidth = 3; ctx.strokeRect(x + 2.5, y + 2.5, cell - 5, cell - 5);
    }
    ctx.fillStyle = Math.abs(v) > 0.6 * limit ? "#fff" : "#1d2330";
    ctx.fillText(v.toFixed(Math.abs(v) < 10 ? 1 : 0), x + cell / 2, y + cell / 2 + 3);
  });
  colourBar(ctx, "diverging", [`${(-limit).toFixed(1)} nm`, `${limit.toFixed(1)} nm`]);
  const clamped = frame.saturated.map((i, k) => `act_${String(i).padStart(2, "0")} (asked ` +
    `${frame.requested_nm[k].toFixed(0)} nm)`);
  const source = state.mode === "replay" && state.selected && state.selected.surface_topic !== "dm/surface"
    ? ` (from ${state.selected.surface_topic})` : "";
  $("dm-caption").textContent = `stamp ${frame.stamp}${source}; stroke limit ±${L.max_stroke_nm.toFixed(0)} nm; ` +
    (clamped.length ? `clamped (outlined): ${clamped.join(", ")}` : "no actuator clamped");
}

// ------------------------------------------------------------------ contrast plot
const SVG = "http://www.w3.org/2000/svg";
function svgElement(name, attributes, text) {
  const element = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attributes)) element.setAttribute(key, value);
  if (text !== undefined) element.textContent = text;
  return element;
}

function drawContrast() {
  const svg = $("contrast-plot");
  svg.replaceChildren();
  const episodes = [...state.episodes.values()];
  const values = episodes.flatMap((e) => [...e.points.values()].map((p) => p[0])).filter((v) => v > 0);
  const box = {x: 60, y: 10, w: 580, h: 240};
  const steps = Math.max(state.layout ? state.layout.steps : 1,
    ...episodes.flatMap((e) => [...e.points.keys()]), 1);
  const lo = values.length ? Math.floor(Math.log10(Math.min(...values))) : -12;
  const hi = values.length ? Math.max(Math.ceil(Math.log10(Math.max(...values))), lo + 1) : -3;
  const toX = (s) => box.x + s / steps * box.w;
  const toY = (v) => box.y + box.h - (Math.log10(v) - lo) / (hi - lo) * box.h;
  svg.append(svgElement("rect", {x: box.x, y: box.y, width: box.w, height: box.h, fill: "none", stroke: "#999"}));
  for (let d = lo; d <= hi; d++) {
    svg.append(svgElement("line", {x1: box.x, x2: box.x + box.w, y1: toY(10 ** d), y2: toY(10 ** d), stroke: "#eee"}));
    svg.append(svgElement("text", {x: box.x - 6, y: toY(10 ** d) + 4, "text-anchor": "end"}, `1e${d}`));
  }
  for (let s = 0; s <= steps; s++) {
    svg.append(svgElement("text", {x: toX(s), y: box.y + box.h + 15, "text-anchor": "middle"}, String(s)));
  }
  svg.append(svgElement("text", {x: box.x + box.w / 2, y: box.y + box.h + 32, "text-anchor": "middle"}, "step"));
  for (const episode of episodes) {
    const isCurrent = episode.index === state.current;
    const points = [...episode.points.entries()].filter(([, p]) => p[0] > 0).sort((a, b) => a[0] - b[0]);
    const colour = isCurrent ? "#1565c0" : "#b0b7c3";
    svg.append(svgElement("polyline", {points: points.map(([s, p]) => `${toX(s)},${toY(p[0])}`).join(" "),
      fill: "none", stroke: colour, "stroke-width": isCurrent ? 2.5 : 1, class: isCurrent ? "current" : "past"}));
    for (const [s, p] of points) {
      const dot = svgElement("circle", {cx: toX(s), cy: toY(p[0]), r: isCurrent ? 4 : 2, fill: colour,
        class: isCurrent ? "point current" : "point past"});
      dot.append(svgElement("title", {}, `seed ${episode.seed}, step ${s}: ${p[0].toExponential(3)}`));
      svg.append(dot);
    }
  }
  if (state.mode === "replay" && state.selected) {
    const x = toX(state.selected.step);
    svg.append(svgElement("line", {x1: x, x2: x, y1: box.y, y2: box.y + box.h, stroke: "#c62828",
      "stroke-dasharray": "4 3", class: "selected-step"}));
  }
  const current = state.episodes.get(state.current);
  const past = episodes.length - (current ? 1 : 0);
  svg.append(svgElement("text", {x: box.x + 8, y: box.y + 16},
    (current ? `blue: seed ${current.seed}` : "no episode yet") + (past ? `; grey: ${past} other episode(s)` : "")));
}

// ------------------------------------------------------------------ header, nodes, warnings
// the page's text changes only when what it says changes: no layout work at the frame rate
function setText(id, text) {
  const element = $(id);
  if (element.textContent !== text) element.textContent = text;
}

function showFacts() {
  const episode = state.episodes.get(state.current);
  const steps = state.layout ? state.layout.steps : "?";
  let step = "–", contrast = "–";
  if (episode) {
    const shown = state.mode === "replay" && state.selected ? state.selected.step
      : Math.max(-1, ...episode.points.keys());
    const point = episode.points.get(shown);
    if (point) { step = `${shown} of ${steps}`; contrast = point[0].toExponential(3); }
  }
  setText("controller", episode && episode.controller ? episode.controller : "–");
  setText("seed", episode ? String(episode.seed) : "–");
  setText("step", step);
  setText("snr", episode ? (episode.snr === null ? "∞ (noiseless)" : String(episode.snr)) : "–");
  setText("contrast", contrast);
}

let shownWarnings = null;
function showWarnings() {
  const lines = [...state.warnings];
  if (!state.connected) lines.unshift("no connection to the dashboard server (reconnecting)");
  const notes = [...state.notes, ...(state.notice ? [state.notice] : [])];
  const episode = state.episodes.get(state.current);
  if (episode && episode.notes) notes.push(...episode.notes);
  const key = JSON.stringify([lines, notes]);
  if (key === shownWarnings) return;
  shownWarnings = key;
  const paragraphs = (texts) => texts.map((text) => Object.assign(document.createElement("p"), {textContent: text}));
  $("warnings").replaceChildren(...paragraphs(lines));
  $("notes").replaceChildren(...paragraphs(notes));
}

let shownNodes = null;
function showNodes() {
  const key = JSON.stringify(state.nodes);
  if (key === shownNodes) return;
  shownNodes = key;
  const absent = state.nodes.filter((node) => node.state === "not running").map((node) => node.name);
  const rows = state.nodes.filter((node) => node.state !== "not running").map((node) => {
    const tr = document.createElement("tr");
    tr.dataset.node = node.name;
    tr.dataset.state = node.state;
    const badge = node.state === "up" ? "up" : node.state === "down" ? "down" : "absent";
    const detail = node.lifecycle ? node.lifecycle : node.active === null ? "" : node.active ? "active" : "passive";
    tr.innerHTML = `<td>${node.name}</td><td><span class="badge ${badge}">${node.state}</span></td>` +
      `<td>${detail}</td><td>${node.last_heard === null ? "–" : node.last_heard.toFixed(1) + " s ago"}</td>`;
    return tr;
  });
  if (absent.length) {  // the nodes of other set-ups (other controllers, another driver): one line
    const tr = document.createElement("tr");
    tr.innerHTML = `<td colspan="4" class="absent-nodes">not running: ${absent.join(", ")}</td>`;
    rows.push(tr);
  }
  $("nodes").tBodies[0].replaceChildren(...rows);
}

function showLatency() {
  const recent = state.latencies.slice(-200).map((l) => l[0]).sort((a, b) => a - b);
  if (!recent.length) return;
  const median = recent[Math.floor(recent.length / 2)];
  setText("latency", `camera/image stamp → drawn: median ${median.toFixed(0)} ms over the last ` +
    `${recent.length} frames drawn`);
}

// ------------------------------------------------------------------ frames
function setEpisode(summary) {
  const points = new Map(summary.points.map(([step, contrast, stamp]) => [step, [contrast, stamp]]));
  state.episodes.set(summary.index, {...summary, points});
}

const textHandlers = {
  layout(m) {
    state.layout = m; state.mode = m.mode; state.notes = m.notes || []; state.episodes.clear();
    state.dark = new Set(m.dark_hole);
    $("mode").textContent = m.mode === "replay" ? `replay of ${m.source}` : "live";
    $("replay-controls").hidden = m.mode !== "replay";
    $("nodes-panel").hidden = m.mode === "replay";  // a recording has no live nodes
  },
  history(m) {
    state.episodes.clear();
    m.episodes.forEach(setEpisode);
    state.current = m.episodes.length ? m.episodes[m.episodes.length - 1].index : null;
  },
  episode(m) { setEpisode(m.episode); state.current = m.episode.index; },
  step(m) {  // the episode's header and one new point
    const known = state.episodes.get(m.episode.index);
    const points = known ? known.points : new Map();
    points.set(m.step, [m.contrast, m.stamp]);
    state.episodes.set(m.episode.index, {...(known || {}), ...m.episode, points});
    state.current = m.episode.index;
  },
  status(m) { state.nodes = m.nodes; state.warnings = m.warnings; },
  replay(m) {
    state.episodes.clear();
    m.episodes.forEach(setEpisode);
    $("episode").replaceChildren(...m.episodes.map((e) => Object.assign(document.createElement("option"),
      {value: e.index, textContent: `${e.index}: seed ${e.seed}${e.partial ? " (partial)" : ""}`})));
  },
  selected(m) {
    state.selected = {episode: m.episode, step: m.step, stamp: m.stamp, surface_topic: m.surface_topic};
    state.current = m.episode;
    $("episode").value = String(m.episode);
    const episode = state.episodes.get(m.episode);
    $("slider").max = String(episode ? episode.points.size - 1 : 0);
    $("slider").value = String(m.step);
    $("slider-value").textContent = `${m.step}`;
    delete missing.image; delete missing.estimate;
  },
  missing(m) { missing[m.panel] = m; pending[m.panel] = null; },
  notice(m) { state.notice = m.text; },
  batch() { batchReceived = true; },  // the server waits for the page to draw it (see tick)
};

function onBinary(buffer) {
  const length = new DataView(buffer).getUint32(0, true);
  const header = JSON.parse(decoder.decode(new Uint8Array(buffer, 4, length)));
  header.values = new Float32Array(buffer, 4 + length);
  pending[header.kind] = header;
}

// All drawing happens in one tick, at most MAX_FPS times a second (10, or ?fps=N up to 60), in an
// animation frame: a person watches the loop, and each frame a browser draws costs CPU the loop may
// need (the page is sent at most what it draws).
const MAX_FPS = Math.min(60, Math.max(1, Number(new URLSearchParams(location.search).get("fps")) || 10));
// The next batch is asked for ACK_LEAD ms before the next tick may run, so that what is drawn then
// is the loop's state of a moment ago rather than of the previous tick.
const ACK_LEAD = 15;
let lastTick = -Infinity, tickQueued = false, batchReceived = false;
function schedule() {
  if (tickQueued) return;
  tickQueued = true;
  setTimeout(() => requestAnimationFrame(tick), Math.max(0, lastTick + 1000 / MAX_FPS - performance.now()));
}

function tick() {
  tickQueued = false;
  lastTick = performance.now();
  drawPending();
  if (batchReceived) {  // drawn: the server may send the next batch
    batchReceived = false;
    const ready = socket;
    setTimeout(() => { if (ready.readyState === WebSocket.OPEN) ready.send(JSON.stringify({ack: true})); },
      Math.max(0, 1000 / MAX_FPS - ACK_LEAD));
  }
  refresh();
}

function drawPending() {
  const now = () => performance.timeOrigin + performance.now();
  for (const [kind, frame] of Object.entries(pending)) {
    if (frame === null) {
      state[kind] = null;
      const canvas = $(kind);
      canvas.getContext("2d").clearRect(0, 0, canvas.width, canvas.height);
      $(`${kind}-caption`).textContent = missing[kind].text;
      continue;
    }
    if (kind === "image") {
      let sum = 0;
      for (const i of state.dark) sum += frame.values[i];
      frame.darkHoleMean = sum / state.dark.size;
      const episode = state.episodes.get(state.current);
      if (episode) for (const [step, p] of episode.points) if (p[1] === frame.stamp) frame.step = step;
      state.image = frame;
      drawImage();
      state.drawn.push({stamp: frame.stamp, darkHoleMean: frame.darkHoleMean});
      if (state.drawn.length > 5000) state.drawn.shift();
      if (state.mode === "live" && frame.received) {  // a live camera frame (not a latched science one)
        state.latencies.push([now() - frame.t * 1000, now() - frame.received * 1000]);
        if (state.latencies.length > 5000) state.latencies.shift();
      }
    } else if (kind === "dm") {
      state.dm = frame; drawDm();
    } else if (kind === "estimate") {
      state.estimate = frame; drawEstimate();
    }
  }
  pending = {};
}

// the contrast plot is rebuilt when its points change, at most every PLOT_INTERVAL ms (a long
// episode at the loop's rate would otherwise rebuild a growing plot a hundred times a second)
const PLOT_INTERVAL = 200;
let plotDirty = true, lastPlot = -Infinity, plotTimer = null;
function refresh() {
  const wait = lastPlot + PLOT_INTERVAL - performance.now();
  if (plotDirty && wait <= 0) {
    drawContrast(); plotDirty = false; lastPlot = performance.now();
  } else if (plotDirty && plotTimer === null) {
    plotTimer = setTimeout(() => { plotTimer = null; schedule(); }, wait);
  }
  showFacts(); showWarnings(); showNodes(); showLatency();
}

function connect() {
  socket = new WebSocket(`ws://${location.host}/ws`);
  socket.binaryType = "arraybuffer";
  socket.onopen = () => {
    state.connected = true;
    $("connection").textContent = "connected"; $("connection").className = "badge up";
  };
  socket.onmessage = (event) => {
    if (typeof event.data !== "string") { onBinary(event.data); schedule(); return; }
    const message = JSON.parse(event.data);
    const handler = textHandlers[message.kind];
    if (handler) handler(message);
    if (["layout", "history", "episode", "step", "replay", "selected"].includes(message.kind)) plotDirty = true;
    schedule();
  };
  socket.onclose = () => {
    state.connected = false;
    $("connection").textContent = "disconnected"; $("connection").className = "badge down";
    batchReceived = false;  // a new connection starts with the credit of a batch
    schedule();
    setTimeout(connect, 2000);
  };
}

function select(episode, step) {
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify({select: [episode, step]}));
}
$("slider").addEventListener("input", () => select(Number($("episode").value), Number($("slider").value)));
$("episode").addEventListener("change", () => select(Number($("episode").value), 0));
$("estimate-part").addEventListener("change", () => { if (state.estimate) drawEstimate(); });
connect();
