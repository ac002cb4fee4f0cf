"""The regions a large team's task broadcasts are addressed to, and those a robot hears.

A large team scopes task broadcasts (`neighbourhood.py`): a robot takes in an offer,
award, cancel, termination or completion only for a task it is involved in or that lies
within its neighbourhood disc (a completion also when a task depending on it does). Both
drivers use these regions to avoid handing a robot what it would drop:
- the simulator's routing index (`robot_agent/sim/interest.py`);
- a deployment's Zenoh keys: an agent publishes a task broadcast to its regions' keys and
  subscribes to the regions it hears (`services/protocol/keys.py`, `robot_agent/agent.py`).

Regions are coarse cells over every task's site (about NEAR_TASKS / 2 tasks each): a
robot's disc overlaps a few of them. They follow from the mission alone, so every robot
and the simulator draw the same ones. Rules:
- a broadcast about task `t` concerns `t`'s region; a completion also those of the tasks
  that depend on `t` (it unblocks them);
- a robot hears the regions its disc's bounding box overlaps and those of the tasks it is
  involved in (`RobotCore.involved`), or every region while its disc is unbounded.
So the robots hearing a broadcast are a superset of those whose `wants` accepts it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

from robot_agent.core.neighbourhood import NEAR_TASKS
from robot_agent.core.robot import RobotCore
from robot_agent.core.spatial import Cell, GridLayout
from robot_agent.core.tables import MissionTables


class Regions:
    def __init__(self, tables: MissionTables) -> None:
        self.grid = GridLayout(tables.tasks.values(), per_cell=NEAR_TASKS / 2)
        where = self.grid.where
        self.task_cell: dict[str, Cell] = where
        deps = tables.dependents
        self.completion_cells: dict[str, tuple[Cell, ...]] = {
            t: tuple(dict.fromkeys((where[t], *(where[d.id] for d in deps.get(t, ())))))
            for t in tables.tasks
        }

    def of_broadcast(self, task_id: str, completion: bool) -> tuple[Cell, ...]:
        """The regions a broadcast about `task_id` (a completion if `completion`)
        concerns; none for a task not in the mission."""
        if completion:
            return self.completion_cells.get(task_id, ())
        own = self.task_cell.get(task_id)
        return () if own is None else (own,)

    def of_disc(self, x: float, y: float, r: float) -> Iterator[Cell]:
        """The regions the bounding box of the disc of radius `r` around (x, y)
        overlaps (finite `r`)."""
        g = self.grid
        i0, j0 = g.cell_of(x - r, y - r)
        i1, j1 = g.cell_of(x + r, y + r)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                yield i, j

    def heard_by(self, core: RobotCore, pad: float = 0.0) -> set[Cell] | None:
        """The regions `core` hears now, its disc widened by `pad`; None for all of them
        (an unbounded disc)."""
        r = core.near_radius + pad
        if math.isinf(r):
            return None
        x, y = core.position
        out = set(self.of_disc(x, y, r))
        for t in core.involved():
            c = self.task_cell.get(t)
            if c is not None:
                out.add(c)
        return out
