// sfcomp viewer: the page around sfcomp-core compiled to WebAssembly.
//
// The module (sfcomp_viewer.wasm, built by scripts/build-viewer.sh) owns the
// scene: the blob, the robots, the task, the rule. This file only sends it
// what the controls say and draws what the last step computed. One control
// step per animation frame: at 60 frames per second the robots fly in real
// time (the control period is 1/60 s).

const VIEW_HALF_M = 20; // metres from the centre to the canvas edge
const TRAIL = 90; // positions kept per robot (1.5 s)
const FRAME = { pose: 0, action: 1, candidates: 2, kappa: 3, chosen: 4, weights: 5, ret: 6, steps: 7 };
const POSE = 8;

class Engine {
  static async create(url) {
    const response = await fetch(url);
    if (!response.ok) {
      throw new Error(`${url}: ${response.status} ${response.statusText} (build it with: bash scripts/build-viewer.sh)`);
    }
    const { instance } = await WebAssembly.instantiate(await response.arrayBuffer(), {});
    return new Engine(instance.exports);
  }

  constructor(exports) {
    this.x = exports;
    this.info = null;
  }

  text() {
    const x = this.x;
    return new TextDecoder().decode(new Uint8Array(x.memory.buffer, x.sfc_text_ptr(), x.sfc_text_len()));
  }

  check(code) {
    if (code !== 0) throw new Error(this.text());
  }

  bytesIn(bytes) {
    const p = this.x.sfc_input(bytes.length);
    if (p === 0 && bytes.length > 0) throw new Error(this.text());
    new Uint8Array(this.x.memory.buffer, p, bytes.length).set(bytes);
  }

  load(bytes) {
    this.bytesIn(bytes);
    this.check(this.x.sfc_load(bytes.length));
    this.check(this.x.sfc_info());
    this.info = JSON.parse(this.text());
    return this.info;
  }

  setRule(name) {
    const b = new TextEncoder().encode(name);
    this.bytesIn(b);
    this.check(this.x.sfc_set_rule(b.length));
  }

  setWeights(w) {
    const p = this.x.sfc_floats(w.length);
    if (p === 0 && w.length > 0) throw new Error(this.text());
    new Float32Array(this.x.memory.buffer, p, w.length).set(w);
    this.check(this.x.sfc_set_weights(w.length));
  }

  setMixture() { this.check(this.x.sfc_set_mixture()); }
  setExplore(on) { this.check(this.x.sfc_set_explore(on ? 1 : 0)); }
  setRobots(n) { this.check(this.x.sfc_set_robots(n)); }
  reset(seed) { this.check(this.x.sfc_reset(seed >>> 0)); }
  setGoal(x, y) { this.check(this.x.sfc_set_goal(x, y)); }
  step(k = 1) { this.check(this.x.sfc_step(k)); }
  robots() { return this.x.sfc_robots(); }

  // A copy of one of the last step's arrays (a view would go stale when memory grows).
  frame(name) {
    const which = FRAME[name];
    const n = this.x.sfc_frame_len(which);
    return new Float32Array(this.x.memory.buffer, this.x.sfc_frame(which), n).slice();
  }
}

const $ = (id) => document.getElementById(id);
const world = $("world");
const ctx = world.getContext("2d");

const ui = {
  engine: null,
  running: true,
  selected: 0,
  task: "navigation", // a preset name, "mixture" or "custom"
  weights: new Float32Array(0),
  trails: [],
  lastSteps: [],
  frameTimes: [],
  stepMs: [],
  drawMs: [],
  error: "",
};

function showError(message, from = "") {
  ui.error = message;
  ui.errorFrom = message ? from : "";
  const e = $("error");
  e.textContent = message;
  e.style.display = message ? "block" : "none";
}

// Runs a control's action; a refusal shows the module's message. A control
// that succeeds clears a refusal of a step (a task, rule or reset may be what
// fixes it), but not a refused blob's message.
function attempt(f, from = "control") {
  try {
    f();
    if (from === "control" && ui.errorFrom === "step") showError("");
    return true;
  } catch (err) {
    showError(String(err.message || err), from);
    return false;
  }
}

// ---- model and controls -------------------------------------------------

function loadModel(bytes, name) {
  const engine = ui.engine;
  let info;
  try {
    info = engine.load(bytes);
  } catch (err) {
    // The module keeps flying the scene it had; the page says why this one was refused.
    showError(String(err.message || err));
    return false;
  }
  showError("");
  $("model-name").textContent = `${name}: ${info.env} ${info.features} ${info.kind}`;
  const rule = $("rule");
  rule.replaceChildren(...info.rules.map((r) => new Option(r, r)));
  rule.value = info.kind === "sac" ? "sac" : "dacgpi";
  buildSliders(info);
  applyRobots();
  choosePreset("navigation");
  attempt(() => engine.setExplore($("explore").checked));
  return true;
}

function buildSliders(info) {
  const box = $("sliders");
  box.replaceChildren();
  info.feature_labels.forEach((label, i) => {
    const row = document.createElement("div");
    row.className = "slider";
    const id = `w${i}`;
    row.innerHTML = `<label for="${id}"></label><input type="range" id="${id}" min="-20" max="20" step="0.1" value="0"><output></output>`;
    row.querySelector("label").textContent = label;
    const input = row.querySelector("input");
    input.addEventListener("input", () => {
      ui.task = "custom";
      applyWeights(readSliders());
      markPreset();
    });
    box.appendChild(row);
  });
}

function readSliders() {
  const inputs = $("sliders").querySelectorAll("input");
  return Float32Array.from(inputs, (el) => parseFloat(el.value));
}

function writeSliders(w) {
  $("sliders").querySelectorAll(".slider").forEach((row, i) => {
    row.querySelector("input").value = String(w[i]);
    row.querySelector("output").textContent = Number(w[i]).toFixed(1);
  });
}

function applyWeights(w) {
  if (attempt(() => ui.engine.setWeights(w))) {
    ui.weights = Float32Array.from(w);
    writeSliders(ui.weights);
  }
}

function choosePreset(name) {
  const info = ui.engine.info;
  if (!info) return;
  if (name === "mixture") {
    if (attempt(() => ui.engine.setMixture())) {
      ui.task = "mixture";
      ui.weights = Float32Array.from(info.presets.navigation);
      writeSliders(ui.weights);
    }
  } else {
    ui.task = name;
    applyWeights(info.presets[name]);
  }
  markPreset();
}

function markPreset() {
  document.querySelectorAll("#presets button").forEach((b) => b.classList.toggle("on", b.dataset.preset === ui.task));
}

function applyRobots() {
  const n = Math.max(1, Math.min(256, parseInt($("robots").value, 10) || 1));
  $("robots").value = String(n);
  if (attempt(() => ui.engine.setRobots(n))) resetRobots();
}

function resetRobots() {
  const seed = Math.max(0, parseInt($("seed").value, 10) || 0);
  if (!attempt(() => ui.engine.reset(seed))) return;
  ui.trails = [];
  ui.lastSteps = [];
  ui.selected = Math.min(ui.selected, ui.engine.robots() - 1);
  draw();
}

function stepOnce() {
  const t0 = performance.now();
  const ok = attempt(() => ui.engine.step(1), "step");
  ui.stepMs.push(performance.now() - t0);
  if (ui.stepMs.length > 120) ui.stepMs.shift();
  if (!ok) setRunning(false);
  return ok;
}

function setRunning(on) {
  ui.running = on;
  $("pause").textContent = on ? "pause" : "run";
}

// ---- drawing -----------------------------------------------------------

const px = (m) => (m / VIEW_HALF_M) * (world.width / 2);
const toCanvas = (x, y) => [world.width / 2 + px(x), world.height / 2 - px(y)];
const fromCanvas = (cx, cy) => [((cx - world.width / 2) / (world.width / 2)) * VIEW_HALF_M, (-(cy - world.height / 2) / (world.height / 2)) * VIEW_HALF_M];
const hue = (i, n) => `hsl(${(i * 360) / Math.max(n, 1)}, 65%, 45%)`;

function draw() {
  const engine = ui.engine;
  ctx.clearRect(0, 0, world.width, world.height);
  drawGrid();
  if (!engine || !engine.info) return;
  const info = engine.info;
  const pose = engine.frame("pose");
  const steps = engine.frame("steps");
  const n = pose.length / POSE;
  // Trails: cleared where a robot's episode started over.
  for (let i = 0; i < n; i++) {
    if (!ui.trails[i] || steps[i] < (ui.lastSteps[i] ?? 0)) ui.trails[i] = [];
    const t = ui.trails[i];
    t.push([pose[i * POSE], pose[i * POSE + 1]]);
    if (t.length > TRAIL) t.shift();
    ui.lastSteps[i] = steps[i];
  }
  ui.trails.length = n;
  ui.drawn = (ui.drawn || 0) + 1;
  // Goals (the mixture's switch circle around the followed robot's).
  const goals = new Set();
  for (let i = 0; i < n; i++) {
    const g = [pose[i * POSE + 4], pose[i * POSE + 5]];
    const key = g.join(",");
    if (goals.has(key) && i !== ui.selected) continue;
    goals.add(key);
    const [gx, gy] = toCanvas(g[0], g[1]);
    ctx.strokeStyle = "#2a9d4b";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(gx, gy, 6, 0, 2 * Math.PI);
    ctx.stroke();
    if (ui.task === "mixture" && i === ui.selected) {
      ctx.setLineDash([4, 4]);
      ctx.beginPath();
      ctx.arc(gx, gy, px(info.presets.switch_distance), 0, 2 * Math.PI);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    if (info.env === "pointer2d") arrowHead(gx, gy, pose[i * POSE + 7], 12, "#2a9d4b");
  }
  for (let i = 0; i < n; i++) {
    const colour = hue(i, n);
    const t = ui.trails[i];
    ctx.strokeStyle = colour;
    ctx.globalAlpha = 0.35;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    t.forEach(([x, y], k) => (k ? ctx.lineTo(...toCanvas(x, y)) : ctx.moveTo(...toCanvas(x, y))));
    ctx.stroke();
    ctx.globalAlpha = 1;
    const [rx, ry] = toCanvas(pose[i * POSE], pose[i * POSE + 1]);
    // Pointmass3D from above: the higher, the larger.
    const r = info.env === "pointmass3d" ? Math.max(2, 5 + pose[i * POSE + 2] * 0.3) : 5;
    ctx.fillStyle = colour;
    ctx.beginPath();
    ctx.arc(rx, ry, r, 0, 2 * Math.PI);
    ctx.fill();
    if (info.env === "pointer2d") arrowHead(rx, ry, pose[i * POSE + 3], 14, colour);
    if (i === ui.selected) {
      ctx.strokeStyle = "#111";
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.arc(rx, ry, r + 5, 0, 2 * Math.PI);
      ctx.stroke();
    }
  }
  // The panels are text and tables: redrawn at 15 Hz (every 4th frame), which
  // is as fast as they can be read, and leaves the frame's time to the robots.
  if (!ui.running || ui.drawn % 4 === 0) drawPanels();
}

function drawGrid() {
  ctx.strokeStyle = "#e6e6e0";
  ctx.lineWidth = 1;
  for (let m = -VIEW_HALF_M; m <= VIEW_HALF_M; m += 5) {
    const [x] = toCanvas(m, 0);
    const [, y] = toCanvas(0, m);
    ctx.beginPath();
    ctx.moveTo(x, 0);
    ctx.lineTo(x, world.height);
    ctx.moveTo(0, y);
    ctx.lineTo(world.width, y);
    ctx.stroke();
  }
  ctx.fillStyle = "#999";
  ctx.font = "11px system-ui";
  ctx.fillText(`grid 5 m`, 6, world.height - 6);
}

function arrowHead(x, y, yaw, len, colour) {
  ctx.strokeStyle = colour;
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(x, y);
  ctx.lineTo(x + Math.cos(yaw) * len, y - Math.sin(yaw) * len);
  ctx.stroke();
}

function drawPanels() {
  const engine = ui.engine;
  const info = engine.info;
  const i = ui.selected;
  const A = info.action_dim;
  const H = info.heads;
  const action = engine.frame("action").slice(i * A, (i + 1) * A);
  const cand = engine.frame("candidates").slice(i * H * A, (i + 1) * H * A);
  const kappa = engine.frame("kappa").slice(i * H * A, (i + 1) * H * A);
  const chosen = engine.frame("chosen").slice(i * A, (i + 1) * A);
  const ret = engine.frame("ret");
  const mean = ret.reduce((s, v) => s + v, 0) / Math.max(ret.length, 1);
  const rule = $("rule").value;
  const ms = ui.stepMs.length ? ui.stepMs[ui.stepMs.length - 1] : 0;
  $("sel").textContent = String(i);
  $("ret").textContent = `return so far ${ret[i]?.toFixed(1) ?? "-"} (mean over robots ${mean.toFixed(1)})`;
  $("status").textContent = `${engine.robots()} robots, ${rule}, ${$("explore").checked ? "explore" : "exploit"}, task ${ui.task} | step ${ms.toFixed(2)} ms/frame | ${fps().toFixed(0)} frames/s${ui.running ? "" : " | paused"}`;

  // Arrows: each primitive's candidate action (thin, coloured) and the action flown (thick).
  const c = $("arrows");
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const cx = c.width / 2;
  const cy = c.height / 2;
  const s = Math.min(cx, cy) - 16;
  g.strokeStyle = "#ddd";
  g.strokeRect(cx - s, cy - s, 2 * s, 2 * s);
  g.font = "11px system-ui";
  const vec = (a) => [a[0], A > 1 ? a[1] : 0];
  const labels = info.env === "pointer2d" ? ["thrust", "torque"] : ["a x", "a y", "a z"];
  g.fillStyle = "#777";
  g.fillText(`${labels[0]} ->, ${labels[1]} ^ (unit box: |a| <= 1)`, 4, 12);
  if (info.kind === "composition") {
    for (let j = 0; j < H; j++) {
      const [ax, ay] = vec(cand.slice(j * A, (j + 1) * A));
      line(g, cx, cy, cx + ax * s, cy - ay * s, hue(j, H), 1.5);
      g.fillStyle = hue(j, H);
      g.fillText(info.feature_labels[j], cx + ax * s + 3, cy - ay * s - 3);
    }
  }
  const [ax, ay] = vec(action);
  line(g, cx, cy, cx + ax * s, cy - ay * s, "#111", 3.5);

  // kappa per primitive and action component (DAC, DAC-GPI); the chosen head outlined.
  const box = $("kappa");
  if (info.kind !== "composition") {
    box.textContent = "SAC: one policy, no primitives";
    return;
  }
  const usesKappa = rule === "dac" || rule === "dacgpi";
  const showsChosen = rule === "sfgpi" || rule === "dacgpi";
  let html = `<table><tr><th>primitive</th>${Array.from({ length: A }, (_, k) => `<th>${usesKappa ? "kappa" : "a"} ${labels[k] ?? k}</th>`).join("")}</tr>`;
  for (let j = 0; j < H; j++) {
    html += `<tr><th style="color:${hue(j, H)}">${info.feature_labels[j]}</th>`;
    for (let k = 0; k < A; k++) {
      const v = usesKappa ? kappa[j * A + k] : cand[j * A + k];
      const shade = usesKappa ? Math.round(255 - 180 * Math.max(0, Math.min(1, v))) : 255;
      const isChosen = showsChosen && chosen[k] === j;
      html += `<td class="${isChosen ? "chosen" : ""}" style="background:rgb(${shade},${shade},255)">${v.toFixed(3)}</td>`;
    }
    html += "</tr>";
  }
  html += "</table>";
  if (showsChosen) html += `<div>chosen head per component: ${Array.from(chosen, (j) => info.feature_labels[j]).join(", ")}</div>`;
  box.innerHTML = html;
}

function line(g, x0, y0, x1, y1, colour, width) {
  g.strokeStyle = colour;
  g.lineWidth = width;
  g.beginPath();
  g.moveTo(x0, y0);
  g.lineTo(x1, y1);
  g.stroke();
}

function fps() {
  const t = ui.frameTimes;
  if (t.length < 2) return 0;
  return ((t.length - 1) * 1000) / (t[t.length - 1] - t[0]);
}

// ---- the loop and the events ---------------------------------------------

function tick(now) {
  ui.frameTimes.push(now);
  if (ui.frameTimes.length > 121) ui.frameTimes.shift();
  if (ui.running && ui.engine?.info) stepOnce();
  if (ui.engine?.info) {
    const t0 = performance.now();
    draw();
    ui.drawMs.push(performance.now() - t0);
    if (ui.drawMs.length > 120) ui.drawMs.shift();
  }
  requestAnimationFrame(tick);
}

function wire() {
  $("file").addEventListener("change", async (ev) => {
    const f = ev.target.files[0];
    if (f) loadModel(new Uint8Array(await f.arrayBuffer()), f.name);
  });
  $("robots").addEventListener("change", applyRobots);
  $("seed").addEventListener("change", resetRobots);
  $("rule").addEventListener("change", () => attempt(() => ui.engine.setRule($("rule").value)));
  $("explore").addEventListener("change", () => attempt(() => ui.engine.setExplore($("explore").checked)));
  $("pause").addEventListener("click", () => setRunning(!ui.running));
  $("step").addEventListener("click", () => {
    setRunning(false);
    if (ui.engine?.info) stepOnce() && draw();
  });
  $("reset").addEventListener("click", resetRobots);
  document.querySelectorAll("#presets button").forEach((b) => b.addEventListener("click", () => choosePreset(b.dataset.preset)));
  world.addEventListener("click", (ev) => {
    if (!ui.engine?.info) return;
    const r = world.getBoundingClientRect();
    const cx = ((ev.clientX - r.left) / r.width) * world.width;
    const cy = ((ev.clientY - r.top) / r.height) * world.height;
    // A robot under the pointer is selected; anywhere else becomes the goal.
    const pose = ui.engine.frame("pose");
    for (let i = 0; i < pose.length / POSE; i++) {
      const [rx, ry] = toCanvas(pose[i * POSE], pose[i * POSE + 1]);
      if (Math.hypot(rx - cx, ry - cy) < 9) {
        ui.selected = i;
        draw();
        return;
      }
    }
    const [x, y] = fromCanvas(cx, cy);
    if (attempt(() => ui.engine.setGoal(x, y))) showError("");
    draw();
  });
}

async function main() {
  wire();
  ui.engine = await Engine.create("sfcomp_viewer.wasm");
  const response = await fetch("model.sfc");
  if (response.ok) {
    loadModel(new Uint8Array(await response.arrayBuffer()), response.headers.get("x-sfcomp-model") || "model.sfc");
  } else {
    $("status").textContent = "no model given: choose a blob (.sfc) above";
  }
  requestAnimationFrame(tick);
}

// For tests and the console: the engine, the page's state, and the frame timing.
window.sfcomp = {
  ui,
  loadModel,
  choosePreset,
  setRunning,
  stats: () => ({ fps: fps(), stepMs: [...ui.stepMs], drawMs: [...ui.drawMs], frames: ui.frameTimes.length }),
  ready: main().catch((err) => showError(String(err.message || err))),
};
