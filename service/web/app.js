// The page at /: lists the maps, draws the selected one from its JSON snapshot (redrawn when its
// version changes), and plans on it by clicking. It calls the public API as any client does,
// with the API key typed in (kept in this tab's sessionStorage) as Authorization: Bearer.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const KEY_STORAGE = "tgng.apiKey";
const POLL_MS = 1500;
const REACHABLE_PATH = "/v1/maps/{map_id}/reachable";

const state = {
  key: sessionStorage.getItem(KEY_STORAGE) || "",
  maps: [],
  mapId: null,
  map: null, // the selected map's public record
  graph: null, // {version, name, sensorDim, nodes: [[x, y]], edges: [{source, target, experience}]}
  start: null,
  goal: null,
  regions: [],
  plan: null,
  reachable: null,
  hasReachable: false,
  errors: {}, // source -> message; every source's last failure until it succeeds again
  planSeq: 0,
  reachableSeq: 0,
  timer: null,
  polling: false,
};

const $ = (id) => document.getElementById(id);

// ---------------------------------------------------------------- the API

class ApiError extends Error {
  constructor(status, problem) {
    const code = problem.code ? ` ${problem.code}` : "";
    super(`${problem.title || "Error"} (${status}${code}): ${problem.detail || ""}`.trim());
    this.status = status;
    this.problem = problem;
  }
}

async function api(path, { method = "GET", body } = {}) {
  const headers = { Accept: "application/json, application/problem+json" };
  if (state.key) headers.Authorization = `Bearer ${state.key}`;
  const init = { method, headers };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(path.replace(/^\//, ""), init); // relative: works under a prefix
  } catch (exc) {
    throw new Error(`the service did not answer (${exc.message})`);
  }
  if (!response.ok) {
    let problem;
    try {
      problem = await response.json();
    } catch {
      problem = { title: response.statusText, detail: await response.text().catch(() => "") };
    }
    const error = new ApiError(response.status, problem);
    if (response.status === 401) error.message += " — enter an API key above.";
    throw error;
  }
  return response;
}

// ---------------------------------------------------------------- errors

function setError(source, error) {
  if (error) state.errors[source] = error.message || String(error);
  else delete state.errors[source];
  const messages = Object.values(state.errors);
  const box = $("error");
  box.hidden = messages.length === 0;
  box.replaceChildren(...messages.map((m) => Object.assign(document.createElement("p"), { textContent: m })));
}

// ---------------------------------------------------------------- maps list and polling

function renderMaps() {
  const rows = state.maps.map((m) => {
    const tr = document.createElement("tr");
    tr.dataset.mapId = m.id;
    if (m.id === state.mapId) tr.classList.add("selected");
    for (const value of [m.id, m.name, m.nodes, m.edges, m.steps, m.version]) {
      const td = document.createElement("td");
      td.textContent = typeof value === "number" ? value.toLocaleString("en") : value;
      if (typeof value === "string") td.title = value; // the name, whole, where it is cut
      tr.append(td);
    }
    tr.tabIndex = 0;
    tr.addEventListener("click", () => selectMap(m.id));
    tr.addEventListener("keydown", (e) => { if (e.key === "Enter") selectMap(m.id); });
    return tr;
  });
  $("maps").tBodies[0].replaceChildren(...rows);
  $("maps-empty").hidden = state.maps.length > 0;
}

async function poll() {
  if (state.polling) return;
  state.polling = true;
  clearTimeout(state.timer);
  try {
    const listed = await (await api("/v1/maps")).json();
    state.maps = listed.data;
    renderMaps();
    setError("poll", null);
    if (state.mapId !== null) {
      state.map = state.maps.find((m) => m.id === state.mapId) || null;
      if (state.map === null) {
        setError("map", new Error(`map ${state.mapId} is gone (deleted?)`));
      } else if (!state.graph || state.graph.version !== state.map.version) {
        await loadGraph();
      }
    }
  } catch (error) {
    setError("poll", error);
  } finally {
    state.polling = false;
    state.timer = setTimeout(poll, POLL_MS);
  }
}

function selectMap(id) {
  if (id !== state.mapId) {
    state.mapId = id;
    state.graph = null;
    state.start = state.goal = state.plan = state.reachable = null;
    state.regions = [];
    setError("map", null);
    setError("plan", null);
    setError("reachable", null);
    history.replaceState(null, "", `#map=${id}`);
    draw();
    renderControls();
  }
  renderMaps();
  poll();
}

async function loadGraph() {
  const id = state.mapId;
  try {
    const response = await api(`/v1/maps/${id}/snapshot?format=json`);
    const data = await response.json();
    if (id !== state.mapId) return;
    const header = response.headers.get("X-Map-Version"); // the version the snapshot is of
    const version = header === null ? state.map.version : Number(header);
    state.graph = {
      version,
      name: data.graph.name,
      sensorDim: data.graph.sensor_dim,
      nodes: data.nodes.map((n) => [n.prototype[0], n.prototype.length > 1 ? n.prototype[1] : 0]),
      edges: data.edges.map((e) => ({ source: e.source, target: e.target, experience: e.experience })),
    };
    setError("map", null);
    draw();
    if (state.start !== null && state.goal !== null) requestPlan();
    if (state.start !== null) requestReachable();
  } catch (error) {
    setError("map", error);
  }
}

// ---------------------------------------------------------------- drawing

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.append(node);
  return node;
}

// Data (x, y up) to SVG user space (y down): (x, -y).
const pointsOf = (coords) => coords.map(([x, y]) => `${x},${-y}`).join(" ");

function geometry() {
  const nodes = state.graph.nodes;
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of nodes) {
    x0 = Math.min(x0, x); x1 = Math.max(x1, x);
    y0 = Math.min(y0, y); y1 = Math.max(y1, y);
  }
  for (const r of state.regions) {
    x0 = Math.min(x0, r.center[0] - r.radius); x1 = Math.max(x1, r.center[0] + r.radius);
    y0 = Math.min(y0, r.center[1] - r.radius); y1 = Math.max(y1, r.center[1] + r.radius);
  }
  const span = Math.max(x1 - x0, y1 - y0, 1e-9);
  const pad = span * 0.04;
  return { x0: x0 - pad, y0: y0 - pad, w: x1 - x0 + 2 * pad, h: y1 - y0 + 2 * pad, r: span * 0.007 };
}

// The directed edges by pair of nodes: {source, target, experience (both ways), both}.
function pairsOf(edges) {
  const pairs = new Map();
  for (const e of edges) {
    const k = e.source < e.target ? `${e.source}-${e.target}` : `${e.target}-${e.source}`;
    const p = pairs.get(k);
    if (p) { p.both = true; p.experience += e.experience; } else pairs.set(k, { ...e, both: false });
  }
  return pairs;
}

function draw() {
  const svg = $("map-svg");
  svg.replaceChildren();
  const g = state.graph;
  $("map-title").textContent = state.mapId === null ? "Select a map" : `Map ${state.mapId}${g ? `: ${g.name}` : ""}`;
  if (!g) {
    $("map-info").textContent = state.mapId === null ? "" : "loading…";
    svg.removeAttribute("data-version");
    return;
  }
  const dims = g.sensorDim === 2 ? "" : ` · ${g.sensorDim}-D readings, drawn by their first two values`;
  const pairs = pairsOf(g.edges);
  const oneWay = [...pairs.values()].filter((p) => !p.both).length;
  $("map-info").textContent = `version ${g.version} · ${g.nodes.length} nodes · ${pairs.size} edges, ${oneWay} of them one-way${dims}`;
  if (g.nodes.length === 0) {
    svg.removeAttribute("viewBox");
    el("text", { x: 20, y: 40, class: "empty" }, svg).textContent = "no nodes yet: the map grows as observations arrive";
    svg.dataset.version = g.version;
    return;
  }
  const geo = geometry();
  svg.setAttribute("viewBox", `${geo.x0} ${-(geo.y0 + geo.h)} ${geo.w} ${geo.h}`);
  const defs = el("defs", {}, svg);
  const arrow = el("marker", {
    id: "arrow", viewBox: "0 0 10 10", refX: 5, refY: 5, orient: "auto",
    markerUnits: "userSpaceOnUse", markerWidth: geo.r * 2.2, markerHeight: geo.r * 2.2,
  }, defs);
  el("path", { d: "M0,0 L10,5 L0,10 z", class: "arrow" }, arrow);

  // One line per pair of nodes; an arrow at its middle where only one direction was learned.
  let maxExp = 1;
  for (const p of pairs.values()) maxExp = Math.max(maxExp, p.experience);
  const edges = el("g", { class: "edges" }, svg);
  for (const p of pairs.values()) {
    const [a, b] = [g.nodes[p.source], g.nodes[p.target]];
    const mid = [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2];
    const width = 0.6 + 1.6 * Math.log1p(p.experience) / Math.log1p(maxExp);
    el("polyline", {
      points: pointsOf([a, mid, b]),
      class: p.both ? "edge" : "edge oneway",
      "stroke-width": width.toFixed(2),
      ...(p.both ? {} : { "marker-mid": "url(#arrow)" }),
    }, edges);
  }
  const regions = el("g", { class: "regions" }, svg);
  for (const r of state.regions) {
    el("circle", { cx: r.center[0], cy: -r.center[1], r: r.radius, class: "region" }, regions);
  }
  const reach = el("g", { id: "reachable-layer" }, svg);
  if (state.reachable) drawReachable(reach, geo);
  const nodes = el("g", { class: "nodes" }, svg);
  g.nodes.forEach(([x, y], i) => {
    el("circle", { cx: x, cy: -y, r: geo.r, class: "node", "data-node": i }, nodes);
  });
  if (state.plan) {
    el("polyline", {
      id: "plan-path", points: pointsOf(state.plan.prototypes.map((p) => [p[0], p.length > 1 ? p[1] : 0])),
      "data-nodes": state.plan.nodes.join(","), class: "plan",
    }, svg);
  }
  for (const [node, cls] of [[state.start, "start"], [state.goal, "goal"]]) {
    if (node !== null && node < g.nodes.length) {
      const [x, y] = g.nodes[node];
      el("circle", { cx: x, cy: -y, r: geo.r * 2.2, class: `marker ${cls}`, id: `${cls}-marker` }, svg);
    }
  }
  svg.dataset.version = g.version;
}

function drawReachable(layer, geo) {
  const entries = state.reachable.entries;
  const top = entries.reduce((m, e) => Math.max(m, e.value), 1e-9);
  layer.dataset.nodes = entries.map((e) => e.node).join(",");
  for (const e of entries) {
    if (e.node >= state.graph.nodes.length) continue;
    const [x, y] = state.graph.nodes[e.node];
    const share = e.value / top; // 0 at the start, 1 at the farthest
    el("circle", {
      cx: x, cy: -y, r: geo.r * 2.6, class: "reach", "data-node": e.node,
      "fill-opacity": (0.9 - 0.5 * share).toFixed(2),
    }, layer);
  }
}

// ---------------------------------------------------------------- planning

function constraints() {
  const penalty = Number.parseFloat($("penalty").value);
  const direction_penalties = {};
  for (const box of document.querySelectorAll("input.penalty:checked")) direction_penalties[box.value] = penalty;
  const body = { direction_penalties, effort: Number.parseFloat($("effort").value) };
  if (state.regions.length) body.avoid_regions = state.regions;
  return body;
}

function renderControls() {
  $("start-node").textContent = state.start === null ? "–" : state.start;
  $("goal-node").textContent = state.goal === null ? "–" : state.goal;
  $("region-count").textContent = state.regions.length;
  const summary = $("plan-summary");
  const p = state.plan;
  summary.textContent = p
    ? `cost ${p.cost.toFixed(3)} · length ${p.length.toFixed(2)} · ${p.hops} hops · nodes ${shortList(p.nodes)} (version ${p.version})`
    : state.start !== null && state.goal === null ? "click a goal" : "";
  const r = state.reachable;
  $("reachable-summary").textContent = r ? `${r.entries.length} nodes within ${r.bound} ${r.limit}` : "";
}

function shortList(nodes) {
  if (nodes.length <= 16) return nodes.join(" → ");
  return `${nodes.slice(0, 8).join(" → ")} → … → ${nodes.slice(-4).join(" → ")}`;
}

async function requestPlan() {
  if (state.start === null || state.goal === null || state.mapId === null) return;
  const seq = ++state.planSeq;
  const body = { start: { node: state.start }, goal: { node: state.goal }, constraints: constraints() };
  try {
    const plan = await (await api(`/v1/maps/${state.mapId}/plan`, { method: "POST", body })).json();
    if (seq !== state.planSeq) return;
    state.plan = plan;
    setError("plan", null);
  } catch (error) {
    if (seq !== state.planSeq) return;
    state.plan = null;
    setError("plan", error);
  }
  draw();
  renderControls();
}

async function requestReachable() {
  if (!state.hasReachable || !$("reachable-on").checked || state.start === null) {
    if (state.reachable) { state.reachable = null; draw(); renderControls(); }
    setError("reachable", null);
    return;
  }
  const seq = ++state.reachableSeq;
  const bound = $("reachable-bound").value; // max_cost or max_length
  const limit = Number.parseFloat($("reachable-cost").value);
  const body = { start: { node: state.start }, [bound]: limit, constraints: constraints() };
  try {
    const answer = await (await api(`/v1/maps/${state.mapId}/reachable`, { method: "POST", body })).json();
    if (seq !== state.reachableSeq) return;
    const field = bound === "max_cost" ? "cost" : "length";
    state.reachable = { bound: field, limit, entries: reachableEntries(answer, field) };
    setError("reachable", null);
  } catch (error) {
    if (seq !== state.reachableSeq) return;
    state.reachable = null;
    setError("reachable", error);
  }
  draw();
  renderControls();
}

// The nodes of a /reachable answer (parallel lists) as [{node, value}], value its cost or length.
function reachableEntries(answer, field) {
  return answer.nodes.map((node, i) => ({ node, value: answer[field][i] }));
}

function onMapClick(event) {
  const g = state.graph;
  if (!g || g.nodes.length === 0) return;
  const svg = $("map-svg");
  const pt = svg.createSVGPoint();
  pt.x = event.clientX;
  pt.y = event.clientY;
  const p = pt.matrixTransform(svg.getScreenCTM().inverse());
  const [x, y] = [p.x, -p.y];
  if (event.shiftKey) {
    if (g.sensorDim !== 2) {
      setError("plan", new Error("avoided regions are circles of 2-D readings; this map's readings are not 2-D"));
      return;
    }
    state.regions.push({ center: [x, y], radius: Number.parseFloat($("region-radius").value) });
    replan();
    return;
  }
  let best = 0;
  let bestD = Infinity;
  g.nodes.forEach(([nx, ny], i) => {
    const d = (nx - x) ** 2 + (ny - y) ** 2;
    if (d < bestD) { bestD = d; best = i; }
  });
  if (state.start === null || state.goal !== null) {
    state.start = best;
    state.goal = null;
    state.plan = null;
    setError("plan", null);
    draw();
    renderControls();
    requestReachable();
  } else {
    state.goal = best;
    renderControls();
    requestPlan();
  }
}

function replan() {
  draw();
  renderControls();
  requestPlan();
  requestReachable();
}

// ---------------------------------------------------------------- start

async function detectReachable() {
  try {
    const spec = await (await api("/openapi.json")).json();
    state.hasReachable = Boolean(spec.paths && spec.paths[REACHABLE_PATH]);
  } catch {
    state.hasReachable = false;
  }
  $("reachable-set").hidden = !state.hasReachable;
}

function renderKeyState() {
  $("key-state").textContent = state.key ? "a key is in use (this tab only)" : "no key";
}

function init() {
  $("key-form").addEventListener("submit", (e) => {
    e.preventDefault();
    state.key = $("api-key").value.trim();
    $("api-key").value = "";
    if (state.key) sessionStorage.setItem(KEY_STORAGE, state.key);
    else sessionStorage.removeItem(KEY_STORAGE);
    renderKeyState();
    state.graph = null;
    poll();
  });
  $("key-forget").addEventListener("click", () => {
    state.key = "";
    sessionStorage.removeItem(KEY_STORAGE);
    renderKeyState();
    poll();
  });
  $("map-svg").addEventListener("click", onMapClick);
  $("clear-plan").addEventListener("click", () => {
    state.start = state.goal = state.plan = state.reachable = null;
    setError("plan", null);
    setError("reachable", null);
    draw();
    renderControls();
  });
  $("clear-regions").addEventListener("click", () => { state.regions = []; replan(); });
  for (const input of document.querySelectorAll("#controls input, #controls select")) {
    input.addEventListener("change", replan);
  }
  const match = /^#map=(\d+)$/.exec(location.hash);
  if (match) state.mapId = Number(match[1]);
  renderKeyState();
  renderControls();
  draw();
  detectReachable();
  poll();
}

init();
