"""The missions the commander holds: submit, abort, distribution, transitions, the store.

Rules:
- Every mission is in `records` (oldest first) and in the store; the store is written
  before anything is published. At most one mission is active (distributing or running):
  an upload while one is is *queued* (validated now, its position in the queue shown in
  its status); when the active one ends, the oldest queued one is validated again against
  the fleet of that moment (a mission without a team takes the live robots then) and
  distributed, or fails with the reasons. A reload that finds several active keeps the
  newest and fails the others, and starts the queue if none is active.
- Distribution (see distribution.py): the MissionPackage to the world, then to every
  roster robot; once all have acknowledged, start_at = now + start_delay_s and
  Control(start) to the world and every robot. A phase that misses its deadline fails the
  mission, and everyone is sent an abort. A reloaded mission that was distributing is
  distributed again (targets ack repeated queries; a start_at already chosen is kept).
- A running mission reloaded at start is checked with its robots (holders.py). Robots
  that do not hold it are in `not_holding` and cannot staff it; when none of the team
  does (the deployment was restarted under the mission), it fails at once, and the next
  upload is accepted.
- Robots: a robot told to retire (`retire_robot`) and a live announced robot outside
  the running mission's team (`join_robot`, called by the observer: it joins) are
  revisions too: the package's `retiring` list and its roster.
- Revisions (revisions.py: tasks added, cancelled, changed) of an active mission are
  saved before the request is answered (so an accepted change survives a commander
  restart), raise its `version` by one, and are logged (`revision`). Once it runs, a
  keeper (`_keep_revised`) compares every RobotState's and the world's echoed
  `mission_version` with the mission's every REVISE_PERIOD_S and sends the current
  package again to each live holder that lags (a robot cut off, or one that restarted
  under a running mission, catches up so), until the mission ends.
- Every state change is checked against lifecycle.TRANSITIONS, saved (an ended mission
  with its frozen summary), logged, streamed, and announced: MissionAnnounce on
  `mrcf/mission/current` (the observer also repeats it every `announce_period_s`).
  `on_reset` listeners hear of a new mission and of every mission that ended.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import secrets
import time
from collections.abc import Callable, Coroutine
from typing import Any

from pydantic import ValidationError

from mission_commander import revisions
from mission_commander.config import CommanderSettings
from mission_commander.distribution import Delivery, Distributor, Op, Target
from mission_commander.errors import MissionConflict, UnknownMission, UploadRejected
from mission_commander.fleet import Tally
from mission_commander.holders import Ask, ask_holders
from mission_commander.lifecycle import (
    LiveRobot,
    MissionRecord,
    check_transition,
    new_mission_id,
    validate_upload,
)
from mission_commander.store import MissionRow, Store
from mission_commander.stream import EventStream
from mission_commander.views import Views
from services.protocol import keys
from services.protocol.states import ACTIVE_MISSION_STATES, ENDED_MISSION_STATES, MissionState
from services.protocol.wire import Control, MissionAnnounce, RosterEntry, encode

log = logging.getLogger("mrcf.commander")

REVISE_PERIOD_S = 1.0  # how often lagging holders of a revised mission are sent it again
REVISE_DEADLINE_S = 5.0  # one resend's delivery deadline

Spawn = Callable[[Coroutine[Any, Any, None], str], "asyncio.Task[None]"]
Publish = Callable[[str, bytes], None]  # one publication, off the event loop


class Missions:
    def __init__(
        self,
        settings: CommanderSettings,
        store: Store,
        views: Views,
        stream: EventStream,
        distributor: Distributor,
        ask: Ask,
        spawn: Spawn,
        publish: Publish,
    ) -> None:
        self.settings = settings
        self.store = store
        self.views = views
        self.stream = stream
        self.distributor = distributor
        self.records: dict[str, MissionRecord] = {}
        self.not_holding: dict[str, set[str]] = {}  # mission -> robots that do not hold it
        self.on_reset: list[Callable[[MissionRecord], None]] = []
        self.summary_saved_at = 0.0
        self.closing = False  # the commander stops: no more aborts are sent
        self._ask = ask
        self._spawn = spawn
        self._publish = publish
        self._distributing: dict[str, asyncio.Task[None]] = {}
        self._keepers: dict[str, asyncio.Task[None]] = {}
        # (mission) -> the holders that lag: world and robot states' echoes (set by the
        # commander: it reads the fleet view, which this module does not know)
        self.lagging: Callable[[MissionRecord], list[str]] = lambda _rec: []
        # (mission) -> the tasks that have started (work done, achieved, a coalition)
        self.started: Callable[[MissionRecord], set[str]] = lambda _rec: set()
        # the live fleet now, as upload validation sees it (a queued mission's turn)
        self.fleet_now: Callable[[], dict[str, LiveRobot]] = dict
        self._advancing = False
        views.position_of = self.queue_position

    # ------------------------------------------------------------------ queries

    @property
    def current(self) -> MissionRecord | None:
        """The active (distributing or running) mission."""
        for rec in reversed(self.records.values()):
            if rec.state in ACTIVE_MISSION_STATES:
                return rec
        return None

    @property
    def queue(self) -> list[MissionRecord]:
        """The queued missions, the next first."""
        return [r for r in self.records.values() if r.state == "queued"]

    def queue_position(self, rec: MissionRecord) -> int | None:
        """1 for the next mission to run, ...; None for a mission not queued."""
        if rec.state != "queued":
            return None
        return next(i for i, r in enumerate(self.queue, 1) if r is rec)

    @property
    def latest(self) -> MissionRecord | None:
        return next(reversed(self.records.values()), None)

    def get(self, mission_id: str) -> MissionRecord:
        rec = self.records.get(mission_id)
        if rec is None:
            raise UnknownMission(mission_id)
        return rec

    # ------------------------------------------------------------------ life

    def load(self) -> None:
        """Every mission of the store (see the module rules)."""
        for row in self.store.list_missions():
            try:
                rec = MissionRecord.of_row(row)
            except (ValidationError, KeyError, TypeError) as exc:
                log.error(
                    "mission %s in %s is unreadable, skipped: %s", row.id, self.store.path, exc
                )
                continue
            self.records[rec.id] = rec
            if rec.state in ACTIVE_MISSION_STATES:
                self.views.tallies[rec.id] = Tally(rec.summary.get("tally"))
        active = [r for r in self.records.values() if r.state in ACTIVE_MISSION_STATES]
        for rec in active[:-1]:  # never more than one; keep the newest
            self.transition(rec, "failed", "superseded by a newer mission at commander restart")
        # (a queue with nothing active is started by `resume`)

    def resume(self) -> None:
        """Distribute again a reloaded distributing mission; check a running one's holders;
        start the queue when nothing is active."""
        if self.current is None:
            self._next()
        for rec in self.records.values():
            if rec.state == "distributing":
                log.info("resuming the distribution of %s", rec.id)
                self._start_distribution(rec)
            elif rec.state == "running":
                self.stream.log(rec.id, "reloaded", {"source": "commander", "state": rec.state})
                self._spawn(self._check_holders(rec), f"holders {rec.id}")
                self._keep(rec)

    def save_summaries(self, now: float) -> None:
        for rec in self.records.values():
            if rec.state == "running":
                self.save_summary(rec, now)

    # ------------------------------------------------------------------ commands

    def submit(self, data: Any, robots: dict[str, LiveRobot], seed: int | None) -> MissionRecord:
        """Validate an upload against `robots` (the live fleet) and start distributing it.

        Queued when another is active (module rules). Raises UploadRejected (422)."""
        mission, roster = validate_upload(data, robots)
        unannounced = sorted(r.id for r in robots.values() if r.alive and r.announce is None)
        queued = self.current is not None  # it waits its turn (module rules)
        rec = MissionRecord(
            id=new_mission_id(mission.name),
            name=mission.name,
            body=data,
            mission=mission,
            roster=roster,
            seed=secrets.randbelow(2**31) if seed is None else seed,
            tick_s=self.settings.tick_s,
            state="queued" if queued else "distributing",
            created_at=time.time(),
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
        self.records[rec.id] = rec
        self.views.tallies[rec.id] = Tally()
        for listener in self.on_reset:
            listener(rec)
        self.stream.log(rec.id, "state", {"state": rec.state, "team": rec.team, "seed": rec.seed})
        if unannounced and mission.team is None:
            self.stream.warn(
                rec.id,
                "left_out",
                f"live robots without an announced spec are not in the team: {unannounced}",
            )
        self.stream.flush()
        self.changed(rec)
        if not queued:
            self._start_distribution(rec)
        return rec

    def _next(self) -> None:
        """Nothing is active: the oldest queued mission goes, validated again against the
        fleet now, or fails with the reasons (module rules); then the next."""
        if self._advancing:
            return  # a queued mission failing its turn: the loop below goes on
        self._advancing = True
        try:
            self._advance()
        finally:
            self._advancing = False

    def _advance(self) -> None:
        while self.current is None and self.queue:
            rec = self.queue[0]
            try:
                mission, roster = validate_upload(rec.body, self.fleet_now())
            except UploadRejected as exc:
                self.transition(rec, "failed", f"no longer valid when its turn came: {exc}")
                continue
            if rec.version == 0:  # a revised mission keeps what it became
                rec.mission = mission
            rec.roster = roster
            self.store.update_mission(rec.id, package=rec.package_fields())
            self.transition(rec, "distributing")
            self._start_distribution(rec)

    def abort(self, mission_id: str) -> MissionRecord:
        """Abort an active mission: state aborted now, Control(abort) to all in background;
        a queued one leaves the queue."""
        rec = self.get(mission_id)
        if rec.state in ENDED_MISSION_STATES:
            raise MissionConflict(f"mission {rec.id!r} is already {rec.state}; nothing to abort")
        if rec.state == "queued":
            self.transition(rec, "aborted", "aborted by the operator while queued")
            return rec
        task = self._distributing.pop(rec.id, None)
        if task is not None:
            task.cancel()
        self.transition(rec, "aborted", "aborted by the operator")
        self._send_abort(rec)
        return rec

    def fail(self, rec: MissionRecord, reason: str) -> None:
        log.warning("mission %s failed: %s", rec.id, reason)
        self.stream.warn(rec.id, "mission_failed", reason)
        self.transition(rec, "failed", reason)
        self._send_abort(rec)

    # ------------------------------------------------------------------ revisions

    def add_tasks(self, mission_id: str, request: Any) -> MissionRecord:
        rec = self._revisable(mission_id)
        step = rec.step_now(time.time())
        body, mission = revisions.add_tasks(rec.body, rec.roster, rec.cancelled, request, step)
        added = [t.id for t in mission.tasks[len(rec.mission.tasks) :]]
        return self._revise(rec, {"added": added}, body=body, mission=mission)

    def cancel_task(self, mission_id: str, task_id: str) -> MissionRecord:
        rec = self._revisable(mission_id)
        cancelled = revisions.cancel(rec.mission, rec.cancelled, task_id, self.started(rec))
        return self._revise(rec, {"cancelled": [task_id]}, cancelled=cancelled)

    def patch_task(self, mission_id: str, task_id: str, request: Any) -> MissionRecord:
        rec = self._revisable(mission_id)
        body, mission = revisions.patch(rec.body, rec.roster, rec.cancelled, task_id, request)
        change = {k: request[k] for k in ("priority", "deadline") if k in request}
        return self._revise(rec, {"changed": {task_id: change}}, body=body, mission=mission)

    def retire_robot(self, robot_id: str) -> MissionRecord:
        """Tell a robot of the running mission to retire (a revision: module rules)."""
        rec = self.current
        if rec is None or rec.state != "running" or robot_id not in rec.team:
            where = f"mission {rec.id!r}" if rec is not None else "no mission"
            raise MissionConflict(
                f"robot {robot_id!r} is not in a running mission ({where} is current):"
                " nothing to retire from"
            )
        if robot_id in rec.retiring:
            raise MissionConflict(f"robot {robot_id!r} is retiring already")
        return self._revise(rec, {"retiring": [robot_id]}, retiring=rec.retiring | {robot_id})

    def join_robot(self, rec: MissionRecord, entry: RosterEntry) -> None:
        """A live robot outside the running mission's team joins it (module rules)."""
        if rec.state != "running" or entry.id in rec.team:
            return
        self._revise(rec, {"joined": [entry.id]}, roster=[*rec.roster, entry])

    def _revisable(self, mission_id: str) -> MissionRecord:
        rec = self.get(mission_id)
        if rec.state in ENDED_MISSION_STATES:
            raise MissionConflict(f"mission {rec.id!r} is {rec.state}: it can no longer change")
        return rec

    def _revise(self, rec: MissionRecord, what: dict[str, Any], **changes: Any) -> MissionRecord:
        """Save the revision (`changes`: the record's body, mission, cancelled, retiring or
        roster as revised), then make it the mission's (module rules)."""
        revised = dataclasses.replace(rec, version=rec.version + 1, **changes)
        self.store.update_mission(rec.id, body=revised.body, package=revised.package_fields())
        for name in ("version", *changes):
            setattr(rec, name, getattr(revised, name))
        version = rec.version
        data = {"source": "commander", "mission": rec.id, "version": version} | what
        self.stream.log(rec.id, "revision", data)
        self.stream.publish("event", data | {"ev": "revision"})
        self.stream.flush()
        log.info("mission %s: version %d (%s)", rec.id, version, what)
        self.changed(rec)
        if rec.state == "running":
            self._keep(rec)
        return rec

    def _keep(self, rec: MissionRecord) -> None:
        if rec.version > 0 and rec.id not in self._keepers:
            task = self._spawn(self._keep_revised(rec), f"revisions {rec.id}")
            self._keepers[rec.id] = task
            task.add_done_callback(lambda _t: self._keepers.pop(rec.id, None))

    async def _keep_revised(self, rec: MissionRecord) -> None:
        """Send the current package to every live holder that lags, until the mission
        ends (module rules)."""
        while rec.state == "running" and not self.closing:
            lagging = self.lagging(rec)
            targets = [t for t in _targets(rec, control=False) if t.name in lagging]
            if targets:
                package = encode(rec.package())
                deadline = time.monotonic() + REVISE_DEADLINE_S
                result = await self.distributor.deliver_all(
                    targets, package, rec.id, "mission", rec.seed + rec.version, deadline
                )
                if not result.ok:
                    log.info("mission %s: version %d not acknowledged yet", rec.id, rec.version)
            await asyncio.sleep(REVISE_PERIOD_S)

    # ------------------------------------------------------------------ distribution

    def _start_distribution(self, rec: MissionRecord) -> None:
        task = self._spawn(self._distribute(rec), f"distribute {rec.id}")
        self._distributing[rec.id] = task
        task.add_done_callback(lambda _t: self._distributing.pop(rec.id, None))

    async def _check_holders(self, rec: MissionRecord) -> None:
        """Ask the team of a running mission reloaded at start whether they still hold it
        (see the module rules)."""
        answers = await ask_holders(rec, self._ask, self.settings)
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
        self.not_holding[rec.id] = self.not_holding.get(rec.id, set()) | set(without)
        self.stream.log(rec.id, "not_holding", {"source": "commander", "robots": without})
        if len(without) == len(rec.team):
            self.fail(
                rec,
                "nobody holds the mission any more: every robot of the team"
                f" ({', '.join(without)}) answered that it has not received it (the"
                " deployment was restarted under it)",
            )

    async def _distribute(self, rec: MissionRecord) -> None:
        s = self.settings
        package = encode(rec.package())
        targets = _targets(rec, control=False)
        deadline = time.monotonic() + s.distribution_deadline_s
        # The world first (it must know the mission before any robot can act on it).
        for phase in (targets[:1], targets[1:]):
            result = await self.distributor.deliver_all(
                phase, package, rec.id, "mission", rec.seed, deadline
            )
            if rec.state != "distributing":
                return
            if not result.ok:
                self.fail(rec, result.failure("mission package", s.distribution_deadline_s))
                return
        if rec.start_at is None:
            rec.start_at = time.time() + s.start_delay_s
            self.store.update_mission(rec.id, start_at=rec.start_at)
            self.stream.log(rec.id, "start_at", {"start_at": rec.start_at})
            self.changed(rec)
        control = encode(Control(op="start", mission_id=rec.id, start_at=rec.start_at))
        result = await self.distributor.deliver_all(
            _targets(rec, control=True),
            control,
            rec.id,
            "start",
            rec.seed,
            time.monotonic() + s.distribution_deadline_s,
        )
        if rec.state != "distributing":
            return
        if not result.ok:
            self.fail(rec, result.failure("start order", s.distribution_deadline_s))
            return
        self.transition(rec, "running")
        self._keep(rec)  # a revision made while it was distributing

    def _send_abort(self, rec: MissionRecord) -> None:
        if self.closing:
            return
        control = encode(Control(op="abort", mission_id=rec.id))
        deadline = time.monotonic() + self.settings.distribution_deadline_s
        self._spawn(
            self._deliver_abort(_targets(rec, control=True), control, rec, "abort", deadline),
            f"abort {rec.id}",
        )

    async def _deliver_abort(
        self, targets: list[Target], payload: bytes, rec: MissionRecord, op: Op, deadline: float
    ) -> None:
        result = await self.distributor.deliver_all(
            targets, payload, rec.id, op, rec.seed, deadline
        )
        if not result.ok:
            reason = result.failure("abort", self.settings.distribution_deadline_s)
            self.stream.warn(rec.id, "abort_unacknowledged", reason)

    def on_delivery(self, mission_id: str, d: Delivery) -> None:
        """Every delivery's outcome: in the mission's log, and on the stream."""
        data = {
            "op": d.op,
            "target": d.target,
            "ok": d.ok,
            "attempts": d.attempts,
            "error": d.error,
            "detail": d.detail,
        }
        kind = "ack" if d.ok else "no_ack"
        self.stream.log(mission_id, kind, data)
        self.stream.publish(
            "event" if d.ok else "warning",
            {"source": "commander", "mission": mission_id, "ev": kind} | data,
        )

    # ------------------------------------------------------------------ state changes

    def transition(self, rec: MissionRecord, new: MissionState, reason: str = "") -> None:
        check_transition(rec.state, new)
        now = time.time()
        fields: dict[str, Any] = {"state": new}
        if new in ENDED_MISSION_STATES:
            rec.finished_at = now
            rec.summary = self.views.measures(rec, now)
            rec.reason = reason
            fields |= {"finished_at": now, "reason": reason, "summary": rec.summary}
        rec.state = new
        self.store.update_mission(rec.id, **fields)
        self.stream.log(rec.id, "state", {"state": new, "reason": reason})
        self.stream.flush()
        log.info("mission %s: %s%s", rec.id, new, f" ({reason})" if reason else "")
        self.changed(rec)
        if new in ENDED_MISSION_STATES:
            self.views.tallies.pop(rec.id, None)
            self.not_holding.pop(rec.id, None)
            for listener in self.on_reset:
                listener(rec)
            if self.current is None and not self.closing:
                self._next()

    def changed(self, rec: MissionRecord) -> None:
        """Tell the world and the dashboards now (state or start_at changed)."""
        self.stream.mission_now(self.views.status(rec))
        self.announce(rec)

    def announce(self, rec: MissionRecord) -> None:
        msg = MissionAnnounce(
            mission_id=rec.id,
            state=rec.state,
            start_at=rec.start_at or 0.0,
            tick_s=rec.tick_s,
        )
        self._publish(keys.MISSION_CURRENT, encode(msg))

    def save_summary(self, rec: MissionRecord, now: float) -> None:
        rec.summary = self.views.measures(rec, now)
        self.store.update_mission(rec.id, summary=rec.summary)
        self.summary_saved_at = now


def _targets(rec: MissionRecord, control: bool) -> list[Target]:
    world = keys.WORLD_CONTROL if control else keys.WORLD_MISSION
    robot_key = keys.control_query if control else keys.mission_query
    return [Target("world", world)] + [Target(r, robot_key(r)) for r in rec.team]
