"""The commander at run time: wires the missions, the fleet observer and the event stream.

Rules:
- The app's lifespan builds it on a Zenoh session and a store it owns (and the settings
  read once at the app's start); the commander declares its subscriptions and
  publishers on that session and undeclares them in `stop()`. All its state lives on the
  event loop: every route is `async def`, so requests, the observer and the distribution
  tasks never run concurrently. Every Zenoh call (get, put, info, declare, undeclare)
  runs on a thread pool, never on the event loop.
- The commander is not in the coordination loop: it distributes, starts, aborts and
  observes; the robots coordinate among themselves, and a commander that dies or restarts
  changes nothing for them. On start it reloads every mission from the store
  (missions.py), syncs the active and the latest one with their traces (stream.py), and
  starts the observer (observer.py); a distributing mission is distributed again, a
  running one is observed again (a `reloaded` event in its log) until the world reports
  it done.
- The pieces, one job each: `Missions` (missions.py: submit, abort, distribution,
  transitions, the store), `FleetObserver` (observer.py: the inbox, liveliness, stalls,
  completion and failure), `EventStream` (stream.py: the event log, the SSE hub, trace
  sync), `Views` (views.py: the rows of mission_commander/schemas.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Coroutine
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import zenoh

from mission_commander.config import CommanderSettings
from mission_commander.distribution import Backoff, Delivery, Distributor, Reply, zenoh_query
from mission_commander.fleet import Fleet
from mission_commander.hub import Hub
from mission_commander.lifecycle import LiveRobot, MissionRecord
from mission_commander.missions import Missions
from mission_commander.observer import FleetObserver
from mission_commander.schemas import CoalitionOut, MissionOut, RobotOut, Snapshot
from mission_commander.store import Store
from mission_commander.stream import EventStream
from mission_commander.views import Views
from services.protocol import keys
from services.protocol.fabric import Inbox, Publishers
from services.protocol.states import ACTIVE_MISSION_STATES

log = logging.getLogger("mrcf.commander")

SPEC_WAIT_S = 3.0  # an upload waits this long for live robots' specs (agents announce every 2 s)


class Commander:
    def __init__(self, settings: CommanderSettings, session: zenoh.Session, store: Store) -> None:
        self.settings = settings
        self.session = session
        self.store = store
        self.fleet = Fleet()
        self.hub = Hub()
        self._io = ThreadPoolExecutor(max_workers=32, thread_name_prefix="mrcf-query")
        self._pub_io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mrcf-pub")
        self._inbox = Inbox(session)
        self._pubs = Publishers(session)
        self._tasks: set[asyncio.Task[None]] = set()
        self._closing = False
        self._query = zenoh_query(session)
        self.views = Views(self.fleet)
        self.stream = EventStream(store, self.hub, settings.data_dir)
        self.missions = Missions(
            settings,
            store,
            self.views,
            self.stream,
            Distributor(
                self._query,
                self._io,
                Backoff(settings.retry_initial_s, settings.retry_max_s),
                settings.query_timeout_s,
                on_result=self._on_delivery,
            ),
            self._ask,
            self._spawn,
            self._publish,
        )
        self.observer = FleetObserver(
            settings, session, self._inbox, self.missions, self.views, self.stream
        )
        self.missions.lagging = self._lagging
        self.missions.started = self._started
        self.missions.fleet_now = self.live_robots

    def _lagging(self, rec: MissionRecord) -> list[str]:
        """The live holders of `rec` whose echo is older than its version: the world,
        and team robots alive (not dead in the world's view)."""
        out: list[str] = []
        world = self.fleet.worlds.get(rec.id)
        if world is None or world.mission_version < rec.version:
            out.append("world")
        dead = set(world.dead) if world is not None else set()
        for rid in rec.team:
            view = self.fleet.robots.get(rid)
            if view is None or not view.alive or rid in dead:
                continue
            st = view.state
            if st is None or st.mission != rec.id or st.mission_version < rec.version:
                out.append(rid)
        return out

    def _started(self, rec: MissionRecord) -> set[str]:
        """The tasks of `rec` that have started: work done or achieved (the world), or a
        coalition on it (a live robot leads or is a member of it)."""
        world = self.fleet.worlds.get(rec.id)
        out: set[str] = set()
        if world is not None:
            out |= set(world.achieved) | {t for t, p in world.progress.items() if p > 0}
        for st in self.fleet.mission_states(rec.id):
            out |= set(st.achieved)
        for st in self.fleet.live_states(rec.id):
            if st.role in ("leader", "member") and st.task is not None:
                out.add(st.task)
        return out

    # ------------------------------------------------------------------ life

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._pub_io, self._declare)
        await loop.run_in_executor(self._pub_io, self.observer.start_link)
        self.missions.load()
        latest = self.missions.latest
        for rec in self.missions.records.values():
            if rec.state in ACTIVE_MISSION_STATES or rec is latest:
                self.stream.sync_traces(rec, "commander start")
        settle = time.monotonic() + self.settings.startup_settle_s
        self.observer.resync_at(settle, "commander start, in flight")
        self._spawn(self.observer.run(), "observer")
        self.missions.resume()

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
        self._closing = self.missions.closing = True
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await self.observer.stop()
        self.hub.close()
        self.missions.save_summaries(time.time())
        self.stream.flush()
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

    async def _ask(self, key: str, payload: bytes, timeout: float) -> list[Reply]:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._io, self._query, key, payload, timeout)

    def _publish(self, key: str, payload: bytes) -> None:
        if self._closing:
            return
        fut = self._pub_io.submit(self._pubs.put, key, payload)
        fut.add_done_callback(_log_failure)

    def _on_delivery(self, mission_id: str, d: Delivery) -> None:
        self.missions.on_delivery(mission_id, d)

    # ------------------------------------------------------------------ queries

    @property
    def zenoh_ok(self) -> bool:
        return self.observer.zenoh_ok

    @property
    def current(self) -> MissionRecord | None:
        """The active (distributing or running) mission."""
        return self.missions.current

    @property
    def latest(self) -> MissionRecord | None:
        return self.missions.latest

    def get(self, mission_id: str) -> MissionRecord:
        """The mission `mission_id`, or UnknownMission."""
        return self.missions.get(mission_id)

    def all_missions(self) -> list[MissionRecord]:
        """Every mission, newest first."""
        return list(self.missions.records.values())[::-1]

    def status(self, rec: MissionRecord, now: float | None = None) -> MissionOut:
        return self.views.status(rec, now)

    def robots(self, now: float | None = None) -> list[RobotOut]:
        return self.views.robots(now)

    def coalitions(self) -> list[CoalitionOut]:
        cur = self.current
        return self.views.coalitions(cur.id if cur else None)

    def snapshot(self) -> Snapshot:
        rec = self.current or self.latest
        return Snapshot(
            robots=self.robots(),
            coalitions=self.coalitions(),
            mission=self.status(rec) if rec is not None else None,
            zenoh=self.zenoh_ok,
        )

    def live_robots(self) -> dict[str, LiveRobot]:
        """What upload validation needs of the fleet, as it is now."""
        return {rid: LiveRobot(rid, v.alive, v.announce) for rid, v in self.fleet.robots.items()}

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
        return self.missions.submit(data, self.live_robots(), seed)

    def abort(self, mission_id: str) -> MissionRecord:
        """Abort an active mission (UnknownMission, or MissionConflict once it ended)."""
        return self.missions.abort(mission_id)

    def add_tasks(self, mission_id: str, request: Any) -> MissionRecord:
        """Add tasks to an active mission (mission_commander/revisions.py)."""
        return self.missions.add_tasks(mission_id, request)

    def cancel_task(self, mission_id: str, task_id: str) -> MissionRecord:
        return self.missions.cancel_task(mission_id, task_id)

    def patch_task(self, mission_id: str, task_id: str, request: Any) -> MissionRecord:
        return self.missions.patch_task(mission_id, task_id, request)


def _log_failure(fut: Future[None]) -> None:
    with contextlib.suppress(Exception):
        exc = fut.exception()
        if exc is not None:
            log.warning("publication failed: %s", exc)
