// The SVG map: the model's regions (land = excluded cells, the coastline), every drifter's
// track coloured by posterior, its last position and the 90 % credible region, pan and zoom.
// Drawn elements carry data-* attributes (data-role, data-drifter-id, data-label) for tests.

import {
  circleRadiusKm, confidenceColour, makeProjection, metastableColour, multiPolygonPath, probabilityColour, regionFill,
} from "./geo.js";
import { logRuns, trackNotes, trackPoints } from "./track.js";

const SVG_NS = "http://www.w3.org/2000/svg";
const MARKER_PX = 6;
const CURSOR_PX = 5;
const START_PX = 3;

function svgEl(name, attrs = {}, parent = null) {
  const el = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (parent) parent.append(el);
  return el;
}

function regionTitle({ label, kind, cells, absorption }) {
  const probs = Object.entries(absorption).map(([a, p]) => `P(${a}) ${p.toFixed(2)}`).join(", ");
  const what = kind === "excluded" ? "land / littoral (excluded)" : `${kind} ${label}`;
  return `${what} · ${cells} cells${probs ? ` · mean ${probs}` : ""}`;
}

export class FleetMap {
  constructor(svg, { onSelect }) {
    this.svg = svg;
    this.onSelect = onSelect;
    this.proj = null;
    this.home = null;
    this.view = null;
    this.tracks = new Map(); // drifter id -> {feature, group, marker, credible}
    this.predictions = new Map(); // drifter id -> {doc, overdue}
    this.overdue = new Set(); // drifter ids whose marker is marked overdue (set before setTrack)
    this.selected = null;
    this.cursorIndex = -1;
    const root = svgEl("g", { class: "root" }, svg);
    this.layers = Object.fromEntries(
      ["cells", "regions", "predicted", "credible", "tracks", "markers", "cursor"].map((name) => [name, svgEl("g", { class: name }, root)]),
    );
    this.#enablePanZoom();
  }

  // ----------------------------------------------------------------- regions and view

  setRegions(collection) {
    this.proj = makeProjection(collection.bbox);
    this.layers.regions.replaceChildren();
    this.shadeCells(null, null);
    for (const { properties, geometry } of collection.features) {
      const path = svgEl("path", {
        d: multiPolygonPath(geometry.coordinates, this.proj),
        fill: regionFill(properties),
        class: `region ${properties.kind}`,
        "data-role": "region",
        "data-label": properties.label,
        "data-kind": properties.kind,
      }, this.layers.regions);
      svgEl("title", {}, path).textContent = regionTitle(properties);
    }
    const [w, s, e, n] = collection.bbox;
    const [x0, y0] = this.proj.forward(w, n);
    const [x1, y1] = this.proj.forward(e, s);
    this.home = { x: x0, y: y0, w: x1 - x0, h: y1 - y0 };
    this.fit();
    for (const id of [...this.tracks.keys()]) this.setTrack(id, this.tracks.get(id).feature);
    for (const [id, { doc, overdue }] of [...this.predictions]) this.setPrediction(id, doc, overdue);
    this.setCursor(this.cursorIndex); // in the new projection
  }

  /** Shade by the metastable regions: one outline per region of the regions collection's
   * `metastable` layer (and the transition zone), over the classes. */
  shadeMetastable(layer) {
    this.layers.cells.replaceChildren();
    this.svg.classList.toggle("shade-cells", Boolean(layer));
    if (!layer || !this.proj) return;
    for (const { id, geometry, properties: p } of layer.features) {
      const colour = metastableColour(id);
      const path = svgEl("path", {
        d: multiPolygonPath(geometry.coordinates, this.proj),
        fill: colour,
        stroke: colour,
        class: "metastable",
        "data-role": "metastable",
        "data-region": id,
      }, this.layers.cells);
      const figures = p.kind === "transition" ? "" : ` · retention ${p.retention.toFixed(3)} per step · `
        + `P(leave in 7 d) ${p.exit_probability["7d"].toFixed(2)} · residence ${p.residence_days === null ? "never left" : `${p.residence_days.toFixed(1)} d`}`;
      svgEl("title", {}, path).textContent = `${p.label} · ${p.cells} cells${figures}`;
    }
  }

  /** Shade every water cell by its probability of leaving the domain within 7 days. */
  shadeExit(cells) {
    this.layers.cells.replaceChildren();
    this.svg.classList.toggle("shade-cells", true);
    if (!this.proj) return;
    for (const { id, geometry, properties: p } of cells.features) {
      const colour = probabilityColour(p.exit_7d ?? 0);
      const path = svgEl("path", {
        d: multiPolygonPath([geometry.coordinates], this.proj),
        fill: colour, stroke: colour, class: "cell", "data-role": "cell", "data-cell": id,
      }, this.layers.cells);
      const region = p.metastable_region === null ? "transition zone" : `M${p.metastable_region}`;
      svgEl("title", {}, path).textContent = `cell ${id} · ${region} · P(leave in 7 d) ${(p.exit_7d ?? 0).toFixed(2)}`;
    }
  }

  /** Shade every water cell by its probability of ending in `attractor` (a cells collection of
   * the API); without `attractor`, back to the region colours. */
  shadeCells(cells, attractor) {
    this.layers.cells.replaceChildren();
    this.svg.classList.toggle("shade-cells", Boolean(attractor));
    if (!attractor || !this.proj) return;
    for (const { id, geometry, properties: p } of cells.features) {
      const colour = probabilityColour(p.absorption[attractor] ?? 0);
      const path = svgEl("path", {
        d: multiPolygonPath([geometry.coordinates], this.proj),
        fill: colour,
        stroke: colour, // hides the anti-aliasing seams between neighbouring cells
        class: "cell",
        "data-role": "cell",
        "data-cell": id,
      }, this.layers.cells);
      const probs = Object.entries(p.absorption).map(([a, v]) => `P(${a}) ${v.toFixed(2)}`).join(", ");
      const steps = p.time_to_absorption === null ? "" : ` · ${p.time_to_absorption.toFixed(1)} steps to an attractor`;
      svgEl("title", {}, path).textContent = `cell ${id} · ${p.label} · ${probs}${steps}`;
    }
  }

  fit() {
    if (this.home) this.#setView({ ...this.home });
  }

  #setView(view) {
    this.view = view;
    this.svg.setAttribute("viewBox", `${view.x} ${view.y} ${view.w} ${view.h}`);
    this.#scaleSymbols();
  }

  /** Map units (km) per screen pixel. */
  #unitsPerPx() {
    const rect = this.svg.getBoundingClientRect();
    if (!this.view || !rect.width || !rect.height) return 1;
    return Math.max(this.view.w / rect.width, this.view.h / rect.height);
  }

  #scaleSymbols() {
    const u = this.#unitsPerPx();
    for (const m of this.layers.markers.querySelectorAll("circle")) m.setAttribute("r", MARKER_PX * u);
    for (const c of this.layers.cursor.querySelectorAll("circle.cursor")) c.setAttribute("r", CURSOR_PX * u);
    for (const c of this.layers.tracks.querySelectorAll("circle.start")) c.setAttribute("r", START_PX * u);
    for (const t of this.layers.markers.querySelectorAll("text")) {
      t.setAttribute("font-size", 12 * u);
      t.setAttribute("dx", 9 * u);
      t.setAttribute("dy", 4 * u);
    }
  }

  #enablePanZoom() {
    const toMap = (evt) => {
      const p = new DOMPoint(evt.clientX, evt.clientY).matrixTransform(this.svg.getScreenCTM().inverse());
      return [p.x, p.y];
    };
    this.svg.addEventListener("wheel", (evt) => {
      if (!this.view) return;
      evt.preventDefault();
      const [mx, my] = toMap(evt);
      const k = Math.exp(Math.sign(evt.deltaY) * 0.15);
      const v = this.view;
      this.#setView({ x: mx - (mx - v.x) * k, y: my - (my - v.y) * k, w: v.w * k, h: v.h * k });
    }, { passive: false });
    let drag = null;
    this.svg.addEventListener("pointerdown", (evt) => {
      if (!this.view || evt.button !== 0) return;
      drag = { start: toMap(evt), view: { ...this.view }, id: evt.pointerId, moved: false };
    });
    this.svg.addEventListener("pointermove", (evt) => {
      if (!drag || evt.pointerId !== drag.id) return;
      const [mx, my] = toMap(evt);
      const dx = mx - drag.start[0];
      const dy = my - drag.start[1];
      if (!drag.moved && Math.hypot(dx, dy) < 2 * this.#unitsPerPx()) return;
      if (!drag.moved) this.svg.setPointerCapture(drag.id);
      drag.moved = true;
      this.#setView({ ...this.view, x: this.view.x - dx, y: this.view.y - dy });
    });
    const end = () => { drag = null; };
    this.svg.addEventListener("pointerup", end);
    this.svg.addEventListener("pointercancel", end);
    new ResizeObserver(() => this.#scaleSymbols()).observe(this.svg);
  }

  // ----------------------------------------------------------------- drifters

  /** Draw (or redraw) one drifter's stitched track (a GeoJSON Feature of the API). */
  setTrack(drifterId, feature) {
    this.removeTrack(drifterId);
    const entry = { feature, points: trackPoints(feature) };
    this.tracks.set(drifterId, entry);
    if (!this.proj || entry.points.length === 0) return;
    const xy = entry.points.map((p) => this.proj.forward(p.lon, p.lat));
    entry.xy = xy;
    const group = svgEl("g", { class: "track", "data-role": "track", "data-drifter-id": drifterId,
      "data-points": entry.points.length }, this.layers.tracks);
    // one line per log: logs whose times overlap are interleaved in the stitched track
    for (const { logId, indices } of logRuns(entry.points)) {
      const run = svgEl("g", { class: "log-run", "data-role": "log-run", "data-log-id": logId,
        "data-points": indices.length }, group);
      svgEl("polyline", { class: "casing", points: indices.map((i) => xy[i].join(",")).join(" ") }, run);
      for (let k = 1; k < indices.length; k++) {
        const [a, b] = [indices[k - 1], indices[k]];
        // data-index: the track point the segment ends at (the cursor fades the later ones)
        // a segment into the outside state (the track left the domain) or through a held matrix
        // (the log past its model's time) is dashed: see dashboard.css
        const kind = entry.points[b].outside ? " outside" : entry.points[b].held ? " held" : "";
        svgEl("line", { class: `segment${kind}`, "data-index": b, x1: xy[a][0], y1: xy[a][1], x2: xy[b][0],
          y2: xy[b][1], stroke: confidenceColour(entry.points[b].posterior) }, run);
      }
    }
    svgEl("circle", { class: "start", "data-role": "start", cx: xy[0][0], cy: xy[0][1] }, group);
    const last = entry.points.at(-1);
    const [lx, ly] = xy.at(-1);
    entry.credible = svgEl("circle", { class: "credible", "data-role": "credible", "data-drifter-id": drifterId,
      cx: lx, cy: ly, r: circleRadiusKm(last.credible_area_km2) }, this.layers.credible);
    const notes = trackNotes(feature);
    const late = this.overdue.has(drifterId) ? " overdue" : "";
    const marker = svgEl("g", { class: `marker${last.outside ? " left-domain" : ""}${late}`, "data-role": "marker",
      "data-drifter-id": drifterId, "data-outside": String(last.outside), "data-overdue": String(Boolean(late)),
      tabindex: 0, role: "button",
      "aria-label": `drifter ${drifterId}` }, this.layers.markers);
    svgEl("circle", { cx: lx, cy: ly, fill: confidenceColour(last.posterior) }, marker);
    svgEl("text", { x: lx, y: ly }, marker).textContent = `${drifterId}${last.outside ? " (left)" : ""}${late ? " (overdue)" : ""}`;
    svgEl("title", {}, marker).textContent = [`${drifterId} · ${last.time} · posterior ${last.posterior.toFixed(2)}`,
      notes.left, ...notes.held].filter(Boolean).join(" · ");
    const select = (evt) => { evt.stopPropagation(); this.onSelect(drifterId); };
    marker.addEventListener("click", select);
    group.addEventListener("click", select);
    marker.addEventListener("keydown", (evt) => { if (evt.key === "Enter" || evt.key === " ") select(evt); });
    entry.group = group;
    entry.marker = marker;
    this.#scaleSymbols();
    this.#styleSelection();
  }

  /** Draw (or redraw) a drifter's predicted 90 % region (a `GET /drifters/{id}/prediction`
   * document, its first time), marked overdue when the drifter is; `null` removes it. */
  setPrediction(drifterId, doc, overdue = false) {
    for (const el of this.layers.predicted.querySelectorAll(`[data-drifter-id="${CSS.escape(drifterId)}"]`)) el.remove();
    this.predictions.delete(drifterId);
    const at = doc?.predictions?.[0];
    const region = at?.regions.find((r) => r.level === 0.9);
    if (!region) return;
    this.predictions.set(drifterId, { doc, overdue });
    if (!this.proj || !region.polygon?.coordinates.length) return;
    const path = svgEl("path", { d: multiPolygonPath(region.polygon.coordinates, this.proj),
      class: `predicted${overdue ? " overdue" : ""}`, "data-role": "prediction", "data-drifter-id": drifterId,
      "data-time": at.time, "data-area-km2": region.area_km2.toFixed(1) }, this.layers.predicted);
    const left = at.outside_probability >= 0.005 ? ` · left the domain ${(100 * at.outside_probability).toFixed(0)} %` : "";
    svgEl("title", {}, path).textContent = `${drifterId}${overdue ? " (overdue)" : ""}: predicted 90 % region at `
      + `${at.time.replace("T", " ")} · ${region.area_km2.toFixed(0)} km²${left}`;
  }

  removeTrack(drifterId) {
    const entry = this.tracks.get(drifterId);
    if (!entry) return;
    for (const el of [entry.group, entry.marker, entry.credible]) el?.remove();
    this.tracks.delete(drifterId);
  }

  select(drifterId) {
    this.selected = drifterId;
    this.#styleSelection();
    const entry = this.tracks.get(drifterId);
    this.setCursor(entry ? entry.points.length - 1 : -1);
  }

  #styleSelection() {
    for (const [id, entry] of this.tracks) {
      const on = id === this.selected;
      entry.group?.classList.toggle("selected", on);
      entry.marker?.classList.toggle("selected", on);
      entry.credible?.classList.toggle("selected", on);
      if (on) {
        entry.group?.parentNode.append(entry.group);
        entry.marker?.parentNode.append(entry.marker);
      }
    }
  }

  /** Put the time cursor of the selected track on point `index`: a ring there, its credible
   * region, and the part of the track after it faded. */
  setCursor(index) {
    this.cursorIndex = index;
    this.layers.cursor.replaceChildren();
    const entry = this.tracks.get(this.selected);
    if (!entry?.xy || index < 0) return;
    for (const seg of entry.group.querySelectorAll("line.segment")) {
      seg.classList.toggle("future", Number(seg.dataset.index) > index);
    }
    const [x, y] = entry.xy[index];
    const p = entry.points[index];
    svgEl("circle", { class: "cursor-credible", "data-role": "cursor-credible", cx: x, cy: y,
      r: circleRadiusKm(p.credible_area_km2) }, this.layers.cursor);
    svgEl("circle", { class: "cursor", "data-role": "cursor", "data-index": index, cx: x, cy: y }, this.layers.cursor);
    this.#scaleSymbols();
  }
}
