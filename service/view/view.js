// The plan page: a stored plan (GET /plans/{id}) and its line (GET /plans/{id}/route) drawn
// against position, a cab panel at the train's position, a simulated run and a wet re-plan.
// Every name that came with a request is shown as text, never parsed as HTML.
"use strict";

const KEY_ITEM = "eetc.apiKey";
const REGIME_COLOURS = {
  traction: "rgba(255, 140, 20, 0.16)",
  cruise: "rgba(40, 170, 80, 0.14)",
  coast: "rgba(60, 130, 230, 0.12)",
  brake: "rgba(220, 40, 30, 0.18)",
};
const RUN_FRAMES = 60;
const RUN_FRAME_MS = 40;
const WET = "rgba(20, 110, 200, 0.10)";
const NEUTRAL = "rgba(90, 90, 90, 0.16)";
const REASONS = {
  limit_ahead: "limit ahead",
  speed_limit: "at the limit",
  stop: "stop",
  timing_point: "timing point",
  wet_rail: "wet rail",
  neutral_section: "neutral section",
  gradient: "gradient",
  timetable: "timetable",
};

const state = { plan: null, route: null, replan: null, replanRoute: null, sim: null, x: 0 };
const $ = (id) => document.getElementById(id);

/** Text safe inside a Plotly label (Plotly reads a few HTML tags in its strings). */
function plain(text) {
  return String(text).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
}

function setStatus(text, kind) {
  $("status").textContent = text;
  $("status").dataset.state = kind;
}

let keyAsked = null;

/** The API key from the person, once for every call waiting on it. */
function askKey() {
  if (keyAsked) return keyAsked;
  const form = $("key-form");
  form.hidden = false;
  setStatus("the service needs its API key", "key");
  $("key-input").focus();
  keyAsked = new Promise((resolve) => {
    form.onsubmit = (event) => {
      event.preventDefault();
      sessionStorage.setItem(KEY_ITEM, $("key-input").value);
      $("key-input").value = "";
      form.hidden = true;
      keyAsked = null;
      resolve();
    };
  });
  return keyAsked;
}

/** A JSON call to the service with the API key from sessionStorage; asks for it on 401. */
async function api(method, path, body) {
  for (;;) {
    const headers = {};
    const key = sessionStorage.getItem(KEY_ITEM);
    if (key) headers["X-API-Key"] = key;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    const response = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    if (response.status === 401) {
      sessionStorage.removeItem(KEY_ITEM);
      await askKey();
      continue;
    }
    const data = await response.json();
    if (!response.ok) throw new Error(data.detail || `${response.status} ${response.statusText}`);
    return data;
  }
}

// --- numbers -------------------------------------------------------------------------------

/** Index i with xs[i] <= x < xs[i + 1] (clamped), xs ascending. */
function bracket(xs, x) {
  let lo = 0;
  let hi = xs.length - 1;
  if (x <= xs[0]) return 0;
  if (x >= xs[hi]) return hi - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (xs[mid] <= x) lo = mid;
    else hi = mid;
  }
  return lo;
}

function interp(xs, ys, x) {
  const i = bracket(xs, x);
  const span = xs[i + 1] - xs[i];
  const share = span > 0 ? Math.min(Math.max((x - xs[i]) / span, 0), 1) : 0;
  return ys[i] + share * (ys[i + 1] - ys[i]);
}

function clock(seconds) {
  const sign = seconds < 0 ? "−" : "";
  const s = Math.abs(Math.round(seconds));
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  const rest = String(s % 60).padStart(2, "0");
  return h ? `${sign}${h}:${String(m).padStart(2, "0")}:${rest}` : `${sign}${m}:${rest}`;
}

const km = (m) => (m / 1000).toFixed(2);

/** A step line through per-segment values: x at both ends of every segment. */
function steps(segments, values, scale) {
  const x = [];
  const y = [];
  segments.start_m.forEach((start, i) => {
    x.push(start / 1000, segments.end_m[i] / 1000);
    y.push(values[i] * scale, values[i] * scale);
  });
  return { x, y };
}

/** Energy since the run's start at each node (kWh); a re-plan starts from the plan's. */
function cumulativeEnergy(plan) {
  const x0 = plan.profile.nodes.position_m[0];
  const base = state.plan;
  const before = plan === base || !base ? 0
    : interp(base.profile.nodes.position_m, cumulativeEnergy(base), x0);
  const out = [before];
  plan.profile.segments.energy_kwh.forEach((e, i) => out.push(out[i] + e));
  return out;
}

/** The plan in force at position x: the re-plan from where it starts, else the plan. */
function planAt(x) {
  const r = state.replan;
  return r && x >= r.profile.nodes.position_m[0] ? r : state.plan;
}

// --- the chart -----------------------------------------------------------------------------

function band(line, from) {
  return {
    type: "rect", xref: "x", yref: "y domain", x0: Math.max(line.start_m, from) / 1000,
    x1: line.end_m / 1000, y0: 0, y1: 1, fillcolor: REGIME_COLOURS[line.regime],
    line: { width: 0 }, layer: "below",
  };
}

/** The regime bands (the plan's up to a re-plan, the re-plan's after), wet rail, neutral. */
function bands() {
  const { plan, replan, route } = state;
  const from = replan ? replan.profile.nodes.position_m[0] : Infinity;
  const shapes = plan.advice.filter((a) => a.start_m < from).map((a) => band(a, -Infinity));
  if (replan) {
    shapes.forEach((s) => { s.x1 = Math.min(s.x1, from / 1000); });
    shapes.push(...replan.advice.map((a) => band(a, from)));
  }
  for (const span of (state.replanRoute || route).rail_conditions) {
    if (span.condition === "dry") continue;
    shapes.push({
      type: "rect", xref: "x", yref: "paper", x0: span.start_m / 1000, x1: span.end_m / 1000,
      y0: 0, y1: 1, fillcolor: WET, line: { width: 0 }, layer: "below",
    });
  }
  for (const span of route.neutral_sections) {
    shapes.push({
      type: "rect", xref: "x", yref: "paper", x0: span.start_m / 1000, x1: span.end_m / 1000,
      y0: 0, y1: 1, fillcolor: NEUTRAL, line: { width: 0 }, layer: "below",
    });
  }
  return shapes;
}

function timeTicks(plan) {
  const nodes = plan.profile.nodes;
  const t = nodes.time_s;
  const total = t[t.length - 1] - t[0];
  const every = [60, 120, 300, 600, 900, 1800, 3600].find((s) => total / s <= 12) || 7200;
  const vals = [];
  const text = [];
  for (let s = Math.ceil(t[0] / every) * every; s <= t[t.length - 1]; s += every) {
    const i = t.findIndex((v) => v >= s);
    if (i < 0) break;
    vals.push(nodes.position_m[i] / 1000);
    text.push(clock(s));
  }
  return { vals, text };
}

/** A plan's own curves: speed, time, limit, forces and the adhesion limit, energy. */
function planTraces(plan, tag, faint) {
  const nodes = plan.profile.nodes;
  const seg = plan.profile.segments;
  const xs = nodes.position_m.map((x) => x / 1000);
  const width = faint ? 1 : 2;
  const dash = faint ? "dot" : "solid";
  const grey = (colour) => (faint ? "#8a96a3" : colour);
  const out = [
    { name: `speed${tag}`, x: xs, y: nodes.speed_mps.map((v) => v * 3.6), yaxis: "y",
      line: { color: grey("#0b3d91"), width, dash } },
    { name: `limit (train length)${tag}`, x: xs, y: nodes.speed_limit_mps.map((v) => v * 3.6),
      yaxis: "y", line: { color: faint ? "#d5a6a0" : "#c0392b", width: 1.5, shape: "hv", dash } },
    { name: `time${tag}`, x: xs, y: nodes.time_s.map((t) => t / 60), yaxis: "y2",
      line: { color: grey("#0b3d91"), width, dash } },
    { name: `motor force${tag}`, ...steps(seg, seg.motor_force_n, 1e-3), yaxis: "y4",
      line: { color: grey("#d35400"), width, dash } },
    { name: `rail force${tag}`, ...steps(seg, seg.adhesion_force_n, 1e-3), yaxis: "y4",
      line: { color: grey("#8e44ad"), width: 1, dash } },
    { name: `pneumatic brake${tag}`, ...steps(seg, seg.mechanical_brake_force_n, 1e-3),
      yaxis: "y4", line: { color: grey("#7f8c8d"), width: 1, dash } },
    { name: `energy${tag}`, x: xs, y: cumulativeEnergy(plan), yaxis: "y5",
      line: { color: grey("#16a085"), width, dash } },
  ];
  if (!faint) {
    const limit = steps(seg, seg.adhesion_limit_n, 1e-3);
    out.push(
      { name: `adhesion limit${tag}`, ...limit, yaxis: "y4",
        line: { color: "#2c7fb8", width: 1, dash: "dash" } },
      { name: `−adhesion limit${tag}`, x: limit.x, y: limit.y.map((f) => -f), yaxis: "y4",
        showlegend: false, line: { color: "#2c7fb8", width: 1, dash: "dash" } },
    );
  }
  return out;
}

/** The line's curves: its limit at the head, the gradient under the train, the altitude. */
function lineTraces(plan, route) {
  const seg = plan.profile.segments;
  return [
    { name: "line limit (head)", ...steps(seg, route.line_limit_kmh, 1), yaxis: "y",
      line: { color: "#e67e73", width: 1, dash: "dot" } },
    { name: "gradient ‰", ...steps(seg, route.gradient_permille, 1), yaxis: "y3",
      line: { color: "#6d4c41", width: 1.5 } },
    { name: "altitude m", x: plan.profile.nodes.position_m.map((x) => x / 1000),
      y: route.altitude_m, yaxis: "y6", line: { color: "#a1887f", width: 1, dash: "dot" } },
  ];
}

function journeyTraces(route) {
  const stops = route.stops;
  const points = route.timing_points;
  const out = [];
  if (stops.length) {
    const plan = state.plan;
    out.push({
      name: "stops", mode: "markers+text", yaxis: "y2",
      x: stops.map((s) => s.position_m / 1000),
      y: stops.map((s) => interp(plan.profile.nodes.position_m, plan.profile.nodes.time_s,
        s.position_m) / 60),
      text: stops.map((s) => plain(s.name)), textposition: "top left",
      marker: { symbol: "square", size: 9, color: "#2c3e50" },
    });
  }
  for (const p of points) {
    const lo = p.earliest_s ?? p.latest_s;
    const hi = p.latest_s ?? p.earliest_s;
    if (lo === undefined || lo === null) continue;
    out.push({
      name: `window ${plain(p.name)}`, mode: "lines+markers+text", yaxis: "y2", showlegend: false,
      x: [p.position_m / 1000, p.position_m / 1000], y: [lo / 60, hi / 60],
      text: [plain(p.name), ""], textposition: "middle right",
      line: { color: "#f39c12", width: 6 }, marker: { symbol: "line-ew", size: 12 },
    });
  }
  return out;
}

/** The force axis scaled to the motor (the dry adhesion limit would squeeze it). */
function forceRange(plans) {
  const top = Math.max(1, ...plans.flatMap((p) => p.profile.segments.motor_force_n.map(Math.abs)));
  const kn = (1.15 * top) / 1000;
  return [-kn, kn];
}

function draw() {
  const { plan, route } = state;
  const ticks = timeTicks(plan);
  const data = state.replan
    ? [...planTraces(state.replan, " (re-plan)", false), ...planTraces(plan, " (plan)", true)]
    : planTraces(plan, "", false);
  data.push(...lineTraces(plan, route), ...journeyTraces(route));
  data.push({ name: "_time axis", x: [ticks.vals[0] ?? 0], y: [0], xaxis: "x2", yaxis: "y",
    showlegend: false, hoverinfo: "skip", mode: "markers", marker: { opacity: 0 } });
  const shown = state.replan || plan;
  const endKm = plan.profile.nodes.position_m.at(-1) / 1000;
  const startKm = plan.profile.nodes.position_m[0] / 1000;
  const layout = {
    margin: { l: 60, r: 60, t: 40, b: 40 },
    hovermode: "x",
    legend: { orientation: "h", y: -0.06, font: { size: 11 } },
    xaxis: { title: { text: "position (km)" }, range: [startKm, endKm], anchor: "y5" },
    xaxis2: { overlaying: "x", side: "top", anchor: "y", tickvals: ticks.vals,
      ticktext: ticks.text, range: [startKm, endKm], matches: "x", title: { text: "planned time" },
      showgrid: false },
    yaxis: { domain: [0.64, 1], title: { text: "speed (km/h)" }, rangemode: "tozero" },
    yaxis2: { domain: [0.46, 0.6], title: { text: "time (min)" } },
    yaxis3: { domain: [0.32, 0.42], title: { text: "gradient (‰)" }, zeroline: true },
    yaxis6: { overlaying: "y3", side: "right", title: { text: "altitude (m)" }, showgrid: false },
    yaxis4: { domain: [0.12, 0.28], title: { text: "force (kN)" }, range: forceRange([plan, state.replan].filter(Boolean)) },
    yaxis5: { domain: [0, 0.08], title: { text: "energy (kWh)" } },
    shapes: [...bands(),
      { type: "line", xref: "x", yref: "paper", x0: state.x / 1000, x1: state.x / 1000, y0: 0,
        y1: 1, line: { color: "#111", width: 2 }, name: "train" }],
  };
  Plotly.react($("chart"), data, layout, { responsive: true, displaylogo: false });
  drawLegend();
  drawTable(shown);
}

function drawLegend() {
  const legend = $("legend");
  legend.replaceChildren();
  const items = [...Object.entries(REGIME_COLOURS), ["wet rail", WET], ["neutral section", NEUTRAL]];
  for (const [name, colour] of items) {
    const span = document.createElement("span");
    const swatch = document.createElement("i");
    swatch.style.background = colour.replace(/0\.\d+\)$/, "0.55)");
    span.append(swatch, name);
    legend.append(span);
  }
}

function drawTable(plan) {
  const body = $("advice-table").tBodies[0];
  body.replaceChildren();
  for (const line of plan.advice) {
    const row = body.insertRow();
    const cells = [km(line.start_m), km(line.end_m), clock(line.start_time_s),
      clock(line.end_time_s), line.regime, line.target_speed_kmh.toFixed(0),
      REASONS[line.reason] || line.reason,
      line.regen_share === null ? "" : `${Math.round(100 * line.regen_share)} %`];
    for (const text of cells) row.insertCell().textContent = text;
  }
}

// --- the cab -------------------------------------------------------------------------------

function adviceAt(plan, x) {
  const k = plan.advice.findIndex((a) => x >= a.start_m && x < a.end_m);
  return k < 0 ? plan.advice.length - 1 : k;
}

function updateCab() {
  const x = state.x;
  const plan = planAt(x);
  const nodes = plan.profile.nodes;
  const t = interp(nodes.position_m, nodes.time_s, x);
  const v = interp(nodes.position_m, nodes.speed_mps, x) * 3.6;
  const limit = nodes.speed_limit_mps[Math.min(bracket(nodes.position_m, x) + 1,
    nodes.speed_limit_mps.length - 1)] * 3.6;
  $("cab-position").textContent = `km ${km(x)}`;
  $("cab-time").textContent = clock(t);
  $("cab-speed").textContent = `${v.toFixed(0)} / ${limit.toFixed(0)} km/h`;
  const k = adviceAt(plan, x);
  const line = plan.advice[k];
  const regime = $("cab-regime");
  regime.textContent = line.regime;
  regime.className = `regime ${line.regime}`;
  $("cab-target").textContent = `${line.target_speed_kmh.toFixed(0)} km/h`;
  $("cab-reason").textContent = REASONS[line.reason] || line.reason;
  $("cab-regen").textContent =
    line.regen_share === null ? "–" : `${Math.round(100 * line.regen_share)} % of the braking`;
  $("cab-until").textContent = `km ${km(line.end_m)}, ${clock(line.end_time_s - t)} from now`;
  const next = plan.advice[k + 1];
  $("cab-next").textContent = next
    ? `${next.regime} to ${next.target_speed_kmh.toFixed(0)} km/h in ${km(next.start_m - x)} km`
    : "end of the run";
  const route = plan === state.replan ? state.replanRoute : state.route;
  const ahead = [
    ...plan.timing_points.map((p) => ({ name: p.name, at: p.position_m, time: p.time_s,
      lo: p.earliest_s, hi: p.latest_s })),
    ...plan.stops.map((s) => {
      const stop = route.stops.find((r) => r.name === s.name) || {};
      return { name: s.name, at: s.position_m, time: s.arrival_s,
        lo: stop.earliest_arrival_s, hi: stop.latest_arrival_s };
    }),
  ].filter((p) => p.at > x).sort((a, b) => a.at - b.at)[0];
  if (ahead) {
    const window = ahead.lo ?? ahead.hi;
    const edge = ahead.hi ?? ahead.lo;
    let margin = "";
    if (window !== undefined && window !== null) {
      const early = ahead.lo !== undefined && ahead.lo !== null ? ahead.time - ahead.lo : null;
      const late = ahead.hi !== undefined && ahead.hi !== null ? ahead.time - ahead.hi : null;
      if (late !== null && late > 0) margin = `, ${late.toFixed(0)} s late`;
      else if (early !== null && early < 0) margin = `, ${(-early).toFixed(0)} s early`;
      else margin = `, in its window ${clock(window)}–${clock(edge)}`;
    }
    $("cab-point").textContent =
      `${ahead.name} in ${km(ahead.at - x)} km, ${clock(ahead.time - t)}${margin}`;
  } else {
    $("cab-point").textContent = "none ahead";
  }
  const energy = cumulativeEnergy(plan);
  $("cab-energy").textContent = `${interp(nodes.position_m, energy, x).toFixed(1)} kWh`;
  if (state.sim) {
    const s = state.sim.series;
    const tRun = interp(s.position_m, s.t_s, x) + nodes.time_s[0];
    const late = tRun - t;
    $("cab-punctuality").textContent =
      Math.abs(late) < 0.5 ? "on time" : late > 0 ? `${late.toFixed(1)} s late` : `${(-late).toFixed(1)} s early`;
  } else {
    $("cab-punctuality").textContent = "on the plan";
  }
  const rows = $("advice-table").tBodies[0].rows;
  const shown = state.replan || state.plan;
  for (let i = 0; i < rows.length; i++) {
    rows[i].classList.toggle("current", plan === shown && i === k);
  }
  Plotly.relayout($("chart"), {
    [`shapes[${$("chart").layout.shapes.length - 1}].x0`]: x / 1000,
    [`shapes[${$("chart").layout.shapes.length - 1}].x1`]: x / 1000,
  });
}

function moveTo(x) {
  state.x = x;
  $("position").value = String(x);
  updateCab();
}

// --- actions -------------------------------------------------------------------------------

async function simulateRun() {
  setStatus("simulating…", "busy");
  const plan = state.replan || state.plan;
  const run = await api("POST", "/simulate", { plan_id: plan.plan_id, sample_s: 1 });
  state.sim = run;
  setStatus(`simulated: ${run.energy_kwh.toFixed(1)} kWh, ${run.delay_s.toFixed(1)} s delay`,
    "ready");
  // About 60 frames, whatever the run's length: each redraws the cab and the train's line.
  const xs = run.series.position_m;
  const stride = Math.max(1, Math.ceil(xs.length / RUN_FRAMES));
  for (let k = 0; k < xs.length + stride - 1; k += stride) {
    moveTo(xs[Math.min(k, xs.length - 1)]);
    await new Promise((resolve) => setTimeout(resolve, RUN_FRAME_MS));
  }
}

/** The rail conditions of the whole line with [from, to) wet, the others cut around it. */
function withWet(spans, from, to) {
  const out = [];
  for (const s of spans) {
    if (s.end_m <= from || s.start_m >= to) out.push(s);
    else {
      if (s.start_m < from) out.push({ ...s, end_m: from });
      if (s.end_m > to) out.push({ ...s, start_m: to });
    }
  }
  out.push({ start_m: from, end_m: to, condition: "wet" });
  return out.sort((a, b) => a.start_m - b.start_m);
}

async function wetAhead() {
  const plan = state.plan;
  const nodes = plan.profile.nodes;
  const end = nodes.position_m.at(-1);
  let j = Math.min(bracket(nodes.position_m, state.x) + 1, nodes.position_m.length - 2);
  while (j < nodes.position_m.length - 2 && nodes.speed_mps[j] < 0.5) j++;
  const at = nodes.position_m[j];
  const from = Math.min(at + 1000 * Number($("wet-from").value), end - 1);
  const to = Math.min(from + 1000 * Number($("wet-length").value), end);
  setStatus("re-planning…", "busy");
  const replan = await api("POST", "/replan", {
    plan_id: plan.plan_id,
    state: { position_m: at, speed_mps: nodes.speed_mps[j], elapsed_s: nodes.time_s[j] },
    rail_conditions: withWet(state.route.rail_conditions, from, to),
  });
  state.replan = replan;
  state.replanRoute = await api("GET", `/plans/${encodeURIComponent(replan.plan_id)}/route`);
  state.sim = null;
  $("replan-id").textContent = `re-plan ${replan.plan_id}: ${replan.energy_kwh.toFixed(1)} kWh`;
  $("replan-id").dataset.planId = replan.plan_id;
  draw();
  moveTo(at);
  setStatus(`re-planned from km ${km(at)}, wet km ${km(from)}–${km(to)}`, "ready");
}

async function load(planId) {
  setStatus("loading…", "loading");
  const id = encodeURIComponent(planId);
  const [plan, route] = await Promise.all([
    api("GET", `/plans/${id}`), api("GET", `/plans/${id}/route`)]);
  state.plan = plan;
  state.route = route;
  state.replan = state.replanRoute = state.sim = null;
  $("plan-id").textContent = plan.plan_id;
  $("main").hidden = false;
  $("start").hidden = true;
  const slider = $("position");
  slider.min = String(plan.profile.nodes.position_m[0]);
  slider.max = String(plan.profile.nodes.position_m.at(-1));
  state.x = plan.profile.nodes.position_m[0];
  draw();
  moveTo(state.x);
  setStatus(`${plan.energy_kwh.toFixed(1)} kWh in ${clock(plan.running_time_s)}, ` +
    `${plan.advice.length} advice lines`, "ready");
}

async function start() {
  const names = await api("GET", "/view/examples");
  const select = $("example-select");
  for (const name of names) {
    const option = document.createElement("option");
    option.value = option.textContent = name;
    select.append(option);
  }
  $("start").hidden = false;
  setStatus("plan an example or open a stored plan", "ready");
  $("example-plan").onclick = guarded(async () => {
    setStatus("planning…", "busy");
    const body = await api("GET", `/view/examples/${encodeURIComponent(select.value)}`);
    const plan = await api("POST", "/plan", body);
    history.pushState(null, "", `/view/${encodeURIComponent(plan.plan_id)}`);
    await load(plan.plan_id);
  });
  $("open-plan").onclick = guarded(async () => {
    const id = $("open-id").value.trim();
    history.pushState(null, "", `/view/${encodeURIComponent(id)}`);
    await load(id);
  });
}

function guarded(fn) {
  return async (...args) => {
    try {
      await fn(...args);
    } catch (error) {
      setStatus(String(error.message || error), "error");
    }
  };
}

document.addEventListener("DOMContentLoaded", guarded(async () => {
  $("position").addEventListener("input", (e) => moveTo(Number(e.target.value)));
  $("run").onclick = guarded(simulateRun);
  $("wet").onclick = guarded(wetAhead);
  const id = decodeURIComponent(location.pathname.replace(/^\/view\/?/, ""));
  if (id) await load(id);
  else await start();
}));
