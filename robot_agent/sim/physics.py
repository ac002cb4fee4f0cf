"""The one rule of task progress, shared by the simulator and the deployment's world.

A task's progress goes up by one in a step when at least `reqno` of the robots executing
it at its site count — their work counts when they are healthy (not malfunctioning) and
hold the task's reqcap — and, for a joint-skill task, the counted robots together hold
every skill of its `jointcap`. At `work` the task is achieved. Every robot executing at the site
adds one step of active time, counted or not.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from robot_agent.core.model import Task, covers
from services.protocol.trace import Event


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
