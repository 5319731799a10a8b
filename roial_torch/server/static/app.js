// The live page of roial serve: a client of the same JSON API as the device's software.
// No library and no build step. The token (when the server has one) comes from the address,
// /#token=..., is kept for this tab only and sent as "Authorization: Bearer ...".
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
};

const $ = (id) => document.getElementById(id);

function takeToken() {
  const match = /(?:^|[#&])token=([^&]+)/.exec(location.hash);
  if (match) {
    sessionStorage.setItem("roial-token", decodeURIComponent(match[1]));
    history.replaceState(null, "", location.pathname + location.search);
  }
  return sessionStorage.getItem("roial-token");
}
const token = takeToken();

async function api(path, options = {}) {
  const headers = Object.assign({Accept: "application/json"}, options.headers || {});
  if (token) headers.Authorization = "Bearer " + token;
  const reply = await fetch(path, Object.assign({}, options, {headers}));
  const text = await reply.text();
  let body = text;
  if ((reply.headers.get("Content-Type") || "").includes("json")) body = JSON.parse(text);
  if (!reply.ok) {
    const err = new Error(body && body.error ? body.error : "HTTP " + reply.status);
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

function renderTrial() {
  const s = state.status, g = state.suggestion;
  $("answer").hidden = s.finished;
  $("complete").hidden = !s.finished;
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
  for (const h of ["#", "phase", ...s.parameters.map((p) => p.name + (p.units ? ` (${p.units})` : "")), "label",
    "preference", "recorded"]) {
    const th = document.createElement("th");
    th.textContent = h;
    head.append(th);
  }
  const body = table.createTBody();
  for (const t of [...state.trials].reverse()) {
    const row = body.insertRow();
    row.className = t.phase;
    const cells = [t.index + 1, t.phase, ...Object.values(t.action).map(fmt),
      t.label === null ? "declined" : `${t.label} (${t.label_name})`, t.preference || "none",
      (t.timestamp || "").replace("T", " ").slice(0, 19)];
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
  const query = new URLSearchParams({x});
  if (state.status.parameters.length > 1) query.set("y", y);
  state.landscape = await api("/api/landscape?" + query.toString());
  drawLandscape();
}

function geometry(canvas, land) {
  const nx = land.x.values.length, ny = land.y ? land.y.values.length : 1;
  const left = 64, right = 12, top = 12, bottom = 52;
  const cw = (canvas.width - left - right) / nx, ch = (canvas.height - top - bottom) / ny;
  // the fractional cell index of a value (the values are evenly spaced in a grid or a box)
  const index = (v, vals, n) => {
    const a = vals[0], b = vals[vals.length - 1];
    return n === 1 || b === a ? 0 : (v - a) / (b - a) * (n - 1);
  };
  return {
    nx, ny, left, top, cw, ch,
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
  const g = geometry(view, land);
  const quantity = $("quantity").value;
  const grid = land[quantity];
  const values = grid.flat().filter((v) => v !== null);
  const lo = Math.min(...values), hi = Math.max(...values);
  const scale = (v) => (hi > lo ? (v - lo) / (hi - lo) : 0.5);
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
  // the tried actions (coloured by label, squares for validation), the pending one, the best
  const r = state.status.categories.length;
  for (const t of land.tried) {
    const x = g.cx(t.x), y = g.cy(t.y === null ? 0 : t.y);
    ctx.fillStyle = labelColor(t.label, r);
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    if (t.phase === "validation") ctx.rect(x - 6, y - 6, 12, 12);
    else ctx.arc(x, y, 6.5, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
  }
  const star = (x, y) => {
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
  };
  star(g.cx(land.fixed[land.x.name]), g.cy(land.y ? land.fixed[land.y.name] : 0));
  if (land.pending) {
    const x = g.cx(land.pending.x), y = g.cy(land.pending.y === null ? 0 : land.pending.y);
    ctx.lineWidth = 3;
    ctx.strokeStyle = "#fff";
    ctx.beginPath(); ctx.arc(x, y, 11, 0, 2 * Math.PI); ctx.stroke();
    ctx.lineWidth = 1.5;
    ctx.strokeStyle = "#d0021b";
    ctx.beginPath(); ctx.arc(x, y, 11, 0, 2 * Math.PI); ctx.stroke();
  }
  // axes
  ctx.fillStyle = "#1d2733";
  ctx.font = "12px system-ui, sans-serif";
  ctx.textAlign = "center";
  const every = (n) => Math.max(1, Math.ceil(n / 8));
  land.x.values.forEach((v, c) => {
    if (c % every(g.nx)) return;
    ctx.fillText(fmt(v), g.left + (c + 0.5) * g.cw, g.top + g.ny * g.ch + 16);
  });
  ctx.font = "13px system-ui, sans-serif";
  ctx.fillText(land.x.name + (land.x.units ? ` (${land.x.units})` : ""), g.left + g.nx * g.cw / 2, view.height - 12);
  if (land.y) {
    ctx.font = "12px system-ui, sans-serif";
    ctx.textAlign = "right";
    land.y.values.forEach((v, rr) => {
      if (rr % every(g.ny)) return;
      ctx.fillText(fmt(v), g.left - 6, g.top + (g.ny - 1 - rr + 0.5) * g.ch + 4);
    });
    ctx.save();
    ctx.translate(14, g.top + g.ny * g.ch / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.font = "13px system-ui, sans-serif";
    ctx.fillText(land.y.name + (land.y.units ? ` (${land.y.units})` : ""), 0, 0);
    ctx.restore();
  }
  $("color-low").textContent = String(Number(lo.toPrecision(3)));
  $("color-high").textContent = String(Number(hi.toPrecision(3)));
  const others = Object.entries(land.fixed).filter(([n]) => n !== land.x.name && (!land.y || n !== land.y.name));
  $("landscape-note").textContent = `${quantity === "mean" ? "Posterior mean" : "Posterior standard deviation"} of ` +
    `the utility after ${land.num_trials} trials; outlined: the region of interest (dimmed outside). ` +
    (others.length ? "Other parameters at the best predicted action (star): " +
      others.map(([n, v]) => `${n} = ${fmt(v)}${units(n)}`).join(", ") + ". " : "Star: the best predicted action. ") +
    "Dots: tried actions by label (squares: validation)" + (land.pending ? "; ring: the pending suggestion." : ".");
  canvas.dataset.numTrials = String(land.num_trials);
  canvas.dataset.axes = land.x.name + "|" + (land.y ? land.y.name : "");
}

function hover(event) {
  const land = state.landscape, canvas = $("landscape");
  if (!land) return;
  const box = canvas.getBoundingClientRect();
  const g = geometry({width: box.width, height: box.height}, land);
  const c = Math.floor((event.clientX - box.left - g.left) / g.cw);
  const r = g.ny - 1 - Math.floor((event.clientY - box.top - g.top) / g.ch);
  if (c < 0 || c >= g.nx || r < 0 || r >= g.ny || land.mean[r][c] === null) {
    $("landscape-hover").textContent = "";
    return;
  }
  const where = `${land.x.name} ${fmt(land.x.values[c])}${units(land.x.name)}` +
    (land.y ? `, ${land.y.name} ${fmt(land.y.values[r])}${units(land.y.name)}` : "");
  $("landscape-hover").textContent = `${where}: mean ${fmt(land.mean[r][c])}, sd ${fmt(land.std[r][c])}, ` +
    (land.roi[r][c] ? "in" : "outside") + " the region of interest";
}

// ---------------------------------------------------------------- refresh and events
async function refresh() {
  try {
    state.status = await api("/api/status");
    renderHeader();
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
      if (s.num_trials !== state.shownTrials) await refresh();
    } catch (err) {
      showError("The server does not answer: " + err.message);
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
$("landscape").addEventListener("pointermove", hover);
$("landscape").addEventListener("pointerdown", hover);
window.addEventListener("resize", drawLandscape);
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
