"""The step world the two yardsticks (central, dispatcher) run in: the simulator's physics
(`services.protocol.physics`), with the controller deciding who goes where.

Rules:
- The world holds the robots taking part (the team, then joiners from their step, until
  they leave), their positions, each task's progress and the step each was achieved.
- One `step(targets, may_work)`: every robot present, in id order, that starts the step
  at its target task's site is at the site; every other robot with a target moves one
  step toward it at its speed (`step_toward`). Of the robots at a site, the controller's
  `may_work(task, robots)` says whether they execute this step; the work is tallied by
  `physics.tally_work` (progress up by one when at least reqno capable robots execute;
  achieved at `work`). So a robot that arrives works from the next step, as in `Simulation`.
- Everything is logged in the trace's vocabulary (`release`, `join`, `retired`, `work`,
  `achieved`), which `check.check_log` reads.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from robot_agent.core.model import RobotSpec, Task
from services.lab.bench.online.streams import Stream
from services.protocol.physics import Point, reached, step_toward, tally_work
from services.protocol.trace import Event


@dataclass
class Executed:
    """What a yardstick did: its log (trace vocabulary), the step each task was achieved,
    the steps run, the messages it sent."""

    log: list[Event]
    achieved_at: dict[str, int]
    steps: int
    messages: int


class World:
    def __init__(self, stream: Stream) -> None:
        self.tasks: dict[str, Task] = {t.id: t for t in stream.mission.tasks}
        self.specs: dict[str, RobotSpec] = {r.id: r for r in stream.mission.team}
        self.caps = {r.id: r.capabilities for r in stream.mission.team}
        self.position: dict[str, Point] = {r.id: r.start for r in stream.mission.team}
        self.present: set[str] = set(self.specs)
        self.progress: dict[str, int] = dict.fromkeys(self.tasks, 0)
        self.achieved_at: dict[str, int] = {}
        self.log: list[Event] = [
            {"ev": "start", "step": 0, "robots": sorted(self.present), "tasks": list(self.tasks)}
        ]
        self.now = 0

    @property
    def done(self) -> bool:
        return len(self.achieved_at) == len(self.tasks)

    def released(self, step: int) -> list[Task]:
        """The tasks released at `step` (logged)."""
        out = [t for t in self.tasks.values() if t.release == step]
        for t in out:
            self.log.append({"ev": "release", "step": step, "task": t.id})
        return out

    def known(self, step: int) -> list[Task]:
        return [t for t in self.tasks.values() if t.release <= step]

    def join(self, spec: RobotSpec) -> None:
        self.specs[spec.id] = spec
        self.caps[spec.id] = spec.capabilities
        self.position[spec.id] = spec.start
        self.present.add(spec.id)
        self.log.append(
            {"ev": "join", "step": self.now, "robot": spec.id}
            | {"capabilities": sorted(spec.capabilities), "speed": spec.speed}
        )

    def leave(self, robot: str) -> None:
        self.present.discard(robot)
        self.log.append({"ev": "retired", "step": self.now, "robot": robot})

    def step(
        self,
        targets: Mapping[str, str | None],
        may_work: Callable[[str, list[str]], bool],
    ) -> list[str]:
        """One step (module rules); the tasks achieved in it."""
        s = self.now
        at_site: dict[str, list[str]] = {}
        for rid in sorted(self.present):
            tid = targets.get(rid)
            if tid is None or tid in self.achieved_at:
                continue
            site = self.tasks[tid].location
            if reached(self.position[rid], site):
                at_site.setdefault(tid, []).append(rid)
            else:
                self.position[rid] = step_toward(self.position[rid], site, self.specs[rid].speed)
        executing = {t: rs for t, rs in at_site.items() if may_work(t, rs)}
        achieved: list[str] = []
        if executing:
            events, achieved, _ = tally_work(
                s, self.tasks, executing, self.caps, lambda _r: True, self.progress
            )
            self.log.extend(events)
            for t in achieved:
                self.achieved_at[t] = s
        self.now = s + 1
        return achieved


def travel_steps(a: Point, b: Point, speed: float) -> int:
    """The steps of motion from `a` to `b` at `speed` (what `step_toward` takes, up to
    float noise: an estimate for planning, never for execution)."""
    if reached(a, b):
        return 0
    return max(1, math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / speed - 1e-9))
