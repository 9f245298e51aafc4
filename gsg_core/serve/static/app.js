// gsg map page: the floor plan (SVG from /objects and /graph), queries, a rendered view and the
// change log from /events. Plain JS, nothing loaded from elsewhere.
"use strict";

const SVG = "http://www.w3.org/2000/svg";
const TOKEN = new URLSearchParams(location.search).get("token");
const CATEGORIES = ["Asset", "Ordinary", "Standalone"];
const $ = (id) => document.getElementById(id);

const state = { objects: [], graph: null, selected: null, hits: [], lastFrame: null,
                version: null, refreshTimer: null, viewTimer: null, viewUrl: null, viewSeq: 0 };

// -- requests ---------------------------------------------------------------------------------
function url(path, params = {}) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== null && v !== undefined) q.set(k, v);
  if (TOKEN) q.set("token", TOKEN);
  const s = q.toString();
  return s ? `${path}?${s}` : path;
}

async function getJson(path, params) {
  const r = await fetch(url(path, params));
  const body = await r.json().catch(() => ({ error: `HTTP ${r.status}` }));
  if (!r.ok) throw new Error(body.error || `HTTP ${r.status}`);
  return body;
}

// -- the map ----------------------------------------------------------------------------------
async function refresh() {
  try {
    const [health, objects, graph] = await Promise.all(
      [getJson("/health"), getJson("/objects"), getJson("/graph")]);
    state.objects = objects;
    state.graph = graph;
    showStatus(health);
    if (health.last_frame !== null && state.lastFrame === null) setFrame(health.last_frame);
    drawPlan();
    drawTable();
    const version = health.map ? health.map.version : null;
    select(state.selected, { keepView: version === state.version });
    state.version = version;
  } catch (e) {
    $("status").textContent = `waiting for the map: ${e.message}`;
  }
}

function scheduleRefresh() {
  if (state.refreshTimer) return;
  state.refreshTimer = setTimeout(() => { state.refreshTimer = null; refresh(); }, 1000);
}

function showStatus(h) {
  const m = h.map;
  const parts = [h.phase];
  if (h.command) parts.push(`gsg ${h.command}`);
  if (m) parts.push(`${m.n_objects} objects`, `${m.n_gaussians} Gaussians`,
                    m.saved ? "saved map" : `after frame ${m.frame_index}`, `version ${m.version}`);
  $("status").textContent = parts.join(" · ");
}

function parents() {
  const p = new Map();
  if (!state.graph) return p;
  for (const l of state.graph.links) p.set(l.source, { id: l.target, relation: l.relation });
  return p;
}

function catClass(c) { return CATEGORIES.includes(c) ? `cat-${c}` : "cat-none"; }

function el(name, attrs = {}, text = null) {
  const e = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== null) e.textContent = text;
  return e;
}

// world (x right, y forward, z up; metres) seen from above: SVG x = world x, SVG y = -world y
function drawPlan() {
  const svg = $("plan");
  svg.replaceChildren();
  const boxed = state.objects.filter((o) => o.bbox_min && o.bbox_max);
  if (!boxed.length) return;
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const o of boxed) {
    x0 = Math.min(x0, o.bbox_min[0]); x1 = Math.max(x1, o.bbox_max[0]);
    y0 = Math.min(y0, o.bbox_min[1]); y1 = Math.max(y1, o.bbox_max[1]);
  }
  const m = 0.05 * Math.max(x1 - x0, y1 - y0, 0.5);
  svg.setAttribute("viewBox", `${x0 - m} ${-y1 - m} ${x1 - x0 + 2 * m} ${y1 - y0 + 2 * m}`);
  svg.setAttribute("preserveAspectRatio", "xMidYMid meet");
  const defs = el("defs");
  const marker = el("marker", { id: "arrow", viewBox: "0 0 10 10", refX: "9", refY: "5",
                                markerWidth: "6", markerHeight: "6", orient: "auto" });
  marker.appendChild(el("path", { d: "M0,0 L10,5 L0,10 z", fill: "#444" }));
  defs.appendChild(marker);
  svg.appendChild(defs);
  // assets first, so the objects standing on them are drawn on top
  const order = [...boxed].sort((a, b) => (b.category === "Asset") - (a.category === "Asset")
                                          || (b.bbox_max[0] - b.bbox_min[0]) * (b.bbox_max[1] - b.bbox_min[1])
                                           - (a.bbox_max[0] - a.bbox_min[0]) * (a.bbox_max[1] - a.bbox_min[1]));
  const boxes = el("g", { class: "boxes" });
  for (const o of order) {
    const r = el("rect", {
      id: `obj-${o.id}`, "data-id": String(o.id), "data-selected": "false",
      class: `obj ${catClass(o.category)}`, x: o.bbox_min[0], y: -o.bbox_max[1],
      width: Math.max(o.bbox_max[0] - o.bbox_min[0], 1e-3),
      height: Math.max(o.bbox_max[1] - o.bbox_min[1], 1e-3), "vector-effect": "non-scaling-stroke",
    });
    r.appendChild(el("title", {}, `${o.label} #${o.id} (${o.category ?? "not classified"})`));
    r.addEventListener("click", () => select(o.id));
    boxes.appendChild(r);
  }
  svg.appendChild(boxes);
  const centre = new Map(boxed.filter((o) => o.center).map((o) => [o.id, o.center]));
  const edges = el("g", { class: "edges" });
  for (const [child, p] of parents()) {
    if (p.relation !== "on" || !centre.has(child) || !centre.has(p.id)) continue;
    const a = centre.get(child), b = centre.get(p.id);
    edges.appendChild(el("line", { class: "edge-on", x1: a[0], y1: -a[1], x2: b[0], y2: -b[1],
                                   "vector-effect": "non-scaling-stroke" }));
  }
  svg.appendChild(edges);
  const labels = el("g", { class: "labels" });
  const size = 0.025 * Math.max(x1 - x0, y1 - y0, 0.5);
  for (const o of boxed) {
    if (!o.center) continue;
    labels.appendChild(el("text", { class: "label", x: o.center[0], y: -o.center[1],
                                    "font-size": size, "text-anchor": "middle" },
                          `${o.label} #${o.id}`));
  }
  svg.appendChild(labels);
}

function drawTable() {
  const body = $("objects").querySelector("tbody");
  body.replaceChildren();
  const par = parents();
  const byId = new Map(state.objects.map((o) => [o.id, o]));
  for (const o of state.objects) {
    const tr = document.createElement("tr");
    tr.dataset.id = String(o.id);
    const p = par.get(o.id);
    const on = p && p.relation === "on" && byId.has(p.id) ? `${byId.get(p.id).label} #${p.id}` : "";
    for (const v of [o.id, o.label, o.category ?? "—", o.n_gaussians, on]) {
      const td = document.createElement("td");
      td.textContent = String(v);
      tr.appendChild(td);
    }
    tr.addEventListener("click", () => select(o.id));
    body.appendChild(tr);
  }
}

// -- selection and the rendered view ----------------------------------------------------------
function select(id, { keepView = false } = {}) {
  const known = state.objects.some((o) => o.id === id);
  state.selected = known ? id : null;
  const hitIds = new Set(state.hits.map((h) => h.id));
  for (const r of $("plan").querySelectorAll("rect.obj")) {
    const rid = Number(r.dataset.id);
    r.setAttribute("data-selected", String(rid === state.selected));
    r.classList.toggle("selected", rid === state.selected);
    r.classList.toggle("hit", hitIds.has(rid) && rid !== state.selected);
  }
  for (const tr of $("objects").querySelectorAll("tbody tr")) {
    tr.classList.toggle("selected", Number(tr.dataset.id) === state.selected);
  }
  if (!keepView || state.selected !== null) scheduleView();
}

function setFrame(k) {
  state.lastFrame = k;
  $("frame").value = String(k);
}

function scheduleView() {
  clearTimeout(state.viewTimer);
  state.viewTimer = setTimeout(loadView, 150);
}

// a camera-to-world pose (OpenCV camera: x right, y down, z forward) that looks at object o from
// the side of the room's middle and from above, far enough to see all of it
function lookAt(o) {
  const c = o.center;
  const size = Math.hypot(...o.bbox_max.map((v, i) => v - o.bbox_min[i]));
  const centres = state.objects.filter((x) => x.center).map((x) => x.center);
  let dx = centres.reduce((s, x) => s + x[0], 0) / centres.length - c[0];
  let dy = centres.reduce((s, x) => s + x[1], 0) / centres.length - c[1];
  const n = Math.hypot(dx, dy);
  [dx, dy] = n > 1e-6 ? [dx / n, dy / n] : [1, 0];
  const d = Math.max(1.0, 1.8 * size);
  const eye = [c[0] + dx * d, c[1] + dy * d, c[2] + 0.7 * d];
  const unit = (v) => { const l = Math.hypot(...v); return v.map((x) => x / l); };
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                           a[0] * b[1] - a[1] * b[0]];
  const fwd = unit(c.map((v, i) => v - eye[i]));
  const right = unit(cross(fwd, [0, 0, 1]));
  const down = cross(fwd, right);
  return [0, 1, 2].map((i) => [right[i], down[i], fwd[i], eye[i]]).concat([[0, 0, 0, 1]]);
}

// views can finish out of order (a slow first render, a quick one after it): only the newest
// request may change the image, so the view always shows what was asked for last
async function loadView() {
  const seq = ++state.viewSeq;
  const frame = Number($("frame").value);
  const mode = $("render-mode").value;
  const obj = state.objects.find((o) => o.id === state.selected && o.center && o.bbox_min);
  const look = $("look").checked && obj !== undefined;
  try {
    const r = look
      ? await fetch(url("/render"), { method: "POST", headers: { "Content-Type": "application/json" },
                                      body: JSON.stringify({ pose: lookAt(obj), mode, width: 400,
                                                             highlight: state.selected }) })
      : await fetch(url("/render", { frame, mode, highlight: state.selected }));
    if (!r.ok) {
      const body = await r.json().catch(() => ({}));
      throw new Error(body.error || `HTTP ${r.status}`);
    }
    const blob = await r.blob();
    if (seq !== state.viewSeq) return;
    if (state.viewUrl) URL.revokeObjectURL(state.viewUrl);
    state.viewUrl = URL.createObjectURL(blob);
    $("view").src = state.viewUrl;
    $("view").dataset.frame = look ? "" : String(frame);
    $("view").dataset.highlight = state.selected === null ? "" : String(state.selected);
    $("view-note").textContent = state.selected === null ? ""
      : `object #${state.selected} tinted${look ? ", seen from beside it" : ""}`;
  } catch (e) {
    if (seq === state.viewSeq) $("view-note").textContent = `no view: ${e.message}`;
  }
}

// -- queries ----------------------------------------------------------------------------------
async function runQuery(ev) {
  ev.preventDefault();
  const q = $("query").value.trim();
  if (!q) return;
  const list = $("answers");
  list.replaceChildren();
  $("query-note").textContent = "…";
  try {
    const res = await getJson("/query", { q, mode: $("mode").value, k: 5 });
    state.hits = res.results;
    const parsed = res.parsed && res.parsed.anchor
      ? `target “${res.parsed.target}” on “${res.parsed.anchor}”. ` : "";
    $("query-note").textContent = parsed + (res.note || "") + (res.results.length ? "" : "no objects");
    for (const h of res.results) {
      const li = document.createElement("li");
      li.dataset.id = String(h.id);
      const on = h.parent ? ` on ${h.parent_label} #${h.parent}` : "";
      li.textContent = `${h.label} #${h.id}${on} — score ${h.score.toFixed(3)}`;
      li.addEventListener("click", () => select(h.id));
      list.appendChild(li);
    }
    select(res.results.length ? res.results[0].id : null);
  } catch (e) {
    state.hits = [];
    $("query-note").textContent = `error: ${e.message}`;
    select(null);
  }
}

// -- live events ------------------------------------------------------------------------------
function logLine(text) {
  const li = document.createElement("li");
  li.textContent = `${new Date().toLocaleTimeString()} ${text}`;
  const log = $("log");
  log.appendChild(li);
  while (log.children.length > 500) log.firstChild.remove();
  log.scrollTop = log.scrollHeight;
}

function fmt(v) { return v ? `(${v.map((x) => x.toFixed(2)).join(", ")})` : ""; }

function listen() {
  const es = new EventSource(url("/events"));
  const on = (kind, f) => es.addEventListener(kind, (e) => f(JSON.parse(e.data)));
  on("run_started", (d) => logLine(`gsg ${d.command} started`));
  on("frame", (d) => {
    $("status").textContent = `mapping · frame ${d.frame_index} · ${d.n_objects} objects · ` +
                              `${d.n_gaussians} Gaussians`;
    if ($("follow").checked) { setFrame(d.frame_index); scheduleView(); }
    scheduleRefresh();
  });
  on("map_saved", (d) => { logLine(d.final ? "map saved (final)" : "checkpoint saved"); scheduleRefresh(); });
  on("change", (d) => {
    const prev = d.previous_center ? ` from ${fmt(d.previous_center)}` : "";
    logLine(`${d.type} ${d.label} #${d.object_id}${prev} ${fmt(d.center)} at frame ${d.frame}`);
    scheduleRefresh();
  });
  on("run_finished", (d) => { logLine(d.ok ? "run finished" : "run failed"); scheduleRefresh(); });
  es.onerror = () => { $("status").textContent = "event stream lost, retrying…"; };
}

$("query-form").addEventListener("submit", runQuery);
$("frame").addEventListener("change", () => { $("follow").checked = false; scheduleView(); });
$("render-mode").addEventListener("change", scheduleView);
$("look").addEventListener("change", scheduleView);
refresh();
listen();
