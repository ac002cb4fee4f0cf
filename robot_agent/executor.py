"""The robot's executor: turns the core's Command into motion and reports an Observation.

This is the simulated kinematic executor of a deployment: the robot moves toward its
target at `speed` world units per step and, once there, executes. A real robot replaces
this class with its own motion stack and perception, keeping the three methods.

Rules (the same as the simulator's world, robot_agent/sim/runner.py):
- a step either moves the robot toward its target or, if it starts the step at the
  target and the command says so, executes there; a command with a target but no task
  (a planner's standby) only moves the robot, it never executes;
- the task's progress and completion come from what the robot perceives at the site (in
  a deployment: the world service's WorldState).
"""

from __future__ import annotations

import math

from robot_agent.core.messages import Command, Observation
from robot_agent.core.model import RobotSpec

AT_SITE_EPS = 1e-9


class KinematicExecutor:
    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        self.position: tuple[float, float] = spec.start
        self.command = Command()
        self.executing = False

    def at_site(self) -> str | None:
        cmd = self.command
        if cmd.task is None or cmd.target is None:
            return None
        x, y = self.position
        tx, ty = cmd.target
        if abs(x - tx) <= AT_SITE_EPS and abs(y - ty) <= AT_SITE_EPS:
            return cmd.task
        return None

    def observe(
        self, progress: dict[str, int], achieved: set[str], effective: bool = True
    ) -> Observation:
        site = self.at_site()
        return Observation(
            position=self.position,
            at_site=site,
            progress=progress.get(site, 0) if site else 0,
            achieved=site in achieved if site else False,
            effective=effective,
        )

    def apply(self, command: Command) -> None:
        """One step of the command: move toward the target, or execute if already there."""
        self.command = command
        self.executing = False
        if command.target is None:
            return
        x, y = self.position
        if command.task is None:  # standby: drive to the target, never execute
            if (
                abs(x - command.target[0]) <= AT_SITE_EPS
                and abs(y - command.target[1]) <= AT_SITE_EPS
            ):
                return
        elif self.at_site() is not None:
            self.executing = command.execute
            return
        dx, dy = command.target[0] - x, command.target[1] - y
        dist = math.hypot(dx, dy)
        if dist <= self.spec.speed:
            self.position = command.target
        else:
            k = self.spec.speed / dist
            self.position = (x + dx * k, y + dy * k)
