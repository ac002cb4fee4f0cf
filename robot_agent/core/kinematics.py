"""The one rule of robot motion, shared by the simulator's world and the deployment's
kinematic executor: a robot moves straight toward its target at `speed` world units per
step, and has reached it when within AT_SITE_EPS on both axes."""

from __future__ import annotations

import math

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
