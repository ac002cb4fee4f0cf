"""`python -m services.world`: the simulated physical world of a deployment.

The robots' agents move themselves (robot_agent/executor.py) but the objects they push are
shared: this process plays them. It is physics, not coordination — it decides nothing for
the robots, and killing the mission commander does not touch it. A deployment on real
robots replaces it with the robots' own perception of the task sites.

Rules (the same as the simulator's world, robot_agent/sim/runner.py):
- Time base: step = floor((time - start_at) / tick_s), shared with every agent.
- Each step, a robot counts as executing a task when its latest Effort (at most
  FRESH_STEPS old) says it executes that task, at the task's location, and it is alive
  (its liveliness token is present). Its work counts when it also holds the task's
  reqcap (from the distributed roster). Progress goes up by one in a step when at least
  reqno robots' work counts; at `work` the task is achieved.
- Every step it publishes WorldState; events (work, achieved, kill, revive, end) go to
  `mrcf/world/events` and to DATA_DIR/traces/{mission}/world.jsonl, the world half of
  the deployment's trace (services/protocol/deploy_trace.py merges it with the agents' halves).
  The events carry their numbers in that file and its states the count, and the recorder
  asks for what it missed on `mrcf/world/trace` (services/protocol/tracelog.py).
- Presence (services/protocol/presence.py): a robot is dead once its liveliness token is gone
  while the world's own session stays connected; a router restart kills nobody. A dead
  robot is alive again (`revive`) when its token is back and its Effort carries a later
  incarnation than the one that died (its agent dropped its roles and starts afresh:
  robot_agent/agent.py); the world's state lists the incarnation each dead robot died in.
- Missions that change: a package of the same mission with a newer `version` revises the
  model (`WorldModel.revise`): new tasks join it, and a cancelled task (`cancel` in the
  trace, at the step the world learnt it) counts no more work and is not needed for
  completion. A task with a `release` step gets its `release` event when the world's step
  reaches it (at once if past). The state echoes the version it holds.
- Restarts: the mission package and its start time are kept in DATA_DIR/world/mission.json
  until the mission is aborted or replaced; a restarted world reads them back and rebuilds
  its progress, achievements and deaths from its own trace (world.jsonl is the log; a
  line cut short by the kill is dropped), then carries on at the current step. Steps
  while it was down count no work.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

import zenoh

from services.protocol import keys
from services.protocol.config import DeploymentSettings
from services.protocol.fabric import ChannelInbox, Publishers, connected, open_session
from services.protocol.mission import MissionError, parse_mission
from services.protocol.physics import Task, reached, tally_work
from services.protocol.presence import Presence
from services.protocol.trace import Event
from services.protocol.tracelog import TraceLog, TraceLogs, complete_lines
from services.protocol.wire import (
    Ack,
    Control,
    Effort,
    MissionPackage,
    WireError,
    WorldEvents,
    WorldState,
    control_reply,
    decode,
    encode,
)

FRESH_STEPS = 2


class WorldModel:
    """The world of one mission, stepped by `advance(step)`; no I/O (tests drive it)."""

    def __init__(self, package: MissionPackage) -> None:
        mission = parse_mission(package.mission)
        self.mission_id = package.mission_id
        self.version = package.version
        self.tasks: dict[str, Task] = {t.id: t.to_core() for t in mission.tasks}
        self.caps = {r.id: frozenset(r.capabilities) for r in package.roster}
        self.progress: dict[str, int] = dict.fromkeys(self.tasks, 0)
        self.cancelled: set[str] = set(package.cancelled)  # every task cancelled so far
        self.cancel_logged: set[str] = set()  # ... whose `cancel` event is out
        # tasks released after the start whose `release` event is not out yet
        self.unreleased: set[str] = {t for t, task in self.tasks.items() if task.release > 0}
        self.achieved: list[str] = []
        self.efforts: dict[str, Effort] = {}
        self.dead: set[str] = set()
        self.incarnations: dict[str, int] = {}  # each robot's latest, from its Effort
        self.dead_incarnations: dict[str, int] = {}  # the incarnation each dead robot died in
        self.active_time = 0
        self.step = -1
        self.last_achieved = 0
        self.ended = False
        self.poses: dict[str, tuple[float, float]] = {}

    @property
    def completed(self) -> bool:
        left = len(self.tasks) - len(self.achieved)  # asked every step: O(1) but for cancels
        return left == 0 or (
            bool(self.cancelled) and left == len(self.cancelled.difference(self.achieved))
        )

    def revise(self, package: MissionPackage) -> bool:
        """Take a newer version of the mission (module rules); False when not newer."""
        if package.version <= self.version:
            return False
        mission = parse_mission(package.mission)
        self.version = package.version
        self.caps = {r.id: frozenset(r.capabilities) for r in package.roster}  # joiners too
        for t in mission.tasks:
            if t.id not in self.tasks and t.release > 0:
                self.unreleased.add(t.id)
            self.tasks[t.id] = t.to_core()  # new, or changed (priority, deadline)
            self.progress.setdefault(t.id, 0)
        self.cancelled |= set(package.cancelled)
        return True

    def effort(self, e: Effort, step: int, present: bool = True) -> list[Event]:
        """Take a robot's Effort; `present`: its liveliness token is there. Returns the
        `revive` of a dead robot back in a later incarnation."""
        if e.robot not in self.caps or e.mission != self.mission_id:
            return []
        out: list[Event] = []
        if e.robot in self.dead:
            if not present or e.incarnation <= self.dead_incarnations.get(e.robot, 0):
                return []  # the dead one's last words, or a late copy
            self.dead.discard(e.robot)
            self.dead_incarnations.pop(e.robot, None)
            self.efforts.pop(e.robot, None)
            out.append(
                {"ev": "revive", "step": max(step, 0), "robot": e.robot}
                | {"incarnation": e.incarnation}
            )
        if e.incarnation < self.incarnations.get(e.robot, 0):
            return out  # from a life that is over
        self.incarnations[e.robot] = e.incarnation
        prev = self.efforts.get(e.robot)
        if prev is None or e.step >= prev.step or e.incarnation > prev.incarnation:
            self.efforts[e.robot] = e
        return out

    def died(self, robot: str, step: int) -> list[Event]:
        if robot not in self.caps or robot in self.dead:
            return []
        self.dead.add(robot)
        life = self.incarnations.get(robot, 0)
        self.dead_incarnations[robot] = life
        return [{"ev": "kill", "step": max(step, 0), "robot": robot, "incarnation": life}]

    def replay(self, events: list[Event]) -> None:
        """Rebuild the state from this mission's own trace (a restarted world)."""
        for e in events:
            ev, step = e.get("ev"), int(e.get("step", 0))
            self.step = max(self.step, step)
            robot, task = str(e.get("robot", "")), str(e.get("task", ""))
            if ev == "pose":
                self.poses[robot] = (float(e["x"]), float(e["y"]))
            elif ev == "work" and task in self.progress:
                self.progress[task] = int(e["progress"])
                self.active_time += len(e.get("robots", []))
            elif ev == "achieved" and task in self.progress and task not in self.achieved:
                self.achieved.append(task)
                self.last_achieved = step
            elif ev == "kill" and robot in self.caps:
                self.dead.add(robot)
                life = int(e.get("incarnation", 0))
                self.dead_incarnations[robot] = life
                self.incarnations[robot] = life
            elif ev == "release":
                self.unreleased.discard(task)
            elif ev == "cancel":
                self.cancelled.add(task)
                self.cancel_logged.add(task)
            elif ev == "revive":
                self.dead.discard(robot)
                self.dead_incarnations.pop(robot, None)
                self.incarnations[robot] = int(e.get("incarnation", 0))
            elif ev == "end":
                self.ended = True

    def advance(self, step: int) -> list[Event]:
        """The world's step `step`: count executing robots, progress, achievements."""
        self.step = step
        events: list[Event] = []
        for tid in sorted(self.cancelled - self.cancel_logged):
            self.cancel_logged.add(tid)
            events.append({"ev": "cancel", "step": step, "task": tid})
        for tid in sorted(self.unreleased):
            if self.tasks[tid].release <= step:
                self.unreleased.discard(tid)
                if tid not in self.cancelled:
                    events.append({"ev": "release", "step": step, "task": tid})
        for robot in sorted(self.efforts):
            pos = self.efforts[robot].position
            if robot not in self.dead and self.poses.get(robot) != pos:
                self.poses[robot] = pos
                events.append(
                    {"ev": "pose", "step": step, "robot": robot, "x": pos[0], "y": pos[1]}
                )
        if self.completed:
            return events
        executing: dict[str, list[str]] = {}
        for robot in sorted(self.efforts):
            e = self.efforts[robot]
            if robot in self.dead or not e.executing or e.task not in self.tasks:
                continue
            if e.task in self.cancelled or self.tasks[e.task].release > step:
                continue  # nobody knows of it: no work counts
            if step - e.step > FRESH_STEPS or e.task in self.achieved:
                continue
            loc = self.tasks[e.task].location
            if not reached((e.position[0], e.position[1]), loc):
                continue
            executing.setdefault(e.task, []).append(robot)
        worked, achieved, active = tally_work(
            step, self.tasks, executing, self.caps, lambda _robot: True, self.progress
        )
        events.extend(worked)
        self.active_time += active
        if achieved:
            self.achieved.extend(achieved)
            self.last_achieved = step
        if self.completed and not self.ended:
            self.ended = True
            events.append(
                {
                    "ev": "end",
                    "step": step,
                    "completed": True,
                    "steps": self.last_achieved + 1,
                    "active_time": self.active_time,
                    "messages": 0,
                    "warnings": 0,
                }
            )
        return events

    def state(self, malformed: int = 0, trace_count: int = 0) -> WorldState:
        return WorldState(
            malformed=malformed,
            trace_count=trace_count,
            mission=self.mission_id,
            mission_version=self.version,
            step=self.step,
            progress=self.progress,
            achieved=self.achieved,
            dead=sorted(self.dead),
            dead_incarnations={r: self.dead_incarnations.get(r, 0) for r in sorted(self.dead)},
            active_time=self.active_time,
            completed=self.completed,
        )


class WorldService:
    def __init__(self, settings: DeploymentSettings) -> None:
        self.settings = settings
        self.stop = threading.Event()
        self.model: WorldModel | None = None
        self.package: MissionPackage | None = None
        self.start_at: float | None = None
        self.trace: TraceLog | None = None
        self.traces = TraceLogs("world")  # its traces of the latest missions, open for pulls
        self._queryables: dict[str, Any] = {}
        self.presence = Presence()
        self.malformed = 0  # payloads dropped as not valid (counted in the world's state)
        self.saved = settings.data_dir / "world" / "mission.json"

    # ------------------------------------------------------------------ persistence

    def _save(self) -> None:
        """Keep the package and start time (atomically) for a restarted world."""
        if self.package is None:
            with contextlib.suppress(FileNotFoundError):
                self.saved.unlink()
            return
        self.saved.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.saved.with_suffix(".tmp")
        body = {"package": self.package.model_dump(mode="json"), "start_at": self.start_at}
        tmp.write_text(json.dumps(body))
        os.replace(tmp, self.saved)

    def restore(self) -> bool:
        """Take up the mission a previous world process held (module docstring)."""
        try:
            body = json.loads(self.saved.read_text())
            package = MissionPackage.model_validate(body["package"])
            start_at = body.get("start_at")
            model = WorldModel(package)
        except FileNotFoundError:
            return False
        except (ValueError, KeyError, TypeError, MissionError) as exc:
            print(f"mrcf world: {self.saved} unreadable, ignored: {exc}", flush=True)
            return False
        trace = self.settings.data_dir / "traces" / package.mission_id / "world.jsonl"
        model.replay(_read_trace(trace))
        self.package, self.model = package, model
        self.trace = self.traces.open(package.mission_id, trace)
        self.start_at = float(start_at) if start_at is not None else None
        print(
            f"mrcf world: resumed {package.mission_id} at step {model.step}"
            f" ({len(model.achieved)} of {len(model.tasks)} achieved)",
            flush=True,
        )
        return True

    # ------------------------------------------------------------------ serving

    def serve(self) -> None:
        session = open_session(self.settings)
        pubs = Publishers(session)
        inbox = ChannelInbox(session)
        # Queries wait in Zenoh's own channels until the loop answers them.
        self._queryables = {
            "mission": session.declare_queryable(keys.WORLD_MISSION),
            "control": session.declare_queryable(keys.WORLD_CONTROL),
            "trace": session.declare_queryable(keys.WORLD_TRACE),
        }
        try:
            inbox.subscribe(keys.EFFORT_ALL)
            inbox.subscribe_liveliness(keys.ALIVE_ALL, history=True)
            while not self.stop.is_set():
                self._answer_queries()
                self._tick(inbox, pubs, connected(session))
        finally:
            inbox.close()
            for q in self._queryables.values():
                q.undeclare()
            pubs.close()
            session.close()
            self.traces.close()

    def _answer_queries(self) -> None:
        for what, queryable in self._queryables.items():
            while (query := queryable.try_recv()) is not None:
                self._answer(what, query)

    def _answer(self, what: str, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if what == "trace":
            try:
                lines = self.traces.reply(payload)
            except WireError:
                self.malformed += 1
                return
            if lines is not None:
                query.reply(str(query.key_expr), encode(lines))
            return
        try:
            ack = self._mission(payload) if what == "mission" else self._control(payload)
        except (WireError, MissionError) as exc:
            ack = Ack.model_validate(
                {"robot": "world", "mission_id": "unknown", "op": "mission", "ok": False}
                | {"detail": str(exc)}
            )
        query.reply(str(query.key_expr), encode(ack))

    def _mission(self, payload: bytes) -> Ack:
        package = decode(MissionPackage, payload)
        same = self.package is not None and self.package.mission_id == package.mission_id
        if same and self.model is not None and self.model.revise(package):
            self.package = package  # what a restarted world takes up
            self._save()
        if not same:
            self.package = package
            self.model = WorldModel(package)
            self.start_at = None
            trace_dir = self.settings.data_dir / "traces" / package.mission_id
            trace_dir.mkdir(parents=True, exist_ok=True)
            (trace_dir / "world.jsonl").write_text("")
            self.trace = self.traces.open(package.mission_id, trace_dir / "world.jsonl")
            self._save()
        return Ack(robot="world", mission_id=package.mission_id, op="mission")

    def _control(self, payload: bytes) -> Ack:
        control = decode(Control, payload)
        mine = self.package is not None and self.package.mission_id == control.mission_id
        if mine:
            if control.op == "start":
                if self.start_at is None:
                    self.start_at = control.start_at
            else:
                self.model, self.package, self.start_at = None, None, None
            self._save()
        return control_reply("world", control, mine)

    def _tick(self, inbox: ChannelInbox, pubs: Publishers, online: bool = True) -> None:
        model, start_at = self.model, self.start_at
        tick = self.package.tick_s if self.package else 0.1
        step = 0
        if model is not None and start_at is not None:
            step = math.floor((time.time() - start_at) / tick)
        events: list[Event] = []
        for item in inbox.drain():
            if item.key.startswith(f"{keys.ROOT}/alive/"):
                self.presence.token(keys.robot_of(item.key), not item.deleted, time.monotonic())
                continue
            if model is None or start_at is None:
                continue  # no mission: an Effort means nothing yet
            try:
                effort = decode(Effort, item.payload)
            except WireError:
                self.malformed += 1
                continue
            present = effort.robot in self.presence.alive
            events.extend(model.effort(effort, step, present))
        lost = self.presence.poll(time.monotonic(), online).lost
        if model is None or start_at is None:
            self.stop.wait(0.05)
            return
        for robot in lost:
            events.extend(model.died(robot, step))
        if step > model.step and step >= 0:
            events.extend(model.advance(step))
            count = self.trace.count if self.trace is not None else 0
            pubs.put(keys.WORLD_STATE, encode(model.state(self.malformed, count)))
        if events:
            self._record(pubs, model, events)
        due = start_at + (model.step + 1) * tick
        self.stop.wait(max(0.0, min(due - time.time(), 0.02)))

    def _record(self, pubs: Publishers, model: WorldModel, events: list[Event]) -> None:
        seq = self.trace.append(events) if self.trace is not None else None
        body = WorldEvents(mission=model.mission_id, events=events, seq=seq)
        pubs.put(keys.WORLD_EVENTS, encode(body))


def _read_trace(path: Path) -> list[Event]:
    """The events of a world trace; a last line cut short (a kill mid-write) is cut off
    the file too, so what the restarted world appends starts on a line of its own."""
    events: list[Event] = []
    for line in complete_lines(path).splitlines():
        with contextlib.suppress(ValueError):
            e = json.loads(line)
            if isinstance(e, dict):
                events.append(e)
    return events


def main() -> int:
    service = WorldService(DeploymentSettings())

    def _stop(_sig: int, _frame: types.FrameType | None) -> None:
        service.stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print("mrcf world up", flush=True)
    service.restore()
    service.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
