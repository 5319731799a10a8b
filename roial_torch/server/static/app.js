// The live page of roial serve: a client of the same JSON API as the device's software.
// No library and no build step. The token (when the server has one) comes from the address,
// /#token=... (at load and whenever the address changes), is kept for this tab only and sent as
// "Authorization: Bearer ...".
// Trials are numbered for people from 1 ("Trial 2 of 30"); the API's trial_index counts from 0,
// and the server's messages name both ("trial_index 1 (trial 2)").
"use strict";

const POLL_MS = 2500;
const VIRIDIS = ["#440154", "#46327e", "#365c8d", "#277f8e", "#1fa187", "#4ac16d", "#a0da39", "#fde725"];

const state = {
  status: null,       // GET /api/status
  suggestion: null,   // GET /api/suggestion (null once the study is complete)
  trials: [],         // GET /api/trials
  landscape: null,    // GET /api/landscape
  label: undefined,   // chosen label: a number, null (skipped) or undefined (not chosen)
  preference: undefined,  // "better", "worse", null (none) or undefined
  busy: false,
  shownTrials: -1,
  geometry: null,     // the drawn landscape's layout, in CSS pixels (the hover text reads it)
  pointer: null,      // the last pointer position over the landscape {x, y}, in CSS pixels
};

const $ = (id) => document.getElementById(id);

// The token of the address (#token=...), kept for this tab; whether the address had one.
function takeToken() {
  const match = /(?:^|[#&])token=([^&]+)/.exec(location.hash);
  if (match) {
    sessionStorage.setItem("roial-token", decodeURIComponent(match[1]));
    history.replaceState(null, "", location.pathname + location.search);
  }
  token = sessionStorage.getItem("roial-token");
  return Boolean(match);
}
let token = null;
takeToken();

// What the operator reads when the server wants its token (its 401 tells a program which
// header to send; a person opens the address roial serve printed).
function tokenMessage() {
  return (token ? "The token this page has is not the server's." : "This server needs its token.") +
    " Open the page at the address roial serve printed, or add #token= and the server's token (of ROIAL_TOKEN " +
    "or its --token-file) to this page's address: " + location.origin + "/#token=...";
}

async function api(path, options = {}) {
  const headers = Object.assign({Accept: "application/json"}, options.headers || {});
  if (token) headers.Authorization = "Bearer " + token;
  const reply = await fetch(path, Object.assign({}, options, {headers}));
  const text = await reply.text();
  let body = text;
  if ((reply.headers.get("Content-Type") || "").includes("json")) body = JSON.parse(text);
  if (!reply.ok) {
    const err = new Error(reply.status === 401 ? tokenMessage() : body && body.error ? body.error
      : "HTTP " + reply.status);
    err.status = reply.status;
    throw err;
  }
  return body;
}

function showError(message) {
  const box = $("error");
  box.textContent = message || "";
  box.hidden = !message;
}

function fmt(value) {
  return Number.isInteger(value) ? String(value) : String(Number(value.toPrecision(6)));
}

function units(name) {
  const p = state.status.parameters.find((q) => q.name === name);
  return p && p.units ? " " + p.units : "";
}

function labelColor(label, r) {
  if (label === null || label === undefined) return "#9aa5b1";
  const t = r > 1 ? label / (r - 1) : 1;
  const stops = [[180, 35, 24], [230, 170, 20], [26, 127, 55]];
  const s = t < 0.5 ? 0 : 1;
  const u = t < 0.5 ? t * 2 : (t - 0.5) * 2;
  const c = stops[s].map((a, i) => Math.round(a + (stops[s + 1][i] - a) * u));
  return `rgb(${c[0]}, ${c[1]}, ${c[2]})`;
}

function viridis(t) {
  const x = Math.min(1, Math.max(0, t)) * (VIRIDIS.length - 1);
  const i = Math.min(VIRIDIS.length - 2, Math.floor(x));
  const a = VIRIDIS[i], b = VIRIDIS[i + 1], u = x - i;
  const ch = (h, k) => parseInt(h.slice(1 + 2 * k, 3 + 2 * k), 16);
  const c = [0, 1, 2].map((k) => Math.round(ch(a, k) + (ch(b, k) - ch(a, k)) * u));
  return `rgb(${c[0]}, ${c[1]}, ${c[2]})`;
}

// ---------------------------------------------------------------- the trial and its answer
function renderHeader() {
  const s = state.status;
  $("study-name").textContent = s.name;
  document.title = s.name + " · roial serve";
  const phase = $("phase");
  phase.textContent = s.phase;
  phase.className = "badge " + s.phase;
  const banner = $("banner");
  if (s.finished) {
    $("progress").textContent = `${s.num_trials} of ${s.total_trials} trials recorded`;
    banner.textContent = `Study complete: all ${s.total_trials} trials are recorded (training ${s.training.done}, ` +
      `validation ${s.validation.done}).`;
    banner.className = "banner complete";
    banner.hidden = false;
  } else {
    $("progress").textContent = `Trial ${s.num_trials + 1} of ${s.total_trials}`;
    if (s.phase === "validation") {
      const k = s.validation.done + 1;
      banner.textContent = `Validation trial ${k} of ${s.validation.total}: the model is no longer updated; ` +
        "these answers test its predictions.";
      banner.className = "banner";
      banner.hidden = false;
    } else {
      banner.hidden = true;
    }
  }
}

// the hyperparameters the served model uses (GET /api/status's hyperparameters): what the landscape shows
function renderHyperparameters() {
  const h = state.status.hyperparameters, el = $("hyperparameters");
  el.hidden = !h;
  if (!h) return;
  const v = h.values || {}, iv = h.intervals || {};
  const num = (x) => Number(x).toPrecision(3).replace(/\.?0+(e|$)/, "$1");
  const one = (label, name) => {
    if (v[name] === undefined || v[name] === null) return null;
    const range = iv[name] ? ` [${num(iv[name][0][0])}, ${num(iv[name][0][1])}]` : "";
    return `${label} ${num(v[name])}${range}`;
  };
  const parts = [one("c_o", "ordinal_noise"), one("c_p", "preference_noise")].filter(Boolean);
  if (v.threshold_gaps && v.threshold_gaps.length) parts.push("gaps " + v.threshold_gaps.map(num).join(" / "));
  let source;
  if (h.source === "refresh") {
    source = (h.mode === "posterior" ? `medians of the mixture's ${h.num_samples} posterior samples` : "MAP") +
      `, fitted on the answers up to trial ${h.trial_index + 1}`;
  } else if (h.source === "refit") {
    source = `refitted on the answers up to trial ${h.trial_index + 1}`;
  } else {
    source = "the preset's values" + (h.next_refresh === null ? "" : ", nothing learned yet");
  }
  const next = h.next_refresh === null ? "" : `; next refresh after training trial ${h.next_refresh}`;
  el.textContent = `Hyperparameters in force (policy ${h.policy}): ${parts.join(", ")} (${source}${next}).`;
}

function renderTrial() {
  const s = state.status, g = state.suggestion;
  $("answer").hidden = s.finished;
  $("complete").hidden = !s.finished;
  document.querySelector(".layout").classList.toggle("finished", s.finished);  // one column: the table fits
  const table = $("action");
  table.replaceChildren();
  if (s.finished) {
    $("trial-title").textContent = "Study complete";
    $("complete-text").textContent = `${s.num_trials} trials are recorded in the study file.`;
    const validation = s.model && s.model.validation;
    $("validation").hidden = !validation;
    $("validation").textContent = validation ? "Validation (rows: reported, columns: predicted)\n" + validation : "";
    return;
  }
  $("trial-title").textContent = `Trial ${g.trial_index + 1} of ${g.total_trials} (${g.phase})`;
  const index = document.createElement("span");
  index.className = "index";
  index.textContent = `trial_index ${g.trial_index}`;
  index.title = "The API's number of this trial (from 0); people count trials from 1.";
  $("trial-title").append(" ", index);
  for (const [name, value] of Object.entries(g.action)) {
    const row = table.insertRow();
    row.insertCell().textContent = name;
    const cell = row.insertCell();
    cell.className = "value";
    cell.textContent = fmt(value) + units(name);
    const prev = row.insertCell();
    prev.className = "previous";
    if (g.previous_action) {
      const p = g.previous_action[name];
      prev.textContent = p === value ? "same as before" : "before: " + fmt(p) + units(name);
    }
  }
  const labels = $("labels");
  labels.replaceChildren();
  s.categories.forEach((c) => {
    const b = document.createElement("button");
    b.type = "button";
    b.dataset.label = String(c.label);
    b.title = c.description || c.name;
    b.append(c.name + " ");
    const k = document.createElement("kbd");
    k.textContent = String(c.label);
    b.append(k);
    labels.append(b);
  });
  const skip = document.createElement("button");
  skip.type = "button";
  skip.dataset.label = "skip";
  skip.append("skip ");
  const ks = document.createElement("kbd");
  ks.textContent = "s";
  skip.append(ks);
  labels.append(skip);
  $("preference-note").hidden = g.ask_preference;
  $("preference-note").textContent = g.trial_index === 0 ? "No preference on the first trial."
    : "Same action as the previous trial: no preference asked.";
  renderChoice();
}

function renderChoice() {
  const g = state.suggestion;
  if (!g) return;
  for (const b of $("labels").querySelectorAll("button")) {
    const value = b.dataset.label === "skip" ? null : Number(b.dataset.label);
    b.classList.toggle("chosen", state.label === value);
    b.setAttribute("aria-pressed", String(state.label === value));
    b.disabled = state.busy;
  }
  for (const b of $("preferences").querySelectorAll("button")) {
    const value = b.dataset.preference === "none" ? null : b.dataset.preference;
    b.classList.toggle("chosen", g.ask_preference && state.preference === value);
    b.setAttribute("aria-pressed", String(g.ask_preference && state.preference === value));
    b.disabled = state.busy || !g.ask_preference;
  }
  const ready = state.label !== undefined && (!g.ask_preference || state.preference !== undefined);
  $("record").disabled = state.busy || !ready;
  $("record").textContent = state.busy ? "Recording…" : "Record answer ";
  if (!state.busy) {
    const k = document.createElement("kbd");
    k.textContent = "Enter";
    $("record").append(k);
  }
}

function choose(kind, value) {
  if (!state.suggestion || state.busy) return;
  if (kind === "preference" && !state.suggestion.ask_preference) return;
  state[kind] = value;
  renderChoice();
}

async function record() {
  const g = state.suggestion;
  if (!g || state.busy || $("record").disabled) return;
  state.busy = true;
  renderChoice();
  const body = {trial_index: g.trial_index, label: state.label,
    preference: g.ask_preference ? state.preference : null};
  try {
    await api("/api/trials", {method: "POST", headers: {"Content-Type": "application/json"},
      body: JSON.stringify(body)});
    showError("");
  } catch (err) {
    showError(err.status === 409 ? "Not recorded: " + err.message + " (the page shows the study as it is now)"
      : "Not recorded: " + err.message);
  } finally {
    state.busy = false;
  }
  await refresh();
}

// ---------------------------------------------------------------- the trials so far
function renderTrials() {
  const s = state.status;
  const table = $("trials");
  table.replaceChildren();
  const head = table.createTHead().insertRow();
  // the answers first, then the action: on a narrow screen what was answered stays in view
  const columns = ["trial", "phase", "label", "preference", "recorded",
    ...s.parameters.map((p) => p.name + (p.units ? ` (${p.units})` : ""))];
  for (const h of columns) {
    const th = document.createElement("th");
    th.textContent = h;
    th.dataset.column = h;
    if (h === "trial") th.title = "Trials are counted from 1 here; the API's trial_index counts from 0.";
    head.append(th);
  }
  const body = table.createTBody();
  for (const t of [...state.trials].reverse()) {
    const row = body.insertRow();
    row.className = "phase-" + t.phase;
    row.title = `trial ${t.trial_number} (trial_index ${t.index})`;
    const cells = [t.trial_number, t.phase, t.label === null ? "declined" : `${t.label} (${t.label_name})`,
      t.preference || "none", (t.timestamp || "").replace("T", " ").slice(0, 19), ...Object.values(t.action).map(fmt)];
    for (const c of cells) row.insertCell().textContent = c;
  }
  if (!state.trials.length) {
    const row = body.insertRow();
    const cell = row.insertCell();
    cell.colSpan = s.parameters.length + 5;
    cell.textContent = "No trial recorded yet.";
    cell.className = "muted";
  }
}

// ---------------------------------------------------------------- the landscape
function fillAxes() {
  const names = state.status.parameters.map((p) => p.name);
  for (const [id, pick] of [["axis-x", 0], ["axis-y", 1]]) {
    const select = $(id);
    if (select.options.length) continue;
    for (const n of names) select.add(new Option(n, n));
    select.value = names[Math.min(pick, names.length - 1)];
  }
  $("axis-y").disabled = names.length < 2;
}

async function loadLandscape() {
  const x = $("axis-x").value, y = $("axis-y").value;
  const query = new URLSearchParams({x, at: $("cut").value});
  if (state.status.parameters.length > 1) query.set("y", y);
  state.landscape = await api("/api/landscape?" + query.toString());
  drawLandscape();
}

// Round tick values across [lo, hi]: steps of 1, 2, 2.5 or 5 times a power of ten, at most
// maxTicks of them, each written with the same number of decimals.
function niceTicks(lo, hi, maxTicks) {
  if (!(hi > lo)) return [{value: lo, text: fmt(lo)}];
  const raw = (hi - lo) / Math.max(1, maxTicks - 1);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((v) => v >= raw * (1 - 1e-9));
  const decimals = Math.max(0, -Math.floor(Math.log10(step) + 1e-9)) + (Math.abs(step / mag - 2.5) < 1e-9 ? 1 : 0);
  const first = Math.ceil(lo / step - 1e-9);
  const ticks = [];
  for (let k = first; k * step <= hi + step * 1e-9; k++) {
    const value = k * step;
    ticks.push({value, text: (Math.abs(value) < step * 1e-9 ? 0 : value).toFixed(decimals)});
  }
  return ticks;
}

// Decimals of a number written plainly (99 when it needs an exponent).
function decimals(v) {
  const text = String(Number(v.toPrecision(12)));
  if (text.includes("e")) return 99;
  const dot = text.indexOf(".");
  return dot < 0 ? 0 : text.length - dot - 1;
}

// The ticks of an axis. On a grid (the axis's values evenly spaced by a step of at most 3
// decimals): every k-th value of the grid, k of 1, 2, 5, 10, 20, 25, 50... so that at most
// maxTicks are shown, starting at the first value that is a multiple of k steps, so every tick is
// a value of the grid. Otherwise (a continuous parameter): round values across the range.
function axisTicks(values, maxTicks) {
  const n = values.length, lo = values[0], hi = values[n - 1];
  if (n >= 2 && hi > lo) {
    const step = (hi - lo) / (n - 1);
    const even = values.every((v, i) => Math.abs(v - (lo + i * step)) <= 1e-9 * (hi - lo));
    const places = Math.max(decimals(step), decimals(lo));
    if (even && places <= 3) {
      for (const k of [1, 2, 5, 10, 20, 25, 50, 100, 200, 250, 500, 1000]) {
        const big = k * step;
        let first = values.findIndex((v) => Math.abs(v / big - Math.round(v / big)) < 1e-6);
        if (first < 0 || first >= k) first = 0;
        const shown = Math.max(decimals(big), decimals(values[first]));  // as many decimals as the ticks need
        const ticks = [];
        for (let i = first; i < n; i += k) ticks.push({value: values[i], text: values[i].toFixed(shown)});
        if (ticks.length <= maxTicks) return ticks;
      }
    }
  }
  return niceTicks(lo, hi, maxTicks);
}

const TICK_FONT = "12px system-ui, sans-serif";
const TITLE_FONT = "13px system-ui, sans-serif";

// Where everything of the landscape goes (CSS pixels): the margins come from the measured
// width of the tick labels, so that no tick label reaches an axis title.
function layout(ctx, view, land) {
  const nx = land.x.values.length, ny = land.y ? land.y.values.length : 1;
  const pad = 6, titleBand = 16, gap = 6, right = 14, top = 12;
  ctx.font = TICK_FONT;
  const plotH0 = view.height - top - 60;
  const yTicks = land.y ? axisTicks(land.y.values, Math.max(2, Math.floor(plotH0 / 34))) : [];
  const tickW = Math.max(0, ...yTicks.map((t) => ctx.measureText(t.text).width));
  const left = pad + (land.y ? titleBand + gap : 0) + tickW + gap;
  const bottom = gap + 14 + gap + titleBand + pad;
  const plotW = view.width - left - right, plotH = view.height - top - bottom;
  const cw = plotW / nx, ch = plotH / ny;
  const index = (v, vals, n) => {  // the fractional cell index of a value (evenly spaced values)
    const a = vals[0], b = vals[vals.length - 1];
    return n === 1 || b === a ? 0 : (v - a) / (b - a) * (n - 1);
  };
  const xTicks = axisTicks(land.x.values, Math.max(2, Math.floor(plotW / 70)));
  return {
    nx, ny, left, top, cw, ch, plotW, plotH, pad, titleBand, gap, xTicks, yTicks,
    cx: (v) => left + (index(v, land.x.values, nx) + 0.5) * cw,
    cy: (v) => (land.y ? top + (ny - 1 - index(v, land.y.values, ny) + 0.5) * ch : top + 0.5 * ch),
  };
}

function drawLandscape() {
  const land = state.landscape, canvas = $("landscape");
  if (!land) return;
  const ratio = window.devicePixelRatio || 1;
  const width = Math.max(320, Math.round(canvas.clientWidth || 640));
  canvas.width = Math.round(width * ratio);
  canvas.height = Math.round(width * 0.72 * ratio);
  const ctx = canvas.getContext("2d");
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.scale(ratio, ratio);
  const view = {width: canvas.width / ratio, height: canvas.height / ratio};
  const g = layout(ctx, view, land);
  state.geometry = g;
  const quantity = $("quantity").value;
  const grid = land[quantity];
  const [lo, hi] = range(grid);
  const flat = isFlat(lo, hi);
  const scale = (v) => (flat ? 0.5 : (v - lo) / (hi - lo));
  // no best predicted action on a posterior mean that is the same everywhere (no trial yet)
  const showBest = land.num_trials > 0 && !isFlat(...range(land.mean));
  for (let r = 0; r < g.ny; r++) {
    for (let c = 0; c < g.nx; c++) {
      const v = grid[r][c];
      const x0 = g.left + c * g.cw, y0 = g.top + (g.ny - 1 - r) * g.ch;
      ctx.fillStyle = v === null ? "#e4e8ec" : viridis(scale(v));
      ctx.fillRect(x0, y0, g.cw + 0.5, g.ch + 0.5);
      if (v !== null && land.roi[r][c] === false) {  // outside the region of interest: dimmed
        ctx.fillStyle = "rgba(255, 255, 255, 0.55)";
        ctx.fillRect(x0, y0, g.cw + 0.5, g.ch + 0.5);
      }
    }
  }
  // the boundary of the region of interest
  ctx.strokeStyle = "#111";
  ctx.lineWidth = 2.5;
  ctx.beginPath();
  const inRoi = (r, c) => r >= 0 && r < g.ny && c >= 0 && c < g.nx && land.roi[r][c] === true;
  for (let r = 0; r < g.ny; r++) {
    for (let c = 0; c < g.nx; c++) {
      if (!inRoi(r, c)) continue;
      const x0 = g.left + c * g.cw, y0 = g.top + (g.ny - 1 - r) * g.ch;
      if (!inRoi(r, c - 1)) { ctx.moveTo(x0, y0); ctx.lineTo(x0, y0 + g.ch); }
      if (!inRoi(r, c + 1)) { ctx.moveTo(x0 + g.cw, y0); ctx.lineTo(x0 + g.cw, y0 + g.ch); }
      if (!inRoi(r + 1, c)) { ctx.moveTo(x0, y0); ctx.lineTo(x0 + g.cw, y0); }
      if (!inRoi(r - 1, c)) { ctx.moveTo(x0, y0 + g.ch); ctx.lineTo(x0 + g.cw, y0 + g.ch); }
    }
  }
  ctx.stroke();
  // the tried actions: coloured by label, squares for validation; those off the slice faded
  // and hollow (drawn first, under those on it), at their own x and y
  const r = state.status.categories.length;
  const drawn = {on: 0, off: 0, marks: []};
  const tried = [...land.tried].sort((a, b) => Number(a.on_slice) - Number(b.on_slice));
  for (const t of tried) {
    const x = g.cx(t.x), y = g.cy(t.y === null ? 0 : t.y);
    drawn.marks.push({index: t.index, x, y, label: t.label, on_slice: t.on_slice});
    ctx.save();
    ctx.beginPath();
    if (t.phase === "validation") ctx.rect(x - 6, y - 6, 12, 12);
    else ctx.arc(x, y, 6.5, 0, 2 * Math.PI);
    if (t.on_slice) {
      ctx.fillStyle = labelColor(t.label, r);
      ctx.strokeStyle = "#fff";
      ctx.lineWidth = 1.5;
      ctx.fill();
      ctx.stroke();
      drawn.on++;
    } else {
      ctx.globalAlpha = 0.45;
      ctx.strokeStyle = labelColor(t.label, r);
      ctx.lineWidth = 2.5;
      ctx.setLineDash([3, 2]);
      ctx.stroke();
      drawn.off++;
    }
    ctx.restore();
  }
  const star = (x, y, faded) => {
    ctx.save();
    ctx.globalAlpha = faded ? 0.45 : 1;
    ctx.beginPath();
    for (let k = 0; k < 10; k++) {
      const a = -Math.PI / 2 + k * Math.PI / 5, rad = k % 2 ? 4 : 10;
      ctx.lineTo(x + rad * Math.cos(a), y + rad * Math.sin(a));
    }
    ctx.closePath();
    ctx.fillStyle = "#fff";
    ctx.strokeStyle = "#111";
    ctx.lineWidth = 1.5;
    ctx.fill();
    ctx.stroke();
    ctx.restore();
  };
  if (showBest) star(g.cx(land.best.x), g.cy(land.best.y === null ? 0 : land.best.y), !land.best.on_slice);
  if (land.pending) {
    const x = g.cx(land.pending.x), y = g.cy(land.pending.y === null ? 0 : land.pending.y);
    ctx.save();
    ctx.globalAlpha = land.pending.on_slice ? 1 : 0.45;
    ctx.lineWidth = 3;
    ctx.strokeStyle = "#fff";
    ctx.beginPath(); ctx.arc(x, y, 11, 0, 2 * Math.PI); ctx.stroke();
    ctx.lineWidth = 1.5;
    ctx.strokeStyle = "#d0021b";
    ctx.beginPath(); ctx.arc(x, y, 11, 0, 2 * Math.PI); ctx.stroke();
    ctx.restore();
  }
  // axes: round ticks, titles clear of them (the boxes are kept for the browser test)
  const boxes = {xTicks: [], yTicks: [], xTitle: null, yTitle: null, view};
  const plotBottom = g.top + g.ny * g.ch;
  ctx.fillStyle = "#1d2733";
  ctx.font = TICK_FONT;
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (const t of g.xTicks) {
    const x = g.cx(t.value), w = ctx.measureText(t.text).width, y = plotBottom + g.gap;
    ctx.fillText(t.text, x, y);
    ctx.fillRect(x - 0.5, plotBottom, 1, 4);
    boxes.xTicks.push({text: t.text, x0: x - w / 2, x1: x + w / 2, y0: y, y1: y + 14});
  }
  ctx.font = TITLE_FONT;
  ctx.textBaseline = "bottom";
  const xTitle = land.x.name + (land.x.units ? ` (${land.x.units})` : "");
  const xw = ctx.measureText(xTitle).width, xc = g.left + g.plotW / 2;
  ctx.fillText(xTitle, xc, view.height - g.pad);
  boxes.xTitle = {text: xTitle, x0: xc - xw / 2, x1: xc + xw / 2, y0: view.height - g.pad - g.titleBand,
    y1: view.height - g.pad};
  if (land.y) {
    ctx.font = TICK_FONT;
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const t of g.yTicks) {
      const y = g.cy(t.value), w = ctx.measureText(t.text).width, x = g.left - g.gap;
      ctx.fillText(t.text, x, y);
      ctx.fillRect(g.left - 4, y - 0.5, 4, 1);
      boxes.yTicks.push({text: t.text, x0: x - w, x1: x, y0: y - 7, y1: y + 7});
    }
    const yTitle = land.y.name + (land.y.units ? ` (${land.y.units})` : "");
    ctx.font = TITLE_FONT;
    const yw = ctx.measureText(yTitle).width, yc = g.top + g.plotH / 2;
    ctx.save();
    ctx.translate(g.pad, yc);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    ctx.fillText(yTitle, 0, 0);
    ctx.restore();
    boxes.yTitle = {text: yTitle, x0: g.pad, x1: g.pad + g.titleBand, y0: yc - yw / 2, y1: yc + yw / 2};
  }
  renderColorbar(land, quantity, lo, hi);
  renderLegend(drawn, showBest, Boolean(land.pending));
  renderCut(land, showBest);
  const others = Object.entries(land.fixed).filter(([n]) => n !== land.x.name && (!land.y || n !== land.y.name));
  const cut = land.cut_at === "pending" ? "the pending suggestion" : "the best predicted action";
  const tolerance = `${Math.round(land.slice_tolerance * 100)}%`;
  $("slice-note").textContent = others.length
    ? `The slice: every other parameter at its value in ${cut} (${others.map(([n, v]) => `${n} = ${fmt(v)}${units(n)}`)
      .join(", ")}). Filled marks are tried actions on this slice: each of their other parameters is within ` +
      `${tolerance} of its range of these values. Dashed, faded rings are tried actions off the slice, drawn at ` +
      "their own x and y: the colours under them are not their posterior."
    : "Every parameter is on the axes: every tried action is drawn.";
  $("landscape-note").textContent = `${quantity === "mean" ? "Posterior mean" : "Posterior standard deviation"} of ` +
    `the utility after ${land.num_trials} trials; outlined: the region of interest (dimmed outside).` +
    (showBest ? "" : " No best predicted action yet: the posterior mean is the same everywhere.");
  canvas.dataset.numTrials = String(land.num_trials);
  canvas.dataset.best = showBest ? "drawn" : "none";
  canvas.dataset.axes = land.x.name + "|" + (land.y ? land.y.name : "");
  canvas.dataset.cutAt = land.cut_at;
  canvas.dataset.tried = `${drawn.on} on, ${drawn.off} off`;
  canvas.dataset.marks = JSON.stringify(drawn.marks);
  canvas.dataset.layout = JSON.stringify(boxes);
  if (state.pointer) hoverAt(state.pointer.x, state.pointer.y);  // the hover text follows the new axes
}

// The smallest and largest value of a grid of the landscape (null: not an action).
function range(grid) {
  const values = grid.flat().filter((v) => v !== null);
  return [Math.min(...values), Math.max(...values)];
}

function isFlat(lo, hi) {
  return !(hi - lo > 1e-9 * Math.max(1, Math.abs(lo), Math.abs(hi)));
}

// The colour bar: what it shows, its range, and where the label thresholds b_1 < ... < b_{r-1}
// fall on it (the posterior mean is on the scale of the thresholds: a mean above b_k is
// predicted label k or better).
function renderColorbar(land, quantity, lo, hi) {
  const mean = quantity === "mean", flat = isFlat(lo, hi);
  $("color-title").textContent = (mean ? "Posterior mean" : "Posterior standard deviation") + " of the utility";
  $("color-scale").hidden = flat;
  $("color-flat").hidden = !flat;
  $("color-flat").textContent = flat ? `the same everywhere on this slice: ${fmt(Number(lo.toPrecision(3)))}` +
    (land.num_trials ? "" : " (no trial recorded yet)") : "";
  $("color-low").textContent = String(Number(lo.toPrecision(3)));
  $("color-high").textContent = String(Number(hi.toPrecision(3)));
  const ramp = $("color-ramp");
  ramp.replaceChildren();
  const names = state.status.categories.map((c) => c.name);
  const pairs = land.thresholds.map((b, k) => ({b, k, text: `${names[k]} | ${names[k + 1]}`}));
  if (mean && !flat) {
    for (const t of pairs.filter((t) => t.b >= lo && t.b <= hi)) {
      const mark = document.createElement("span");
      mark.className = "threshold";
      mark.style.left = `${(100 * (t.b - lo)) / (hi - lo)}%`;
      mark.dataset.threshold = String(t.b);
      mark.title = `b${t.k + 1} = ${fmt(t.b)}: ${t.text}`;
      const label = document.createElement("span");
      label.textContent = `b${t.k + 1}`;
      mark.append(label);
      ramp.append(mark);
    }
  }
  $("color-thresholds").textContent = mean
    ? "Label thresholds on the utility: " + pairs.map((t) => `b${t.k + 1} = ${fmt(Number(t.b.toPrecision(3)))} ` +
      `(${t.text})`).join(", ") + (flat ? "." : "; marked on the bar where they fall within its range.") +
      (land.roi_lambda === null ? "" : " The region of interest is where mean + lambda sd > b1 " +
        `(lambda = ${fmt(land.roi_lambda)}).`)
    : "The label thresholds are on the scale of the posterior mean (show: posterior mean).";
}

// "slice at": what the slice is cut at (nothing is pending once the study is complete: the best
// predicted action; no best predicted action before the first trial).
function renderCut(land, showBest) {
  const select = $("cut");
  const pending = select.querySelector("option[value='pending']"), best = select.querySelector("option[value='best']");
  pending.disabled = !land.pending;
  pending.textContent = "the pending suggestion" + (land.pending ? "" : " (none: the study is complete)");
  best.disabled = !showBest && Boolean(land.pending);
  best.textContent = "the best predicted action" + (best.disabled ? " (none yet)" : "");
  select.value = land.cut_at;
}

function renderLegend(drawn, showBest, pending) {
  // the marks of the landscape: a colour per label, then the shapes
  const legend = $("legend");
  legend.replaceChildren();
  const item = (cls, color, text) => {
    const span = document.createElement("span");
    span.className = "item";
    if (cls !== null) {
      const sw = document.createElement("span");
      sw.className = "swatch " + cls;
      if (color) sw.style.background = color;
      span.append(sw);
    }
    span.append(text);
    legend.append(span);
    return span;
  };
  const r = state.status.categories.length;
  for (const c of state.status.categories) {
    item("", labelColor(c.label, r), `${c.label} ${c.name}`).dataset.label = String(c.label);
  }
  item("", labelColor(null, r), "declined").dataset.label = "declined";
  item("square", null, "validation trial");
  item("faded", "#8894a0", `off the slice (${drawn.off})`);
  if (pending) item("ring", null, "pending suggestion");
  if (showBest) item(null, null, "\u2605 best predicted action");
}

function hoverAt(px, py) {
  const land = state.landscape, g = state.geometry;
  if (!land || !g) return;
  const c = Math.floor((px - g.left) / g.cw);
  const r = g.ny - 1 - Math.floor((py - g.top) / g.ch);
  if (c < 0 || c >= g.nx || r < 0 || r >= g.ny || land.mean[r][c] === null) {
    $("landscape-hover").textContent = "";
    return;
  }
  const where = `${land.x.name} ${fmt(land.x.values[c])}${units(land.x.name)}` +
    (land.y ? `, ${land.y.name} ${fmt(land.y.values[r])}${units(land.y.name)}` : "");
  $("landscape-hover").textContent = `${where}: mean ${fmt(land.mean[r][c])}, sd ${fmt(land.std[r][c])}, ` +
    (land.roi[r][c] ? "in" : "outside") + " the region of interest";
}

function hover(event) {
  const box = $("landscape").getBoundingClientRect();
  const view = state.geometry ? (state.landscape && $("landscape").width / (window.devicePixelRatio || 1)) : box.width;
  const k = view && box.width ? view / box.width : 1;  // CSS pixels of the drawing per pixel on screen
  state.pointer = {x: (event.clientX - box.left) * k, y: (event.clientY - box.top) * k};
  hoverAt(state.pointer.x, state.pointer.y);
}

// ---------------------------------------------------------------- refresh and events
async function refresh() {
  try {
    state.status = await api("/api/status");
    renderHeader();
    renderHyperparameters();
    fillAxes();
    state.suggestion = state.status.finished ? null : await api("/api/suggestion");
    if (state.status.num_trials !== state.shownTrials) {
      state.label = undefined;
      state.preference = undefined;
    }
    state.trials = await api("/api/trials");
    renderTrial();
    renderTrials();
    state.shownTrials = state.status.num_trials;
    await loadLandscape();
  } catch (err) {
    showError(err.message);
  }
}

async function poll() {
  if (!state.busy && state.status) {
    try {
      const s = await api("/api/status");
      // a new trial, or the model summary (the validation table) logged after the last answer
      if (s.num_trials !== state.shownTrials || (s.model && !state.status.model)) await refresh();
    } catch (err) {
      showError(err.status ? err.message : "The server does not answer: " + err.message);
    }
  }
  setTimeout(poll, POLL_MS);
}

async function downloadCsv() {
  try {
    const text = await api("/api/export.csv", {headers: {Accept: "text/csv"}});
    const link = document.createElement("a");
    link.href = URL.createObjectURL(new Blob([text], {type: "text/csv"}));
    link.download = (state.status.name || "study").replace(/[^A-Za-z0-9_-]+/g, "_") + ".csv";
    link.click();
    URL.revokeObjectURL(link.href);
  } catch (err) {
    showError(err.message);
  }
}

$("labels").addEventListener("click", (event) => {
  const b = event.target.closest("button");
  if (b) choose("label", b.dataset.label === "skip" ? null : Number(b.dataset.label));
});
$("preferences").addEventListener("click", (event) => {
  const b = event.target.closest("button");
  if (b) choose("preference", b.dataset.preference === "none" ? null : b.dataset.preference);
});
$("record").addEventListener("click", record);
$("export").addEventListener("click", downloadCsv);
for (const id of ["axis-x", "axis-y"]) {
  $(id).addEventListener("change", () => {
    const other = id === "axis-x" ? $("axis-y") : $("axis-x");
    if (other.value === $(id).value) {
      other.value = [...other.options].map((o) => o.value).find((v) => v !== $(id).value);
    }
    loadLandscape().catch((err) => showError(err.message));
  });
}
$("quantity").addEventListener("change", drawLandscape);
$("cut").addEventListener("change", () => loadLandscape().catch((err) => showError(err.message)));
$("landscape").addEventListener("pointerleave", () => { state.pointer = null; $("landscape-hover").textContent = ""; });
$("landscape").addEventListener("pointermove", hover);
$("landscape").addEventListener("pointerdown", hover);
window.addEventListener("resize", drawLandscape);
// a #token=... typed into the address of this tab is taken at once, without a reload
window.addEventListener("hashchange", () => {
  if (takeToken()) {
    showError("");
    refresh();
  }
});
document.addEventListener("keydown", (event) => {
  if (event.target.closest("select, input, textarea") || event.ctrlKey || event.metaKey || event.altKey) return;
  const key = event.key.toLowerCase();
  const categories = state.status ? state.status.categories.length : 0;
  if (/^[0-9]$/.test(key) && Number(key) < categories) choose("label", Number(key));
  else if (key === "s") choose("label", null);
  else if (key === "b") choose("preference", "better");
  else if (key === "w") choose("preference", "worse");
  else if (key === "n") choose("preference", null);
  else if (key === "enter") { event.preventDefault(); record(); }
  else if (key === "escape") { state.label = undefined; state.preference = undefined; renderChoice(); }
  else return;
  event.preventDefault();
});

refresh().then(() => setTimeout(poll, POLL_MS));
