// The task DAG, laid out by dagre (static/vendor/dagre.min.js, the global `dagre`; see
// static/vendor/README.md): ranks left to right, a task right of everything it depends on
// (hard and soft together), node order and edge routes chosen by the layout, so nodes
// never overlap and edges bend around them. Hard dependencies are solid edges, soft ones
// dashed; an edge greys out once its dependency is met (hard: achieved; soft: started),
// so the dark edges are what the tasks still wait for, which a node's tooltip also lists.
// Each node shows its state (colour), staffing (members / reqno), progress / work, and a
// progress bar; a late task (past its deadline unachieved, or achieved after it: the
// mission status's `late_tasks`) is outlined red with its deadline on it.
//
// The layout is computed once per mission version (tasks arrived or cancelled); the
// drawing then scales to the panel (viewBox), but never below MIN_SCALE: a bigger graph
// is drawn at that scale and the panel scrolls. Updates only touch classes, texts and
// bar widths.

import { s, setAttr, setText, toggleClass } from './dom.js';

const NODE_W = 112;
const NODE_H = 36;
const MIN_SCALE = 0.6; // node texts stay readable; beyond that the panel scrolls
const GRAPH = { rankdir: 'LR', nodesep: 12, edgesep: 4, ranksep: 40, marginx: 4, marginy: 4 };

/** The layout library, vendored (undefined if its script did not load). */
function library() {
  return globalThis.dagre;
}

/**
 * Positions of `tasks` (id, hard_deps, soft_deps) and routes of their dependency edges:
 * {nodes: Map id -> {x, y} (top left), edges: [{dep, task, kind, points}], width, height}.
 */
export function layoutGraph(tasks) {
  const dagre = library();
  if (!dagre) throw new Error('dashboard: the layout library (static/vendor/dagre.min.js) did not load');
  const g = new dagre.graphlib.Graph();
  g.setGraph({ ...GRAPH });
  g.setDefaultEdgeLabel(() => ({}));
  const ids = new Set(tasks.map((t) => t.id));
  for (const t of tasks) g.setNode(t.id, { width: NODE_W, height: NODE_H });
  const edges = [];
  for (const t of tasks) {
    const hard = new Set(t.hard_deps || []);
    const deps = [...hard, ...(t.soft_deps || []).filter((x) => !hard.has(x))];
    for (const dep of deps) {
      if (!ids.has(dep) || dep === t.id) continue;
      const kind = hard.has(dep) ? 'hard' : 'soft';
      g.setEdge(dep, t.id, { weight: kind === 'hard' ? 2 : 1 });
      edges.push({ dep, task: t.id, kind });
    }
  }
  dagre.layout(g);
  const nodes = new Map();
  for (const t of tasks) {
    const n = g.node(t.id);
    nodes.set(t.id, { x: n.x - NODE_W / 2, y: n.y - NODE_H / 2 });
  }
  for (const e of edges) e.points = (g.edge(e.dep, e.task) || {}).points || [];
  const info = g.graph();
  return { nodes, edges, width: info.width || NODE_W, height: info.height || NODE_H };
}

/** An SVG path through `points` as a uniform B-spline (what d3's curveBasis draws). */
export function splinePath(points) {
  const p = points.map((q) => [Math.round(q.x * 10) / 10, Math.round(q.y * 10) / 10]);
  if (!p.length) return '';
  if (p.length < 3) return `M${p[0][0]} ${p[0][1]}` + (p[1] ? `L${p[1][0]} ${p[1][1]}` : '');
  const f = (v) => Math.round(v * 10) / 10;
  let d = `M${p[0][0]} ${p[0][1]}`;
  let [x0, y0] = p[0];
  let [x1, y1] = p[1];
  d += `L${f((5 * x0 + x1) / 6)} ${f((5 * y0 + y1) / 6)}`;
  const curve = (x, y) => {
    d += `C${f((2 * x0 + x1) / 3)} ${f((2 * y0 + y1) / 3)} ${f((x0 + 2 * x1) / 3)} ${f((y0 + 2 * y1) / 3)} ` +
      `${f((x0 + 4 * x1 + x) / 6)} ${f((y0 + 4 * y1 + y) / 6)}`;
  };
  for (let i = 2; i < p.length; i++) {
    const [x, y] = p[i];
    curve(x, y);
    [x0, y0, x1, y1] = [x1, y1, x, y];
  }
  curve(x1, y1);
  d += `L${x1} ${y1}`;
  return d;
}

/** What a task still waits for: hard deps not achieved, soft deps not started. */
export function unmet(def, rows) {
  if (!def) return [];
  const state = (id) => (rows.get(id) ? rows.get(id).state : 'free');
  const out = def.hard_deps.filter((d) => state(d) !== 'achieved').map((d) => `${d} (hard)`);
  for (const d of def.soft_deps) {
    if (!['executing', 'achieved'].includes(state(d))) out.push(`${d} (soft)`);
  }
  return out;
}

export class DagView {
  constructor(svg) {
    this.svg = svg;
    this.defId = null;
    this.nodes = new Map();
    this.edges = [];
    svg.setAttribute('preserveAspectRatio', 'xMidYMid meet');
    this.gEdges = s('g', { class: 'edges' });
    this.gNodes = s('g', { class: 'nodes' });
    svg.append(this.gEdges, this.gNodes);
    this.extent = null; // the drawing's size in layout units
    // The panel's size from a ResizeObserver (never read while drawing: that would force
    // a layout of the page on every frame).
    this.box = svg.parentNode;
    this.avail = { w: 800, h: 400 };
    if (typeof ResizeObserver !== 'undefined' && this.box) {
      new ResizeObserver((entries) => {
        for (const e of entries) this.avail = { w: e.contentRect.width, h: e.contentRect.height };
        this.fit();
      }).observe(this.box);
    }
  }

  /** Fill the panel, or draw at MIN_SCALE and let the panel scroll. */
  fit() {
    const e = this.extent;
    const fits = !e || Math.min(this.avail.w / e.w, this.avail.h / e.h) >= MIN_SCALE;
    const width = fits ? '100%' : `${Math.ceil(e.w * MIN_SCALE)}px`;
    const height = fits ? '100%' : `${Math.ceil(e.h * MIN_SCALE)}px`;
    if (this.svg.style.width !== width) this.svg.style.width = width;
    if (this.svg.style.height !== height) this.svg.style.height = height;
  }

  layout(model) {
    const def = model.def;
    this.defId = def ? `${def.id}@${def.version || 0}` : null;
    this.nodes.clear();
    this.edges = [];
    this.gEdges.replaceChildren();
    this.gNodes.replaceChildren();
    this.extent = null;
    this.fit();
    if (!def) return;
    const tasks = def.mission.tasks;
    if (!library()) {
      // Never a broken page: the other views go on; the DAG says what is missing.
      this.svg.setAttribute('viewBox', '0 0 400 40');
      const note = s('text', { class: 'missing', x: 6, y: 22, 'font-size': 12 });
      note.textContent = 'no layout library: static/vendor/dagre.min.js did not load';
      this.gNodes.append(note);
      return;
    }
    const { nodes, edges, width, height } = layoutGraph(tasks);
    this.svg.setAttribute('viewBox', `0 0 ${Math.ceil(width)} ${Math.ceil(height)}`);
    this.extent = { w: width, h: height };
    this.fit();
    for (const e of edges) {
      const path = s('path', { class: `edge ${e.kind}`, d: splinePath(e.points), 'data-edge': `${e.dep}>${e.task}` });
      this.gEdges.append(path);
      this.edges.push({ path, dep: e.dep, kind: e.kind, met: false });
    }
    for (const t of tasks) {
      const at = nodes.get(t.id);
      const title = s('title');
      const box = s('rect', { class: 'box', width: NODE_W, height: NODE_H, rx: 5 });
      const name = s('text', { x: 6, y: 13, 'font-size': 11, 'font-weight': 600 });
      const room = t.deadline === null || t.deadline === undefined ? 17 : 11; // the deadline's room
      name.textContent = t.id.length > room ? `${t.id.slice(0, room - 1)}…` : t.id;
      const sub = s('text', { class: 'sub', x: 6, y: 26, 'font-size': 9.5 });
      const due = s('text', { class: 'due', x: NODE_W - 5, y: 13, 'font-size': 9, 'text-anchor': 'end' });
      const barBg = s('rect', { class: 'bar-bg', x: 4, y: NODE_H - 7, width: NODE_W - 8, height: 3.5, rx: 1.5 });
      const bar = s('rect', { class: 'bar', x: 4, y: NODE_H - 7, width: 0, height: 3.5, rx: 1.5 });
      const g = s('g', {
        class: 'node st-free', transform: `translate(${at.x.toFixed(1)} ${at.y.toFixed(1)})`,
        'data-testid': `dag-${t.id}`, 'data-task': t.id,
      }, title, box, name, due, sub, barBg, bar);
      this.gNodes.append(g);
      this.nodes.set(t.id, { g, title, sub, due, bar, state: 'free', tip: '', late: false });
    }
  }

  render(model) {
    const defId = model.def ? `${model.def.id}@${model.def.version || 0}` : null;
    if (defId !== this.defId) this.layout(model);
    const late = new Set((model.mission && model.mission.late_tasks) || []);
    for (const [id, node] of this.nodes) {
      const row = model.taskRows.get(id);
      const def = model.taskDefs.get(id);
      const state = row ? row.state : 'free';
      if (state !== node.state) {
        node.g.classList.replace(`st-${node.state}`, `st-${state}`);
        node.state = state;
      }
      const isLate = late.has(id);
      if (isLate !== node.late) {
        toggleClass(node.g, 'late', isLate);
        node.late = isLate;
      }
      const deadline = def && def.deadline !== null && def.deadline !== undefined ? def.deadline : null;
      const waits = state === 'free' || state === 'auctioned' ? unmet(def, model.taskRows) : [];
      const sig = `${row ? `${state}|${row.progress}|${row.leader}|${row.members.length}` : state}|${waits}|${isLate}|${deadline}`;
      if (sig === node.sig) continue;
      node.sig = sig;
      const reqno = row ? row.reqno : def ? def.reqno : 1;
      const work = row ? row.work : def ? def.work : 1;
      const progress = row ? row.progress : 0;
      const members = row && row.members ? row.members.length : 0;
      setText(node.sub, `${state} · ${members}/${reqno} · ${progress}/${work}`);
      setText(node.due, deadline === null ? '' : `${isLate ? 'late ' : ''}≤${deadline}`);
      setAttr(node.bar, 'width', ((NODE_W - 8) * Math.min(1, progress / Math.max(1, work))).toFixed(1));
      const tip = `${id} (${def ? def.kind : ''}) ${state}; staffing ${members}/${reqno}` +
        `${row && row.leader ? `, leader ${row.leader}` : ''}; progress ${progress}/${work}` +
        (deadline !== null ? `; deadline step ${deadline}${isLate ? ' (LATE)' : ''}` : '') +
        (def && def.hard_deps.length ? `; hard deps ${def.hard_deps.join(', ')}` : '') +
        (def && def.soft_deps.length ? `; soft deps ${def.soft_deps.join(', ')}` : '') +
        (waits.length ? `; waits for ${waits.join(', ')}` : '');
      if (tip !== node.tip) {
        node.title.textContent = tip;
        node.tip = tip;
      }
    }
    for (const e of this.edges) {
      const row = model.taskRows.get(e.dep);
      const st = row ? row.state : 'free';
      const met = e.kind === 'hard' ? st === 'achieved' : st === 'executing' || st === 'achieved';
      if (met !== e.met) {
        e.path.classList.toggle('met', met);
        e.met = met;
      }
    }
  }
}
