// The dashboard: model selector, fleet list, map, drifter panel and time slider, wired to the
// public API. `window.driftlocDashboard` and `body[data-state]` expose the state to tests.

import { api, apiKey, setApiKey } from "./api.js";
import { LAND, confidenceColour, metastableColour, probabilityColour, regionFill } from "./geo.js";
import { FleetMap } from "./map.js";
import { fmtTime, renderCursor, renderPanel } from "./panel.js";
import { trackPoints } from "./track.js";

const REFRESH_MS = 30_000;
// shade choices beside the attractors (labels B_i never start with "@")
const METASTABLE = "@metastable";
const EXIT_7D = "@exit_7d";
const PLAY_MS = 120;
const $ = (sel) => document.querySelector(sel);

const state = {
  models: [],
  model: null,
  regions: null,
  cells: null, // the model's cells, fetched when a shading by absorption is first chosen
  shade: "",
  drifters: [],
  tracks: new Map(),
  predictions: new Map(), // drifter id -> prediction document, or {error} when none could be made
  selected: null,
  logs: [],
  cursor: -1,
  error: null,
};
window.driftlocDashboard = state;

const map = new FleetMap($("#map"), { onSelect: (id) => selectDrifter(id) });

function setStatus(text, kind = "ok") {
  const el = $("#status");
  el.textContent = text;
  el.dataset.kind = kind;
}

function showError(err) {
  state.error = err;
  document.body.dataset.state = err.needsKey ? "needs-key" : "error";
  setStatus(err.needsKey ? `The API refused the request (${err.status}): enter an operator API key.` : `Error: ${err.message}`, "error");
}

// ------------------------------------------------------------------- model selector

const windowOf = (m) => `${fmtTime(m.valid_from)} → ${fmtTime(m.valid_to)}`;
const regionOf = (m) => `${m.name} (${m.bbox.map((v) => v.toFixed(1)).join(", ")})`;

function fillSelect(select, options, keep) {
  select.replaceChildren(...options.map(([value, text]) => new Option(text, value)));
  if (options.some(([value]) => value === keep)) select.value = keep;
}

function refreshSelectors(preferred) {
  const models = state.models;
  const region = preferred ? regionOf(preferred) : $("#model-region").value;
  fillSelect($("#model-region"), [...new Set(models.map(regionOf))].map((r) => [r, r]), region);
  const here = models.filter((m) => regionOf(m) === $("#model-region").value);
  const depth = preferred ? String(preferred.depth) : $("#model-depth").value;
  fillSelect($("#model-depth"), [...new Set(here.map((m) => m.depth))].sort((a, b) => a - b).map((d) => [String(d), `${d} m`]), depth);
  const atDepth = here.filter((m) => String(m.depth) === $("#model-depth").value);
  const id = preferred ? preferred.id : $("#model-window").value;
  fillSelect($("#model-window"), atDepth.map((m) => [m.id, `${windowOf(m)}${m.status === "active" ? "" : " (inactive)"}`]), id);
}

async function chooseModel(model) {
  if (!model || model.id === state.model?.id) return;
  setStatus(`loading the regions of ${model.name} …`);
  const regions = await api.regions(model.id);
  state.model = model;
  state.regions = regions;
  state.cells = null;
  map.setRegions(regions);
  const metastable = regions.metastable
    ? [[METASTABLE, `metastable regions (${regions.metastable.k})`], [EXIT_7D, "P(leave in 7 d)"]]
    : [];
  // open edges: the probability of ever leaving the domain is one more shading ("outside")
  const leaves = regions.features.some((f) => (f.properties.domiciles ?? []).includes("outside"));
  const shades = [...regions.attractors, ...(leaves ? ["outside"] : [])];
  fillSelect($("#shade"), [["", "regions"], ...metastable, ...shades.map((a) => [a, shadeLabel(a)])], state.shade);
  await applyShade();
  document.body.dataset.modelId = model.id;
}

function onSelectorChange() {
  refreshSelectors(null);
  const model = state.models.find((m) => m.id === $("#model-window").value);
  chooseModel(model).then(() => updateStatus()).catch(showError);
}

async function applyShade() {
  state.shade = $("#shade").value;
  if (state.shade === METASTABLE) {
    map.shadeMetastable(state.regions.metastable);
  } else {
    if (state.shade && !state.cells) state.cells = await api.cells(state.model.id);
    if (state.shade === EXIT_7D) map.shadeExit(state.cells);
    else map.shadeCells(state.cells, state.shade);
  }
  renderLegend(state.regions, state.shade);
}

function legendRamp(ramp, low, high) {
  const row = document.createElement("div");
  row.className = "legend-row";
  const bar = document.createElement("span");
  bar.className = "ramp";
  bar.style.background = ramp.gradient();
  row.append(low, bar, high);
  return row;
}

const shadeLabel = (a) => (a === "outside" ? "P(leave the domain)" : `P(end in ${a})`);

function renderLegend(regions, shade) {
  const rows = regions.features.map(({ properties: p }) => {
    const row = document.createElement("div");
    row.className = "legend-row";
    row.dataset.label = p.label;
    const swatch = document.createElement("span");
    swatch.className = "swatch";
    swatch.style.background = regionFill(p);
    const text = p.kind === "excluded" ? "land / littoral" : `${p.label} ${p.kind}`;
    row.append(swatch, `${text} · ${p.cells}`);
    return row;
  });
  if (shade === METASTABLE) rows.push(...regions.metastable.features.map(({ id, properties: p }) => {
    const row = document.createElement("div");
    row.className = "legend-row";
    row.dataset.metastable = id;
    const swatch = document.createElement("span");
    swatch.className = "swatch";
    swatch.style.background = metastableColour(id);
    const figures = p.kind === "transition" ? ""
      : ` · retention ${p.retention.toFixed(2)}${p.outside ? " · drains out of the domain" : ""}`;
    row.append(swatch, `${p.label === "transition" ? "transition zone" : p.label} · ${p.cells}${figures}`);
    return row;
  }));
  else if (shade === EXIT_7D) rows.push(legendRamp(probabilityColour, "P(leave in 7 d) 0", "1"));
  else if (shade) rows.push(legendRamp(probabilityColour, `${shadeLabel(shade)} 0`, "1"));
  const ramp = legendRamp(confidenceColour, "posterior 0", "1");
  const circle = document.createElement("div");
  circle.className = "legend-row";
  circle.innerHTML = '<span class="swatch circle"></span>90 % credible region (circle of its area)';
  const predicted = document.createElement("div");
  predicted.className = "legend-row";
  predicted.innerHTML = '<span class="swatch predicted"></span>predicted 90 % region at the next surfacing'
    + ' (<span class="overdue-text">overdue: now</span>)';
  $("#legend").replaceChildren(...rows, ramp, circle, predicted);
  $("#legend").style.setProperty("--land", LAND);
}

// ------------------------------------------------------------------- fleet

// a drifter that declares a surfacing interval: its predicted position at its next expected
// surfacing (or now, once that has passed); a refused prediction is kept as its reason
const predictionOf = (d) => (d.due_at ? api.prediction(d.id).catch((err) => ({ error: err.message })) : null);

async function loadFleet() {
  const drifters = await api.drifters();
  const [tracks, predictions] = await Promise.all([
    Promise.all(drifters.map((d) => api.track(d.id))),
    Promise.all(drifters.map(predictionOf)),
  ]);
  state.drifters = drifters;
  state.tracks = new Map(drifters.map((d, i) => [d.id, tracks[i]]));
  state.predictions = new Map(drifters.map((d, i) => [d.id, predictions[i]]).filter(([, p]) => p));
  map.overdue = new Set(drifters.filter((d) => d.overdue).map((d) => d.id));
  for (const id of [...map.tracks.keys()]) if (!state.tracks.has(id)) map.removeTrack(id);
  for (const [id, feature] of state.tracks) map.setTrack(id, feature);
  for (const d of drifters) map.setPrediction(d.id, state.predictions.get(d.id)?.error ? null : state.predictions.get(d.id), d.overdue);
  renderFleetList();
  if (state.selected && state.tracks.has(state.selected)) await selectDrifter(state.selected, { keepCursor: true });
}

function renderFleetList() {
  const items = state.drifters.map((d) => {
    const li = document.createElement("li");
    li.dataset.drifterId = d.id;
    li.classList.toggle("selected", d.id === state.selected);
    const button = document.createElement("button");
    button.type = "button";
    const name = document.createElement("strong");
    name.textContent = d.id;
    const info = document.createElement("span");
    info.textContent = `${fmtTime(d.last_time)} · ${d.last_region ?? "—"}`;
    button.append(name, info);
    li.classList.toggle("overdue", Boolean(d.overdue));
    const next = surfacingNote(d, state.predictions.get(d.id));
    if (next) {
      const note = document.createElement("span");
      note.className = "surfacing";
      note.dataset.field = "surfacing";
      note.textContent = next;
      button.append(note);
    }
    button.addEventListener("click", () => selectDrifter(d.id));
    li.append(button);
    return li;
  });
  $("#drifter-list").replaceChildren(...items);
  if (!items.length) $("#drifter-list").textContent = "no drifter has posted a log yet";
}

/** One line on a drifter's next surfacing: when it is due (or since when overdue) and the area
 * of the predicted 90 % region at that time (or now), or why there is no prediction. */
function surfacingNote(d, prediction) {
  if (!d.due_at) return "";
  const head = d.overdue ? `overdue since ${fmtTime(d.overdue_at)}` : `due ${fmtTime(d.due_at)}`;
  if (!prediction) return head;
  if (prediction.error) return `${head} · no prediction: ${prediction.error}`;
  const at = prediction.predictions[0];
  const r90 = at.regions.find((r) => r.level === 0.9);
  return `${head} · 90 % region at ${fmtTime(at.time)}: ${r90.area_km2.toFixed(0)} km²`;
}

async function selectDrifter(id, { keepCursor = false } = {}) {
  const drifter = state.drifters.find((d) => d.id === id);
  if (!drifter) return;
  const previous = state.cursor;
  state.selected = id;
  map.select(id);
  for (const li of document.querySelectorAll("#drifter-list li")) li.classList.toggle("selected", li.dataset.drifterId === id);
  const panel = $("#panel");
  panel.dataset.state = "loading";
  try {
    state.logs = await api.logs(id);
  } catch (err) {
    showError(err);
    return;
  }
  if (state.selected !== id) return; // another drifter was clicked meanwhile
  renderPanel(panel, { drifter, logs: state.logs, onClose: () => deselect() });
  const points = trackPoints(state.tracks.get(id));
  const slider = $("#time-slider");
  slider.max = Math.max(points.length - 1, 0);
  slider.disabled = points.length < 2;
  $("#play").disabled = points.length < 2;
  setCursor(keepCursor && previous >= 0 && previous < points.length ? previous : points.length - 1);
  panel.dataset.state = "ready";
}

function deselect() {
  stopPlaying();
  state.selected = null;
  state.cursor = -1;
  map.select(null);
  $("#panel").hidden = true;
  $("#time-slider").disabled = true;
  $("#play").disabled = true;
  $("#slider-time").textContent = "select a drifter";
  renderFleetList();
}

// ------------------------------------------------------------------- time slider

function setCursor(index) {
  const points = trackPoints(state.tracks.get(state.selected));
  state.cursor = index;
  $("#time-slider").value = Math.max(index, 0);
  map.setCursor(index);
  const point = points[index];
  $("#slider-time").textContent = point ? `${fmtTime(point.time)} · ${index + 1}/${points.length}` : "no track points";
  renderCursor($("#panel"), point);
}

let playing = null;
function stopPlaying() {
  clearInterval(playing);
  playing = null;
  $("#play").textContent = "▶";
}

function togglePlay() {
  if (playing) return stopPlaying();
  const slider = $("#time-slider");
  if (Number(slider.value) >= Number(slider.max)) setCursor(0);
  $("#play").textContent = "❚❚";
  playing = setInterval(() => {
    const next = Number(slider.value) + 1;
    if (next > Number(slider.max)) return stopPlaying();
    setCursor(next);
  }, PLAY_MS);
}

// ------------------------------------------------------------------- start

function updateStatus() {
  const n = state.drifters.length;
  setStatus(`${n} drifter${n === 1 ? "" : "s"} · model ${state.model?.name ?? "—"} · updated ${new Date().toISOString().slice(11, 19)}Z`);
}

async function load() {
  document.body.dataset.state = "loading";
  state.error = null;
  setStatus("loading …");
  state.models = await api.models();
  if (!state.models.length) {
    setStatus("no model is registered yet (POST /models)", "error");
    document.body.dataset.state = "no-model";
    return;
  }
  const newest = [...state.models].reverse().find((m) => m.status === "active") ?? state.models.at(-1);
  const current = state.models.find((m) => m.id === state.model?.id);
  refreshSelectors(current ?? newest);
  await chooseModel(current ?? newest);
  await loadFleet();
  updateStatus();
  document.body.dataset.state = "ready";
}

const reload = () => load().catch(showError);

$("#api-key").value = apiKey();
$("#key-form").addEventListener("submit", (evt) => {
  evt.preventDefault();
  setApiKey($("#api-key").value.trim());
  reload();
});
for (const sel of ["#model-region", "#model-depth", "#model-window"]) $(sel).addEventListener("change", onSelectorChange);
$("#refresh").addEventListener("click", reload);
$("#fit").addEventListener("click", () => map.fit());
$("#shade").addEventListener("change", () => applyShade().catch(showError));
$("#time-slider").addEventListener("input", (evt) => setCursor(Number(evt.target.value)));
$("#play").addEventListener("click", togglePlay);
setInterval(() => {
  if (document.body.dataset.state === "ready" && !playing) loadFleet().then(updateStatus).catch(showError);
}, REFRESH_MS);
reload();
