// The map: the world with its task sites (coloured by state), the robots at their
// positions with their ids, a line from each coalition member to its task (the leader's
// solid and thicker, the leader ringed), dead robots greyed out with when they died.
//
// World coordinates are drawn as they are, y up (the viewBox spans the task sites, the
// team's starts and every position seen, padded). Elements are created once per task or
// robot and then only their changed attributes are touched.
//
// Labels never overlap (labels.js): the task sites' labels are placed once per layout,
// each beside its square where no other label is (a thin leader line when it had to go
// further out); the robots' labels are placed at every render around their moving
// markers, against the task labels and each other (live robots first, a robot keeps its
// side while it is free); a label with no room left is hidden (the tooltip still names
// it).

import { s, setAttr, toggleClass } from './dom.js';
import { ASCENT, BoxIndex, LINE, place } from './labels.js';

const PAD = 6;

export class MapView {
  constructor(svg) {
    this.svg = svg;
    this.bounds = null;
    this.defId = null;
    this.gWorld = s('g', { class: 'world-layer' });
    this.gLinks = s('g', { class: 'links' });
    this.gTasks = s('g', { class: 'tasks' });
    this.gRobots = s('g', { class: 'robots' });
    svg.append(this.gWorld, this.gLinks, this.gTasks, this.gRobots);
    svg.setAttribute('preserveAspectRatio', 'xMidYMid meet');
    this.tasks = new Map();
    this.robots = new Map();
    this.links = new Map();
  }

  /** Rebuild the task sites and the frame for a new mission definition. */
  layout(model) {
    const def = model.def;
    this.defId = def ? `${def.id}@${def.version || 0}` : null;
    this.bounds = null;
    for (const node of this.tasks.values()) node.g.remove();
    this.tasks.clear();
    const points = [];
    const tasks = def ? def.mission.tasks : [];
    for (const t of tasks) points.push(t.location);
    for (const r of def && def.mission.team ? def.mission.team : []) points.push(r.start);
    for (const r of model.robots.values()) if (r.position) points.push(r.position);
    this.fit(points);
    const u = this.unit;
    const size = tasks.length > 60 ? 2.2 * u : 3.2 * u;
    const font = tasks.length > 60 ? 1.3 * u : 1.9 * u;
    const created = [];
    for (const t of tasks) {
      const [x, y] = t.location;
      const rect = s('rect', { x: x - size / 2, y: -y - size / 2, width: size, height: size, rx: 0.5 * u });
      const label = s('text', { class: 'label', 'font-size': font });
      label.textContent = t.id;
      const leader = s('line', { class: 'leader', visibility: 'hidden' });
      const title = s('title');
      const g = s('g', { class: 'task st-free', 'data-testid': `task-${t.id}`, 'data-task': t.id },
        title, rect, leader, label);
      this.gTasks.append(g);
      this.tasks.set(t.id, { g, title, state: 'free', tip: '' });
      created.push({ x, y: -y, label, leader });
    }
    // Measure every label first (one layout of the page), then place them all.
    for (const c of created) c.w = textWidth(c.label, font);
    this.markers = new BoxIndex(4 * u);
    for (const c of created) {
      this.markers.add({ x0: c.x - size / 2, y0: c.y - size / 2, x1: c.x + size / 2, y1: c.y + size / 2 });
    }
    this.taskLabels = new BoxIndex(4 * u);
    this.gap = 0.25 * u;
    const r = size / 2 + 0.35 * u;
    const spots = place(
      created.map((c) => ({ px: c.x, py: c.y, r, w: c.w, h: LINE * font })),
      this.taskLabels, this.markers, this.gap);
    created.forEach((c, i) => {
      const spot = spots[i];
      toggleClass(c.label, 'unplaced', !spot);
      if (!spot) return;
      c.label.setAttribute('x', spot.box.x0.toFixed(2));
      c.label.setAttribute('y', (spot.box.y0 + ASCENT * font).toFixed(2));
      if (spot.ring > 0) {
        const [lx, ly] = nearest(spot.box, c.x, c.y);
        for (const [k, v] of [['x1', c.x], ['y1', c.y], ['x2', lx], ['y2', ly]]) c.leader.setAttribute(k, v.toFixed(2));
        c.leader.setAttribute('stroke-width', (0.15 * u).toFixed(3));
        c.leader.removeAttribute('visibility');
      }
    });
    for (const node of this.robots.values()) node.g.remove();
    this.robots.clear();
  }

  fit(points) {
    let x0 = 0, y0 = 0, x1 = 100, y1 = 100;
    if (points.length) {
      x0 = Math.min(...points.map((p) => p[0])); x1 = Math.max(...points.map((p) => p[0]));
      y0 = Math.min(...points.map((p) => p[1])); y1 = Math.max(...points.map((p) => p[1]));
    }
    const span = Math.max(x1 - x0, y1 - y0, 10);
    const pad = (PAD / 100) * span;
    this.bounds = { x0: x0 - pad, y0: y0 - pad, x1: x1 + pad, y1: y1 + pad };
    this.unit = Math.max(this.bounds.x1 - this.bounds.x0, this.bounds.y1 - this.bounds.y0) / 100;
    const b = this.bounds;
    this.svg.setAttribute('viewBox', `${b.x0} ${-b.y1} ${b.x1 - b.x0} ${b.y1 - b.y0}`);
    const frame = s('rect', { class: 'world', x: b.x0, y: -b.y1, width: b.x1 - b.x0, height: b.y1 - b.y0 });
    const lines = [frame];
    const step = niceStep(span / 5);
    for (let gx = Math.ceil(b.x0 / step) * step; gx <= b.x1; gx += step) {
      lines.push(s('line', { class: 'gridline', x1: gx, x2: gx, y1: -b.y1, y2: -b.y0 }));
    }
    for (let gy = Math.ceil(b.y0 / step) * step; gy <= b.y1; gy += step) {
      lines.push(s('line', { class: 'gridline', x1: b.x0, x2: b.x1, y1: -gy, y2: -gy }));
    }
    this.gWorld.replaceChildren(...lines);
  }

  outside(p) {
    const b = this.bounds;
    return !b || p[0] < b.x0 || p[0] > b.x1 || p[1] < b.y0 || p[1] > b.y1;
  }

  render(model) {
    const defId = model.def ? `${model.def.id}@${model.def.version || 0}` : null;
    if (defId !== this.defId || !this.bounds) this.layout(model);
    for (const r of model.robots.values()) {
      if (r.position && this.outside(r.position)) {
        this.layout(model);
        break;
      }
    }
    this.renderTasks(model);
    this.renderRobots(model);
    this.renderLinks(model);
  }

  renderTasks(model) {
    const late = new Set((model.mission && model.mission.late_tasks) || []);
    for (const [id, node] of this.tasks) {
      const row = model.taskRows.get(id);
      const state = row ? row.state : 'free';
      if (state !== node.state) {
        node.g.classList.replace(`st-${node.state}`, `st-${state}`);
        node.state = state;
      }
      const isLate = late.has(id);
      toggleClass(node.g, 'late', isLate);
      const sig = (row ? `${state}|${row.progress}|${row.leader}|${row.members.length}` : state) + `|${isLate}`;
      if (sig === node.sig) continue;
      node.sig = sig;
      const def = model.taskDefs.get(id);
      const tip = row
        ? `${id} (${row.kind}) ${state} · ${row.members.length}/${row.reqno} robots · progress ${row.progress}/${row.work}` +
          (row.leader ? ` · leader ${row.leader}` : '') + (def ? ` · at (${def.location.join(', ')})` : '') +
          (isLate ? ` · LATE (deadline step ${def ? def.deadline : '?'})` : '')
        : id;
      if (tip !== node.tip) {
        node.title.textContent = tip;
        node.tip = tip;
      }
    }
  }

  robotNode(id) {
    let node = this.robots.get(id);
    if (node) return node;
    const u = this.unit;
    const halo = s('circle', { class: 'halo', r: 2.6 * u });
    const body = s('circle', { class: 'body', r: 1.7 * u });
    const font = 2.4 * u;
    const label = s('text', { class: 'label', 'font-size': font });
    label.textContent = id;
    const leader = s('line', { class: 'leader', visibility: 'hidden', 'stroke-width': (0.15 * u).toFixed(3) });
    const title = s('title');
    const g = s('g', { class: 'robot', 'data-testid': `robot-${id}`, 'data-robot': id },
      title, halo, body, leader, label);
    this.gRobots.append(g);
    node = { g, title, label, leader, font, w: textWidth(label, font), pos: '', cls: '', tip: '', spot: '' };
    this.robots.set(id, node);
    return node;
  }

  /** Place the robots' labels (see the module comment): live ones first, then the dead. */
  placeRobotLabels(model) {
    const u = this.unit;
    const shown = [...model.robots.values()].filter((r) => r.position && this.robots.has(r.id));
    shown.sort((a, b) => (b.alive - a.alive) || (a.id < b.id ? -1 : a.id > b.id ? 1 : 0));
    const mine = new BoxIndex(4 * u);
    const labels = {
      hits: (b, gap) => (this.taskLabels ? this.taskLabels.hits(b, gap) : false) || mine.hits(b, gap),
      add: (b) => mine.add(b),
    };
    const bodies = new BoxIndex(4 * u);
    const rb = 1.7 * u;
    for (const r of shown) {
      const [x, y] = [r.position[0], -r.position[1]];
      bodies.add({ x0: x - rb, y0: y - rb, x1: x + rb, y1: y + rb });
    }
    const markers = {
      hits: (b, gap) => (this.markers ? this.markers.hits(b, gap) : false) || bodies.hits(b, gap),
    };
    const items = shown.map((r) => {
      const node = this.robots.get(r.id);
      return { px: r.position[0], py: -r.position[1], r: 2.2 * u, w: node.w, h: LINE * node.font, prefer: node.side };
    });
    const spots = place(items, labels, markers, this.gap || 0.25 * u);
    shown.forEach((r, i) => {
      const node = this.robots.get(r.id);
      const spot = spots[i];
      const it = items[i];
      node.side = spot ? spot.side : null;
      const key = spot ? `${spot.side}|${node.w}` : 'none';
      toggleClass(node.label, 'unplaced', !spot);
      if (!spot || key === node.spot) return;
      node.spot = key;
      // In the robot's own coordinates (its group is translated to its position).
      const bx = spot.box.x0 - it.px;
      const by = spot.box.y0 - it.py;
      setAttr(node.label, 'x', bx.toFixed(2));
      setAttr(node.label, 'y', (by + ASCENT * node.font).toFixed(2));
      if (spot.ring > 0) {
        const [lx, ly] = nearest({ x0: bx, y0: by, x1: bx + it.w, y1: by + it.h }, 0, 0);
        for (const [k, v] of [['x1', 0], ['y1', 0], ['x2', lx], ['y2', ly]]) setAttr(node.leader, k, v.toFixed(2));
        node.leader.removeAttribute('visibility');
      } else {
        setAttr(node.leader, 'visibility', 'hidden');
      }
    });
  }

  renderRobots(model) {
    for (const [id, node] of this.robots) {
      if (!model.robots.has(id)) {
        node.g.remove();
        this.robots.delete(id);
      }
    }
    for (const r of model.robots.values()) {
      if (!r.position) continue;
      const node = this.robotNode(r.id);
      const pos = `translate(${r.position[0].toFixed(2)} ${(-r.position[1]).toFixed(2)})`;
      if (pos !== node.pos) {
        node.g.setAttribute('transform', pos);
        node.pos = pos;
      }
      const role = r.alive && r.role ? r.role : 'none';
      const cls = `${role}|${r.alive}|${r.healthy}`;
      if (cls !== node.cls) {
        for (const name of ['auctioneer', 'leader', 'member', 'none']) {
          toggleClass(node.g, `role-${name}`, name === role);
        }
        toggleClass(node.g, 'dead', !r.alive);
        toggleClass(node.g, 'sick', r.alive && r.healthy === false);
        if (!r.alive) this.gRobots.prepend(node.g); // dead robots underneath the live ones
        node.cls = cls;
      }
      const tip = model.robotTip(r);
      if (tip !== node.tip) {
        node.title.textContent = tip;
        node.tip = tip;
      }
    }
    this.placeRobotLabels(model);
  }

  renderLinks(model) {
    const want = new Map();
    for (const row of model.taskRows.values()) {
      if (row.state === 'achieved' || !row.members || !row.members.length) continue;
      const def = model.taskDefs.get(row.id);
      if (!def) continue;
      for (const rid of row.members) {
        const r = model.robots.get(rid);
        if (!r || !r.alive || !r.position) continue;
        want.set(`${rid}>${row.id}`, { from: r.position, to: def.location, lead: rid === row.leader });
      }
    }
    for (const [key, line] of this.links) {
      if (!want.has(key)) {
        line.remove();
        this.links.delete(key);
      }
    }
    for (const [key, w] of want) {
      let line = this.links.get(key);
      if (!line) {
        line = s('line', { class: 'link', 'data-link': key });
        this.gLinks.append(line);
        this.links.set(key, line);
      }
      setAttr(line, 'x1', w.from[0].toFixed(2));
      setAttr(line, 'y1', (-w.from[1]).toFixed(2));
      setAttr(line, 'x2', w.to[0]);
      setAttr(line, 'y2', -w.to[1]);
      toggleClass(line, 'lead', w.lead);
    }
  }
}

/** The width of an SVG text as drawn, or an estimate where it cannot be measured. */
function textWidth(text, font) {
  let w = 0;
  try {
    w = text.getComputedTextLength();
  } catch {
    w = 0;
  }
  return w > 0 ? w : 0.66 * font * text.textContent.length;
}

/** The point of box b nearest to (x, y). */
function nearest(b, x, y) {
  return [Math.min(Math.max(x, b.x0), b.x1), Math.min(Math.max(y, b.y0), b.y1)];
}

function niceStep(raw) {
  const p = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}
