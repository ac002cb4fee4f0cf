"""The robot's executor: turns the core's Command into motion and reports an Observation.

This is the simulated kinematic executor of a deployment: the robot moves toward its
target at `speed` world units per step and, once there, executes. A real robot replaces
this class with its own motion stack and perception, keeping the three methods.

Rules (the same as the simulator's world, robot_agent/sim/runner.py; both move by
services/protocol/physics.py):
- a step either moves the robot toward its target or, if it starts the step at the
  target and the command says so, executes there; a command with a target but no task
  (a planner's standby) only moves the robot, it never executes;
- the task's progress and completion come from what the robot perceives at the site (in
  a deployment: the world service's WorldState).
"""

from __future__ import annotations

from robot_agent.core.messages import Command, Observation
from robot_agent.core.model import RobotSpec
from services.protocol.physics import reached, step_toward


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
        return cmd.task if reached(self.position, cmd.target) else None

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
        if command.task is None:  # standby: drive to the target, never execute
            if reached(self.position, command.target):
                return
        elif self.at_site() is not None:
            self.executing = command.execute
            return
        self.position = step_toward(self.position, command.target, self.spec.speed)
