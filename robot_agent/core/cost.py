"""Cost functions: what a robot bids for a task. Pluggable per domain.

A cost function gets the robot's spec, its current position, the task and the task's
known progress, and returns a cost in steps (lower is better). The construction default
is the travel time to the task plus the robot's share of the remaining execution.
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
