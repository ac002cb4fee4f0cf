"""Cost functions: what a robot bids for a task. Pluggable per domain.

A cost function gets the robot's spec, its current position, the task and the task's
known progress, and returns a cost in steps (lower is better). The construction default
is the travel time to the task plus the robot's share of the remaining execution.

Deadlines (`urgent`): without a planner, a task with a `deadline` costs less the less
slack it has left (its deadline minus the step and its work: the same for every bidder,
so robots still rank alike for it): up to half off once it has none, nothing off with
URGENCY_SLACK steps or more. A task without a deadline costs what
it always did, so the paper's runs of missions without deadlines are unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from robot_agent.core.model import RobotSpec, Task

CostFn = Callable[[RobotSpec, tuple[float, float], Task, int], float]


def travel_time(spec: RobotSpec, position: tuple[float, float], task: Task) -> float:
    return math.hypot(task.location[0] - position[0], task.location[1] - position[1]) / spec.speed


def construction_cost(
    spec: RobotSpec, position: tuple[float, float], task: Task, progress: int
) -> float:
    """Travel time to the task plus this robot's share of the remaining work."""
    return travel_time(spec, position, task) + max(0, task.work - progress) / task.reqno


URGENCY_SLACK = 50.0  # steps of slack at which a deadline stops making a task cheaper


def urgent(cost: float, task: Task, now: int) -> float:
    """`cost` with the module's deadline discount for `task` at step `now`."""
    if task.deadline is None or math.isinf(cost):
        return cost
    slack = task.deadline - now - task.work  # the task's, the same for every bidder
    urgency = 1.0 - min(1.0, max(0.0, slack) / URGENCY_SLACK)
    return cost * (1.0 - 0.5 * urgency)
