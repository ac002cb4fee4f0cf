"""A large team's neighbourhood: which task broadcasts and facts a robot takes in.

Rules (the large-team protocol, `docs/design.md` "Core"; see `robot.py`):
- The neighbourhood is the disc around the robot holding its NEAR_TASKS nearest ready
  capable tasks (`radius`), capped where the mission's task density would put twice as
  many (IDLE_REACH times further for an idle robot, which bids). An idle robot still
  chooses its next task from all it knows ready; it only no longer hears of auctions far
  away, which nearer robots win.
- One word for one idea:
  - a task is *near* when the robot is involved in it (its own, bid for, awarded) or it
    is a capable task within `radius`;
  - a fact about a task (done, started) is *relevant* when the task is near or it
    unblocks a capable task within `radius`. A large team knows only relevant starts.
- `wants`: a scoped task broadcast (`SCOPED_BROADCASTS`) is taken in for a near task,
  a completion for a relevant one; directed messages and statuses always are.
- The radius is drawn afresh only when the robot changes cells or becomes idle or busy,
  or a ready task came or went within it (then at most every NEAR_REDRAW steps).
- Gossip of starts is sorted through `maybe_relevant`, a superset of the relevant tasks
  drawn for the disc grown by MAYBE_RELEVANT_GROWTH plus a cell's width; facts judged
  irrelevant are remembered until it is drawn afresh (a fact that came within reach
  meanwhile is missed, as if its gossip had been lost).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from robot_agent.core.messages import Achieved, Award, Cancel, Offer, Terminate
from robot_agent.core.model import Task
from robot_agent.core.spatial import TaskGrid

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore

INF = float("inf")
NEVER = -(10**9)

# The broadcasts a large team scopes to each robot's neighbourhood (`wants`).
SCOPED_BROADCASTS = (Offer, Award, Cancel, Achieved, Terminate)
# A large team's neighbourhood: the disc around a robot holding this many ready tasks.
NEAR_TASKS = 24
# `maybe_relevant` is drawn for the neighbourhood grown by this factor plus a grid cell's
# width, and drawn afresh when the neighbourhood has grown more or the robot moved further.
MAYBE_RELEVANT_GROWTH = 1.25
# A neighbourhood a ready task's coming or going made stale is drawn afresh at most once
# per this many steps (unless the robot changed cells or roles); see docs/core-notes.md.
NEAR_REDRAW = 8
# An idle robot's neighbourhood is capped this many times further out than a busy one's
# (it bids for tasks); see docs/core-notes.md.
IDLE_REACH = 1.5


class Neighbourhood:
    def __init__(self, grid: TaskGrid, capable: int) -> None:
        self.grid = grid
        area = grid.nx * grid.ny * grid.cell * grid.cell
        # Where the mission's task density would put twice NEAR_TASKS tasks.
        self.radius_cap = math.sqrt(2 * NEAR_TASKS * area / (math.pi * capable))
        self.radius = INF
        self._key: tuple[tuple[int, int], bool] | None = None  # cell, idle
        self._at: tuple[float, float, float] = (0.0, 0.0, INF)  # x, y, radius
        self._dirty = True  # a ready task came or went within it since
        self._drawn = NEVER  # the step it was drawn at
        # The tasks a fact about which may be relevant (None for all); drawn for
        # `_maybe_key`: radius, x, y (only when a task has soft dependencies).
        self.maybe_relevant: frozenset[str] | None = None
        self._maybe_key: tuple[float, float, float] | None = None
        # Facts judged irrelevant since `maybe_relevant` was drawn.
        self._irrelevant: set[str] = set()

    def redraw(self) -> None:
        """Draw the radius afresh at the next `update`, whatever changed."""
        self._key = None

    def near(self, core: RobotCore, t: str) -> bool:
        """A task I am involved in, or a capable one in my neighbourhood."""
        if t == core.task or t in core.pending_bids or t in core.awards:
            return True
        if t not in core.capable_ids:
            return False
        loc = core.tasks[t].location
        x, y = core.position
        return math.hypot(loc[0] - x, loc[1] - y) <= self.radius

    def relevant(self, core: RobotCore, t: str) -> bool:
        """A fact about `t` is worth knowing: `t` is near, or it unblocks a capable task
        in my neighbourhood."""
        if self.near(core, t):
            return True
        x, y = core.position
        near = self.radius
        for d in core.dependents.get(t, ()):
            if math.hypot(d.location[0] - x, d.location[1] - y) <= near:
                return True
        return False

    def relevant_facts(self, core: RobotCore, facts: frozenset[str]) -> frozenset[str]:
        """The relevant facts of a gossip, at the cost of set operations for most."""
        maybe = self.maybe_relevant
        if maybe is not None:
            found = facts & maybe
            if core.task in facts:
                found |= {core.task}
            if core.pending_bids:
                found |= facts.intersection(core.pending_bids)
            if core.awards:
                found |= facts.intersection(core.awards)
            facts = found
        facts = facts - self._irrelevant
        if not facts:
            return facts
        keep = frozenset(t for t in facts if self.relevant(core, t))
        self._irrelevant |= facts - keep
        return keep

    def wants(self, core: RobotCore, msg: object) -> bool:
        """Whether a scoped robot takes in `msg` (see the module's rules)."""
        if type(msg) not in SCOPED_BROADCASTS:
            return True
        if getattr(msg, "dst", None) is not None:
            return True
        t: str = getattr(msg, "task")  # noqa: B009 - every scoped type has one
        if t not in core.tasks:
            return True  # unknown: the handler counts it as dropped
        if type(msg) is Achieved:
            return self.relevant(core, t)
        return self.near(core, t)

    def update(self, core: RobotCore) -> None:
        """`radius`: the distance from here to the NEAR_TASKS-th nearest ready task, at
        most `radius_cap`, or IDLE_REACH times that while idle."""
        grid = self.grid
        x, y = core.position
        # While in one cell, it is the radius where I entered.
        key = (grid.cell_of(x, y), core.duty is None)
        if key == self._key and (not self._dirty or core.now < self._drawn + NEAR_REDRAW):
            return
        self._key, self._dirty, self._drawn = key, False, core.now
        dists: list[float] = []
        cap = radius = self.radius_cap * (IDLE_REACH if core.duty is None else 1.0)
        for bound, group in grid.nearby(x, y):
            if bound > cap:
                break  # the cap is the radius unless NEAR_TASKS tasks lie within it
            if len(dists) >= NEAR_TASKS:
                dists.sort()
                del dists[NEAR_TASKS:]
                if bound > dists[-1]:
                    break  # no task further out can be among the nearest
            dists.extend(math.hypot(t.location[0] - x, t.location[1] - y) for t in group)
        if len(dists) >= NEAR_TASKS:
            dists.sort()
            radius = min(dists[NEAR_TASKS - 1], cap)
        self._at = (x, y, radius)
        self.radius = radius

    def grid_changed(self, task: Task) -> None:
        """A ready task came or went: the neighbourhood is stale if it lay within it."""
        if not self._dirty:
            x, y, radius = self._at
            if math.hypot(task.location[0] - x, task.location[1] - y) <= radius:
                self._dirty = True

    def refresh_maybe_relevant(self, core: RobotCore) -> None:
        """Keep `maybe_relevant` a superset of the relevant tasks (run every step).

        Drawn at (x0, y0) for radius r0 it holds the capable tasks, and their
        prerequisites, within r0 * MAYBE_RELEVANT_GROWTH + cell of (x0, y0). While I am
        within a cell's width of (x0, y0) and my radius below r0 * MAYBE_RELEVANT_GROWTH,
        every task site within my radius lies in that disc, so it stays a superset."""
        grid = self.grid
        x, y = core.position
        radius = self.radius
        ref = self._maybe_key
        if (
            ref is not None
            and radius <= ref[0] * MAYBE_RELEVANT_GROWTH
            and math.hypot(x - ref[1], y - ref[2]) <= grid.cell
        ):
            return
        self._maybe_key = (radius, x, y)
        self._irrelevant.clear()
        if math.isinf(radius):
            self.maybe_relevant = None
            return
        reach = radius * MAYBE_RELEVANT_GROWTH + grid.cell
        layout = grid.layout
        i0, j0 = layout.cell_of(x - reach, y - reach)
        i1, j1 = layout.cell_of(x + reach, y + reach)
        cells = layout.cells
        out: set[str] = set()
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for t in cells.get((i, j), ()):
                    out.add(t.id)
                    out.update(t.hard_deps)
                    out.update(t.soft_deps)
        self.maybe_relevant = frozenset(out)
