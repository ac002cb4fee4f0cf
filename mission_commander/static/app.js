// The mrcf dashboard's entry point: the page's model, the event stream, the render loop.
//
// Data flow:
// - GET api/v1/dashboard/config says whether this is the live commander or a replay
//   (`mrcf replay`), and whether a token is needed for the controls.
// - GET api/v1/events (server-sent events) feeds the model: "snapshot" (robots, coalitions,
//   the current or latest mission; a replay adds history, log and replay state) replaces
//   it, then "robot", "coalition", "mission", "event" (role changes, world events such as
//   pose, work, achieved and kill, acks) and "warning" update it; "replay" moves the
//   replay bar. EventSource reconnects by itself and the next snapshot resets the view.
// - GET api/v1/dashboard/missions/{id} gives the mission's geometry (task locations and
//   dependencies, the roster), fetched once per mission, for the map and the DAG.
// - The queue: a mission uploaded while another is active is "queued". Its status on the
//   stream does not replace the mission shown; it goes to the header's queue list, with
//   the positions of GET api/v1/missions (`queue_position`), read again whenever a
//   mission's state changes (live only; a replay has no queue). A queued mission that
//   starts (distributing) becomes the mission shown.
// - Late tasks: the status's `late_tasks` (deadline misses so far) are outlined on the
//   DAG and the map; the header counts them.
//
// Rendering: handlers only update the model and mark views dirty; one render per
// animation frame, at most one every MIN_FRAME_MS, redraws the dirty views incrementally.
// window.__mrcfRenderStats = {count, meanMs, maxMs, lastMs, messages} measures the time
// each render takes (the browser test reads it). Text is never parsed as markup (dom.js).

import { byId, clock, fmt, h, setText } from './dom.js';
import { Charts } from './charts.js';
import { Controls, ReplayBar } from './controls.js';
import { DagView } from './dag.js';
import { describe, EventLog } from './log.js';
import { MapView } from './map.js';
import { Tables } from './tables.js';

const MIN_FRAME_MS = 100;
const SAMPLE_S = 0.5;
const MAX_SAMPLES = 4000;
const DEF_RETRY_MS = 2000;
const ACTIVE = ['distributing', 'running'];
const ENDED = ['completed', 'failed', 'aborted'];

class Model {
  constructor() {
    this.config = { mode: 'live', auth: true, faults: false, tick_s: 0.1 };
    this.robots = new Map();
    this.coalitions = [];
    this.mission = null;
    this.queue = new Map(); // queued mission id -> {id, name, position, created_at}
    this.missionRecv = 0;
    this.def = null;
    this.taskDefs = new Map();
    this.taskRows = new Map();
    this.series = [];
    this.replay = null;
    this.deaths = new Map();
    this.tallies = new Map();
    this.dirty = new Set(['all']);
    this.log = null;
    this.connected = false;
  }

  get tick() {
    return (this.mission && this.mission.tick_s) || this.config.tick_s || 0.1;
  }

  /** Seconds of mission time now (replay: its clock; live: the last status + local time). */
  missionTime() {
    if (this.replay) return this.replay.elapsed_s;
    const m = this.mission;
    if (!m) return 0;
    if (m.state === 'running') return m.elapsed_s + (performance.now() - this.missionRecv) / 1000;
    return m.elapsed_s;
  }

  wall() {
    return this.replay ? `${this.missionTime().toFixed(1)} s` : clock(Date.now());
  }

  mark(...names) {
    for (const n of names) this.dirty.add(n);
  }

  note(kind, text, robots = [], tasks = []) {
    this.log.add({ kind, text, robots, tasks, step: null }, this.wall());
    this.mark('log');
  }

  setRobot(row) {
    const prev = this.robots.get(row.id);
    if (!row.alive && (!prev || prev.alive)) {
      const death = this.deaths.get(row.id) || {};
      death.at = death.at || Date.now() - (row.last_seen || 0) * 1000;
      if (row.died_step !== undefined && row.died_step !== null) death.step = row.died_step;
      this.deaths.set(row.id, death);
    } else if (row.alive) {
      this.deaths.delete(row.id);
    }
    const tally = this.tallies.get(row.id) || {};
    for (const name of ['sent', 'received', 'dropped']) {
      const v = row[name];
      if (typeof v !== 'number') {
        tally[name] = null;
        continue;
      }
      const t = tally[name] || { base: 0, last: 0 };
      if (v < t.last) t.base += t.last; // the agent restarted: its counters began again
      t.last = v;
      tally[name] = t;
    }
    this.tallies.set(row.id, tally);
    this.robots.set(row.id, { ...row });
    this.mark('map', 'robots', 'controls');
  }

  counter(id, name) {
    const t = this.tallies.get(id);
    if (!t || !t[name]) return null;
    return t[name].base + t[name].last;
  }

  setMission(m, history) {
    if (!m) {
      this.mission = null;
      this.taskRows = new Map();
      this.mark('all');
      return;
    }
    const prev = this.mission;
    if (prev && prev.id !== m.id && (m.state === 'queued' || (this.queue.has(m.id) && ENDED.includes(m.state)))) {
      // a mission waiting its turn (or leaving the queue unrun): the queue, not the view
      if (m.state === 'queued') {
        if (!this.queue.has(m.id)) this.note('mission', `mission ${m.name} (${m.id}): queued`);
        this.queue.set(m.id, { id: m.id, name: m.name, position: m.queue_position, created_at: m.created_at });
      } else {
        this.queue.delete(m.id);
        this.note('mission', `mission ${m.name} (${m.id}): ${m.state}${m.reason ? ` (${m.reason})` : ''}`);
      }
      this.mark('queue');
      refreshQueue();
      return;
    }
    if (this.queue.delete(m.id)) this.mark('queue');
    if (!prev || prev.id !== m.id || prev.state !== m.state) refreshQueue();
    const fresh = !prev || prev.id !== m.id;
    if (fresh) {
      this.series = history ? history.slice() : [];
      this.def = null;
      this.taskDefs = new Map();
      if (prev || !history) this.note('mission', `mission ${m.name} (${m.id}): ${m.state}`);
      loadDefinition(m.id);
    } else if (prev.state !== m.state) {
      this.note('mission', `mission ${m.name}: ${m.state}${m.reason ? ` (${m.reason})` : ''}`);
    }
    if (!fresh && (m.version || 0) !== (prev.version || 0)) {
      // tasks arrived, were cancelled or changed: the definition and the DAG follow
      this.note('mission', `mission ${m.name}: version ${m.version}`);
      loadDefinition(m.id);
    }
    this.mission = m;
    this.missionRecv = performance.now();
    this.taskRows = new Map(m.tasks.map((t) => [t.id, t]));
    if (!fresh && prev.state !== m.state && !ACTIVE.includes(m.state)) this.sample(true);
    this.mark('header', 'map', 'dag', 'coalitions', 'controls', 'charts');
  }

  setDefinition(def) {
    for (const t of def.mission.tasks) {
      t.hard_deps = t.hard_deps || [];
      t.soft_deps = t.soft_deps || [];
    }
    this.def = def;
    this.taskDefs = new Map(def.mission.tasks.map((t) => [t.id, t]));
    this.mark('all');
  }

  onSnapshot(d) {
    this.robots = new Map();
    for (const r of d.robots || []) this.setRobot(r);
    this.coalitions = d.coalitions || [];
    if (d.replay) this.replay = d.replay;
    if (d.log) {
      this.log.clear();
      for (const item of d.log) this.onMessage(item.event, item.data, true);
    }
    if (d.history && this.mission && d.mission && this.mission.id === d.mission.id) {
      this.series = d.history.slice();
    }
    this.setMission(d.mission || null, d.history);
    refreshQueue();
    this.mark('all');
  }

  onMessage(type, d, quiet = false) {
    if (d.ev === 'pose') {
      const r = this.robots.get(d.robot);
      if (r) {
        r.position = [d.x, d.y];
        this.mark('map');
      }
      return;
    }
    const row = d.task ? this.taskRows.get(d.task) : null;
    if (d.ev === 'work' && row && row.state !== 'achieved') {
      row.progress = Math.min(row.work, d.progress);
      this.mark('dag', 'coalitions', 'map');
    } else if (d.ev === 'achieved' && row) {
      Object.assign(row, { state: 'achieved', progress: row.work, leader: null, members: [] });
      this.mark('dag', 'map', 'header');
    } else if (d.ev === 'kill' && d.robot) {
      const death = this.deaths.get(d.robot) || {};
      death.step = d.step;
      this.deaths.set(d.robot, death);
      this.mark('map', 'robots');
    }
    const entry = describe(type, d);
    if (entry) {
      this.log.add(entry, quiet && this.replay ? `${((d.step || 0) * this.tick).toFixed(1)} s` : this.wall());
      this.mark('log');
    }
  }

  /** Robots of the mission's team when there is one, else every robot seen. */
  teamRobots() {
    const ids = this.mission && this.mission.team && this.mission.team.length ? this.mission.team : [...this.robots.keys()];
    return ids.map((id) => this.robots.get(id)).filter(Boolean);
  }

  sample(force = false) {
    const m = this.mission;
    if (!m) return;
    const t = this.missionTime();
    const last = this.series[this.series.length - 1];
    if (last && t < last.t - 1e-6) this.series = this.series.filter((x) => x.t <= t);
    const prev = this.series[this.series.length - 1];
    if (!force && prev && t - prev.t < SAMPLE_S) return;
    if (!force && !ACTIVE.includes(m.state) && prev) return;
    const team = this.teamRobots();
    const sum = (name) => {
      let total = 0;
      for (const r of team) {
        const v = this.counter(r.id, name);
        if (v === null) return null;
        total += v;
      }
      return total;
    };
    const alive = team.filter((r) => r.alive);
    const point = {
      t: Math.round(t * 1000) / 1000,
      achieved: m.tasks.filter((x) => x.state === 'achieved').length,
      sent: sum('sent') ?? m.messages ?? null,
      dropped: sum('dropped') ?? m.dropped ?? null,
      alive: alive.length,
      busy: alive.filter((r) => r.role === 'leader' || r.role === 'member').length,
    };
    if (prev && Math.abs(prev.t - point.t) < 1e-6) this.series[this.series.length - 1] = point;
    else this.series.push(point);
    if (this.series.length > MAX_SAMPLES) this.series = this.series.filter((_, i) => i % 2 === 0);
    this.mark('charts');
  }

  robotTip(r) {
    const caps = (r.capabilities || []).join(',');
    const pos = r.position ? `(${r.position[0].toFixed(1)}, ${r.position[1].toFixed(1)})` : '';
    if (!r.alive) return `${r.id} dead: ${this.deathText(r.id)} · caps ${caps} · last at ${pos}`;
    const what = r.role ? `${r.role} of ${r.task}` : 'idle';
    return `${r.id} ${what}${r.healthy === false ? ' · MALFUNCTION' : ''} · caps ${caps} · at ${pos}`;
  }

  deathText(id) {
    const d = this.deaths.get(id);
    if (!d) return 'died (time unknown)';
    const parts = [];
    if (d.step !== undefined && d.step !== null) parts.push(`died at step ${d.step} (${(d.step * this.tick).toFixed(1)} s into the mission)`);
    if (!this.replay && d.at) parts.push(`${parts.length ? 'lost' : 'died'} at ${clock(d.at)}`);
    return parts.join(', ') || 'died';
  }

  lastSeenText(r, now) {
    if (this.replay) return r.alive ? 'now' : `${fmt(r.last_seen, 1)} s ago`;
    if (r.alive) return 'now';
    const d = this.deaths.get(r.id);
    return d && d.at ? `${Math.max(0, (now - d.at) / 1000).toFixed(0)} s ago` : '–';
  }
}

// ---------------------------------------------------------------------------- wiring

const model = new Model();
const stats = { count: 0, meanMs: 0, maxMs: 0, lastMs: 0, totalMs: 0, messages: 0, views: {} };
window.__mrcfRenderStats = stats;

const views = {};
let scheduled = false;
let lastFrame = 0;

function schedule() {
  if (scheduled) return;
  scheduled = true;
  const wait = Math.max(0, MIN_FRAME_MS - (performance.now() - lastFrame));
  setTimeout(() => requestAnimationFrame(frame), wait);
}

function frame() {
  scheduled = false;
  const t0 = performance.now();
  lastFrame = t0;
  const d = model.dirty;
  model.dirty = new Set();
  const all = d.has('all');
  const timed = (name, fn) => {
    const a = performance.now();
    fn();
    stats.views[name] = (stats.views[name] || 0) + performance.now() - a;
  };
  if (all || d.has('header')) timed('header', renderHeader);
  if (all || d.has('queue')) timed('queue', renderQueue);
  if (all || d.has('map')) timed('map', () => views.map.render(model));
  if (all || d.has('dag')) timed('dag', () => views.dag.render(model));
  if (all || d.has('coalitions')) timed('coalitions', () => views.tables.renderCoalitions(model));
  if (all || d.has('robots')) timed('robots', () => views.tables.renderRobots(model, Date.now()));
  if (all || d.has('log')) timed('log', () => views.log.render());
  if (all || d.has('charts')) {
    const total = model.mission ? model.mission.tasks.length : 0;
    timed('charts', () => views.charts.render(model.series, total, model.teamRobots().length));
  }
  if (all || d.has('controls') || d.has('robots')) {
    timed('controls', () => {
      views.controls.renderRobots();
      views.controls.refresh();
    });
  }
  if (model.replay) timed('replay', () => views.replay.render());
  const ms = performance.now() - t0;
  stats.count += 1;
  stats.totalMs += ms;
  stats.meanMs = stats.totalMs / stats.count;
  stats.maxMs = Math.max(stats.maxMs, ms);
  stats.lastMs = ms;
  if (model.dirty.size) schedule();
}

function renderHeader() {
  const m = model.mission;
  const state = byId('mission-state');
  const name = m ? `${m.name}` : 'no mission';
  setText(byId('mission-name'), name);
  byId('mission-name').title = m ? m.id : '';
  setText(state, m ? m.state : 'none');
  state.className = `state ${m ? m.state : ''}`;
  if (!m) {
    setText(byId('mission-facts'), 'upload a mission to start');
    return;
  }
  const team = model.teamRobots();
  const alive = team.filter((r) => r.alive).length;
  // Achievements arrive as world events before the next status: count the task rows.
  const achieved = [...model.taskRows.values()].filter((t) => t.state === 'achieved').length;
  const late = (m.late_tasks || []).length || m.deadline_misses || 0;
  setText(byId('mission-facts'),
    `step ${m.steps} · ${achieved}/${m.tasks.length} achieved · ${late ? `${late} late · ` : ''}` +
    `${fmt(m.elapsed_s, 1)} s · ` +
    `${fmt(m.messages)} messages · ${fmt(m.dropped)} dropped · ${fmt(m.warnings)} warnings · ` +
    `${alive}/${team.length} robots alive`);
}

function renderQueue() {
  const box = byId('queue');
  const items = [...model.queue.values()].sort(
    (a, b) => (a.position || 1e9) - (b.position || 1e9) || a.created_at - b.created_at);
  box.hidden = items.length === 0;
  const key = items.map((q) => `${q.id}:${q.position}`).join(',');
  if (box.dataset.key === key) return;
  box.dataset.key = key;
  byId('queue-list').replaceChildren(...items.map((q, i) => h('li', {
    'data-testid': `queue-item-${q.id}`, 'data-mission': q.id, 'data-position': q.position || i + 1,
    title: `${q.id}: queued, position ${q.position || i + 1}; it runs when the ones before it end`,
  }, h('b', {}, `#${q.position || i + 1}`), ` ${q.name}`)));
}

// The queue's positions, from GET api/v1/missions (one request at a time; one more if
// something changed meanwhile).
let queueBusy = false;
let queueAgain = false;
async function refreshQueue() {
  if (model.config.mode === 'replay') return;
  if (queueBusy) {
    queueAgain = true;
    return;
  }
  queueBusy = true;
  try {
    const r = await fetch('api/v1/missions');
    if (r.ok) {
      const rows = await r.json();
      const shown = model.mission ? model.mission.id : null;
      model.queue = new Map(rows.filter((m) => m.state === 'queued' && m.id !== shown).map(
        (m) => [m.id, { id: m.id, name: m.name, position: m.queue_position, created_at: m.created_at }]));
      model.mark('queue');
      schedule();
    }
  } catch {
    // the next state change asks again
  } finally {
    queueBusy = false;
    if (queueAgain) {
      queueAgain = false;
      refreshQueue();
    }
  }
}

let defWanted = null;
async function loadDefinition(id) {
  defWanted = id;
  try {
    const r = await fetch(`api/v1/dashboard/missions/${encodeURIComponent(id)}`);
    if (r.ok) {
      const def = await r.json();
      if (defWanted === id && model.mission && model.mission.id === id) {
        model.setDefinition(def);
        schedule();
      }
      return;
    }
  } catch {
    // retried below
  }
  setTimeout(() => {
    if (defWanted === id && !model.def) loadDefinition(id);
  }, DEF_RETRY_MS);
}

function connect() {
  const conn = byId('conn');
  const es = new EventSource('api/v1/events');
  const on = (type, fn) => es.addEventListener(type, (e) => {
    stats.messages += 1;
    let data;
    try {
      data = JSON.parse(e.data);
    } catch {
      return;
    }
    fn(data);
    schedule();
  });
  es.onopen = () => {
    model.connected = true;
    setText(conn, model.replay ? 'replay' : 'live');
    conn.className = 'conn live';
  };
  es.onerror = () => {
    model.connected = false;
    setText(conn, 'reconnecting…');
    conn.className = 'conn down';
  };
  on('snapshot', (d) => model.onSnapshot(d));
  on('robot', (d) => model.setRobot(d));
  on('coalition', (d) => {
    model.coalitions = d.coalitions || [];
    model.mark('coalitions', 'map');
  });
  on('mission', (d) => model.setMission(d));
  on('event', (d) => model.onMessage('event', d));
  on('warning', (d) => model.onMessage('warning', d));
  on('replay', (d) => {
    model.replay = d;
    model.mark('header');
  });
}

async function start() {
  try {
    const r = await fetch('api/v1/dashboard/config');
    if (r.ok) model.config = await r.json();
  } catch {
    // keep the defaults: live, token needed
  }
  views.map = new MapView(byId('map'));
  views.dag = new DagView(byId('dag'));
  views.tables = new Tables(
    byId('coalitions').querySelector('tbody'), byId('robots').querySelector('tbody'),
    byId('coalition-count'), byId('robot-count'));
  views.log = new EventLog(byId('log'), byId('filter-robot'), byId('filter-task'),
    byId('filter-kind'), byId('log-count'));
  views.log.onChange = () => {
    model.mark('log');
    schedule();
  };
  model.log = views.log;
  views.charts = new Charts(byId('chart-achieved'), byId('chart-messages'), byId('chart-robots'));
  views.charts.onResize = () => {
    model.mark('charts');
    schedule();
  };
  views.controls = new Controls(model, schedule);
  views.controls.configure(model.config);
  views.replay = new ReplayBar(model);
  if (model.config.mode === 'replay') {
    model.replay = model.config.replay || null;
    views.replay.show();
    document.title = 'mrcf replay';
  }
  connect();
  setInterval(() => {
    model.sample();
    // Robot rows' "last seen" and the header's time move on even without messages.
    if (model.mission && ACTIVE.includes(model.mission.state)) model.mark('robots');
    if (model.dirty.size) schedule();
  }, 250);
  window.addEventListener('resize', () => {
    model.mark('all');
    schedule();
  });
  // Keep the datalists of the log filters in step with what is known.
  setInterval(() => {
    const fill = (id, values) => {
      const list = byId(id);
      const key = values.join(',');
      if (list.dataset.key === key) return;
      list.dataset.key = key;
      list.replaceChildren(...values.map((v) => {
        const o = document.createElement('option');
        o.value = v;
        return o;
      }));
    };
    fill('robot-ids', [...model.robots.keys()].sort());
    fill('task-ids', [...model.taskRows.keys()]);
  }, 1000);
  schedule();
}

start();
