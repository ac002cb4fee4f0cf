"""A uniform grid over task sites: ranks tasks by distance without scanning them all.

Rules:
- The grid's box and cells are laid out once over a set of tasks (`GridLayout`, read-only,
  shared by every robot with the same capable tasks). A `TaskGrid` holds a subset of them
  (a robot's: those ready to be taken up), added and removed as the robot learns of
  starts and completions.
- A cell's content is made from the holding rule (`holds`) the first time the cell is
  visited; until then adds and removes in it are no-ops. A robot so keeps only the cells
  it has been near, and its grid's memory does not grow with the mission (in a
  simulator holding every robot, robots x tasks of it would slow every step down).
- `add` and `remove` say whether a visited cell's content changed: what a visit saw
  stays true until one of them says so.
- `nearby(x, y)` yields groups of tasks, each with a lower bound on the Euclidean
  distance from (x, y) to any of them, bounds never decreasing; it ends when every cell
  is seen. Near (x, y), a group is the cells at the same offset bound from the cell
  holding (x, y): a cell `a` columns and `b` rows away is at least
  cell * hypot(max(a - 1, 0), max(b - 1, 0)) away, so cells are seen about in order of
  distance (a disc, not a square: half the cells of Chebyshev rings for the same
  radius). Beyond SHELL_CELLS cells, whole Chebyshev rings follow, bound (k - 1) * cell.
- A search remembers which of its groups held nothing (`_void`, from the cell it started
  in): the next search from that cell skips them, until an `add` into one of them (an
  idle robot that stays put searches the same empty cells every step; see
  `docs/core-notes.md`). The cells are visited already and only an `add` can fill one,
  so skipping them yields the same tasks (a caller can see no difference: an empty
  group adds nothing, and any stop it would have caused the next group, with a bound as
  large or larger, causes too).
- Once every cell has been visited and few hold a task (fewer than one in SPARSE), the
  groups are those cells alone, one per group, by the same bound (`docs/core-notes.md`).
  The bounds hold either way, so a caller's search finds the same.
- Group order, cell order within a group and task order within a cell are fixed, so
  iteration is deterministic. The caller keeps the search exact by stopping only when a
  group's bound exceeds its best cost (any cost >= travel distance).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping

from robot_agent.core.model import Task

Cell = tuple[int, int]
# Offsets up to this many cells away are visited by offset bound, further ones by rings.
SHELL_CELLS = 12
# A visited grid with fewer than one cell in this many holding a task is searched by its
# non-empty cells alone.
SPARSE = 4


def _shells(reach: int, cell: float) -> list[tuple[float, tuple[Cell, ...]]]:
    """The offsets within Chebyshev distance `reach`, grouped by bound, nearest first.

    Bounds are capped at `reach * cell`, the bound of the ring that follows: cells of the
    square's corners are further away than that, but must not be yielded after it."""
    groups: dict[int, list[Cell]] = {}
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            a, b = max(abs(di) - 1, 0), max(abs(dj) - 1, 0)
            groups.setdefault(a * a + b * b, []).append((di, dj))
    return [(min(math.sqrt(d2), reach) * cell, tuple(groups[d2])) for d2 in sorted(groups)]


class GridLayout:
    """Cells over a set of tasks' sites, about `per_cell` tasks each (read-only)."""

    def __init__(self, tasks: Iterable[Task], per_cell: float = 2.0) -> None:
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
        cells: dict[Cell, list[Task]] = {}
        self.where: dict[str, Cell] = {}
        for t in items:
            c = self.cell_of(t.location[0], t.location[1])
            cells.setdefault(c, []).append(t)
            self.where[t.id] = c
        self.cells: dict[Cell, tuple[Task, ...]] = {c: tuple(ts) for c, ts in cells.items()}
        self.reach = min(max(self.nx, self.ny) - 1, SHELL_CELLS)  # of the shells
        self.shells = _shells(self.reach, self.cell)
        # offset bound (a * a + b * b of `_shells`) -> the index of its group
        self._shell_of: dict[int, int] = {}
        for n, (_, offsets) in enumerate(self.shells):
            di, dj = offsets[0]
            a, b = max(abs(di) - 1, 0), max(abs(dj) - 1, 0)
            self._shell_of[a * a + b * b] = n

    def group_of(self, c: Cell, origin: Cell) -> int:
        """The index of the group holding cell `c` in `TaskGrid.nearby` from `origin`:
        the shells first, then one Chebyshev ring each."""
        di, dj = abs(c[0] - origin[0]), abs(c[1] - origin[1])
        k = max(di, dj)
        if k > self.reach:
            return len(self.shells) + k - self.reach - 1
        a, b = max(di - 1, 0), max(dj - 1, 0)
        return self._shell_of[a * a + b * b]

    def cell_of(self, x: float, y: float) -> Cell:
        i = min(max(int((x - self.x0) / self.cell), 0), self.nx - 1)
        j = min(max(int((y - self.y0) / self.cell), 0), self.ny - 1)
        return i, j


class TaskGrid:
    def __init__(self, layout: GridLayout, holds: Callable[[Task], bool]) -> None:
        """Hold the layout's tasks for which `holds` is true when their cell is first
        visited, then as `add` and `remove` say (the caller keeps the two consistent)."""
        self.layout = layout
        self.cell = layout.cell
        self.nx, self.ny = layout.nx, layout.ny
        self._holds = holds
        self._cells: dict[Cell, list[Task]] = {}  # the visited cells
        self._unvisited = len(layout.cells)  # cells of the layout not visited yet
        self._nonempty: set[Cell] = set()  # visited cells holding a task
        # The groups of `nearby` from `_void_at` known to hold nothing: _void[n] is 1 for
        # group n (`GridLayout.group_of`).
        self._void_at: Cell | None = None
        self._void = bytearray(len(layout.shells) + max(self.nx, self.ny) + 1)

    def cell_of(self, x: float, y: float) -> Cell:
        return self.layout.cell_of(x, y)

    def _visit(self, c: Cell) -> list[Task]:
        bucket = self._cells.get(c)
        if bucket is None:
            holds = self._holds
            bucket = self._cells[c] = [t for t in self.layout.cells.get(c, ()) if holds(t)]
            if c in self.layout.cells:
                self._unvisited -= 1
            if bucket:
                self._nonempty.add(c)
        return bucket

    def add(self, task: Task) -> bool:
        """Hold `task`; whether a visited cell changed."""
        c = self.layout.where[task.id]
        bucket = self._cells.get(c)
        if bucket is None or task in bucket:
            return False
        bucket.append(task)
        self._nonempty.add(c)
        if self._void_at is not None:
            self._void[self.layout.group_of(c, self._void_at)] = 0
        return True

    @property
    def visited_cells(self) -> Mapping[Cell, list[Task]]:
        """The cells visited so far (a live view: the same mapping for the grid's life)."""
        return self._cells

    def visited(self, task: Task) -> bool:
        """Whether `task`'s cell has been visited (`add` and `remove` act there only)."""
        return self.layout.where[task.id] in self._cells

    def remove(self, task_id: str) -> bool:
        """Stop holding `task_id`; whether a visited cell changed."""
        c = self.layout.where.get(task_id)
        if c is None:
            return False
        bucket = self._cells.get(c)
        if not bucket:
            return False
        kept = [t for t in bucket if t.id != task_id]
        if len(kept) == len(bucket):
            return False
        bucket[:] = kept
        if not kept:
            self._nonempty.discard(c)
        return True

    def held(self) -> list[Task]:
        """Every task held (visits every cell)."""
        return [t for c in self.layout.cells for t in self._visit(c)]

    @property
    def sparse(self) -> bool:
        """Every cell visited and fewer than one in SPARSE holding a task: `nearby` then
        goes by the non-empty cells alone."""
        return not self._unvisited and len(self._nonempty) * SPARSE < len(self.layout.cells)

    def nearby(self, x: float, y: float) -> Iterator[tuple[float, list[Task]]]:
        ci, cj = self.cell_of(x, y)
        if self.sparse:
            yield from self._sparse(ci, cj)
            return
        # A point outside the grid's box is clamped to its nearest cell: that only makes
        # the true distances larger, so the bounds stay valid.
        void = self._void
        if (ci, cj) != self._void_at:
            self._void_at = (ci, cj)
            void[:] = bytes(len(void))
        nx, ny = self.nx, self.ny
        cells, static, visit = self._cells, self.layout.cells, self._visit
        shells = self.layout.shells
        for n in range(len(shells)):
            if void[n]:
                continue
            bound, offsets = shells[n]
            found: list[Task] = []
            for di, dj in offsets:
                i, j = ci + di, cj + dj
                if 0 <= i < nx and 0 <= j < ny:
                    c = (i, j)
                    bucket = cells.get(c)
                    if bucket is None:
                        if c not in static:
                            continue
                        bucket = visit(c)
                    if bucket:
                        found.extend(bucket)
            if not found:
                void[n] = 1
            yield bound, found
        reach, first_ring = self.layout.reach, len(shells)
        for k in range(reach + 1, max(ci, nx - 1 - ci, cj, ny - 1 - cj) + 1):
            n = first_ring + k - reach - 1
            if void[n]:
                continue
            found = []
            for i in range(max(ci - k, 0), min(ci + k, nx - 1) + 1):
                if i in (ci - k, ci + k):
                    js: Iterable[int] = range(max(cj - k, 0), min(cj + k, ny - 1) + 1)
                else:
                    js = [j for j in (cj - k, cj + k) if 0 <= j < ny]
                for j in js:
                    c = (i, j)
                    bucket = cells.get(c)
                    if bucket is None:
                        if c not in static:
                            continue
                        bucket = visit(c)
                    if bucket:
                        found.extend(bucket)
            if not found:
                void[n] = 1
            yield (k - 1) * self.cell, found

    def _sparse(self, ci: int, cj: int) -> Iterator[tuple[float, list[Task]]]:
        """`nearby` for a visited grid with few cells holding a task: those cells, nearest
        first, each with the offset bound of the shells (valid at any offset)."""
        order: list[tuple[int, Cell]] = []
        for c in self._nonempty:
            a, b = max(abs(c[0] - ci) - 1, 0), max(abs(c[1] - cj) - 1, 0)
            order.append((a * a + b * b, c))
        order.sort()
        cell, cells = self.cell, self._cells
        for d2, c in order:
            yield cell * math.sqrt(d2), list(cells[c])
