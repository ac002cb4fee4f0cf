"""The fleet observer: what the robots and the world say, and what it means for the mission.

Rules:
- Zenoh callbacks only enqueue (services.protocol.fabric.Inbox). `run()` drains the inbox
  every `observe_period_s` into the Fleet view, decides completion and failure of the
  running mission, and fans the changes out to the event stream and the log. A drain
  stops after DRAIN_BUDGET_S (the REST routes share the event loop).
- Who is alive: the fleet's presence (services/protocol/presence.py) with this session's
  own connection state, read every LINK_POLL_S by a thread of its own (so a busy event
  loop or a slow publication never makes it stale; a reading older than LINK_STALE_S
  counts as disconnected). A router restart that makes every token vanish and come back
  loses nobody; a robot whose token is gone while the commander stays connected is lost
  within presence's confirm_s; one whose token comes back after that is logged
  `robot_back` and counts again.
- A running mission completes when its WorldState says completed or lists every task as
  achieved. It fails when the live, healthy roster robots (not dead or malfunctioning in
  the world's view, holding the mission) cannot staff some unachieved task for longer
  than `unstaffable_grace_s`; no such verdict is given in the commander's first
  `startup_settle_s` (the liveliness history is still arriving).
- Stalls (lifecycle.StallWatch): a running mission whose world step does not advance, or
  that no team robot reports, for `stall_warn_s` is *stalled*: a `warning` of kind
  `stalled` in its log, the reason in its status; `stall_cleared` when it goes on again;
  failed with that reason once it lasts `stall_fail_s`.
- Joins: a live robot that announces itself outside the running mission's team, when the
  mission's file names no team (the live robots are its team), joins it
  (`Missions.join_robot`: a revision; the keeper sends it the package with the start).
- Trace syncs (stream.EventStream.sync_traces) of the active and the latest mission run
  when `resync_at` says: `startup_settle_s` after the start (what was in flight when the
  commander subscribed), RESYNC_AFTER_S after its session reconnects (what was
  published while the fabric was down), and RESYNC_AFTER_S after a team robot is back
  (what that robot published while its own session was down: a paused process), and
  RESYNC_AFTER_S after the world's states resume from a silence of WORLD_GAP_S (what a
  world killed mid-publication wrote to its trace but never sent).
- Traces over the fabric (mission_commander/recorder.py): every AgentEvents and
  WorldEvents goes through the recorder first, and only the events it had not seen reach
  the stream and the log. The sources' states say how much their traces hold; what the
  recorder lacks is asked for (a TracePull query, its replies enqueued by the callback
  and taken in the next cycle) and logged behind a `recovered` marker.
- A robot's row goes out when its alive/mission/role/task/leader/health changes, and
  otherwise at most every ROBOT_EVENT_PERIOD_S; the coalitions when their shape changes.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from functools import partial
from typing import Any

import zenoh

from mission_commander.config import CommanderSettings
from mission_commander.fleet import Fleet, Update, achieved_tasks
from mission_commander.lifecycle import MissionRecord, StallWatch, unstaffable
from mission_commander.missions import Missions
from mission_commander.recorder import Recorder
from mission_commander.schemas import Coalitions
from mission_commander.stream import EventStream
from mission_commander.views import Views
from services.protocol import keys
from services.protocol.fabric import Inbox, connected
from services.protocol.states import ACTIVE_MISSION_STATES
from services.protocol.wire import RosterEntry, TraceLines, TracePull, WireError, decode, encode

log = logging.getLogger("mrcf.commander")

ROBOT_EVENT_PERIOD_S = 0.5  # a robot's unchanged-role updates go out at most this often
SUMMARY_SAVE_PERIOD_S = 5.0  # a running mission's summary is saved this often
DRAIN_LIMIT = 20_000  # samples handled per observer cycle
DRAIN_BUDGET_S = 0.2  # and at most this long
LINK_POLL_S = 0.1  # the session's connection state is read this often (well under confirm_s)
LINK_STALE_S = 1.0  # a connection state older than this counts as disconnected
RESYNC_AFTER_S = 3.0  # after a reconnection, everyone has reconnected too (presence rejoin_s)
WORLD_GAP_S = 0.5  # the world's states (every tick) stopped this long: it was down
ROBOT_SIG = ("alive", "mission", "role", "task", "leader", "healthy")
PULL_TIMEOUT_S = 2.0  # a trace pull's query waits this long for its reply


class FleetObserver:
    def __init__(
        self,
        settings: CommanderSettings,
        session: zenoh.Session,
        inbox: Inbox,
        missions: Missions,
        views: Views,
        stream: EventStream,
        recorder: Recorder | None = None,
    ) -> None:
        self.settings = settings
        self.recorder = recorder or Recorder(settings.data_dir)
        # (mission, source, reply payload or None when the query is over), from callbacks
        self._pulled: queue.SimpleQueue[tuple[str, str, bytes | None]] = queue.SimpleQueue()
        self._pull_new: dict[tuple[str, str], int] = {}  # events the pull in flight brought
        self.session = session
        self.fleet: Fleet = views.fleet
        self.zenoh_ok = False
        self._inbox = inbox
        self._missions = missions
        self._views = views
        self._stream = stream
        self._started_at = time.monotonic()
        self._unstaffable_since: float | None = None
        self._robot_sent: dict[str, tuple[float, tuple[Any, ...]]] = {}
        self._dirty_robots: set[str] = set()
        self._coalition_shape: tuple[Any, ...] = ()
        self._malformed_warned_at = 0.0
        self._link_stop = threading.Event()
        self._link_thread = threading.Thread(target=self._watch_link, name="mrcf-link", daemon=True)
        self._link_ok = True
        self._link_at = time.monotonic()
        self._link_was_up = True
        self._resync: tuple[float, str] | None = None  # (monotonic) when to sync traces, why
        self._watch: StallWatch | None = None
        self._world_heard: float | None = None  # (monotonic) the world's last state
        self._watch_id = ""
        missions.on_reset.append(self._reset)

    # ------------------------------------------------------------------ life

    def start_link(self) -> None:
        """Read the connection state now (blocking: call it off the event loop)."""
        self._started_at = time.monotonic()
        self._read_link()

    def resync_at(self, mono: float, why: str) -> None:
        self._resync = (mono, why)

    async def run(self) -> None:
        self._link_thread.start()
        next_periodic = 0.0
        while True:
            try:
                self._cycle(time.time())
                if time.monotonic() >= next_periodic:
                    next_periodic = time.monotonic() + self.settings.announce_period_s
                    rec = self._missions.current or self._missions.latest
                    if rec is not None:
                        self._missions.announce(rec)
            except Exception:
                log.exception("observer cycle failed; continuing")
            await asyncio.sleep(self.settings.observe_period_s)

    async def stop(self) -> None:
        self._link_stop.set()
        if self._link_thread.is_alive():
            await asyncio.to_thread(self._link_thread.join, 5.0)

    def _reset(self, rec: MissionRecord) -> None:
        """A mission was submitted or ended: its staffing and stall verdicts start over."""
        self._unstaffable_since = None
        self._views.stalled.pop(rec.id, None)
        if rec.id == self._watch_id:
            self._watch, self._watch_id = None, ""

    # ------------------------------------------------------------------ link

    def _watch_link(self) -> None:
        """The link thread: read the session's connection state every LINK_POLL_S."""
        while not self._link_stop.wait(LINK_POLL_S):
            self._read_link()

    def _read_link(self) -> None:
        ok = connected(self.session)
        self._link_ok, self._link_at = ok, time.monotonic()
        self.zenoh_ok = ok

    def _link_up(self, mono: float) -> bool:
        return self._link_ok and mono - self._link_at < LINK_STALE_S

    # ------------------------------------------------------------------ cycle

    def _cycle(self, now: float) -> None:
        missions = self._missions
        cur = missions.current
        changed = False
        mono = time.monotonic()
        link = self._link_up(mono)
        if link and not self._link_was_up:
            log.info("the fabric is back; trace sync in %.0f s", RESYNC_AFTER_S)
            self._resync = (mono + RESYNC_AFTER_S, "the fabric was down")
        elif not link and self._link_was_up:
            log.warning("the commander's session lost the fabric")
        self._link_was_up = link
        self._stream.expire_synced(mono)
        budget = mono + DRAIN_BUDGET_S
        for i, rx in enumerate(self._inbox.drain(limit=DRAIN_LIMIT)):
            update = self.fleet.apply(rx, now)
            if update is not None:
                changed = True
                self._on_update(update, cur, now)
            if i % 256 == 255 and time.monotonic() > budget:
                break
        now = time.time()
        for update in self.fleet.poll(now, link):
            changed = True
            self._on_update(update, cur, now)
        self._take_pulled()
        if link:
            self._ask_pulls(mono)
        if self._resync is not None and mono >= self._resync[0] and link:
            why, self._resync = self._resync[1], None
            for rec in {id(r): r for r in (cur, missions.latest) if r is not None}.values():
                self._stream.sync_traces(rec, why)
        if cur is not None and cur.state == "running":
            self._evaluate(cur, now, link)
            due = now - missions.summary_saved_at >= SUMMARY_SAVE_PERIOD_S
            if due and cur.state == "running":
                missions.save_summary(cur, now)
        if changed or self._dirty_robots:
            self._emit_views(now)
        self._stream.flush()

    def _on_update(self, u: Update, cur: MissionRecord | None, now: float) -> None:
        stream = self._stream
        if u.kind in ("alive", "lost", "back") and u.robot is not None:
            self._robot_sent.pop(u.robot, None)  # goes out right away
            self._dirty_robots.add(u.robot)
            if u.kind in ("alive", "back") and cur is not None:
                # "back": a robot taken for dead whose agent started again. Its announce
                # may have come first (while it was not alive yet), and an unchanged
                # announce is no update: this is the join's last chance.
                self._maybe_join(cur, u.robot)
            if cur is not None and u.robot in cur.team:
                stream.log(cur.id, "robot_" + u.kind, {"robot": u.robot})
                if u.kind == "lost":
                    why = f"robot {u.robot!r} lost its liveliness token"
                    stream.warn(cur.id, "robot_lost", why)
                elif u.kind == "back":
                    log.info("robot %s is back (its liveliness token returned)", u.robot)
                    # What it published while its session was down never arrived: its
                    # trace has it once it has reconnected (as after our own blink).
                    self._resync = (time.monotonic() + RESYNC_AFTER_S, f"robot {u.robot} is back")
                    stream.publish(
                        "event",
                        {"source": "commander", "mission": cur.id, "ev": "robot_back"}
                        | {"robot": u.robot},
                    )
        elif u.kind in ("announce", "state") and u.robot is not None:
            self._dirty_robots.add(u.robot)
            if u.kind == "announce" and cur is not None:
                self._maybe_join(cur, u.robot)
            if u.kind == "state" and u.mission is not None:
                tally = self._views.tallies.get(u.mission)
                state = self.fleet.robots[u.robot].state
                if state is not None and u.mission in self._missions.records:
                    self.recorder.announce(u.mission, u.robot, state.trace_count)
                if tally is not None and state is not None:
                    tally.observe(state)
                if _running(cur, u.mission) and cur is not None and u.robot in cur.team:
                    self._watch_of(cur, now).robot(now)
                    self._missions.not_holding.get(cur.id, set()).discard(u.robot)
        elif u.kind == "world" and u.mission is not None:
            mono = time.monotonic()
            if self._world_heard is not None and mono - self._world_heard > WORLD_GAP_S:
                # The world was down (killed, restarted): what it wrote to its trace just
                # before may never have been published.
                gap = mono - self._world_heard
                log.info(
                    "the world is back after %.1f s; trace sync in %.0f s", gap, RESYNC_AFTER_S
                )
                self._resync = (mono + RESYNC_AFTER_S, "the world is back")
            self._world_heard = mono
            world = self.fleet.worlds.get(u.mission)
            if world is not None and u.mission in self._missions.records:
                self.recorder.announce(u.mission, "world", world.trace_count)
            if _running(cur, u.mission) and cur is not None and world is not None:
                self._watch_of(cur, now).world(world.step, now)
        elif u.kind in ("agent_events", "world_events"):
            source = u.robot if u.kind == "agent_events" else "world"
            known = u.mission in self._missions.records
            events = list(u.events)
            if u.seq is not None and known and source is not None and u.mission is not None:
                # Numbered: the recorder keeps it and says whether it is new.
                events = self.recorder.take(u.mission, source, u.seq, events)
            for ev in events:
                data = {"source": source, "mission": u.mission} | ev
                kind = str(ev.get("ev", "event"))
                stream.publish("warning" if kind == "warning" else "event", data)
                if not known or u.mission is None:
                    continue
                if u.seq is not None or not stream.already_synced(kind, data):
                    stream.log(u.mission, kind, data)
        elif u.kind == "malformed" and now - self._malformed_warned_at >= 1.0:
            self._malformed_warned_at = now
            stream.warn(None, "malformed", u.detail)
            log.warning("dropped a malformed sample: %s", u.detail)

    # ------------------------------------------------------------------ trace pulls

    def _ask_pulls(self, mono: float) -> None:
        """Ask every source of the active and the latest mission for what the recorder
        lacks (module rules)."""
        missions = self._missions
        wanted = {r.id for r in (missions.current, missions.latest) if r is not None}
        for mission, source, first in self.recorder.due_pulls(mono, wanted):
            key = keys.WORLD_TRACE if source == "world" else keys.trace_query(source)
            payload = encode(TracePull(mission=mission, first=first))

            def on_reply(reply: zenoh.Reply, m: str = mission, s: str = source) -> None:
                if reply.ok is not None:
                    self._pulled.put((m, s, reply.ok.payload.to_bytes()))

            def on_done(m: str = mission, s: str = source) -> None:
                self._pulled.put((m, s, None))

            try:
                self.session.get(
                    key,
                    zenoh.handlers.Callback(on_reply, on_done),
                    payload=payload,
                    timeout=PULL_TIMEOUT_S,
                )
            except zenoh.ZError as exc:
                log.warning("trace pull of %s from %s failed: %s", mission, source, exc)
                self.recorder.answered(mission, source, progressed=False)

    def _take_pulled(self) -> None:
        while True:
            try:
                mission, source, payload = self._pulled.get_nowait()
            except queue.Empty:
                return
            if payload is None:
                self.recorder.answered(
                    mission, source, self._pull_new.pop((mission, source), 0) > 0
                )
                continue
            try:
                lines = decode(TraceLines, payload)
            except WireError as exc:
                self._stream.warn(None, "malformed", f"a trace pull's reply: {exc}")
                continue
            if lines.source != source or lines.mission != mission:
                why = f"a trace reply of {lines.source} for {source}"
                self._stream.warn(None, "malformed", why)
                continue
            self.recorder.announce(mission, source, lines.count)
            new = self.recorder.take(mission, source, lines.first, lines.events)
            self.recorder.pulled(mission, source, len(new))
            self._pull_new[(mission, source)] = self._pull_new.get((mission, source), 0) + len(new)
            rec = self._missions.records.get(mission)
            if new and rec is not None:
                log.info("mission %s: %d events of %s pulled", mission, len(new), source)
                self._stream.log_recovered(rec, source, new, f"pulled from {source}")

    def _maybe_join(self, rec: MissionRecord, robot: str) -> None:
        """A live robot that announces itself outside the running mission's team joins it,
        when the mission's team is the live robots (its file names none)."""
        view = self.fleet.robots.get(robot)
        if rec.state != "running" or rec.names_team or robot in rec.team:
            return
        if view is None or not view.alive or view.announce is None:
            return
        st = view.state
        if st is not None and st.mission is not None and st.mission != rec.id:
            return  # it holds another mission
        log.info("robot %s joins mission %s", robot, rec.id)
        self._missions.join_robot(rec, RosterEntry.of(view.announce))

    # ------------------------------------------------------------------ verdicts

    def _watch_of(self, rec: MissionRecord, now: float) -> StallWatch:
        """The stall watch of the running mission `rec` (its clocks start at step 0, or
        now if that is later: a commander that just started knows nothing older)."""
        if self._watch is None or self._watch_id != rec.id:
            s = self.settings
            origin = max(now, rec.start_at) if rec.start_at is not None else now
            self._watch = StallWatch(s.stall_warn_s, s.stall_fail_s, origin)
            self._views.stalled.pop(self._watch_id, None)
            self._watch_id = rec.id
            self._views.stalled[rec.id] = ""
        return self._watch

    def _check_stall(self, rec: MissionRecord, now: float, link: bool) -> bool:
        """Update the mission's stall state; True when it failed for it."""
        watch = self._watch_of(rec, now)
        watch.link(link, now)
        check = watch.check(now)
        self._views.stalled[rec.id] = check.reason
        if check.began:
            log.warning("mission %s stalled: %s", rec.id, check.reason)
            self._stream.warn(rec.id, "stalled", check.reason)
            self._missions.changed(rec)
        if check.cleared_after is not None:
            log.info("mission %s goes on again", rec.id)
            data: dict[str, Any] = {"source": "commander", "mission": rec.id}
            data |= {"ev": "stall_cleared", "after_s": round(check.cleared_after, 3)}
            self._stream.log(rec.id, "stall_cleared", data)
            self._stream.publish("event", data)
            self._missions.changed(rec)
        if check.fail:
            reason = f"stalled for more than {self.settings.stall_fail_s:g} s: {check.reason}"
            self._missions.fail(rec, reason)
            return True
        return False

    def _evaluate(self, rec: MissionRecord, now: float, link: bool = True) -> None:
        world = self.fleet.worlds.get(rec.id)
        if world is not None and (world.completed or set(rec.task_ids) <= set(world.achieved)):
            self._missions.transition(rec, "completed")
            return
        if self._check_stall(rec, now, link):
            return
        if time.monotonic() - self._started_at < self.settings.startup_settle_s:
            return  # the fleet view is still filling in (commander just started)
        achieved = achieved_tasks(world, self.fleet.mission_states(rec.id))
        gone = set(world.dead) | set(world.malfunctioning) if world is not None else set()
        gone |= self._missions.not_holding.get(rec.id, set())
        able: list[RosterEntry] = []
        for r in rec.roster:
            view = self.fleet.robots.get(r.id)
            if view is None or not view.alive or r.id in gone:
                continue
            if view.state is not None and view.state.mission == rec.id and not view.state.healthy:
                continue
            able.append(r)
        problems = unstaffable(rec.mission, achieved, able)
        grace = self.settings.unstaffable_grace_s
        if not problems:
            if self._unstaffable_since is not None:
                self._stream.log(rec.id, "staffable", {"able": [r.id for r in able]})
            self._unstaffable_since = None
            return
        if self._unstaffable_since is None:
            self._unstaffable_since = now
            self._stream.warn(rec.id, "unstaffable", "; ".join(problems))
        elif now - self._unstaffable_since > grace:
            reason = (
                f"the live team ({', '.join(r.id for r in able) or 'nobody'}) can no longer"
                f" staff the mission for {grace:g} s: " + "; ".join(problems)
            )
            self._missions.fail(rec, reason)

    # ------------------------------------------------------------------ stream

    def _emit_views(self, now: float) -> None:
        mono = time.monotonic()
        for rid in sorted(self._dirty_robots):
            view = self.fleet.robots.get(rid)
            if view is None:
                self._dirty_robots.discard(rid)
                continue
            row = view.row(now)
            sig = tuple(getattr(row, k) for k in ROBOT_SIG)
            sent = self._robot_sent.get(rid)
            if sent is None or sent[1] != sig or mono - sent[0] >= ROBOT_EVENT_PERIOD_S:
                self._stream.publish("robot", row)
                self._robot_sent[rid] = (mono, sig)
                self._dirty_robots.discard(rid)
        cur = self._missions.current
        rows = self._views.coalitions(cur.id if cur else None)
        shape = tuple((c.task, c.leader, tuple(c.members)) for c in rows)
        if shape != self._coalition_shape:
            self._coalition_shape = shape
            self._stream.publish("coalition", Coalitions(coalitions=rows))
            if cur is not None:
                rows_data = [c.model_dump(mode="json") for c in rows]
                self._stream.log(cur.id, "coalitions", {"coalitions": rows_data})
        rec = cur or self._missions.latest
        if rec is not None and rec.state in ACTIVE_MISSION_STATES:
            self._stream.mission_progress(partial(self._views.status, rec, now))


def _running(rec: MissionRecord | None, mission_id: str | None) -> bool:
    return rec is not None and rec.state == "running" and rec.id == mission_id
