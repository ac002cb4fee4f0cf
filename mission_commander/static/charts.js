// Three small charts, SVG polylines over mission time (no chart library): tasks achieved,
// messages and drops per second (differences of the cumulative counters between two
// samples), and robots alive / in a coalition. Samples are {t, achieved, sent, dropped,
// alive, busy}; at most MAX_POINTS are drawn (evenly strided).

import { s, setAttr, setText } from './dom.js';

const MAX_POINTS = 400;
const M = { l: 4, r: 4, t: 11, b: 11 };

class Chart {
  constructor(svg, lines) {
    this.svg = svg;
    this.frame = s('rect', { class: 'frame' });
    this.lines = lines.map((cls) => s('polyline', { class: cls, points: '' }));
    this.top = s('text', { x: M.l + 2, y: 9 });
    this.right = s('text', { 'text-anchor': 'end', y: 9 });
    this.bottom = s('text', { 'text-anchor': 'end' });
    this.left = s('text', { x: M.l + 2 });
    svg.append(this.frame, ...this.lines, this.top, this.right, this.bottom, this.left);
    // Sizes come from a ResizeObserver: reading clientWidth while drawing would force a
    // layout of the whole page on every frame.
    this.W = 200;
    this.H = 60;
    if (typeof ResizeObserver !== 'undefined') {
      new ResizeObserver((entries) => {
        for (const e of entries) {
          this.W = Math.max(60, Math.round(e.contentRect.width));
          this.H = Math.max(36, Math.round(e.contentRect.height));
        }
        if (this.onResize) this.onResize();
      }).observe(svg);
    }
  }

  draw(series, values, yMaxHint, label) {
    const { W, H } = this;
    setAttr(this.svg, 'viewBox', `0 0 ${W} ${H}`);
    setAttr(this.frame, 'x', M.l); setAttr(this.frame, 'y', M.t);
    setAttr(this.frame, 'width', W - M.l - M.r); setAttr(this.frame, 'height', H - M.t - M.b);
    const stride = Math.max(1, Math.ceil(series.length / MAX_POINTS));
    const pts = [];
    for (let i = 0; i < series.length; i += stride) pts.push(i);
    if (series.length && pts[pts.length - 1] !== series.length - 1) pts.push(series.length - 1);
    const t0 = series.length ? series[0].t : 0;
    const t1 = Math.max(t0 + 1, series.length ? series[series.length - 1].t : 1);
    let yMax = yMaxHint || 1;
    const cols = values.map((f) => pts.map((i) => f(series, i)));
    for (const col of cols) for (const v of col) if (v !== null && v > yMax) yMax = v;
    const x = (t) => M.l + ((t - t0) / (t1 - t0)) * (W - M.l - M.r);
    const y = (v) => H - M.b - (v / yMax) * (H - M.t - M.b);
    cols.forEach((col, k) => {
      const parts = [];
      col.forEach((v, j) => {
        if (v !== null) parts.push(`${x(series[pts[j]].t).toFixed(1)},${y(v).toFixed(1)}`);
      });
      setAttr(this.lines[k], 'points', parts.join(' '));
    });
    setText(this.top, `max ${formatNum(yMax)}`);
    setAttr(this.right, 'x', W - M.r - 2);
    setText(this.right, label);
    setAttr(this.bottom, 'x', W - M.r - 2); setAttr(this.bottom, 'y', H - 1);
    setText(this.bottom, `${Math.round(t1)} s`);
    setAttr(this.left, 'y', H - 1);
    setText(this.left, `${Math.round(t0)} s`);
  }
}

function formatNum(v) {
  return v >= 100 ? String(Math.round(v)) : String(Math.round(v * 10) / 10);
}

function rate(field) {
  return (series, i) => {
    if (i === 0) return null;
    const a = series[i - 1], b = series[i];
    if (a[field] === null || b[field] === null || a[field] === undefined || b[field] === undefined) return null;
    const dt = b.t - a.t;
    return dt > 0 ? Math.max(0, (b[field] - a[field]) / dt) : null;
  };
}

export class Charts {
  constructor(achieved, messages, robots) {
    this.achieved = new Chart(achieved, ['c1']);
    this.messages = new Chart(messages, ['c1', 'c2']);
    this.robots = new Chart(robots, ['c1', 'c2']);
  }

  set onResize(fn) {
    for (const c of [this.achieved, this.messages, this.robots]) c.onResize = fn;
  }

  render(series, totalTasks, teamSize) {
    const last = series.length ? series[series.length - 1] : null;
    this.achieved.draw(series, [(sr, i) => sr[i].achieved], totalTasks,
      last ? `${last.achieved}/${totalTasks}` : '');
    const msg = rate('sent'), drop = rate('dropped');
    const n = series.length;
    const cur = n > 1 ? msg(series, n - 1) : null;
    const curDrop = n > 1 ? drop(series, n - 1) : null;
    this.messages.draw(series, [msg, drop], 1,
      cur === null ? '' : `${formatNum(cur)}/s, ${curDrop === null ? '–' : formatNum(curDrop)}/s`);
    this.robots.draw(series, [(sr, i) => sr[i].alive, (sr, i) => sr[i].busy], teamSize,
      last ? `${last.alive} alive, ${last.busy} busy` : '');
  }
}
