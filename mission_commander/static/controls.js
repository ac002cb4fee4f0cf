// The controls: an API token field (kept in sessionStorage for this tab only) that enables
// mission upload (file picker or drag and drop; a 422's field/reason list is shown next to
// the field), abort, a drop rate for all robots or one, kill a robot, and reset faults.
// Every action is one REST call of the commander (missions) or of its proxy to the fault
// injector (api/v1/dashboard/faults), with `Authorization: Bearer <token>`; results and
// errors are shown in the panel. In a replay the panel is disabled and the replay bar
// (play, pause, speed, time slider; POST api/v1/replay) is shown instead.

import { byId, clock, h, setText } from './dom.js';

const TOKEN_KEY = 'mrcf-token';
const FAULTS_POLL_MS = 2000;

async function call(method, url, body, token) {
  const headers = { Accept: 'application/json' };
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  if (token) headers.Authorization = `Bearer ${token}`;
  let response;
  try {
    response = await fetch(url, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    return { ok: false, status: 0, data: { detail: `not reachable: ${err.message}` } };
  }
  let data = null;
  try {
    data = await response.json();
  } catch {
    data = null;
  }
  return { ok: response.ok, status: response.status, data };
}

/** A non-2xx answer as lines: a 422's list becomes one `field: reason` per problem. */
export function errorLines(res) {
  const detail = res.data && typeof res.data === 'object' && 'detail' in res.data ? res.data.detail : res.data;
  if (Array.isArray(detail)) {
    return detail.map((e) => {
      const loc = (e.loc || []).filter((p, i) => !(i === 0 && p === 'body')).join('.');
      let reason = String(e.msg ?? JSON.stringify(e)).replace(/^Value error, /, '');
      // The commander's messages often start with the location already (tasks[0].reqno: ...).
      const head = reason.match(/^([\w.\[\]-]+): /);
      if (head && head[1].replace(/\[(\d+)\]/g, '.$1') === loc) reason = reason.slice(head[0].length);
      return loc ? `${loc}: ${reason}` : reason;
    });
  }
  const text = typeof detail === 'string' ? detail : detail ? JSON.stringify(detail) : '';
  return [`${res.status || 'error'}${text ? `: ${text}` : ''}`];
}

function sameTargets(a, b) {
  return a.length === b.length && [...a].sort().join(',') === [...b].sort().join(',');
}

export class Controls {
  constructor(model, onChange) {
    this.model = model;
    this.onChange = onChange;
    this.token = byId('token');
    this.note = byId('controls-note');
    this.result = byId('control-result');
    this.uploadBox = byId('upload-box');
    this.faultBox = byId('fault-box');
    this.file = byId('mission-file');
    this.zone = byId('drop-zone');
    this.uploadBtn = byId('upload');
    this.abortBtn = byId('abort');
    this.errors = byId('upload-errors');
    this.dropRate = byId('drop-rate');
    this.dropTarget = byId('drop-target');
    this.killTarget = byId('kill-target');
    this.faultList = byId('faults');
    this.pendingMission = null;
    this.robotKey = '';
    this.mode = 'live';
    this.faultsEnabled = false;
    this.busy = false;
    this.token.value = sessionStorage.getItem(TOKEN_KEY) || '';
    this.token.addEventListener('input', () => {
      sessionStorage.setItem(TOKEN_KEY, this.token.value.trim());
      this.refresh();
    });
    this.file.addEventListener('change', () => {
      if (this.file.files && this.file.files[0]) this.read(this.file.files[0]);
    });
    this.zone.addEventListener('dragover', (e) => {
      e.preventDefault();
      this.zone.classList.add('over');
    });
    this.zone.addEventListener('dragleave', () => this.zone.classList.remove('over'));
    this.zone.addEventListener('drop', (e) => {
      e.preventDefault();
      this.zone.classList.remove('over');
      if (this.uploadBox.disabled) return;
      const f = e.dataTransfer && e.dataTransfer.files && e.dataTransfer.files[0];
      if (f) this.read(f);
    });
    this.uploadBtn.addEventListener('click', () => this.upload());
    this.abortBtn.addEventListener('click', () => this.abort());
    byId('drop-set').addEventListener('click', () => this.setDrop());
    byId('kill').addEventListener('click', () => this.kill());
    byId('faults-reset').addEventListener('click', () => this.resetFaults());
  }

  configure(config) {
    this.mode = config.mode;
    this.auth = Boolean(config.auth);
    this.faultsEnabled = config.mode === 'live' && Boolean(config.faults);
    if (this.faultsEnabled) {
      this.pollFaults();
      setInterval(() => this.pollFaults(), FAULTS_POLL_MS);
    }
    this.refresh();
  }

  get tokenValue() {
    return this.token.value.trim();
  }

  refresh() {
    const live = this.mode === 'live';
    const allowed = live && (!this.auth || this.tokenValue !== '');
    this.uploadBox.disabled = !allowed;
    this.faultBox.disabled = !allowed || !this.faultsEnabled;
    this.token.disabled = !live;
    if (!live) setText(this.note, 'replay: the controls act on live deployments only');
    else if (!allowed) setText(this.note, 'enter the API token (DATA_DIR/api-token) to enable the controls');
    else setText(this.note, '');
    this.uploadBtn.disabled = !allowed || !this.pendingMission || this.busy;
    const m = this.model.mission;
    this.abortBtn.disabled = !allowed || !m || !['distributing', 'running'].includes(m.state) || this.busy;
  }

  /** Keep the robot selects in step with the robots seen. */
  renderRobots() {
    const ids = [...this.model.robots.keys()].sort((a, b) => a.localeCompare(b, undefined, { numeric: true }));
    const alive = ids.filter((id) => this.model.robots.get(id).alive);
    const key = `${ids.join(',')}|${alive.join(',')}`;
    if (key === this.robotKey) return;
    this.robotKey = key;
    const dropWas = this.dropTarget.value;
    this.dropTarget.replaceChildren(h('option', { value: '*' }, 'all robots'),
      ...ids.map((id) => h('option', { value: id }, id)));
    if ([...this.dropTarget.options].some((o) => o.value === dropWas)) this.dropTarget.value = dropWas;
    const killWas = this.killTarget.value;
    this.killTarget.replaceChildren(...alive.map((id) => h('option', { value: id }, id)));
    if (alive.includes(killWas)) this.killTarget.value = killWas;
  }

  say(text, cls = '') {
    this.result.className = `note ${cls}`;
    setText(this.result, text);
  }

  read(file) {
    this.pendingMission = null;
    this.errors.replaceChildren();
    const reader = new FileReader();
    reader.onload = () => {
      try {
        this.pendingMission = { name: file.name, body: JSON.parse(String(reader.result)) };
        this.say(`${file.name}: ready to upload`);
      } catch (err) {
        this.errors.replaceChildren(h('li', {}, `${file.name}: not valid JSON: ${err.message}`));
        this.say('');
      }
      this.refresh();
    };
    reader.onerror = () => {
      this.errors.replaceChildren(h('li', {}, `${file.name}: cannot be read`));
      this.refresh();
    };
    reader.readAsText(file);
  }

  async run(what, fn) {
    this.busy = true;
    this.refresh();
    try {
      await fn();
    } catch (err) {
      this.say(`${what}: ${err.message}`, 'bad');
    } finally {
      this.busy = false;
      this.refresh();
      if (this.onChange) this.onChange();
    }
  }

  upload() {
    const pending = this.pendingMission;
    if (!pending) return;
    return this.run('upload', async () => {
      this.errors.replaceChildren();
      this.say(`uploading ${pending.name}…`);
      const res = await call('POST', 'api/v1/missions', pending.body, this.tokenValue);
      if (res.ok) {
        this.say(`mission ${res.data.id}: ${res.data.state}`, 'good');
        this.pendingMission = null;
        this.file.value = '';
      } else {
        this.errors.replaceChildren(...errorLines(res).map((line) => h('li', {}, line)));
        this.say(`upload of ${pending.name} refused (${res.status})`, 'bad');
      }
    });
  }

  abort() {
    const m = this.model.mission;
    if (!m) return;
    return this.run('abort', async () => {
      const res = await call('POST', `api/v1/missions/${encodeURIComponent(m.id)}/abort`, undefined, this.tokenValue);
      if (res.ok) this.say(`mission ${m.id}: ${res.data.state}`, 'good');
      else this.say(`abort refused: ${errorLines(res).join('; ')}`, 'bad');
    });
  }

  setDrop() {
    const rate = Number(this.dropRate.value);
    const target = this.dropTarget.value || '*';
    if (!(rate >= 0 && rate <= 1)) {
      this.say('drop rate: a number from 0 to 1', 'bad');
      return;
    }
    return this.run('drop', async () => {
      const targets = [target];
      const view = await call('GET', 'api/v1/dashboard/faults');
      if (!view.ok) throw new Error(errorLines(view).join('; '));
      for (const rule of view.data.rules || []) {
        if (rule.type === 'drop' && !rule.kinds && sameTargets(rule.targets, targets)) {
          const del = await call('DELETE', `api/v1/dashboard/faults/${encodeURIComponent(rule.id)}`, undefined, this.tokenValue);
          if (!del.ok && del.status !== 404) throw new Error(errorLines(del).join('; '));
        }
      }
      const who = target === '*' ? 'every robot' : target;
      if (rate > 0) {
        const res = await call('POST', 'api/v1/dashboard/faults', { type: 'drop', rate, targets }, this.tokenValue);
        if (!res.ok) throw new Error(errorLines(res).join('; '));
        this.say(`drop ${Math.round(rate * 100)}% on ${who} (rule ${res.data.id})`, 'good');
      } else {
        this.say(`no drop on ${who}`, 'good');
      }
      this.model.note('fault', `operator: drop ${Math.round(rate * 100)}% on ${who}`, target === '*' ? [] : [target]);
      await this.pollFaults();
    });
  }

  kill() {
    const robot = this.killTarget.value;
    if (!robot) return;
    return this.run('kill', async () => {
      const res = await call('POST', 'api/v1/dashboard/faults', { type: 'kill', targets: [robot] }, this.tokenValue);
      if (!res.ok) throw new Error(errorLines(res).join('; '));
      const how = (res.data.kills || []).map((k) => `${k.method}${k.pid ? ` pid ${k.pid}` : ''}`).join(', ');
      this.say(`killed ${robot}${how ? ` (${how})` : ''}`, 'good');
      this.model.note('fault', `operator: kill ${robot}${how ? ` (${how})` : ''}`, [robot]);
      await this.pollFaults();
    });
  }

  resetFaults() {
    return this.run('reset', async () => {
      const res = await call('POST', 'api/v1/dashboard/faults/reset', undefined, this.tokenValue);
      if (!res.ok) throw new Error(errorLines(res).join('; '));
      this.say(`faults reset (${res.data.cleared} cleared)`, 'good');
      this.model.note('fault', `operator: faults reset (${res.data.cleared} cleared)`, []);
      await this.pollFaults();
    });
  }

  async pollFaults() {
    if (!this.faultsEnabled) return;
    const res = await call('GET', 'api/v1/dashboard/faults');
    if (!res.ok) {
      this.faultList.replaceChildren(h('li', { class: 'bad' }, `fault injector: ${errorLines(res).join('; ')}`));
      return;
    }
    const items = [];
    for (const r of res.data.rules || []) {
      const targets = r.targets.join(',') === '*' ? 'all robots' : r.targets.join(', ');
      const kinds = r.kinds ? ` [${r.kinds.join(',')}]` : '';
      const until = r.expires_at ? ` until ${clock(r.expires_at * 1000)}` : '';
      let what = r.type;
      if (r.type === 'drop') what = `drop ${Math.round(r.rate * 100)}%`;
      if (r.type === 'delay') what = `delay ${r.ms} ms`;
      items.push(h('li', { 'data-rule': r.id }, `${what} on ${targets}${kinds}${until}`));
    }
    for (const k of (res.data.kills || []).slice(-3)) {
      items.push(h('li', {}, `killed ${k.robot} at ${clock(k.at * 1000)} (${k.method})`));
    }
    if (!items.length) items.push(h('li', { class: 'empty' }, 'no fault active'));
    this.faultList.replaceChildren(...items);
  }
}

/** The replay bar: play/pause, speed, and a slider to seek (POST api/v1/replay). */
export class ReplayBar {
  constructor(model) {
    this.model = model;
    this.bar = byId('replay-bar');
    this.play = byId('replay-play');
    this.speed = byId('replay-speed');
    this.slider = byId('replay-slider');
    this.pos = byId('replay-pos');
    this.dragging = false;
    this.play.addEventListener('click', () => {
      const r = this.model.replay;
      this.send({ action: r && r.playing ? 'pause' : 'play' });
    });
    this.speed.addEventListener('change', () => this.send({ action: 'speed', speed: Number(this.speed.value) }));
    this.slider.addEventListener('input', () => {
      this.dragging = true;
      setText(this.pos, `step ${this.slider.value}/${this.slider.max}`);
    });
    this.slider.addEventListener('change', () => {
      this.dragging = false;
      this.send({ action: 'seek', step: Number(this.slider.value) });
    });
  }

  show() {
    this.bar.hidden = false;
  }

  async send(body) {
    const res = await call('POST', 'api/v1/replay', body);
    if (res.ok) {
      this.model.replay = res.data;
      this.render();
    }
  }

  render() {
    const r = this.model.replay;
    if (!r) return;
    setText(this.play, r.playing ? 'pause' : 'play');
    const speed = String(r.speed);
    if (![...this.speed.options].some((o) => o.value === speed)) {
      this.speed.append(h('option', { value: speed }, `x${speed}`));
    }
    if (this.speed.value !== speed && document.activeElement !== this.speed) this.speed.value = speed;
    if (!this.dragging) {
      if (this.slider.max !== String(r.steps)) this.slider.max = String(r.steps);
      if (this.slider.value !== String(r.step)) this.slider.value = String(r.step);
      setText(this.pos, `step ${r.step}/${r.steps} · ${r.elapsed_s.toFixed(1)} s${r.counters ? '' : ' · no message counters'}`);
    }
  }
}
