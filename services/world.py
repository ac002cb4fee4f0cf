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
- Every step it publishes WorldState; events (work, achieved, kill, end) go to
  `mrcf/world/events` and to DATA_DIR/traces/{mission}/world.jsonl, the world half of
  the deployment's trace (services/deploy_trace.py merges it with the agents' halves).
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

import zenoh

from robot_agent.core.model import Task
from robot_agent.sim.physics import tally_work
from services import keys
from services.config import DeploymentSettings
from services.fabric import ChannelInbox, Publishers, open_session
from services.mission import MissionError, parse_mission
from services.trace import Event
from services.wire import (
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
AT_SITE_EPS = 1e-6


class WorldModel:
    """The world of one mission, stepped by `advance(step)`; no I/O (tests drive it)."""

    def __init__(self, package: MissionPackage) -> None:
        mission = parse_mission(package.mission)
        self.mission_id = package.mission_id
        self.tasks: dict[str, Task] = {t.id: t.to_core() for t in mission.tasks}
        self.caps = {r.id: frozenset(r.capabilities) for r in package.roster}
        self.progress: dict[str, int] = dict.fromkeys(self.tasks, 0)
        self.achieved: list[str] = []
        self.efforts: dict[str, Effort] = {}
        self.dead: set[str] = set()
        self.active_time = 0
        self.step = -1
        self.last_achieved = 0
        self.ended = False
        self.poses: dict[str, tuple[float, float]] = {}

    @property
    def completed(self) -> bool:
        return len(self.achieved) == len(self.tasks)

    def effort(self, e: Effort) -> None:
        if e.robot in self.caps and e.mission == self.mission_id:
            prev = self.efforts.get(e.robot)
            if prev is None or e.step >= prev.step:
                self.efforts[e.robot] = e

    def died(self, robot: str, step: int) -> list[Event]:
        if robot not in self.caps or robot in self.dead:
            return []
        self.dead.add(robot)
        return [{"ev": "kill", "step": max(step, 0), "robot": robot}]

    def advance(self, step: int) -> list[Event]:
        """The world's step `step`: count executing robots, progress, achievements."""
        self.step = step
        events: list[Event] = []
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
            if step - e.step > FRESH_STEPS or e.task in self.achieved:
                continue
            loc = self.tasks[e.task].location
            if (
                abs(e.position[0] - loc[0]) > AT_SITE_EPS
                or abs(e.position[1] - loc[1]) > AT_SITE_EPS
            ):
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

    def state(self) -> WorldState:
        return WorldState(
            mission=self.mission_id,
            step=self.step,
            progress=self.progress,
            achieved=self.achieved,
            dead=sorted(self.dead),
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
        self.trace: Path | None = None
        self._queryables: dict[str, Any] = {}

    def serve(self) -> None:
        session = open_session(self.settings)
        pubs = Publishers(session)
        inbox = ChannelInbox(session)
        # Queries wait in Zenoh's own channels until the loop answers them.
        self._queryables = {
            "mission": session.declare_queryable(keys.WORLD_MISSION),
            "control": session.declare_queryable(keys.WORLD_CONTROL),
        }
        try:
            inbox.subscribe(keys.EFFORT_ALL)
            inbox.subscribe_liveliness(keys.ALIVE_ALL, history=True)
            while not self.stop.is_set():
                self._answer_queries()
                self._tick(inbox, pubs)
        finally:
            inbox.close()
            for q in self._queryables.values():
                q.undeclare()
            pubs.close()
            session.close()

    def _answer_queries(self) -> None:
        for what, queryable in self._queryables.items():
            while (query := queryable.try_recv()) is not None:
                self._answer(what, query)

    def _answer(self, what: str, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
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
        if self.package is None or self.package.mission_id != package.mission_id:
            self.package = package
            self.model = WorldModel(package)
            self.start_at = None
            trace_dir = self.settings.data_dir / "traces" / package.mission_id
            trace_dir.mkdir(parents=True, exist_ok=True)
            self.trace = trace_dir / "world.jsonl"
            self.trace.write_text("")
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
        return control_reply("world", control, mine)

    def _tick(self, inbox: ChannelInbox, pubs: Publishers) -> None:
        model, start_at = self.model, self.start_at
        if model is None or start_at is None:
            for _ in inbox.drain():
                pass
            self.stop.wait(0.05)
            return
        tick = self.package.tick_s if self.package else 0.1
        step = math.floor((time.time() - start_at) / tick)
        events: list[Event] = []
        for item in inbox.drain():
            if item.key.startswith(f"{keys.ROOT}/alive/"):
                if item.deleted:
                    events.extend(model.died(keys.robot_of(item.key), step))
                continue
            try:
                model.effort(decode(Effort, item.payload))
            except WireError:
                continue
        if step > model.step and step >= 0:
            events.extend(model.advance(step))
            pubs.put(keys.WORLD_STATE, encode(model.state()))
        if events:
            self._record(pubs, model, events)
        due = start_at + (model.step + 1) * tick
        self.stop.wait(max(0.0, min(due - time.time(), 0.02)))

    def _record(self, pubs: Publishers, model: WorldModel, events: list[Event]) -> None:
        if self.trace is not None:
            with self.trace.open("a") as f:
                for e in events:
                    f.write(json.dumps(e, sort_keys=True) + "\n")
        pubs.put(keys.WORLD_EVENTS, encode(WorldEvents(mission=model.mission_id, events=events)))


def main() -> int:
    service = WorldService(DeploymentSettings())

    def _stop(_sig: int, _frame: types.FrameType | None) -> None:
        service.stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print("mrcf world up", flush=True)
    service.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
