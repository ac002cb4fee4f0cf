// The task DAG: a layered drawing of the mission's tasks. A task's layer is the length of
// the longest dependency path (hard and soft together) leading to it; within a layer,
// tasks are ordered by the mean position of their dependencies (a few barycentre sweeps,
// fewer crossings). Hard dependencies are solid edges, soft ones dashed; an edge greys out
// once its dependency is met (hard: achieved; soft: started), so the dark edges are what
// the tasks still wait for, which a node's tooltip also lists. Each node shows its state
// (colour), staffing (members / reqno), progress / work, and a progress bar.
//
// Layers run left to right or top to bottom, a long layer wrapped into several bands,
// whichever lets the drawing fill the panel at the largest scale. The layout is computed
// once per mission (and on a resize); updates only touch classes, texts and bar widths.

import { s, setAttr, setText } from './dom.js';

const NODE_W = 112;
const NODE_H = 36;
const SWEEPS = 4;

export function layers(tasks) {
  const byId = new Map(tasks.map((t) => [t.id, t]));
  const layer = new Map();
  const visiting = new Set();
  const depth = (id) => {
    if (layer.has(id)) return layer.get(id);
    const t = byId.get(id);
    if (!t || visiting.has(id)) return 0; // unknown dependency or a cycle: validation's job
    visiting.add(id);
    let d = 0;
    for (const dep of [...(t.hard_deps || []), ...(t.soft_deps || [])]) {
      if (byId.has(dep)) d = Math.max(d, depth(dep) + 1);
    }
    visiting.delete(id);
    layer.set(id, d);
    return d;
  };
  for (const t of tasks) depth(t.id);
  const rows = [];
  for (const t of tasks) {
    const d = layer.get(t.id);
    (rows[d] = rows[d] || []).push(t.id);
  }
  const order = new Map();
  rows.forEach((row) => row.forEach((id, i) => order.set(id, i)));
  for (let sweep = 0; sweep < SWEEPS; sweep++) {
    for (let d = 1; d < rows.length; d++) {
      const key = new Map();
      for (const id of rows[d]) {
        const t = byId.get(id);
        const deps = [...(t.hard_deps || []), ...(t.soft_deps || [])].filter((x) => order.has(x));
        key.set(id, deps.length ? deps.reduce((a, x) => a + order.get(x), 0) / deps.length : order.get(id));
      }
      rows[d].sort((a, b) => key.get(a) - key.get(b) || order.get(a) - order.get(b));
      rows[d].forEach((id, i) => order.set(id, i));
    }
  }
  return { rows, layer };
}

/**
 * Node positions for layers `rows`: layers left to right (horizontal) or top to bottom,
 * a long layer wrapped into bands of at most K nodes; the orientation and K that draw the
 * graph at the largest scale in a w x h panel win.
 */
export function arrange(rows, w, h) {
  const widest = Math.max(1, ...rows.map((r) => r.length));
  let best = null;
  for (const horizontal of [true, false]) {
    const main = horizontal ? NODE_W : NODE_H;
    const cross = horizontal ? NODE_H : NODE_W;
    const gapMain = horizontal ? 46 : 30;
    const gapBand = horizontal ? 14 : 10;
    const gapCross = horizontal ? 10 : 12;
    for (let k = 1; k <= widest; k++) {
      let extent = 0;
      for (const row of rows) {
        const bands = Math.ceil(row.length / k);
        extent += bands * main + (bands - 1) * gapBand;
      }
      extent += (rows.length - 1) * gapMain;
      const across = k * cross + (k - 1) * gapCross;
      const W = horizontal ? extent : across;
      const H = horizontal ? across : extent;
      const scale = Math.min(w / W, h / H);
      if (!best || scale > best.scale + 1e-9) best = { scale, horizontal, k, W, H, main, cross, gapMain, gapBand, gapCross };
    }
  }
  const b = best;
  const place = new Map();
  let at = 0;
  for (const row of rows) {
    const bands = Math.ceil(row.length / b.k);
    row.forEach((id, i) => {
      const band = Math.floor(i / b.k);
      const inBand = Math.min(b.k, row.length - band * b.k);
      const off = ((b.k - inBand) * (b.cross + b.gapCross)) / 2;
      const m = at + band * (b.main + b.gapBand);
      const c = off + (i % b.k) * (b.cross + b.gapCross);
      place.set(id, b.horizontal ? { x: m, y: c } : { x: c, y: m });
    });
    at += bands * b.main + (bands - 1) * b.gapBand + b.gapMain;
  }
  return { horizontal: b.horizontal, place, W: b.W, H: b.H };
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
    this.size = '';
    this.nodes = new Map();
    this.edges = [];
    svg.setAttribute('preserveAspectRatio', 'xMidYMid meet');
    this.gEdges = s('g', { class: 'edges' });
    this.gNodes = s('g', { class: 'nodes' });
    svg.append(this.gEdges, this.gNodes);
    // The panel's size comes from a ResizeObserver (never read while drawing: that would
    // force a layout of the page on every frame).
    this.width = 800;
    this.height = 400;
    if (typeof ResizeObserver !== 'undefined') {
      new ResizeObserver((entries) => {
        for (const e of entries) {
          this.width = Math.max(100, Math.round(e.contentRect.width));
          this.height = Math.max(60, Math.round(e.contentRect.height));
        }
        if (this.onResize) this.onResize();
      }).observe(svg);
    }
  }

  layout(model) {
    const def = model.def;
    this.defId = def ? `${def.id}@${def.version || 0}` : null;
    this.nodes.clear();
    this.edges = [];
    this.gEdges.replaceChildren();
    this.gNodes.replaceChildren();
    const w = this.width;
    const h = this.height;
    this.size = `${w}x${h}`;
    if (!def) return;
    const tasks = def.mission.tasks;
    const { rows } = layers(tasks);
    const { horizontal, place, W, H } = arrange(rows, w, h);
    const pad = 4;
    this.svg.setAttribute('viewBox', `${-pad} ${-pad} ${W + 2 * pad} ${H + 2 * pad}`);
    for (const t of tasks) {
      const to = place.get(t.id);
      const hard = new Set(t.hard_deps || []);
      const deps = [...hard, ...(t.soft_deps || []).filter((x) => !hard.has(x))];
      for (const dep of deps) {
        const from = place.get(dep);
        if (!from) continue;
        let d;
        if (horizontal) {
          const x1 = from.x + NODE_W, y1 = from.y + NODE_H / 2, x2 = to.x, y2 = to.y + NODE_H / 2;
          const mx = (x1 + x2) / 2;
          d = `M${x1} ${y1}C${mx} ${y1} ${mx} ${y2} ${x2} ${y2}`;
        } else {
          const x1 = from.x + NODE_W / 2, y1 = from.y + NODE_H, x2 = to.x + NODE_W / 2, y2 = to.y;
          const my = (y1 + y2) / 2;
          d = `M${x1} ${y1}C${x1} ${my} ${x2} ${my} ${x2} ${y2}`;
        }
        const kind = hard.has(dep) ? 'hard' : 'soft';
        const path = s('path', { class: `edge ${kind}`, d, 'data-edge': `${dep}>${t.id}` });
        this.gEdges.append(path);
        this.edges.push({ path, dep, kind, met: false });
      }
      const title = s('title');
      const box = s('rect', { class: 'box', width: NODE_W, height: NODE_H, rx: 5 });
      const name = s('text', { x: 6, y: 13, 'font-size': 11, 'font-weight': 600 });
      name.textContent = t.id.length > 17 ? `${t.id.slice(0, 16)}…` : t.id;
      const sub = s('text', { class: 'sub', x: 6, y: 26, 'font-size': 9.5 });
      const barBg = s('rect', { class: 'bar-bg', x: 4, y: NODE_H - 7, width: NODE_W - 8, height: 3.5, rx: 1.5 });
      const bar = s('rect', { class: 'bar', x: 4, y: NODE_H - 7, width: 0, height: 3.5, rx: 1.5 });
      const g = s('g', {
        class: 'node st-free', transform: `translate(${to.x} ${to.y})`,
        'data-testid': `dag-${t.id}`, 'data-task': t.id,
      }, title, box, name, sub, barBg, bar);
      this.gNodes.append(g);
      this.nodes.set(t.id, { g, title, sub, bar, state: 'free', tip: '' });
    }
  }

  render(model) {
    const defId = model.def ? `${model.def.id}@${model.def.version || 0}` : null;
    const size = `${this.width}x${this.height}`;
    if (defId !== this.defId || size !== this.size) this.layout(model);
    for (const [id, node] of this.nodes) {
      const row = model.taskRows.get(id);
      const def = model.taskDefs.get(id);
      const state = row ? row.state : 'free';
      if (state !== node.state) {
        node.g.classList.replace(`st-${node.state}`, `st-${state}`);
        node.state = state;
      }
      const waits = state === 'free' || state === 'auctioned' ? unmet(def, model.taskRows) : [];
      const sig = `${row ? `${state}|${row.progress}|${row.leader}|${row.members.length}` : state}|${waits}`;
      if (sig === node.sig) continue;
      node.sig = sig;
      const reqno = row ? row.reqno : def ? def.reqno : 1;
      const work = row ? row.work : def ? def.work : 1;
      const progress = row ? row.progress : 0;
      const members = row && row.members ? row.members.length : 0;
      setText(node.sub, `${state} · ${members}/${reqno} · ${progress}/${work}`);
      setAttr(node.bar, 'width', ((NODE_W - 8) * Math.min(1, progress / Math.max(1, work))).toFixed(1));
      const tip = `${id} (${def ? def.kind : ''}) ${state}; staffing ${members}/${reqno}` +
        `${row && row.leader ? `, leader ${row.leader}` : ''}; progress ${progress}/${work}` +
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
