"""Builders for unit tests of the sans-I/O core (`RobotCore`), driven by hand.

The tiny mission (all three tasks cost 12.0 from the origin for a robot of speed 1):
- find   (sense, 1 robot, work 2) at (-10, 0);
- push2  (push, 2 robots, work 4, hard dependency find) at (10, 0);
- push3  (push, 3 robots, work 6) at (0, 10).

Two ways to drive cores:
- by hand: `core.step(now, [obs(...), *messages])`, or `run_steps` for a stretch of steps;
- `Link`: N cores wired together in memory. Every message sent at step t is delivered at
  step t + 1 (a broadcast to every other live robot, a directed message to its `dst`),
  unless `drop(message, recipient, step)` says so. Every step each live robot first gets
  its Observation. A robot commanded to a task is teleported to the task's location at the
  end of the step; a robot at the site with `execute` works; a task progresses by one in a
  step when at least `reqno` effective robots work on it (`world=False` freezes progress).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TypeVar

from robot_agent.core.messages import (
    Award,
    Command,
    CoreEvent,
    Message,
    Observation,
    Outbox,
    Status,
)
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.params import CoreParams
from robot_agent.core.robot import RobotCore

Pos = tuple[float, float]
M = TypeVar("M")

SENSE = frozenset({"sense"})
PUSH = frozenset({"push"})
BOTH = SENSE | PUSH

FIND = Task("find", "find", SENSE, 1, (-10.0, 0.0), 2)
PUSH2 = Task("push2", "push", PUSH, 2, (10.0, 0.0), 4, hard_deps=("find",))
PUSH3 = Task("push3", "push", PUSH, 3, (0.0, 10.0), 6)
MISSION: tuple[Task, ...] = (FIND, PUSH2, PUSH3)
TASKS: dict[str, Task] = {t.id: t for t in MISSION}

ORIGIN: Pos = (0.0, 0.0)


# --- builders ------------------------------------------------------------------------------


def spec(robot_id: str, caps: Iterable[str], pos: Pos = ORIGIN, speed: float = 1.0) -> RobotSpec:
    return RobotSpec(robot_id, frozenset(caps), speed, pos)


def make_core(
    robot_id: str,
    caps: Iterable[str],
    pos: Pos = ORIGIN,
    params: CoreParams | None = None,
    tasks: Iterable[Task] = MISSION,
) -> RobotCore:
    return RobotCore(spec(robot_id, caps, pos), tasks, random.Random(f"test:{robot_id}"), params)


def obs(
    position: Pos,
    at_site: str | None = None,
    progress: int = 0,
    achieved: bool = False,
    effective: bool = True,
) -> Observation:
    return Observation(position, at_site, progress, achieved, effective)


def status_of(
    src: str,
    role: str | None = None,
    task: str | None = None,
    leader: str | None = None,
    cost: float = 0.0,
    *,
    at_site: bool = False,
    healthy: bool = True,
    position: Pos = ORIGIN,
    achieved: Iterable[str] = (),
    started: Iterable[str] = (),
    progress: int = 0,
    members: tuple[str, ...] = (),
    maxcost: float = 0.0,
    released: tuple[str, ...] = (),
) -> Status:
    """A Status as robot `src` would broadcast it (a leader names itself as `leader`)."""
    if role == "leader" and leader is None:
        leader = src
    return Status(
        src=src,
        role=role,
        task=task,
        leader=leader,
        cost=cost,
        at_site=at_site,
        healthy=healthy,
        position=position,
        achieved=frozenset(achieved),
        started=frozenset(started),
        progress=progress,
        members=members,
        maxcost=maxcost,
        released=released,
    )


def award(src: str, task: str, coalition: tuple[str, ...], costs: tuple[float, ...]) -> Award:
    return Award(src, task, coalition, costs)


def cost_from(pos: Pos, task: Task, progress: int = 0, speed: float = 1.0) -> float:
    """The default construction cost, written out independently of the core."""
    dist = math.hypot(task.location[0] - pos[0], task.location[1] - pos[1])
    return dist / speed + max(0, task.work - progress) / task.reqno


# --- reading an Outbox ---------------------------------------------------------------------


def sent(out: Outbox, kind: type[M]) -> list[M]:
    """The messages of one type in an outbox, in send order."""
    return [m for m in out.messages if isinstance(m, kind)]


def non_status(out: Outbox) -> list[Message]:
    """Every message but the Status heartbeat, in send order."""
    return [m for m in out.messages if not isinstance(m, Status)]


def status(out: Outbox) -> Status:
    """The outbox's Status: exactly one, sent last."""
    statuses = sent(out, Status)
    assert len(statuses) == 1 and out.messages[-1] is statuses[0], out.messages
    return statuses[0]


def warnings(out: Outbox, precaution: str | None = None) -> list[CoreEvent]:
    return [
        e
        for e in out.events
        if e.ev == "warning" and (precaution is None or e.precaution == precaution)
    ]


def warning_names(out: Outbox) -> list[str | None]:
    return [e.precaution for e in warnings(out)]


def role_events(out: Outbox) -> list[tuple[str | None, str | None, str | None]]:
    """Role changes as (op, role, task), e.g. ("end", "member", "push2")."""
    return [(e.op, e.role, e.task) for e in out.events if e.ev == "role"]


def run_steps(
    core: RobotCore,
    start: int,
    stop: int,
    *,
    position: Pos | None = None,
    at_site: str | None = None,
    inboxes: Mapping[int, Iterable[object]] | None = None,
    effective: bool = True,
) -> dict[int, Outbox]:
    """Step one core for now in [start, stop), with an Observation and `inboxes[now]`."""
    outs: dict[int, Outbox] = {}
    for now in range(start, stop):
        pos = position if position is not None else core.position
        inbox: list[object] = [obs(pos, at_site, effective=effective)]
        inbox.extend((inboxes or {}).get(now, ()))
        outs[now] = core.step(now, inbox)
    return outs


# --- an in-memory link between cores -------------------------------------------------------

Drop = Callable[[Message, str, int], bool]


@dataclass
class Link:
    """N real cores wired together; see the module docstring for the rules."""

    cores: dict[str, RobotCore]
    drop: Drop | None = None
    world: bool = True
    now: int = 0
    position: dict[str, Pos] = field(default_factory=dict)
    commands: dict[str, Command] = field(default_factory=dict)
    progress: dict[str, int] = field(default_factory=dict)
    achieved: set[str] = field(default_factory=set)
    dead: set[str] = field(default_factory=set)
    ineffective: set[str] = field(default_factory=set)
    outs: dict[str, Outbox] = field(default_factory=dict)
    history: list[tuple[int, str, Outbox]] = field(default_factory=list)
    _due: dict[int, dict[str, list[object]]] = field(default_factory=dict)

    @classmethod
    def of(cls, *cores: RobotCore, drop: Drop | None = None, world: bool = True) -> Link:
        link = cls({c.id: c for c in sorted(cores, key=lambda c: c.id)}, drop, world)
        for c in link.cores.values():
            link.position[c.id] = c.position
            link.commands[c.id] = Command()
        return link

    def inject(self, step: int, robot: str, *messages: object) -> None:
        """Hand-made messages for `robot`'s inbox at `step` (queued in call order)."""
        self._due.setdefault(step, {}).setdefault(robot, []).extend(messages)

    def kill(self, robot: str) -> None:
        """Crash-stop: the robot runs no more steps, and messages to it are lost."""
        self.dead.add(robot)

    def _at_site(self, robot: str) -> str | None:
        cmd = self.commands[robot]
        if cmd.task is not None and cmd.target == self.position[robot]:
            return cmd.task
        return None

    def step(self) -> dict[str, Outbox]:
        """One step of every live robot, in id order; returns this step's outboxes."""
        s = self.now
        due = self._due.pop(s, {})
        self.outs = {}
        for rid, core in self.cores.items():
            if rid in self.dead:
                continue
            site = self._at_site(rid)
            observation = obs(
                self.position[rid],
                site,
                self.progress.get(site, 0) if site else 0,
                site in self.achieved if site else False,
                rid not in self.ineffective,
            )
            out = core.step(s, [observation, *due.get(rid, ())])
            self.outs[rid] = out
            self.history.append((s, rid, out))
            self.commands[rid] = out.command
            for m in out.messages:
                targets = [r for r in self.cores if r != rid] if m.dst is None else [m.dst]
                for r in targets:
                    if r in self.dead or r not in self.cores:
                        continue
                    if self.drop is not None and self.drop(m, r, s):
                        continue
                    self._due.setdefault(s + 1, {}).setdefault(r, []).append(m)
        self._world()
        self.now = s + 1
        return self.outs

    def _world(self) -> None:
        working: dict[str, int] = {}
        for rid in self.cores:
            cmd = self.commands[rid]
            if rid in self.dead or cmd.task is None or cmd.target is None:
                continue
            site = self._at_site(rid)
            if site is None:
                self.position[rid] = cmd.target  # teleport
            elif cmd.execute and rid not in self.ineffective:
                working[site] = working.get(site, 0) + 1
        if not self.world:
            return
        for tid in sorted(working):
            task = self.cores[next(iter(self.cores))].tasks[tid]
            if tid not in self.achieved and working[tid] >= task.reqno:
                self.progress[tid] = self.progress.get(tid, 0) + 1
                if self.progress[tid] >= task.work:
                    self.achieved.add(tid)

    def run(self, n: int) -> list[dict[str, Outbox]]:
        return [self.step() for _ in range(n)]

    def run_until(self, done: Callable[[Link], bool], limit: int = 100) -> int:
        """Step until `done(link)` holds after a step; returns that step's number."""
        for _ in range(limit):
            self.step()
            if done(self):
                return self.now - 1
        raise AssertionError(f"condition not reached within {limit} steps")

    def roles(self) -> dict[str, tuple[str | None, str | None]]:
        """Every live robot's (role, task)."""
        return {
            rid: (c.role.value if c.role is not None else None, c.task)
            for rid, c in self.cores.items()
            if rid not in self.dead
        }

    def events(self, robot: str, step: int) -> list[CoreEvent]:
        return [e for s, r, out in self.history if s == step and r == robot for e in out.events]

    def first_step(self, robot: str, pred: Callable[[Outbox], bool]) -> int | None:
        """The first recorded step at which `robot`'s outbox satisfies `pred`."""
        for s, r, out in self.history:
            if r == robot and pred(out):
                return s
        return None
