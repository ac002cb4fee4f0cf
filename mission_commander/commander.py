"""The commander at run time: the fleet view, the missions, distribution and the live stream.

Rules:
- The app's lifespan builds it on a Zenoh session and a store it owns; the commander
  declares its subscriptions and publishers on that session and undeclares them in
  `stop()`. All its state lives on the event loop: every route is `async def`, so
  requests, the observer and the distribution tasks never run concurrently.
- Zenoh callbacks only enqueue (services.protocol.fabric.Inbox). One observer task drains the inbox
  every `observe_period_s`, updates the fleet view, decides completion and failure, and
  fans the changes out to the SSE hub and the event log. Every Zenoh call (get, put, info,
  declare, undeclare) runs on a thread pool, never on the event loop.
- The commander is not in the coordination loop: it distributes, starts, aborts and
  observes; the robots coordinate among themselves, and a commander that dies or restarts
  changes nothing for them. On start it reloads every mission from the store: one that
  was distributing is distributed again (targets ack repeated queries; a start_at already
  chosen is kept), one that was running is observed again (a `reloaded` event in its log)
  until the world reports it done.
- At most one mission is active (distributing or running).
- Distribution (see distribution.py): the MissionPackage to the world, then to every
  roster robot; once all have acknowledged, start_at = now + start_delay_s and
  Control(start) to the world and every robot. A phase that misses its deadline fails the
  mission, and everyone is sent an abort.
- A running mission completes when its WorldState says completed or lists every task as
  achieved. It fails when the live, healthy roster robots (not dead or malfunctioning in
  the world's view) cannot staff some unachieved task for longer than
  `unstaffable_grace_s`; everyone is then sent an abort.
- Who is alive: the fleet's presence (services/protocol/presence.py) with this session's own
  connection state, read every LINK_POLL_S by a thread of its own (so a busy event loop
  or a slow publication never makes it stale; a reading older than LINK_STALE_S counts
  as disconnected). A router restart that makes every token vanish
  and come back loses nobody; a robot whose token is gone while the commander stays
  connected is lost within confirm_s (0.3 s); one whose token comes back after that is
  logged `robot_back` and counts again.
- Stalls (lifecycle.StallWatch): a running mission whose world step does not advance, or
  that no team robot reports, for `stall_warn_s` is *stalled*: a `warning` of kind
  `stalled` in its log, the reason in its status (`stalled`, and `reason` while it runs);
  `stall_cleared` when it goes on again; failed with that reason once it lasts
  `stall_fail_s` (a world that lost the mission, robots restarted without it).
- A running mission reloaded at start is checked with its robots: each is sent its
  Control(start) again (idempotent for a holder; an agent that does not hold it answers
  "mission not received"), retried until it answers or HOLDERS_WAIT_S. Robots that do
  not hold it cannot staff it; when none of the team does (the deployment was restarted
  under the mission), it fails at once, and the next upload is accepted.
- What the commander missed is taken from the deployment's trace (store.trace_log_events,
  deduplicated by content): at start for every active mission and the latest one, again
  STARTUP_SETTLE_S later (what was in flight when it subscribed), and RESYNC_AFTER_S
  after its session reconnects (what was published while the fabric was down). Live
  events that such a sync already inserted are not logged twice (SYNC_WINDOW_S).
- MissionAnnounce of the latest mission goes to `mrcf/mission/current` on every state
  change and every `announce_period_s`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import secrets
import threading
import time
from collections import Counter
from collections.abc import Coroutine
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import zenoh
from pydantic import ValidationError

from mission_commander.config import CommanderSettings
from mission_commander.distribution import (
    Backoff,
    Delivery,
    Distributor,
    Op,
    Reply,
    Target,
    zenoh_query,
)
from mission_commander.fleet import (
    Fleet,
    Tally,
    TaskView,
    Update,
    achieved_tasks,
    coalitions,
    task_views,
)
from mission_commander.hub import Hub
from mission_commander.lifecycle import (
    ACTIVE,
    TERMINAL,
    LiveRobot,
    MissionRecord,
    StallWatch,
    State,
    check_transition,
    new_mission_id,
    parse_state,
    unstaffable,
    validate_upload,
)
from mission_commander.store import MissionRow, Store, log_key, trace_log_events
from services.protocol import keys
from services.protocol.fabric import Inbox, Publishers, connected
from services.protocol.mission import Mission
from services.protocol.wire import (
    Ack,
    Control,
    MissionAnnounce,
    MissionPackage,
    RosterEntry,
    WireError,
    decode,
    encode,
)

log = logging.getLogger("mrcf.commander")

ROBOT_EVENT_PERIOD_S = 0.5  # a robot's unchanged-role updates go out at most this often
MISSION_EVENT_PERIOD_S = 0.5  # progress-only mission updates go out at most this often
SUMMARY_SAVE_PERIOD_S = 5.0  # a running mission's summary is saved this often
DRAIN_LIMIT = 20_000  # samples handled per observer cycle
DRAIN_BUDGET_S = 0.2  # and at most this long
STARTUP_SETTLE_S = 2.0  # no staffing verdicts until liveliness history has arrived
SPEC_WAIT_S = 3.0  # an upload waits this long for live robots' specs (agents announce every 2 s)
LINK_POLL_S = 0.1  # the session's connection state is read this often (well under confirm_s)
LINK_STALE_S = 1.0  # a connection state older than this counts as disconnected
RESYNC_AFTER_S = 3.0  # after a reconnection, everyone has reconnected too (presence rejoin_s)
SYNC_WINDOW_S = 10.0  # live events a trace sync inserted are skipped this long
SYNC_WINDOW_STEPS = 50  # ... for the sync's last steps only (what can still be in flight)
HOLDERS_WAIT_S = 10.0  # a reloaded running mission's robots are asked this long if they hold it


class MissionConflict(Exception):
    """The request conflicts with a mission's state (HTTP 409)."""


class UnknownMission(KeyError):
    """No mission with that id (HTTP 404)."""


class Commander:
    def __init__(self, settings: CommanderSettings, session: zenoh.Session, store: Store) -> None:
        self.settings = settings
        self.session = session
        self.store = store
        self.fleet = Fleet()
        self.hub = Hub()
        self.missions: dict[str, MissionRecord] = {}
        self.zenoh_ok = False
        self._io = ThreadPoolExecutor(max_workers=32, thread_name_prefix="mrcf-query")
        self._pub_io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mrcf-pub")
        self._inbox = Inbox(session)
        self._pubs = Publishers(session)
        self._tasks: set[asyncio.Task[None]] = set()
        self._distributing: dict[str, asyncio.Task[None]] = {}
        self._tallies: dict[str, Tally] = {}
        self._pending_log: list[tuple[str, float, str, dict[str, Any]]] = []
        self._unstaffable_since: float | None = None
        self._robot_sent: dict[str, tuple[float, tuple[Any, ...]]] = {}
        self._dirty_robots: set[str] = set()
        self._coalition_shape: tuple[Any, ...] = ()
        self._mission_sig: tuple[Any, ...] | None = None
        self._mission_sent_at = 0.0
        self._summary_saved_at = 0.0
        self._malformed_warned_at = 0.0
        self._closing = False
        self._started_at = 0.0
        self._link_stop = threading.Event()
        self._link_thread = threading.Thread(target=self._watch_link, name="mrcf-link", daemon=True)
        self._link_ok = True
        self._link_at = time.monotonic()
        self._link_was_up = True
        self._resync: tuple[float, str] | None = None  # (monotonic) when to sync traces, why
        self._synced: Counter[str] = Counter()  # live events a trace sync already logged
        self._synced_until = 0.0
        self._watch: StallWatch | None = None
        self._watch_id = ""
        self._stall = ""  # why the running mission is stalled, "" when it is not
        self._not_holding: dict[str, set[str]] = {}  # mission -> robots that do not hold it
        self._query = zenoh_query(session)
        self.distributor = Distributor(
            self._query,
            self._io,
            Backoff(settings.retry_initial_s, settings.retry_max_s),
            settings.query_timeout_s,
            on_result=self._on_delivery,
        )

    # ------------------------------------------------------------------ life

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._pub_io, self._declare)
        self._started_at = time.monotonic()
        await loop.run_in_executor(self._pub_io, self._read_link)
        self._link_thread.start()
        self._load()
        latest = self.latest
        for rec in self.missions.values():
            if rec.state in ACTIVE or rec is latest:
                self._sync_traces(rec, "commander start")
        self._resync = (self._started_at + STARTUP_SETTLE_S, "commander start, in flight")
        self._spawn(self._observe(), "observer")
        for rec in self.missions.values():
            if rec.state == "distributing":
                log.info("resuming the distribution of %s", rec.id)
                self._start_distribution(rec)
            elif rec.state == "running":
                self._log(rec.id, "reloaded", {"source": "commander", "state": rec.state})
                self._spawn(self._check_holders(rec), f"holders {rec.id}")

    def _declare(self) -> None:
        self._inbox.subscribe_liveliness(keys.ALIVE_ALL, history=True)
        for key in (
            keys.SPEC_ALL,
            keys.STATE_ALL,
            keys.EVENTS_ALL,
            keys.WORLD_STATE,
            keys.WORLD_EVENTS,
        ):
            self._inbox.subscribe(key)

    def _undeclare(self) -> None:
        self._inbox.close()
        self._pubs.close()

    async def stop(self) -> None:
        self._closing = True
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._link_stop.set()
        if self._link_thread.is_alive():
            await asyncio.to_thread(self._link_thread.join, 5.0)
        self.hub.close()
        for rec in self.missions.values():
            if rec.state == "running":
                self._save_summary(rec, time.time())
        self._flush_log()
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._pub_io, self._undeclare)
        await asyncio.to_thread(self._io.shutdown, True)
        await asyncio.to_thread(self._pub_io.shutdown, True)

    def _spawn(self, coro: Coroutine[Any, Any, None], name: str) -> asyncio.Task[None]:
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[None]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("task %s failed", task.get_name(), exc_info=task.exception())

    def _load(self) -> None:
        for row in self.store.list_missions():
            try:
                rec = _record(row)
            except (ValidationError, KeyError, TypeError) as exc:
                log.error(
                    "mission %s in %s is unreadable, skipped: %s", row.id, self.store.path, exc
                )
                continue
            self.missions[rec.id] = rec
            if rec.state in ACTIVE:
                self._tallies[rec.id] = Tally(rec.summary.get("tally"))
        active = [r for r in self.missions.values() if r.state in ACTIVE]
        for rec in active[:-1]:  # never more than one; keep the newest
            self._transition(rec, "failed", "superseded by a newer mission at commander restart")

    # ------------------------------------------------------------------ queries

    @property
    def current(self) -> MissionRecord | None:
        """The active (distributing or running) mission."""
        for rec in reversed(self.missions.values()):
            if rec.state in ACTIVE:
                return rec
        return None

    @property
    def latest(self) -> MissionRecord | None:
        return next(reversed(self.missions.values()), None)

    def get(self, mission_id: str) -> MissionRecord:
        rec = self.missions.get(mission_id)
        if rec is None:
            raise UnknownMission(mission_id)
        return rec

    def status(self, rec: MissionRecord, now: float | None = None) -> dict[str, Any]:
        """The mission as GET /missions/{id} shows it: frozen once it ended, live before."""
        now = time.time() if now is None else now
        measures = (
            rec.summary if rec.state in TERMINAL and rec.summary else self._measures(rec, now)
        )
        stalled = self._stall if rec.state == "running" and rec.id == self._watch_id else ""
        out = {
            "id": rec.id,
            "name": rec.name,
            "state": rec.state,
            # why it failed or was aborted; while it runs, why it is stalled
            "reason": rec.reason or stalled,
            "stalled": stalled,
            "created_at": rec.created_at,
            "start_at": rec.start_at,
            "finished_at": rec.finished_at,
            "seed": rec.seed,
            "tick_s": rec.tick_s,
            "team": rec.team,
        }
        for name in (
            "tasks",
            "achieved",
            "steps",
            "active_time",
            "elapsed_s",
            "warnings",
            "messages",
            "dropped",
        ):
            out[name] = measures.get(name, [] if name == "tasks" else 0)
        if not out["tasks"]:
            out["tasks"] = [v.row() for v in task_views(rec.mission, None, [], [])]
        return out

    def _task_views(self, rec: MissionRecord) -> list[TaskView]:
        return task_views(
            rec.mission,
            self.fleet.worlds.get(rec.id),
            self.fleet.mission_states(rec.id),
            self.fleet.live_states(rec.id),
        )

    def _measures(self, rec: MissionRecord, now: float) -> dict[str, Any]:
        saved = rec.summary
        world = self.fleet.worlds.get(rec.id)
        reported = self.fleet.mission_states(rec.id)
        if world is None and not reported and saved.get("tasks"):
            tasks: list[dict[str, Any]] = saved["tasks"]
        else:
            tasks = [v.row() for v in self._task_views(rec)]
        tally = self._tallies.get(rec.id) or Tally(saved.get("tally"))
        end = rec.finished_at if rec.finished_at is not None else now
        elapsed = max(0.0, end - rec.start_at) if rec.start_at is not None else 0.0
        return {
            "tasks": tasks,
            "achieved": sum(1 for t in tasks if t["state"] == "achieved"),
            "steps": world.step + 1 if world is not None else int(saved.get("steps", 0)),
            "active_time": world.active_time
            if world is not None
            else int(saved.get("active_time", 0)),
            "elapsed_s": round(elapsed, 3),
            "warnings": tally.total("warnings"),
            "messages": tally.total("sent"),
            "dropped": tally.total("dropped"),
            "received": tally.total("received"),
            "malformed": tally.total("malformed"),
            "tally": tally.dump(),
        }

    def robots(self, now: float | None = None) -> list[dict[str, Any]]:
        now = time.time() if now is None else now
        return [self.fleet.robots[r].row(now) for r in sorted(self.fleet.robots)]

    def coalitions(self) -> list[dict[str, Any]]:
        cur = self.current
        return [c.row() for c in coalitions(self.fleet.live_states(cur.id if cur else None))]

    def snapshot(self) -> dict[str, Any]:
        rec = self.current or self.latest
        return {
            "robots": self.robots(),
            "coalitions": self.coalitions(),
            "mission": self.status(rec) if rec is not None else None,
            "zenoh": self.zenoh_ok,
        }

    # ------------------------------------------------------------------ commands

    async def settle_specs(self, timeout: float = SPEC_WAIT_S) -> list[str]:
        """Wait (at most `timeout`) until every live robot has announced its spec.

        A liveliness token can arrive before the first RobotAnnounce (an agent that just
        started, or a commander that just did); validating then would leave the robot out of
        a live team. Returns the live robots still without a spec."""
        deadline = time.monotonic() + timeout
        while True:
            silent = [v.id for v in self.fleet.robots.values() if v.alive and v.announce is None]
            if not silent or time.monotonic() >= deadline:
                return sorted(silent)
            await asyncio.sleep(self.settings.observe_period_s)

    def submit(self, data: Any, seed: int | None = None) -> MissionRecord:
        """Validate an upload against the live fleet and start distributing it.

        Raises UploadRejected (422) or MissionConflict (409)."""
        robots = {rid: LiveRobot(rid, v.alive, v.announce) for rid, v in self.fleet.robots.items()}
        mission, roster = validate_upload(data, robots)
        unannounced = sorted(r.id for r in robots.values() if r.alive and r.announce is None)
        active = self.current
        if active is not None:
            raise MissionConflict(
                f"mission {active.id!r} is {active.state}; wait until it ends or abort it"
                f" (POST /api/v1/missions/{active.id}/abort)"
            )
        now = time.time()
        rec = MissionRecord(
            id=new_mission_id(mission.name),
            name=mission.name,
            body=data,
            mission=mission,
            roster=roster,
            seed=secrets.randbelow(2**31) if seed is None else seed,
            tick_s=self.settings.tick_s,
            state="distributing",
            created_at=now,
        )
        self.store.insert_mission(
            MissionRow(
                id=rec.id,
                name=rec.name,
                body=rec.body,
                state=rec.state,
                created_at=rec.created_at,
                package=rec.package_fields(),
            )
        )
        self.missions[rec.id] = rec
        self._tallies[rec.id] = Tally()
        self._unstaffable_since = None
        self._log(rec.id, "state", {"state": rec.state, "team": rec.team, "seed": rec.seed})
        if unannounced and mission.team is None:
            self._warn(
                rec.id,
                "left_out",
                f"live robots without an announced spec are not in the team: {unannounced}",
            )
        self._flush_log()
        self._mission_changed(rec)
        self._start_distribution(rec)
        return rec

    def abort(self, mission_id: str) -> MissionRecord:
        """Abort an active mission: state aborted now, Control(abort) to all in background."""
        rec = self.get(mission_id)
        if rec.state in TERMINAL:
            raise MissionConflict(f"mission {rec.id!r} is already {rec.state}; nothing to abort")
        task = self._distributing.pop(rec.id, None)
        if task is not None:
            task.cancel()
        self._transition(rec, "aborted", "aborted by the operator")
        self._send_abort(rec)
        return rec

    # ------------------------------------------------------------------ distribution

    def _start_distribution(self, rec: MissionRecord) -> None:
        task = self._spawn(self._distribute(rec), f"distribute {rec.id}")
        self._distributing[rec.id] = task
        task.add_done_callback(lambda _t: self._distributing.pop(rec.id, None))

    async def _check_holders(self, rec: MissionRecord) -> None:
        """Ask the team of a running mission reloaded at start whether they still hold it
        (see the module rules)."""
        loop = asyncio.get_running_loop()
        control = encode(Control(op="start", mission_id=rec.id, start_at=rec.start_at or 0.0))
        backoff = Backoff(self.settings.retry_initial_s, self.settings.retry_max_s)
        rng = random.Random(f"{rec.seed}:holders")
        answers: dict[str, bool] = {}
        deadline = time.monotonic() + HOLDERS_WAIT_S
        attempt = 0
        while rec.state == "running" and time.monotonic() < deadline:
            todo = [r for r in rec.team if r not in answers]
            if not todo:
                break
            attempt += 1
            timeout = self.settings.query_timeout_s
            results = await asyncio.gather(
                *(
                    loop.run_in_executor(
                        self._io, self._query, keys.control_query(r), control, timeout
                    )
                    for r in todo
                ),
                return_exceptions=True,
            )
            for rid, res in zip(todo, results, strict=True):
                held = None if isinstance(res, BaseException) else holds(res, rid, rec.id)
                if held is not None:
                    answers[rid] = held
            if len(answers) < len(rec.team):
                await asyncio.sleep(backoff.delay(attempt, rng))
        if rec.state != "running":
            return
        without = sorted(r for r, held in answers.items() if not held)
        log.info(
            "mission %s: held by %s, not by %s, no answer from %s",
            rec.id,
            sorted(r for r, held in answers.items() if held) or "nobody",
            without or "nobody",
            sorted(set(rec.team) - set(answers)) or "nobody",
        )
        if not without:
            return
        self._not_holding[rec.id] = self._not_holding.get(rec.id, set()) | set(without)
        self._log(rec.id, "not_holding", {"source": "commander", "robots": without})
        if len(without) == len(rec.team):
            self._fail(
                rec,
                "nobody holds the mission any more: every robot of the team"
                f" ({', '.join(without)}) answered that it has not received it (the"
                " deployment was restarted under it)",
            )

    def _targets(self, rec: MissionRecord, control: bool) -> list[Target]:
        world = keys.WORLD_CONTROL if control else keys.WORLD_MISSION
        robot_key = keys.control_query if control else keys.mission_query
        return [Target("world", world)] + [Target(r, robot_key(r)) for r in rec.team]

    async def _distribute(self, rec: MissionRecord) -> None:
        s = self.settings
        package = encode(
            MissionPackage(
                mission_id=rec.id,
                mission=rec.distributed_mission(),
                roster=rec.roster,
                tick_s=rec.tick_s,
                seed=rec.seed,
            )
        )
        targets = self._targets(rec, control=False)
        deadline = time.monotonic() + s.distribution_deadline_s
        # The world first (it must know the mission before any robot can act on it).
        for phase in (targets[:1], targets[1:]):
            result = await self.distributor.deliver_all(
                phase, package, rec.id, "mission", rec.seed, deadline
            )
            if rec.state != "distributing":
                return
            if not result.ok:
                reason = result.failure("mission package", s.distribution_deadline_s)
                self._fail(rec, reason)
                return
        if rec.start_at is None:
            rec.start_at = time.time() + s.start_delay_s
            self.store.update_mission(rec.id, start_at=rec.start_at)
            self._log(rec.id, "start_at", {"start_at": rec.start_at})
            self._mission_changed(rec)
        control = encode(Control(op="start", mission_id=rec.id, start_at=rec.start_at))
        result = await self.distributor.deliver_all(
            self._targets(rec, control=True),
            control,
            rec.id,
            "start",
            rec.seed,
            time.monotonic() + s.distribution_deadline_s,
        )
        if rec.state != "distributing":
            return
        if not result.ok:
            self._fail(rec, result.failure("start order", s.distribution_deadline_s))
            return
        self._transition(rec, "running")

    def _fail(self, rec: MissionRecord, reason: str) -> None:
        log.warning("mission %s failed: %s", rec.id, reason)
        self._warn(rec.id, "mission_failed", reason)
        self._transition(rec, "failed", reason)
        self._send_abort(rec)

    def _send_abort(self, rec: MissionRecord) -> None:
        control = encode(Control(op="abort", mission_id=rec.id))
        deadline = time.monotonic() + self.settings.distribution_deadline_s
        if self._closing:
            return
        self._spawn(
            self._deliver_quietly(
                self._targets(rec, control=True), control, rec, "abort", deadline
            ),
            f"abort {rec.id}",
        )

    async def _deliver_quietly(
        self, targets: list[Target], payload: bytes, rec: MissionRecord, op: Op, deadline: float
    ) -> None:
        result = await self.distributor.deliver_all(
            targets, payload, rec.id, op, rec.seed, deadline
        )
        if not result.ok:
            reason = result.failure("abort", self.settings.distribution_deadline_s)
            self._warn(rec.id, "abort_unacknowledged", reason)

    def _on_delivery(self, mission_id: str, d: Delivery) -> None:
        data = {
            "op": d.op,
            "target": d.target,
            "ok": d.ok,
            "attempts": d.attempts,
            "error": d.error,
            "detail": d.detail,
        }
        self._log(mission_id, "ack" if d.ok else "no_ack", data)
        self.hub.publish(
            "event" if d.ok else "warning",
            {"source": "commander", "mission": mission_id, "ev": "ack" if d.ok else "no_ack"}
            | data,
        )

    # ------------------------------------------------------------------ state changes

    def _transition(self, rec: MissionRecord, new: State, reason: str = "") -> None:
        check_transition(rec.state, new)
        now = time.time()
        fields: dict[str, Any] = {"state": new}
        if new in TERMINAL:
            rec.finished_at = now
            rec.summary = self._measures(rec, now)
            rec.reason = reason
            fields |= {"finished_at": now, "reason": reason, "summary": rec.summary}
        rec.state = new
        self.store.update_mission(rec.id, **fields)
        self._log(rec.id, "state", {"state": new, "reason": reason})
        self._flush_log()
        log.info("mission %s: %s%s", rec.id, new, f" ({reason})" if reason else "")
        self._mission_changed(rec)
        if new in TERMINAL:
            self._tallies.pop(rec.id, None)
            self._not_holding.pop(rec.id, None)
            self._unstaffable_since = None
            if rec.id == self._watch_id:
                self._watch, self._watch_id, self._stall = None, "", ""

    def _mission_changed(self, rec: MissionRecord) -> None:
        """Tell the world and the dashboards now (state or start_at changed)."""
        status = self.status(rec)
        self._mission_sig = _mission_sig(status)
        self._mission_sent_at = time.monotonic()
        self.hub.publish("mission", status)
        self._announce(rec)

    def _announce(self, rec: MissionRecord) -> None:
        msg = MissionAnnounce(
            mission_id=rec.id,
            state=rec.state,
            start_at=rec.start_at or 0.0,
            tick_s=rec.tick_s,
        )
        self._publish(keys.MISSION_CURRENT, encode(msg))

    def _publish(self, key: str, payload: bytes) -> None:
        if self._closing:
            return
        fut = self._pub_io.submit(self._pubs.put, key, payload)
        fut.add_done_callback(_log_failure)

    def _save_summary(self, rec: MissionRecord, now: float) -> None:
        rec.summary = self._measures(rec, now)
        self.store.update_mission(rec.id, summary=rec.summary)
        self._summary_saved_at = now

    # ------------------------------------------------------------------ observer

    async def _observe(self) -> None:
        next_periodic = 0.0
        while True:
            try:
                self._cycle(time.time())
                if time.monotonic() >= next_periodic:
                    next_periodic = time.monotonic() + self.settings.announce_period_s
                    rec = self.current or self.latest
                    if rec is not None:
                        self._announce(rec)
            except Exception:
                log.exception("observer cycle failed; continuing")
            await asyncio.sleep(self.settings.observe_period_s)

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

    def _cycle(self, now: float) -> None:
        cur = self.current
        changed = False
        mono = time.monotonic()
        link = self._link_up(mono)
        if link and not self._link_was_up:
            log.info("the fabric is back; trace sync in %.0f s", RESYNC_AFTER_S)
            self._resync = (mono + RESYNC_AFTER_S, "the fabric was down")
        elif not link and self._link_was_up:
            log.warning("the commander's session lost the fabric")
        self._link_was_up = link
        if self._synced and mono >= self._synced_until:
            self._synced.clear()
        # A drain stops after DRAIN_BUDGET_S (the rest waits for the next cycle): the REST
        # routes share this event loop, and a flood must not stall them, nor age `now`.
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
        if self._resync is not None and mono >= self._resync[0] and link:
            why, self._resync = self._resync[1], None
            for rec in {id(r): r for r in (cur, self.latest) if r is not None}.values():
                self._sync_traces(rec, why)
        if cur is not None and cur.state == "running":
            self._evaluate(cur, now, link)
            if now - self._summary_saved_at >= SUMMARY_SAVE_PERIOD_S and cur.state == "running":
                self._save_summary(cur, now)
        if changed or self._dirty_robots:
            self._emit_views(now)
        self._flush_log()

    def _on_update(self, u: Update, cur: MissionRecord | None, now: float) -> None:
        if u.kind in ("alive", "lost", "back") and u.robot is not None:
            self._robot_sent.pop(u.robot, None)  # goes out right away
            self._dirty_robots.add(u.robot)
            if cur is not None and u.robot in cur.team:
                self._log(cur.id, "robot_" + u.kind, {"robot": u.robot})
                if u.kind == "lost":
                    self._warn(cur.id, "robot_lost", f"robot {u.robot!r} lost its liveliness token")
                elif u.kind == "back":
                    log.info("robot %s is back (its liveliness token returned)", u.robot)
                    self.hub.publish(
                        "event",
                        {"source": "commander", "mission": cur.id, "ev": "robot_back"}
                        | {"robot": u.robot},
                    )
        elif u.kind in ("announce", "state") and u.robot is not None:
            self._dirty_robots.add(u.robot)
            if u.kind == "state" and u.mission is not None:
                tally = self._tallies.get(u.mission)
                state = self.fleet.robots[u.robot].state
                if tally is not None and state is not None:
                    tally.observe(state)
                if _running(cur, u.mission) and cur is not None and u.robot in cur.team:
                    self._watch_of(cur, now).robot(now)
                    self._not_holding.get(cur.id, set()).discard(u.robot)
        elif u.kind == "world" and u.mission is not None:
            world = self.fleet.worlds.get(u.mission)
            if _running(cur, u.mission) and cur is not None and world is not None:
                self._watch_of(cur, now).world(world.step, now)
        elif u.kind in ("agent_events", "world_events"):
            source = u.robot if u.kind == "agent_events" else "world"
            for ev in u.events:
                data = {"source": source, "mission": u.mission} | ev
                kind = str(ev.get("ev", "event"))
                self.hub.publish("warning" if kind == "warning" else "event", data)
                if u.mission in self.missions and not self._already_synced(kind, data):
                    self._log(u.mission, kind, data)
        elif u.kind == "malformed" and now - self._malformed_warned_at >= 1.0:
            self._malformed_warned_at = now
            self.hub.publish(
                "warning", {"source": "commander", "kind": "malformed", "detail": u.detail}
            )
            log.warning("dropped a malformed sample: %s", u.detail)

    def _watch_of(self, rec: MissionRecord, now: float) -> StallWatch:
        """The stall watch of the running mission `rec` (its clocks start at step 0, or
        now if that is later: a commander that just started knows nothing older)."""
        if self._watch is None or self._watch_id != rec.id:
            s = self.settings
            origin = max(now, rec.start_at) if rec.start_at is not None else now
            self._watch = StallWatch(s.stall_warn_s, s.stall_fail_s, origin)
            self._watch_id, self._stall = rec.id, ""
        return self._watch

    def _check_stall(self, rec: MissionRecord, now: float, link: bool) -> bool:
        """Update the mission's stall state; True when it failed for it."""
        watch = self._watch_of(rec, now)
        watch.link(link, now)
        check = watch.check(now)
        self._stall = check.reason
        if check.began:
            log.warning("mission %s stalled: %s", rec.id, check.reason)
            self._warn(rec.id, "stalled", check.reason)
            self._mission_changed(rec)
        if check.cleared_after is not None:
            log.info("mission %s goes on again", rec.id)
            data: dict[str, Any] = {"source": "commander", "mission": rec.id}
            data |= {"ev": "stall_cleared", "after_s": round(check.cleared_after, 3)}
            self._log(rec.id, "stall_cleared", data)
            self.hub.publish("event", data)
            self._mission_changed(rec)
        if check.fail:
            self._fail(
                rec, f"stalled for more than {self.settings.stall_fail_s:g} s: {check.reason}"
            )
            return True
        return False

    def _evaluate(self, rec: MissionRecord, now: float, link: bool = True) -> None:
        world = self.fleet.worlds.get(rec.id)
        if world is not None and (world.completed or set(rec.task_ids) <= set(world.achieved)):
            self._transition(rec, "completed")
            return
        if self._check_stall(rec, now, link):
            return
        if time.monotonic() - self._started_at < STARTUP_SETTLE_S:
            return  # the fleet view is still filling in (commander just started)
        achieved = achieved_tasks(world, self.fleet.mission_states(rec.id))
        gone = set(world.dead) | set(world.malfunctioning) if world is not None else set()
        gone |= self._not_holding.get(rec.id, set())
        able: list[RosterEntry] = []
        for r in rec.roster:
            view = self.fleet.robots.get(r.id)
            if view is None or not view.alive or r.id in gone:
                continue
            if view.state is not None and view.state.mission == rec.id and not view.state.healthy:
                continue
            able.append(r)
        problems = unstaffable(rec.mission, achieved, able)
        if not problems:
            if self._unstaffable_since is not None:
                self._log(rec.id, "staffable", {"able": [r.id for r in able]})
            self._unstaffable_since = None
            return
        if self._unstaffable_since is None:
            self._unstaffable_since = now
            self._warn(rec.id, "unstaffable", "; ".join(problems))
        elif now - self._unstaffable_since > self.settings.unstaffable_grace_s:
            reason = (
                f"the live team ({', '.join(r.id for r in able) or 'nobody'}) can no longer"
                f" staff the mission for {self.settings.unstaffable_grace_s:g} s: "
                + "; ".join(problems)
            )
            self._fail(rec, reason)

    def _emit_views(self, now: float) -> None:
        mono = time.monotonic()
        for rid in sorted(self._dirty_robots):
            view = self.fleet.robots.get(rid)
            if view is None:
                self._dirty_robots.discard(rid)
                continue
            row = view.row(now)
            sig = tuple(row[k] for k in ("alive", "mission", "role", "task", "leader", "healthy"))
            sent = self._robot_sent.get(rid)
            if sent is None or sent[1] != sig or mono - sent[0] >= ROBOT_EVENT_PERIOD_S:
                self.hub.publish("robot", row)
                self._robot_sent[rid] = (mono, sig)
                self._dirty_robots.discard(rid)
        cur = self.current
        rows = self.coalitions()
        shape = tuple((c["task"], c["leader"], tuple(c["members"])) for c in rows)
        if shape != self._coalition_shape:
            self._coalition_shape = shape
            self.hub.publish("coalition", {"coalitions": rows})
            if cur is not None:
                self._log(cur.id, "coalitions", {"coalitions": rows})
        rec = cur or self.latest
        if (
            rec is not None
            and rec.state in ACTIVE
            and mono - self._mission_sent_at >= MISSION_EVENT_PERIOD_S
        ):
            status = self.status(rec, now)
            sig = _mission_sig(status)
            if sig != self._mission_sig:
                self._mission_sig = sig
                self._mission_sent_at = mono
                self.hub.publish("mission", status)

    # ------------------------------------------------------------------ event log

    def _log(self, mission_id: str, kind: str, data: dict[str, Any]) -> None:
        self._pending_log.append((mission_id, time.time(), kind, data))

    def _warn(self, mission_id: str | None, kind: str, detail: str) -> None:
        data = {"source": "commander", "mission": mission_id, "kind": kind, "detail": detail}
        self.hub.publish("warning", data)
        if mission_id is not None:
            self._log(mission_id, "warning", data)

    def _already_synced(self, kind: str, data: dict[str, Any]) -> bool:
        """Whether a live event is one a trace sync logged already (and consume it)."""
        if not self._synced:
            return False
        key = log_key(kind, data)
        if self._synced[key] <= 0:
            return False
        self._synced[key] -= 1
        return True

    def _sync_traces(self, rec: MissionRecord, why: str) -> int:
        """Log the trace events of `rec` that its log lacks (see the module rules);
        returns how many."""
        trace_dir = self.settings.data_dir / "traces" / rec.id
        if not trace_dir.is_dir():
            return 0
        self._flush_log()
        try:
            events = trace_log_events(trace_dir, rec.id, rec.team, rec.start_at, rec.tick_s)
            missing = self.store.missing_events(rec.id, events)
        except OSError as exc:
            log.warning("cannot read the trace of %s: %s", rec.id, exc)
            return 0
        if not missing:
            return 0
        marker = {"source": "commander", "mission": rec.id, "events": len(missing), "why": why}
        self.store.append_events(rec.id, [(time.time(), "recovered", marker), *missing])
        log.info("mission %s: %d events recovered from its trace (%s)", rec.id, len(missing), why)
        last = max(int(d.get("step", 0)) for _, _, d in missing)
        for _, kind, data in missing:
            if int(data.get("step", 0)) >= last - SYNC_WINDOW_STEPS:
                self._synced[log_key(kind, data)] += 1
        self._synced_until = time.monotonic() + SYNC_WINDOW_S
        return len(missing)

    def _flush_log(self) -> None:
        if not self._pending_log:
            return
        batch, self._pending_log = self._pending_log, []
        by_mission: dict[str, list[tuple[float, str, dict[str, Any]]]] = {}
        for mid, ts, kind, data in batch:
            by_mission.setdefault(mid, []).append((ts, kind, data))
        for mid, events in by_mission.items():
            self.store.append_events(mid, events)


def holds(replies: list[Reply], robot: str, mission_id: str) -> bool | None:
    """What a robot's replies to Control(start) say: it holds the mission (True), it does
    not (False: it refused, "mission not received"), or nothing usable (None)."""
    for r in replies:
        if not r.ok:
            continue
        try:
            ack = decode(Ack, r.payload)
        except WireError:
            continue
        if ack.robot == robot and ack.mission_id == mission_id and ack.op == "start":
            return ack.ok
    return None


def _running(rec: MissionRecord | None, mission_id: str | None) -> bool:
    return rec is not None and rec.state == "running" and rec.id == mission_id


def _mission_sig(status: dict[str, Any]) -> tuple[Any, ...]:
    return (
        status["state"],
        status["start_at"],
        tuple(
            (t["id"], t["state"], t["progress"], t["leader"], tuple(t["members"]))
            for t in status["tasks"]
        ),
    )


def _log_failure(fut: Future[None]) -> None:
    with contextlib.suppress(Exception):
        exc = fut.exception()
        if exc is not None:
            log.warning("publication failed: %s", exc)


def _record(row: MissionRow) -> MissionRecord:
    pkg = row.package
    return MissionRecord(
        id=row.id,
        name=row.name,
        body=row.body,
        mission=Mission.model_validate(row.body),
        roster=[RosterEntry.model_validate(r) for r in pkg["roster"]],
        seed=int(pkg["seed"]),
        tick_s=float(pkg["tick_s"]),
        state=parse_state(row.state),
        created_at=row.created_at,
        start_at=row.start_at,
        finished_at=row.finished_at,
        reason=row.reason,
        summary=row.summary,
    )
