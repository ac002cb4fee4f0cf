"""The replay state at a step: the fold of the trace, shown as the commander's rows.

Rules:
- The replay state at step n is the fold of every trace event with step <= n: roles,
  kills, malfunctions, warnings, poses, work and achievements.
- Task states, coalitions and robot rows follow the commander's rules
  (mission_commander/fleet.py) and are its rows (mission_commander/schemas.py): roles of
  live robots only; achieved > executing (a leader or member) > auctioned (an
  auctioneer) > free; a coalition is a live leader with the live members of its task;
  costs are the construction cost at the replayed position.
- Without pose events (traces recorded before they existed) a robot is placed at its
  start, then at the site of each task a work event lists it at.
- Pose and work events (QUIET) are folded into robot and mission rows, not streamed; the
  others are streamed as the live commander streams them (`streamed`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mission_commander.schemas import CoalitionOut, MissionOut, ReplayRobotOut, TaskOut
from robot_agent.core import model as core
from robot_agent.core.cost import construction_cost
from services.devtools.replay.sources import ReplaySource
from services.protocol.states import ROLE_NAMES, FleetTaskState, MissionState, RoleName
from services.protocol.trace import Event

QUIET = frozenset({"pose", "work", "start", "end"})  # folded into views, not streamed
WORLD_EVENTS = frozenset({"kill", "malfunction", "achieved"})


@dataclass
class RobotTrack:
    spec: core.RobotSpec
    position: tuple[float, float]
    alive: bool = True
    healthy: bool = True
    died: int | None = None
    role: str | None = None
    task: str | None = None
    warnings: int = 0


@dataclass
class ReplayState:
    """The fold of the trace up to `step` (see the module rules)."""

    source: ReplaySource
    step: int = -1
    robots: dict[str, RobotTrack] = field(default_factory=dict)
    roles: dict[str, dict[str, set[str]]] = field(default_factory=dict)  # task -> role -> ids
    progress: dict[str, int] = field(default_factory=dict)
    achieved: list[str] = field(default_factory=list)
    active_time: int = 0
    warnings: int = 0
    ended: bool = False
    completed: bool = False
    steps_total: int | None = None

    def __post_init__(self) -> None:
        for r in sorted(self.source.spec.team, key=lambda r: r.id):
            self.robots[r.id] = RobotTrack(r, r.start)
        self.tasks = {t.id: t for t in self.source.spec.tasks}
        self.progress = dict.fromkeys(self.tasks, 0)
        self.poses = any(e.get("ev") == "pose" for e in self.source.trace)

    def apply(self, e: Event) -> None:
        kind = e.get("ev")
        robot = self.robots.get(str(e.get("robot", "")))
        if kind == "role" and robot is not None:
            task, role = str(e.get("task")), str(e.get("role"))
            holders = self.roles.setdefault(task, {}).setdefault(role, set())
            if e.get("op") == "begin":
                holders.add(robot.spec.id)
                robot.role, robot.task = role, task
            else:
                holders.discard(robot.spec.id)
                if robot.role == role and robot.task == task:
                    robot.role = robot.task = None
        elif kind == "warning":
            self.warnings += 1
            if robot is not None:
                robot.warnings += 1
        elif kind == "kill" and robot is not None:
            robot.alive = False
            robot.died = int(e.get("step", 0))
        elif kind == "revive" and robot is not None:
            # back as a fresh member (services/protocol/trace.py): alive, holding no role
            for by_role in self.roles.values():
                for ids in by_role.values():
                    ids.discard(robot.spec.id)
            robot.alive, robot.died = True, None
            robot.role = robot.task = None
        elif kind == "malfunction" and robot is not None:
            robot.healthy = False
        elif kind == "pose" and robot is not None:
            robot.position = (float(e["x"]), float(e["y"]))
        elif kind == "work":
            tid = str(e.get("task"))
            listed = [str(r) for r in e.get("robots", [])]
            self.active_time += len(listed)
            if tid in self.progress:
                self.progress[tid] = int(e.get("progress", 0))
                if not self.poses:
                    for rid in listed:
                        if rid in self.robots:
                            self.robots[rid].position = self.tasks[tid].location
        elif kind == "achieved":
            tid = str(e.get("task"))
            if tid in self.tasks and tid not in self.achieved:
                self.achieved.append(tid)
                self.progress[tid] = self.tasks[tid].work
        elif kind == "end":
            self.ended = True
            self.completed = bool(e.get("completed"))
            self.steps_total = int(e.get("steps", e.get("step")) or 0)

    # ------------------------------------------------------------------ views

    def holders(self, task: str, role: str) -> list[str]:
        ids = self.roles.get(task, {}).get(role, set())
        return sorted(r for r in ids if self.robots[r].alive)

    def cost(self, rid: str, task: str | None) -> float:
        if task is None or task not in self.tasks:
            return 0.0
        r = self.robots[rid]
        return round(
            construction_cost(r.spec, r.position, self.tasks[task], self.progress[task]), 3
        )

    def task_rows(self) -> list[TaskOut]:
        rows = []
        for t in self.source.spec.tasks:
            leaders = self.holders(t.id, "leader")
            members = self.holders(t.id, "member")
            done = t.id in self.achieved
            state: FleetTaskState
            if done:
                state = "achieved"
            elif leaders or members:
                state = "executing"
            elif self.holders(t.id, "auctioneer"):
                state = "auctioned"
            else:
                state = "free"
            leader = leaders[0] if leaders else None
            members = sorted(set(leaders) | set(members))
            rows.append(TaskOut.of(t, state, leader, members, self.progress[t.id]))
        return rows

    def coalitions(self) -> list[CoalitionOut]:
        out = []
        for t in self.source.spec.tasks:
            if t.id in self.achieved:
                continue
            members = self.holders(t.id, "member")
            for leader in self.holders(t.id, "leader"):
                team = sorted({leader, *members})
                out.append(
                    CoalitionOut(
                        task=t.id,
                        leader=leader,
                        members=team,
                        max_cost=max(self.cost(r, t.id) for r in team),
                        mission=self.source.mission_id,
                        step=max(self.step, 0),
                    )
                )
        return sorted(out, key=lambda c: (c.task, c.leader))

    def robot_row(self, rid: str) -> ReplayRobotOut:
        r = self.robots[rid]
        step = max(self.step, 0)
        counters = self.source.counters
        sent = received = None
        if counters is not None and rid in counters.robots:
            i, at = counters.robots.index(rid), counters.at(step)
            sent, received = counters.sent[at][i], counters.received[at][i]
        role = _role_name(r.role) if r.alive else None
        task = r.task if r.alive else None
        leader = None
        if role == "leader":
            leader = rid
        elif role == "member" and task is not None:
            leaders = self.holders(task, "leader")
            leader = leaders[0] if leaders else None
        tick = self.source.tick_s
        return ReplayRobotOut(
            id=rid,
            capabilities=sorted(r.spec.capabilities),
            alive=r.alive,
            mission=self.source.mission_id,
            step=step,
            role=role,
            task=task,
            leader=leader,
            position=[round(r.position[0], 3), round(r.position[1], 3)],
            last_seen=round((step - r.died) * tick, 3) if r.died is not None else 0.0,
            healthy=r.healthy,
            sent=sent,
            received=received,
            dropped=None,
            malformed=0,
            warnings=r.warnings,
            cost=self.cost(rid, task),
            speed=r.spec.speed,
            host=None,
            pid=None,
            died_step=r.died,
        )

    def totals(self) -> tuple[int | None, int | None]:
        """Messages sent and deliveries dropped so far (None without counters)."""
        counters = self.source.counters
        if counters is None:
            return None, None
        at = counters.at(max(self.step, 0))
        return sum(counters.sent[at]), counters.dropped[at]

    def mission(self) -> MissionOut:
        src = self.source
        tasks = self.task_rows()
        step = max(self.step, 0)
        sent, dropped = self.totals()
        state: MissionState = "running"
        if self.ended:
            state = "completed" if self.completed else "failed"
        elapsed = round(step * src.tick_s, 3)
        return MissionOut(
            id=src.mission_id,
            name=src.spec.name,
            state=state,
            reason="" if state != "failed" else "the recorded run ended incomplete",
            stalled="",
            created_at=0.0,
            start_at=0.0,
            finished_at=elapsed if self.ended else None,
            seed=src.seed,
            tick_s=src.tick_s,
            team=[r.id for r in src.spec.team],
            tasks=tasks,
            achieved=sum(1 for t in tasks if t.state == "achieved"),
            steps=self.steps_total if self.steps_total is not None else step + 1,
            active_time=self.active_time,
            elapsed_s=elapsed,
            warnings=self.warnings,
            messages=sent,
            dropped=dropped,
        )

    def sample(self) -> dict[str, Any]:
        """One chart sample: the page keeps the same ones from live updates."""
        sent, dropped = self.totals()
        alive = [r for r in self.robots.values() if r.alive]
        return {
            "t": round(max(self.step, 0) * self.source.tick_s, 3),
            "achieved": len(self.achieved),
            "sent": sent,
            "dropped": dropped,
            "alive": len(alive),
            "busy": sum(1 for r in alive if r.role in ("leader", "member")),
        }


def _role_name(text: str | None) -> RoleName | None:
    for name in ROLE_NAMES:
        if text == name:
            return name
    return None


def streamed(source: ReplaySource, e: Event) -> tuple[str, dict[str, Any]] | None:
    """A trace event as the live commander streams it ("event" or "warning"), if at all."""
    kind = str(e.get("ev"))
    if kind in QUIET:
        return None
    who = "world" if kind in WORLD_EVENTS else str(e.get("robot", "world"))
    data = {"source": who, "mission": source.mission_id} | e
    return ("warning" if kind == "warning" else "event"), data
