// etv-hil panel: the page's side of the websocket (tools/panel/server.py says the protocol).
"use strict";

const WINDOW_S = 10;          // the plots' span of simulated time
const TARGET_SEND_MS = 50;    // the slider sends at most this often while it moves
const PEDAL_STEP_RAD = 0.02;  // one arrow key press in pedal mode
const PLOTS = [
  { id: "plot-angle", title: "angle vs target [rad]", series: [["target_rad", "target", "#d9480f"], ["angle_rad", "angle", "#1c7ed6"]] },
  { id: "plot-duty", title: "duty [%]", series: [["duty_pct", "duty", "#5f3dc4"]] },
  { id: "plot-current", title: "motor current [A]", series: [["current_a", "current", "#0b7285"]] },
  { id: "plot-fault", title: "actuator fault [V]", series: [["applied_fault_v", "applied", "#e03131"], ["est_fault_v", "estimate", "#2b8a3e"]] },
  { id: "plot-memberships", title: "T-S memberships of the ECU's estimated state", series: [["mu1", "mu1", "#1c7ed6"], ["mu2", "mu2", "#f08c00"], ["mu3", "mu3", "#2b8a3e"], ["mu4", "mu4", "#ae3ec9"]] },
];

const $ = (id) => document.getElementById(id);
const stats = { updates: 0, samples: 0, draws: 0, fps: 0, errors: [], oks: [], status: null, config: null };
window.panel = stats;  // what the browser test reads

let socket = null;
let config = null;
let fields = {};
let columns = [];
let plots = [];
let dirty = false;
let nextId = 1;
let lastTargetSent = 0;
let pendingTarget = null;
let latest = null;

function send(request) {
  if (!socket || socket.readyState !== WebSocket.OPEN) return;
  request.id = nextId++;
  socket.send(JSON.stringify(request));
}

function say(text, ok) {
  const line = document.createElement("div");
  line.textContent = text;
  if (ok) line.className = "ok";
  const box = $("messages");
  box.prepend(line);
  while (box.childNodes.length > 4) box.removeChild(box.lastChild);
}

function plotWidth() {
  return Math.max(300, document.querySelector(".plots").clientWidth - 10);
}

function makePlots() {
  columns = config.fields.map(() => []);
  plots = PLOTS.map((plot) => {
    const opts = {
      title: plot.title,
      width: plotWidth(),
      height: 150,
      scales: { x: { time: false } },
      legend: { live: false },
      cursor: { show: false },
      series: [{ label: "t [s]" }, ...plot.series.map(([, label, stroke]) => ({ label, stroke, width: 1.5, spanGaps: true }))],
      axes: [{ label: "t [s]", size: 28 }, { size: 48 }],
    };
    const indices = plot.series.map(([field]) => fields[field]);
    const chart = new uPlot(opts, [[], ...indices.map(() => [])], $(plot.id));
    return { chart, indices };
  });
  window.addEventListener("resize", () => plots.forEach((p) => p.chart.setSize({ width: plotWidth(), height: 150 })));
}

function buildControls() {
  const [low, high] = config.target_range_rad;
  const slider = $("target");
  slider.min = low;
  slider.max = high;
  $("what").textContent = config.attached_to
    ? `attached to ${config.attached_to}`
    : `${config.scenario} · ${config.controller} (${config.arith})`;
  const body = document.querySelector("#faults tbody");
  body.innerHTML = "";
  for (const [kind, range] of Object.entries(config.fault_kinds)) {
    const row = document.createElement("tr");
    row.id = `fault-${kind}`;
    const switched = range.min === 0 && range.max === 0;
    const initial = kind === "ActuatorVoltage" ? 1.2 : kind === "ActuatorEffectiveness" ? 0.3 : kind.endsWith("Offset") ? 0.2 : 0;
    row.innerHTML =
      `<td title="${range.unit}">${kind}</td>` +
      `<td><input id="fault-${kind}-value" type="number" step="0.01" min="${range.min}" max="${range.max}" value="${initial}"></td>` +
      `<td><input id="fault-${kind}-duration" type="number" step="0.1" min="0" placeholder="hold"></td>` +
      `<td><button id="fault-${kind}-apply">Apply</button></td>` +
      `<td><button id="fault-${kind}-remove">Remove</button></td>`;
    body.appendChild(row);
    $(`fault-${kind}-apply`).onclick = () => {
      const value = Number($(`fault-${kind}-value`).value);
      const duration = $(`fault-${kind}-duration`).value;
      const request = { type: "inject_fault", kind, value };
      if (duration !== "") request.duration_s = Number(duration);
      send(request);
    };
    $(`fault-${kind}-remove`).onclick = () => send({ type: "remove_fault", kind });
  }
  const lamps = $("dtcs");
  lamps.innerHTML = "";
  for (const name of config.dtcs) {
    const lamp = document.createElement("span");
    lamp.id = `dtc-${name}`;
    lamp.textContent = name;
    lamps.appendChild(lamp);
  }
}

function sendTarget(value) {
  const now = performance.now();
  pendingTarget = value;
  if (now - lastTargetSent >= TARGET_SEND_MS) {
    lastTargetSent = now;
    send({ type: "set_target", angle_rad: pendingTarget });
    pendingTarget = null;
  }
}

function wireControls() {
  const slider = $("target");
  slider.addEventListener("input", () => {
    $("target-value").textContent = Number(slider.value).toFixed(3);
    sendTarget(Number(slider.value));
  });
  slider.addEventListener("change", () => {
    lastTargetSent = 0;
    sendTarget(Number(slider.value));
  });
  document.addEventListener("keydown", (event) => {
    if (!$("pedal").checked) return;
    const delta = { ArrowUp: 1, ArrowRight: 1, ArrowDown: -1, ArrowLeft: -1 }[event.key];
    if (delta === undefined) return;
    event.preventDefault();
    const value = Math.min(Math.max(Number(slider.value) + delta * PEDAL_STEP_RAD, Number(slider.min)), Number(slider.max));
    slider.value = value;
    $("target-value").textContent = value.toFixed(3);
    lastTargetSent = 0;
    sendTarget(value);
  });
  $("pause").onclick = () => send({ type: stats.status && stats.status.paused ? "resume" : "pause" });
  $("step").onclick = () => send({ type: "step" });
  $("speed").onchange = () => send({ type: "speed", speed: Number($("speed").value) });
  $("record").onclick = () => send({ type: "record" });
  $("stop").onclick = () => send({ type: "stop" });
  $("clear-dtc").onclick = () => send({ type: "clear_dtc" });
  $("clear-faults").onclick = () => send({ type: "clear_faults" });
}

function addSamples(update) {
  if (update.reset) columns = config.fields.map(() => []);
  for (const sample of update.samples) {
    for (let i = 0; i < sample.length; i++) columns[i].push(sample[i]);
  }
  const time = columns[fields.time_s];
  if (time.length) {
    let drop = 0;
    const start = time[time.length - 1] - WINDOW_S;
    while (drop < time.length && time[drop] < start) drop++;
    if (drop) columns.forEach((column) => column.splice(0, drop));
  }
  stats.samples += update.samples.length;
  if (update.samples.length) {
    latest = update.samples[update.samples.length - 1];
    stats.latest = Object.fromEntries(config.fields.map((name, index) => [name, latest[index]]));
  }
  dirty = dirty || update.samples.length > 0 || update.reset;
}

let targetShown = false;
function showStatus(status, reset) {
  stats.status = status;
  if (reset || !targetShown) {
    // The loop's target, on connecting and when it starts over (a page may join a running panel).
    $("target").value = status.target_rad;
    $("target-value").textContent = status.target_rad.toFixed(3);
    targetShown = true;
  }
  $("time").textContent = status.time_s.toFixed(2);
  $("lag").textContent = (status.lag_s * 1e3).toFixed(1);
  $("pause").textContent = status.paused ? "Resume" : "Pause";
  $("step").disabled = !status.paused;
  $("record").disabled = status.recording !== null;
  $("stop").disabled = status.recording === null;
  $("recording").textContent = status.recording ? `recording to ${status.recording}` : "";
  const mode = $("mode");
  mode.textContent = status.mode || "-";
  mode.className = `lamp ${status.mode || ""}`;
  $("limp-cause").textContent = status.limp_home_cause || "-";
  for (const [name, on] of Object.entries(status.dtcs)) {
    const lamp = $(`dtc-${name}`);
    if (lamp) lamp.className = on ? "on" : "";
  }
  for (const kind of Object.keys(config.fault_kinds)) {
    $(`fault-${kind}`).className = kind in status.faults ? "active" : "";
  }
  const body = document.querySelector("#frames tbody");
  const rows = Object.entries(status.frames).map(([name, frame]) => {
    const rejected = Object.values(frame.rejected).reduce((a, b) => a + b, 0);
    const rate = frame.rate_hz === null ? "-" : frame.rate_hz.toFixed(0);
    const why = Object.entries(frame.rejected).map(([reason, count]) => `${reason} ${count}`).join(", ");
    return `<tr id="frames-${name}"><td>${name}</td><td>${rate}</td><td>${frame.accepted}</td><td title="${why}">${rejected}</td></tr>`;
  });
  body.innerHTML = rows.join("");
  const nodes = Object.entries(status.node_rejections).map(([node, byMessage]) => {
    const count = Object.values(byMessage).reduce((sum, reasons) => sum + Object.values(reasons).reduce((a, b) => a + b, 0), 0);
    const why = Object.entries(byMessage).map(([name, reasons]) => `${name}: ${JSON.stringify(reasons)}`).join("; ");
    return `<span id="rejected-${node}" title="${why}">${node} rejected <b>${count}</b></span>`;
  });
  $("node-rejections").innerHTML = nodes.length ? nodes.join(" · ") : (status.attached_to ? "the ECU's and the plant's own counts stay in them" : "");
  if (status.error) say(status.error);
}

function drawPlate() {
  if (!latest) return;
  const angle = latest[fields.angle_rad];
  const target = latest[fields.target_rad];
  // 0 rad is the closed plate, across the bore; 90 deg is wide open, along the flow.
  if (angle !== null) {
    $("plate").setAttribute("transform", `rotate(${90 - (angle * 180) / Math.PI})`);
    $("plate").dataset.angleRad = angle.toFixed(4);
    $("angle-value").textContent = angle.toFixed(3);
  }
  if (target !== null) $("plate-target").setAttribute("transform", `rotate(${90 - (target * 180) / Math.PI})`);
}

let frameCount = 0;
let frameClock = performance.now();
function frame(now) {
  if (pendingTarget !== null && now - lastTargetSent >= TARGET_SEND_MS) sendTarget(pendingTarget);
  if (dirty && config) {
    const time = columns[fields.time_s];
    for (const plot of plots) plot.chart.setData([time, ...plot.indices.map((i) => columns[i])]);
    drawPlate();
    dirty = false;
    stats.draws++;
    frameCount++;
  }
  if (now - frameClock >= 1000) {
    stats.fps = (frameCount * 1000) / (now - frameClock);
    $("fps").textContent = stats.fps.toFixed(0);
    frameCount = 0;
    frameClock = now;
  }
  requestAnimationFrame(frame);
}

function connect() {
  socket = new WebSocket(`ws://${location.host}/ws`);
  socket.onopen = () => { $("connection").textContent = "connected"; };
  socket.onclose = () => {
    $("connection").textContent = "disconnected";
    stats.closed = true;
  };
  socket.onmessage = (event) => {
    const message = JSON.parse(event.data);
    if (message.type === "config") {
      config = message;
      stats.config = message;
      fields = Object.fromEntries(config.fields.map((name, index) => [name, index]));
      buildControls();
      makePlots();
    } else if (message.type === "update") {
      stats.updates++;
      addSamples(message);
      showStatus(message.status, message.reset);
    } else if (message.type === "error") {
      stats.errors.push(message.message);
      say(message.message);
    } else if (message.type === "ok") {
      stats.oks.push(message);
      if (message.request === "stop" && message.result) say(`recorded ${message.result.folder}`, true);
      if (message.request === "record") say(`recording to ${message.result}`, true);
    }
  };
}

wireControls();
connect();
requestAnimationFrame(frame);
