"""Tasks that arrive: what a team knows of its mission at a step.

Rules:
- A task is known from its `release` step on (default 0: from the start). Before it, no
  robot plans, auctions, bids for or works on it: it is not in the core's tables.
- `Arrivals.known_at(step)` is the mission's tasks released by `step`, in mission order;
  `tables_at(step)` the read-only tables over them, built once per release step and
  shared (the simulator hands one to every core).
- The mission validator (`services.protocol.mission`) refuses a task that depends on one
  released later than itself, so the known tasks' dependencies are always known too.
- A driver feeds a core a `messages.Revision` whenever what it knows changes (a release
  step passed, or the mission was revised by its commander); the core takes a revision
  only when its version is newer than the one it holds.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable

from robot_agent.core.model import Task
from robot_agent.core.tables import MissionTables


class Arrivals:
    def __init__(self, tasks: Iterable[Task]) -> None:
        self.tasks = tuple(tasks)
        # the steps at which something arrives after the start, sorted
        self.steps = sorted({t.release for t in self.tasks if t.release > 0})
        self._tables: dict[int, MissionTables] = {}

    @property
    def dynamic(self) -> bool:
        """Whether any task arrives after the start."""
        return bool(self.steps)

    def epoch(self, step: int) -> int:
        """How many release steps (after the start) have passed by `step`: what the team
        knows changes exactly when this does."""
        return bisect.bisect_right(self.steps, step)

    def known_at(self, step: int) -> tuple[Task, ...]:
        return tuple(t for t in self.tasks if t.release <= step)

    def arriving_at(self, step: int) -> tuple[Task, ...]:
        """The tasks released exactly at `step` (after the start)."""
        return tuple(t for t in self.tasks if t.release == step and step > 0)

    def tables_at(self, step: int) -> MissionTables:
        epoch = self.epoch(step)
        tables = self._tables.get(epoch)
        if tables is None:
            tables = self._tables[epoch] = MissionTables(self.known_at(step))
        return tables
