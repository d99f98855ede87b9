// nfarm studio: draws what the server sends and sends keys. Every rule (steps, limits,
// contact, goal, outcomes) is applied by the server with nfarm's own task code.
"use strict";

const $ = (id) => document.getElementById(id);
const VIEW = { xmin: -2.6, xmax: 2.6, ymin: -1.56, ymax: 2.6 }; // [m] the drawn region
const KEYS = { q: [0, 1], a: [0, -1], w: [1, 1], s: [1, -1], e: [2, 1], d: [2, -1] };
let session = null; // issued by the server for this page load: tabs never share one
let task = null;
let current = null; // the last state the server sent
let paper = { seed: 0, index: -1 };
let queue = Promise.resolve(); // moves are sent one after another, in key order
let animation = null;
let lastRun = null; // the controller's run on the current scenario, kept drawn beside the person's

async function api(method, path, body) {
  const headers = { "Content-Type": "application/json" };
  if (session) headers["X-Nfarm-Session"] = session;
  const response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const data = await response.json().catch(() => ({ error: `HTTP ${response.status}` }));
  if (!response.ok) throw new Error(data.error || `HTTP ${response.status}`);
  return data;
}

function say(text, error = false) {
  $("message").textContent = text;
  $("message").className = error ? "error" : "";
}

async function act(work) {
  try {
    await work();
  } catch (err) {
    say(err.message, true);
  }
}

// -- drawing ---------------------------------------------------------------

function toCanvas(canvas) {
  const scale = Math.min(canvas.width / (VIEW.xmax - VIEW.xmin), canvas.height / (VIEW.ymax - VIEW.ymin));
  return { scale, x: (x) => (x - VIEW.xmin) * scale, y: (y) => canvas.height - (y - VIEW.ymin) * scale };
}

// Every obstacle and the goal where they stand at this step: a variant's state lists them.
function worldOf(state) {
  return state.world || { obstacles: [state.scenario.obstacle], goal: state.scenario.goal };
}

function drawWorld(canvas, scenario, world) {
  const g = canvas.getContext("2d");
  const t = toCanvas(canvas);
  g.clearRect(0, 0, canvas.width, canvas.height);
  g.strokeStyle = "#e4e4e4";
  g.lineWidth = 1;
  for (let x = Math.ceil(VIEW.xmin); x <= VIEW.xmax; x++) line(g, t, [x, VIEW.ymin], [x, VIEW.ymax]);
  for (let y = Math.ceil(VIEW.ymin); y <= VIEW.ymax; y++) line(g, t, [VIEW.xmin, y], [VIEW.xmax, y]);
  g.setLineDash([4, 4]);
  g.strokeStyle = "#bbb";
  g.beginPath();
  g.arc(t.x(0), t.y(0), task.reach * t.scale, 0, 2 * Math.PI);
  g.stroke();
  g.setLineDash([]);
  if (scenario.obstacle_velocity) drawMotion(g, t, scenario, world);
  g.fillStyle = "rgba(192, 57, 43, 0.75)";
  for (const [ox, oy] of world.obstacles) {
    g.beginPath();
    g.arc(t.x(ox), t.y(oy), task.obstacle_radius * t.scale, 0, 2 * Math.PI);
    g.fill();
  }
  canvas.dataset.obstacles = world.obstacles.length;
  const [gx, gy] = world.goal;
  g.strokeStyle = "#2e8b57";
  g.lineWidth = 2;
  g.beginPath();
  g.arc(t.x(gx), t.y(gy), Math.max(task.goal_tolerance * t.scale, 3), 0, 2 * Math.PI);
  g.stroke();
  line(g, t, [gx - 0.1, gy], [gx + 0.1, gy]);
  line(g, t, [gx, gy - 0.1], [gx, gy + 0.1]);
  g.strokeStyle = "#333";
  g.lineWidth = 2;
  line(g, t, [VIEW.xmin + 0.15, VIEW.ymin + 0.15], [VIEW.xmin + 1.15, VIEW.ymin + 0.15]);
  g.fillStyle = "#333";
  g.font = "12px system-ui";
  g.fillText("1 m", t.x(VIEW.xmin + 0.5), t.y(VIEW.ymin + 0.22));
}

// A moving world: the obstacle's and the goal's way from step 0 to now (faint), and on to the last step (dashed).
function drawMotion(g, t, scenario, world) {
  const paths = [
    [scenario.obstacle, world.obstacles[0], scenario.obstacle_velocity, "rgba(192, 57, 43, 0.35)"],
    [scenario.goal, world.goal, scenario.goal_velocity, "rgba(46, 139, 87, 0.45)"],
  ];
  g.lineWidth = 2;
  for (const [start, now, [vx, vy], colour] of paths) {
    g.strokeStyle = colour;
    line(g, t, start, now);
    g.setLineDash([3, 4]);
    line(g, t, now, [start[0] + task.max_steps * vx, start[1] + task.max_steps * vy]);
    g.setLineDash([]);
  }
}

function line(g, t, a, b) {
  g.beginPath();
  g.moveTo(t.x(a[0]), t.y(a[1]));
  g.lineTo(t.x(b[0]), t.y(b[1]));
  g.stroke();
}

function drawTrail(canvas, trail, colour) {
  if (trail.length < 2) return;
  const g = canvas.getContext("2d");
  const t = toCanvas(canvas);
  g.strokeStyle = colour;
  g.lineWidth = 1.5;
  g.beginPath();
  g.moveTo(t.x(trail[0][0]), t.y(trail[0][1]));
  for (const p of trail.slice(1)) g.lineTo(t.x(p[0]), t.y(p[1]));
  g.stroke();
}

function drawArm(canvas, points, colour) {
  const g = canvas.getContext("2d");
  const t = toCanvas(canvas);
  g.strokeStyle = colour;
  g.lineWidth = 5;
  g.lineCap = "round";
  g.beginPath();
  g.moveTo(t.x(points[0][0]), t.y(points[0][1]));
  for (const p of points.slice(1)) g.lineTo(t.x(p[0]), t.y(p[1]));
  g.stroke();
  g.fillStyle = "#111";
  for (const p of points) {
    g.beginPath();
    g.arc(t.x(p[0]), t.y(p[1]), 4, 0, 2 * Math.PI);
    g.fill();
  }
}

function showOutcome(element, outcome) {
  element.textContent = outcome ? outcome.replace("_", " ") : "running";
  element.className = `outcome ${outcome || "running"}`;
  element.dataset.outcome = outcome || "";
}

function render(state) {
  current = state;
  const canvas = $("person");
  drawWorld(canvas, state.scenario, worldOf(state));
  drawTrail(canvas, state.trail, "#2d6cdf");
  drawArm(canvas, state.arm, "#34495e");
  if (!animation) drawPolicyIdle();
  $("source").textContent = state.scenario.source;
  state.theta.forEach((v, i) => {
    $(`theta${i + 1}`).textContent = v.toFixed(4);
    $(`deg${i + 1}`).textContent = ((v * 180) / Math.PI).toFixed(1);
  });
  $("steps").textContent = `${state.steps} / ${task.max_steps}`;
  $("goal-distance").textContent = `${state.goal_distance.toFixed(3)} m`;
  $("obstacle-gap").textContent = `${state.obstacle_gap.toFixed(3)} m`;
  $("steps").dataset.steps = state.steps;
  showOutcome($("outcome"), state.outcome);
  const r = state.recorded;
  const o = r.outcomes;
  $("recorded").textContent =
    `${r.runs} runs (${o.success} success, ${o.collision} collision, ${o.joint_limit} joint limit, ` +
    `${o.timeout} timeout), ${r.samples} samples from successful runs`;
}

function drawPolicy(run, frame) {
  const canvas = $("policy");
  const moving = run && run.world; // a moving world's run: where obstacle and goal stand at this frame
  const world = moving ? { obstacles: moving.obstacles[frame], goal: moving.goals[frame] } : worldOf(current);
  drawWorld(canvas, current.scenario, world);
  drawTrail(canvas, current.trail, "rgba(45, 108, 223, 0.35)");
  showRules(run, frame);
  if (!run) return;
  drawTrail(canvas, run.arms.slice(0, frame + 1).map((arm) => arm[3]), "#d35400");
  drawArm(canvas, run.arms[frame], "#7f3c0a");
}

// A rule base's run: the strongest rules of the decision taken at this frame (the last one once it ended).
function showRules(run, frame) {
  const view = $("rules-view");
  view.hidden = !(run && run.fired);
  if (view.hidden) return;
  const step = Math.min(frame, run.fired.length - 1);
  $("rules-step").textContent = step < 0 ? "" : `(decision at step ${step}${frame > step ? ", the last" : ""})`;
  const fired = step < 0 ? [] : run.fired[step];
  $("fired-rules").replaceChildren(
    ...fired.map(({ rule, strength }) => {
      const item = document.createElement("li");
      const bar = document.createElement("span");
      bar.className = "bar";
      const fill = document.createElement("span");
      fill.style.width = `${(100 * strength).toFixed(1)}%`;
      bar.append(fill);
      const value = document.createElement("span");
      value.className = "strength";
      value.textContent = strength.toFixed(3);
      const text = document.createElement("span");
      text.className = "text";
      text.textContent = `rule ${rule}: ${run.rule_texts[rule]}`;
      item.append(bar, value, text);
      return item;
    }),
  );
}

function drawPolicyIdle() {
  drawPolicy(lastRun, lastRun ? lastRun.arms.length - 1 : 0);
}

// -- driving -----------------------------------------------------------------

function move(joint, sign) {
  const size = Number($("step-size").value);
  const dtheta = [0, 0, 0];
  dtheta[joint] = sign * size;
  queue = queue.then(() => act(async () => render(await api("POST", "/api/step", { dtheta }))));
}

function onKey(event) {
  if (event.target.closest("input, textarea, select") || event.ctrlKey || event.metaKey || event.altKey) return;
  const key = event.key.toLowerCase();
  if (KEYS[key]) {
    move(...KEYS[key]);
  } else if (key === "r") {
    queue = queue.then(() => act(async () => render(await api("POST", "/api/reset", {}))));
  } else if (key === "n") {
    nextPaper();
  } else {
    return;
  }
  event.preventDefault();
}

// -- scenarios ---------------------------------------------------------------

function setScenario(path, body) {
  stopAnimation();
  lastRun = null;
  $("policy-outcome").textContent = "";
  $("policy-outcome").className = "outcome";
  queue = queue.then(() =>
    act(async () => {
      const state = await api("POST", path, body);
      if (state.paper) paper = { seed: state.paper.seed, index: state.paper.index };
      render(state);
      say(`scenario: ${state.scenario.source}`);
    }),
  );
  return queue;
}

function nextPaper() {
  const seed = Number($("paper-seed").value);
  const index = seed === paper.seed ? paper.index + 1 : 0;
  setScenario("/api/scenario/paper", { seed, index });
}

async function loadFile() {
  const file = $("scenario-file").files[0];
  if (!file) return;
  const text = await file.text();
  setScenario("/api/scenario/json", { text, index: Number($("scenario-index").value), label: file.name.slice(0, 100) });
}

// -- a controller's run beside the person's ----------------------------------

function stopAnimation() {
  if (animation) clearInterval(animation);
  animation = null;
}

async function runPolicy() {
  const policy = $("policy-choice").value;
  stopAnimation();
  lastRun = null;
  $("policy-name").textContent = policy;
  $("policy-outcome").textContent = "planning…";
  $("policy-outcome").className = "outcome running";
  $("policy-outcome").dataset.outcome = "";
  await act(async () => {
    const run = await api("POST", "/api/run", { policy });
    let frame = 0;
    animation = setInterval(() => {
      drawPolicy(run, frame);
      $("policy-outcome").textContent = `step ${frame} / ${run.steps}`;
      if (frame === run.arms.length - 1) {
        stopAnimation();
        lastRun = run;
        showOutcome($("policy-outcome"), run.outcome);
        $("policy-outcome").textContent += ` in ${run.steps} steps`;
        const you = current.outcome ? `you: ${current.outcome} in ${current.steps} steps; ` : "";
        say(`${you}${run.policy}: ${run.outcome} in ${run.steps} steps`);
      }
      frame += 1;
    }, 20);
  });
}

// -- recording and training ----------------------------------------------------

async function refreshLists() {
  const [saved, policies] = await Promise.all([api("GET", "/api/sessions"), api("GET", "/api/models")]);
  const list = $("sessions");
  const ticked = new Set([...list.querySelectorAll("input:checked")].map((box) => box.value));
  list.replaceChildren(
    ...saved.map((s) => {
      const item = document.createElement("li");
      const label = document.createElement("label");
      const box = document.createElement("input");
      box.type = "checkbox";
      box.value = s.name;
      box.checked = ticked.has(s.name);
      box.disabled = Boolean(s.error);
      label.append(box, ` ${s.file}: ${s.error ? s.error : `${s.samples} samples, ${s.runs} runs (${s.protocol})`}`);
      item.append(label);
      return item;
    }),
  );
  const choice = $("policy-choice");
  const chosen = choice.value;
  const options = [...policies.baselines, ...policies.models.filter((m) => !m.error).map((m) => m.name)];
  choice.replaceChildren(
    ...options.map((name) => {
      const option = document.createElement("option");
      option.value = option.textContent = name;
      return option;
    }),
  );
  if (options.includes(chosen)) choice.value = chosen;
}

async function save() {
  await act(async () => {
    const body = { name: $("save-name").value, successful_only: $("successful-only").checked };
    const saved = await api("POST", "/api/save", body);
    await refreshLists();
    say(`saved ${saved.samples} samples from ${saved.runs} runs to ${saved.file}`);
  });
}

async function train() {
  const sessions = [...$("sessions").querySelectorAll("input:checked")].map((box) => box.value);
  const number = (id) => Number($(id).value);
  const body = {
    sessions,
    preset: $("preset").value,
    epochs: number("epochs"),
    expert_samples: number("expert-samples"),
    eval_scenarios: number("eval-scenarios"),
    seed: number("train-seed"),
    name: $("model-name").value,
  };
  await act(async () => {
    let job = await api("POST", "/api/train", body);
    $("train").disabled = true;
    $("train-result").textContent = "";
    $("train-result").dataset.state = "running";
    while (job.state === "running") {
      $("train-progress").max = job.total;
      $("train-progress").value = job.done;
      $("train-phase").textContent = job.phase + (job.rms === undefined ? "" : `, epoch ${job.done}, RMS ${job.rms.toFixed(4)}`);
      await new Promise((resolve) => setTimeout(resolve, 300));
      job = await api("GET", `/api/train/${job.id}`);
    }
    $("train").disabled = false;
    $("train-result").dataset.state = job.state;
    if (job.state === "failed") throw new Error(`training failed: ${job.message}`);
    const r = job.result;
    $("train-progress").value = $("train-progress").max;
    $("train-phase").textContent = `done in ${job.seconds.toFixed(1)} s`;
    $("train-result").textContent =
      `model ${r.model}: ${r.samples} samples, final RMS ${r.final_rms.toFixed(4)}\n` + (r.table || "(not evaluated)");
    await refreshLists();
    $("policy-choice").value = r.model;
    say(`trained ${r.model}; pick it under Compare to run it`);
  }).finally(() => ($("train").disabled = false));
}

// -- start ---------------------------------------------------------------------

async function start() {
  const state = await api("POST", "/api/session", { seed: Number($("seed").value) });
  session = state.session;
  task = state.task;
  $("limits").textContent = `limits: θ1 [0, π], θ2, θ3 [−5π/6, 5π/6]; step ≤ ${task.max_step} rad`;
  if (task.variant) showVariant(state.scenario);
  render(state);
  await refreshLists();
  document.body.dataset.ready = "1";
}

// A world beyond the paper's: named in the header, its scenario entry to edit; no paper protocol (one still obstacle).
function showVariant(scenario) {
  $("world").hidden = false;
  $("world-name").textContent = task.name;
  const { source, ...entry } = scenario;
  $("scenario-text").value = JSON.stringify(entry);
  for (const id of ["paper", "paper-next", "paper-seed"]) $(id).disabled = true;
}

document.addEventListener("keydown", onKey);
document.querySelectorAll("button[data-joint]").forEach((button) =>
  button.addEventListener("click", () => move(Number(button.dataset.joint), Number(button.dataset.sign))),
);
$("reset").addEventListener("click", () => (queue = queue.then(() => act(async () => render(await api("POST", "/api/reset", {})))))); // prettier-ignore
$("random").addEventListener("click", () => setScenario("/api/scenario/random", { seed: Number($("seed").value) }));
$("random-next").addEventListener("click", () => {
  $("seed").value = Number($("seed").value) + 1;
  setScenario("/api/scenario/random", { seed: Number($("seed").value) });
});
$("paper").addEventListener("click", () => {
  paper = { seed: Number($("paper-seed").value), index: -1 };
  nextPaper();
});
$("paper-next").addEventListener("click", nextPaper);
$("typed").addEventListener("click", () =>
  setScenario("/api/scenario/json", { text: $("scenario-text").value, index: Number($("scenario-index").value) }),
);
$("scenario-file").addEventListener("change", () => act(loadFile));
$("run-policy").addEventListener("click", runPolicy);
$("save").addEventListener("click", save);
$("train").addEventListener("click", train);
act(start);
