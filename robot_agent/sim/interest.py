"""Who may take in a task broadcast of a large team: the simulator's routing index.

A large team scopes task broadcasts (`RobotCore.wants`, `robot_agent/core/regions.py`).
Asking every robot about every broadcast would cost robots x broadcasts per step, so the
simulator keeps this index, rebuilt after each step from the robots' state: task ->
robots involved in it, and region -> robots whose disc overlaps the region. A broadcast
goes to the index's robots for its task's regions that want it (the robot's own `wants`
has the last word, as in a deployment, where an agent hears whole regions and its core
drops what it does not want). The index is the robots' state after the last step: a robot
whose interest grew during this step (a wider disc, a new bid) may miss a broadcast sent
before its next step, as if the message had been lost. A large plan team's robot
(`RobotCore.plan_scoped`) is indexed by the tasks it is involved in or planned for, its
own region, and takes in every completion.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from robot_agent.core.regions import Regions
from robot_agent.core.robot import RobotCore
from robot_agent.core.spatial import Cell
from robot_agent.core.tables import MissionTables


class InterestIndex:
    def __init__(self, tables: MissionTables) -> None:
        self.regions = Regions(tables)
        self.by_cell: dict[Cell, list[str]] = {}
        self.by_task: dict[str, list[str]] = {}
        self.everywhere: list[str] = []
        # A large plan team's robots take in every completion (`RobotCore.wants`).
        self.completions: list[str] = []

    def rebuild(self, cores: Mapping[str, RobotCore], alive: set[str]) -> None:
        of_disc = self.regions.of_disc
        by_cell: dict[Cell, list[str]] = {}
        by_task: dict[str, list[str]] = {}
        everywhere: list[str] = []
        completions: list[str] = []
        for rid in sorted(alive):
            core = cores[rid]
            if core.plan_scoped:
                completions.append(rid)
            for t in core.involved():
                by_task.setdefault(t, []).append(rid)
            r = core.near_radius
            if math.isinf(r):
                everywhere.append(rid)
                continue
            x, y = core.position
            for c in of_disc(x, y, r):
                by_cell.setdefault(c, []).append(rid)
        self.by_cell, self.by_task, self.everywhere = by_cell, by_task, everywhere
        self.completions = completions

    def candidates(self, task_id: str, completion: bool) -> set[str]:
        """The robots that may want a broadcast about `task_id` (a completion if
        `completion`): a superset of those whose `wants` accepts it."""
        out = set(self.everywhere)
        if completion:
            out.update(self.completions)
        out.update(self.by_task.get(task_id, ()))
        for cell in self.regions.of_broadcast(task_id, completion):
            out.update(self.by_cell.get(cell, ()))
        return out
