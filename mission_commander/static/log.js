// The event log: auctions, awards, joins, releases and leaves (from the robots' role
// changes), precaution warnings (which routine fired and why), failures detected (kills,
// lost robots, malfunctions, missing acks), achievements, mission state changes and the
// operator's own fault actions. Filter by robot (exact id), task (substring) and kind
// (prefix). Newest first; the page keeps MAX_KEPT entries and shows MAX_SHOWN of the
// matching ones. New entries are prepended; a filter change rebuilds the list.
//
// Bids are not in the stream: the robots publish role changes and warnings, not every
// bid, so an auction shows as opened, closed, and the award that follows it.

import { h, setText } from './dom.js';

const MAX_KEPT = 5000;
const MAX_SHOWN = 400;

/** A stream message ("event" | "warning", data) as a log entry, or null (pose, work...). */
export function describe(type, d) {
  const ev = d.ev;
  const robot = d.robot || (d.source && !['world', 'commander'].includes(d.source) ? d.source : null);
  const task = d.task || null;
  const base = { step: d.step ?? null, robots: robot ? [robot] : [], tasks: task ? [task] : [] };
  if (ev === 'role') {
    const begin = d.op === 'begin';
    if (d.role === 'auctioneer') {
      return { ...base, kind: 'auction', text: begin ? `${robot} opens an auction for ${task}` : `${robot} closes its auction for ${task}` };
    }
    if (d.role === 'leader') {
      return begin
        ? { ...base, kind: 'award', text: `${robot} is awarded ${task} and leads its coalition` }
        : { ...base, kind: 'release', text: `${robot} no longer leads ${task}` };
    }
    if (d.role === 'member') {
      return begin
        ? { ...base, kind: 'join', text: `${robot} joins the coalition for ${task}` }
        : { ...base, kind: 'leave', text: `${robot} leaves the coalition for ${task} (left or released)` };
    }
    return { ...base, kind: 'role', text: `${robot} ${d.op} ${d.role} ${task}` };
  }
  if (ev === 'warning') {
    return { ...base, kind: 'precaution', text: `${robot}: ${d.precaution} on ${task}: ${d.reason}` };
  }
  if (ev === 'kill') return { ...base, kind: 'failure', text: `${d.robot} died (crash-stop) at step ${d.step}` };
  if (ev === 'malfunction') return { ...base, kind: 'failure', text: `${d.robot} malfunctions: its work no longer counts` };
  if (ev === 'achieved') return { ...base, kind: 'achieved', text: `${task} achieved at step ${d.step}` };
  if (ev === 'ack') {
    return { ...base, robots: d.target && d.target !== 'world' ? [d.target] : [], kind: 'ack',
      text: `${d.target} acknowledged the ${d.op} (${d.attempts} attempt${d.attempts === 1 ? '' : 's'})` };
  }
  if (ev === 'no_ack') {
    return { ...base, robots: d.target && d.target !== 'world' ? [d.target] : [], kind: 'failure',
      text: `${d.target} did not acknowledge the ${d.op}: ${d.error || ''} ${d.detail || ''}`.trim() };
  }
  if (ev === 'pose' || ev === 'work' || ev === 'start' || ev === 'end') return null;
  if (d.source === 'commander' && d.kind) {
    const lost = d.kind === 'robot_lost';
    const who = lost ? (String(d.detail || '').match(/robot '([^']+)'/) || [])[1] : null;
    return { ...base, robots: who ? [who] : [], kind: lost ? 'failure' : 'warning',
      text: `${lost ? 'failure detected' : d.kind}: ${d.detail || ''}` };
  }
  if (type === 'warning') return { ...base, kind: 'warning', text: JSON.stringify(d) };
  return null;
}

export class EventLog {
  constructor(list, robotInput, taskInput, kindInput, count) {
    this.list = list;
    this.inputs = { robot: robotInput, task: taskInput, kind: kindInput };
    this.count = count;
    this.entries = [];
    this.pending = [];
    this.seq = 0;
    this.filterKey = null;
    this.onChange = null;
    for (const input of Object.values(this.inputs)) {
      input.addEventListener('input', () => this.onChange && this.onChange());
    }
  }

  add(entry, when) {
    const full = { ...entry, seq: ++this.seq, when };
    this.entries.push(full);
    this.pending.push(full);
    if (this.entries.length > MAX_KEPT * 1.2) this.entries.splice(0, this.entries.length - MAX_KEPT);
    if (this.pending.length > MAX_SHOWN) this.pending.splice(0, this.pending.length - MAX_SHOWN);
  }

  clear() {
    this.entries = [];
    this.pending = [];
    this.filterKey = null;
  }

  filters() {
    return {
      robot: this.inputs.robot.value.trim().toLowerCase(),
      task: this.inputs.task.value.trim().toLowerCase(),
      kind: this.inputs.kind.value.trim().toLowerCase(),
    };
  }

  static matches(e, f) {
    if (f.robot && !e.robots.some((r) => r.toLowerCase() === f.robot)) return false;
    if (f.task && !e.tasks.some((t) => t.toLowerCase().includes(f.task))) return false;
    if (f.kind && !e.kind.startsWith(f.kind)) return false;
    return true;
  }

  row(e) {
    const when = e.step !== null && e.step !== undefined ? `s${e.step} ${e.when}` : e.when;
    return h('li', { class: `k-${e.kind}`, 'data-kind': e.kind, 'data-testid': 'log-entry' },
      h('span', { class: 'when' }, when), h('span', { class: 'kind' }, e.kind), e.text);
  }

  render() {
    const f = this.filters();
    const key = JSON.stringify(f);
    if (key !== this.filterKey) {
      this.filterKey = key;
      const shown = [];
      for (let i = this.entries.length - 1; i >= 0 && shown.length < MAX_SHOWN; i--) {
        if (EventLog.matches(this.entries[i], f)) shown.push(this.row(this.entries[i]));
      }
      this.list.replaceChildren(...shown);
    } else if (this.pending.length) {
      const fresh = [];
      for (let i = this.pending.length - 1; i >= 0; i--) {
        if (EventLog.matches(this.pending[i], f)) fresh.push(this.row(this.pending[i]));
      }
      if (fresh.length) this.list.prepend(...fresh);
      while (this.list.childElementCount > MAX_SHOWN) this.list.lastElementChild.remove();
    }
    this.pending = [];
    setText(this.count, `${this.list.childElementCount} shown of ${this.entries.length}`);
  }
}
