"""Who may take in a task broadcast of a large team: the simulator's routing index.

A large team scopes task broadcasts (`RobotCore.wants`): a robot takes in an offer,
award, cancel, termination or completion only for a task it is involved in or that lies
within its neighbourhood disc. Asking every robot about every broadcast would cost
robots x broadcasts per step, so the simulator keeps this index, rebuilt after each step
from the robots' state: task -> robots involved in it, and grid cell -> robots whose disc
overlaps the cell. A broadcast goes to the index's robots for its task that want it (the
robot's own `wants` has the last word, as in a deployment, where Zenoh delivers every
broadcast and the core drops what it does not want). The index is the robots' state
after the last step: a robot whose interest grew during this step (a wider disc, a new
bid) may miss a broadcast sent before its next step, as if the message had been lost.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from robot_agent.core.robot import NEAR_TASKS, RobotCore
from robot_agent.core.spatial import GridLayout
from robot_agent.core.tables import MissionTables


class InterestIndex:
    def __init__(self, tables: MissionTables) -> None:
        # Coarse cells (about NEAR_TASKS / 2 tasks each): a robot's disc overlaps a few of
        # them, so the rebuild stays cheap; `wants` sorts out the candidates exactly.
        self.grid = GridLayout(tables.tasks.values(), per_cell=NEAR_TASKS / 2)
        where = self.grid.where
        # the cells a completion concerns: its task's own, and its dependents' (it
        # unblocks them); any other task broadcast concerns its task's cell only
        self.task_cell: dict[str, tuple[int, int]] = where
        self.completion_cells: dict[str, set[tuple[int, int]]] = {
            t: {where[t], *(where[d.id] for d in tables.dependents.get(t, ()))}
            for t in tables.tasks
        }
        self.by_cell: dict[tuple[int, int], list[str]] = {}
        self.by_task: dict[str, list[str]] = {}
        self.everywhere: list[str] = []

    def rebuild(self, cores: Mapping[str, RobotCore], alive: set[str]) -> None:
        g = self.grid
        by_cell: dict[tuple[int, int], list[str]] = {}
        by_task: dict[str, list[str]] = {}
        everywhere: list[str] = []
        for rid in sorted(alive):
            core = cores[rid]
            for t in core.involved():
                by_task.setdefault(t, []).append(rid)
            r = core.near_radius
            if math.isinf(r):
                everywhere.append(rid)
                continue
            x, y = core.position
            i0, j0 = g.cell_of(x - r, y - r)
            i1, j1 = g.cell_of(x + r, y + r)
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    by_cell.setdefault((i, j), []).append(rid)
        self.by_cell, self.by_task, self.everywhere = by_cell, by_task, everywhere

    def candidates(self, task_id: str, completion: bool) -> set[str]:
        """The robots that may want a broadcast about `task_id` (a completion if
        `completion`): a superset of those whose `wants` accepts it."""
        out = set(self.everywhere)
        out.update(self.by_task.get(task_id, ()))
        if completion:
            cells: Iterable[tuple[int, int]] = self.completion_cells.get(task_id, ())
        else:
            own = self.task_cell.get(task_id)
            cells = () if own is None else (own,)
        for cell in cells:
            out.update(self.by_cell.get(cell, ()))
        return out
