// The coalitions table (task, leader, members, max cost, progress bar) and the robots
// table (id, capabilities, role, current task, cost, alive, last seen, messages sent,
// received and dropped). Rows are keyed (a coalition by task and leader, a robot by id),
// created once and updated cell by cell.

import { fmt, h, setText, toggleClass } from './dom.js';

class KeyedTable {
  constructor(tbody, columns, emptyText) {
    this.tbody = tbody;
    this.columns = columns;
    this.rows = new Map();
    this.empty = h('tr', { class: 'empty' }, h('td', { colspan: columns.length }, emptyText));
  }

  /** items: [{key, testid, cells: [text|{text, bar}], cls: {name: bool}}] in display order. */
  update(items) {
    const seen = new Set();
    let index = 0;
    for (const item of items) {
      seen.add(item.key);
      let row = this.rows.get(item.key);
      if (!row) {
        const tds = this.columns.map((c) => h('td', { class: c.cls || null }));
        const tr = h('tr', { 'data-testid': item.testid, 'data-key': item.key }, ...tds);
        row = { tr, tds, bars: new Map() };
        this.rows.set(item.key, row);
      }
      item.cells.forEach((cell, i) => {
        const td = row.tds[i];
        if (cell && typeof cell === 'object' && 'bar' in cell) {
          let bar = row.bars.get(i);
          if (!bar) {
            const fill = h('span');
            const label = h('span', { class: 'bar-label' });
            td.replaceChildren(h('span', { class: 'bar' }, fill), label);
            bar = { fill, label, width: '' };
            row.bars.set(i, bar);
          }
          const width = `${Math.round(100 * Math.max(0, Math.min(1, cell.bar)))}%`;
          if (width !== bar.width) {
            bar.fill.style.width = width;
            bar.width = width;
          }
          setText(bar.label, cell.text);
        } else {
          setText(td, cell);
        }
      });
      for (const [name, on] of Object.entries(item.cls || {})) toggleClass(row.tr, name, on);
      if (this.tbody.children[index] !== row.tr) this.tbody.insertBefore(row.tr, this.tbody.children[index] || null);
      index++;
    }
    for (const [key, row] of this.rows) {
      if (!seen.has(key)) {
        row.tr.remove();
        this.rows.delete(key);
      }
    }
    if (!items.length) {
      if (this.empty.parentNode !== this.tbody) this.tbody.append(this.empty);
    } else if (this.empty.parentNode) {
      this.empty.remove();
    }
  }
}

export class Tables {
  constructor(coalitionBody, robotBody, coalitionCount, robotCount) {
    this.coalitions = new KeyedTable(coalitionBody, [
      {}, { cls: 'leader' }, {}, { cls: 'num' }, {},
    ], 'no coalition');
    this.robots = new KeyedTable(robotBody, [
      {}, {}, {}, {}, { cls: 'num' }, { cls: 'alive' }, { cls: 'num' }, { cls: 'num' },
      { cls: 'num' }, { cls: 'num' },
    ], 'no robot seen yet');
    this.coalitionCount = coalitionCount;
    this.robotCount = robotCount;
  }

  renderCoalitions(model) {
    const items = model.coalitions.map((c) => {
      const row = model.taskRows.get(c.task);
      const progress = row ? row.progress : 0;
      const work = row ? row.work : 1;
      const reqno = row ? row.reqno : '?';
      return {
        key: `${c.task}|${c.leader}`,
        testid: `coalition-${c.task}`,
        cells: [
          c.task,
          c.leader,
          `${c.members.join(', ')} (${c.members.length}/${reqno})`,
          fmt(c.max_cost, 1),
          { bar: progress / Math.max(1, work), text: `${progress}/${work}` },
        ],
      };
    });
    this.coalitions.update(items);
    setText(this.coalitionCount, `${model.coalitions.length}`);
  }

  renderRobots(model, now) {
    const robots = [...model.robots.values()].sort((a, b) => a.id.localeCompare(b.id, undefined, { numeric: true }));
    const items = robots.map((r) => ({
      key: r.id,
      testid: `robot-row-${r.id}`,
      cls: { dead: !r.alive, sick: r.alive && r.healthy === false },
      cells: [
        r.id,
        (r.capabilities || []).join(', '),
        r.alive ? r.role || '–' : '–',
        r.alive ? r.task || '–' : '–',
        r.alive && r.task ? fmt(r.cost, 1) : '–',
        r.alive ? (r.healthy === false ? 'malfunction' : 'yes') : 'dead',
        model.lastSeenText(r, now),
        fmt(model.counter(r.id, 'sent')),
        fmt(model.counter(r.id, 'received')),
        fmt(model.counter(r.id, 'dropped')),
      ],
    }));
    this.robots.update(items);
    const alive = robots.filter((r) => r.alive).length;
    setText(this.robotCount, `${alive}/${robots.length} alive`);
  }
}
