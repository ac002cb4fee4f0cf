"""The rules of the physical world, shared by the simulator and the deployment's world (and
the agents' kinematic executor): the one home of the motion rule, the at-site rule and the
rule of task progress.

Motion: a robot moves straight toward its target at `speed` world units per step, and has
reached it (is at the site) when within AT_SITE_EPS on both axes.

Progress: a task's progress goes up by one in a step when at least `reqno` of the robots
executing it at its site count — their work counts when they are healthy (not
malfunctioning) and hold the task's reqcap — and, for a joint-skill task, the counted
robots together hold every skill of its `jointcap`. At `work` the task is achieved. Every
robot executing at the site adds one step of active time, counted or not.

Deadlines (`deadline_misses`): a task with a `deadline` misses it when it is achieved
after it, or not achieved and past it at the step counted to; a run that has `ended`
counts every task with a deadline not achieved by then as a miss. Lateness sums the steps
by which the misses are late (up to that step for one not achieved). Cancelled tasks
count nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Iterable, Mapping
from typing import Protocol

from robot_agent.core.model import Task, covers
from services.protocol.trace import Event

__all__ = [
    "AT_SITE_EPS",
    "Point",
    "Task",
    "deadline_misses",
    "reached",
    "step_toward",
    "tally_work",
]

Point = tuple[float, float]

AT_SITE_EPS = 1e-9


def reached(position: Point, target: Point) -> bool:
    dx, dy = abs(position[0] - target[0]), abs(position[1] - target[1])
    return dx <= AT_SITE_EPS and dy <= AT_SITE_EPS


def step_toward(position: Point, target: Point, speed: float) -> Point:
    """Where one step of motion at `speed` takes a robot from `position` to `target`."""
    x, y = position
    dx, dy = target[0] - x, target[1] - y
    dist = math.hypot(dx, dy)
    if dist <= speed:
        return target
    return (x + dx / dist * speed, y + dy / dist * speed)


def tally_work(
    step: int,
    tasks: Mapping[str, Task],
    executing: Mapping[str, list[str]],
    capabilities: Mapping[str, frozenset[str]],
    healthy: Callable[[str], bool],
    progress: dict[str, int],
) -> tuple[list[Event], list[str], int]:
    """Work and achievement events of one step, the tasks achieved, the active robot-steps.

    `executing` maps a task id to the sorted ids of the robots executing it at its site;
    `progress` is updated in place."""
    events: list[Event] = []
    achieved: list[str] = []
    active = 0
    for tid in sorted(executing):
        robots = executing[tid]
        task = tasks[tid]
        counted = [r for r in robots if healthy(r) and task.reqcap <= capabilities[r]]
        active += len(robots)
        if len(counted) >= task.reqno and (
            not task.jointcap or covers([capabilities[r] for r in counted], task.jointcap)
        ):
            progress[tid] += 1
        events.append(
            {
                "ev": "work",
                "step": step,
                "task": tid,
                "robots": robots,
                "counted": counted,
                "progress": progress[tid],
            }
        )
        if progress[tid] >= task.work:
            achieved.append(tid)
            events.append({"ev": "achieved", "step": step, "task": tid})
    return events, achieved, active


class Dated(Protocol):
    """A task as `deadline_misses` reads it (the core's, or a mission file's)."""

    @property
    def id(self) -> str: ...
    @property
    def deadline(self) -> int | None: ...


def deadline_misses(
    tasks: Iterable[Dated],
    achieved_at: Mapping[str, int],
    step: int,
    ended: bool = False,
    cancelled: Collection[str] = (),
) -> tuple[int, int]:
    """(misses, lateness) of the tasks with a deadline at `step` (module rules)."""
    misses = lateness = 0
    for t in tasks:
        if t.deadline is None or t.id in cancelled:
            continue
        done = achieved_at.get(t.id)
        end = step if done is None else done
        if end > t.deadline or (ended and done is None):
            misses += 1
            lateness += max(0, end - t.deadline)
    return misses, lateness
