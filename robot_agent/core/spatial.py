"""A uniform grid over task sites: ranks tasks by distance without scanning them all.

Rules:
- The grid's box and cells are laid out once over a set of tasks (a robot's capable
  tasks); it holds a subset of them (those ready to be taken up), added and removed as
  the robot learns of starts and completions.
- `rings(x, y)` yields, for k = 0, 1, 2, ..., the tasks of the cells at Chebyshev distance
  k from the cell holding (x, y), with a lower bound on the Euclidean distance from (x, y)
  to any of them: (k - 1) * cell for k >= 1, 0 for k = 0. It ends when every cell is seen.
- Cell order within a ring and task order within a cell are fixed (row-major, then the
  build order), so iteration is deterministic. The caller keeps the search exact by
  stopping only when a ring's bound exceeds its best cost (any cost >= travel distance).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator

from robot_agent.core.model import Task


class TaskGrid:
    def __init__(
        self, tasks: Iterable[Task], ready: Iterable[Task] | None = None, per_cell: float = 2.0
    ) -> None:
        """Lay the grid out over `tasks` and hold `ready` (default: all of them)."""
        items = list(tasks)
        if not items:
            raise ValueError("a task grid needs at least one task")
        xs = [t.location[0] for t in items]
        ys = [t.location[1] for t in items]
        self.x0, self.y0 = min(xs), min(ys)
        w, h = max(xs) - self.x0, max(ys) - self.y0
        side = math.sqrt(max(w * h, 1e-9) * per_cell / len(items))
        self.cell = max(side, w / 512, h / 512, 1e-6)
        self.nx = int(w / self.cell) + 1
        self.ny = int(h / self.cell) + 1
        self.cells: dict[tuple[int, int], list[Task]] = {}
        self.where: dict[str, tuple[int, int]] = {}
        self.version = 0  # bumped by every add and remove
        for t in items if ready is None else ready:
            self.add(t)

    def add(self, task: Task) -> None:
        if task.id in self.where:
            return
        c = self.cell_of(task.location[0], task.location[1])
        self.cells.setdefault(c, []).append(task)
        self.where[task.id] = c
        self.version += 1

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        i = min(max(int((x - self.x0) / self.cell), 0), self.nx - 1)
        j = min(max(int((y - self.y0) / self.cell), 0), self.ny - 1)
        return i, j

    def remove(self, task_id: str) -> None:
        c = self.where.pop(task_id, None)
        if c is None:
            return
        bucket = self.cells[c]
        bucket[:] = [t for t in bucket if t.id != task_id]
        if not bucket:
            del self.cells[c]
        self.version += 1

    def __len__(self) -> int:
        return len(self.where)

    def rings(self, x: float, y: float) -> Iterator[tuple[float, list[Task]]]:
        ci, cj = self.cell_of(x, y)
        # A point outside the grid's box is clamped to its nearest cell: that only makes
        # the true distances larger, so the bounds stay valid.
        reach = max(ci, self.nx - 1 - ci, cj, self.ny - 1 - cj)
        cells = self.cells
        for k in range(reach + 1):
            found: list[Task] = []
            if k == 0:
                found.extend(cells.get((ci, cj), ()))
            else:
                for i in range(ci - k, ci + k + 1):
                    if i < 0 or i >= self.nx:
                        continue
                    if i in (ci - k, ci + k):
                        js: Iterable[int] = range(cj - k, cj + k + 1)
                    else:
                        js = (cj - k, cj + k)
                    for j in js:
                        bucket = cells.get((i, j))
                        if bucket:
                            found.extend(bucket)
            bound = (k - 1) * self.cell if k else 0.0
            yield bound, found
