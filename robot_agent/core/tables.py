"""The read-only tables a mission gives every robot core, built once and shared.

A simulator runs every robot's core in one process: if each core copied the mission's
tables (tasks by id, the tasks it can do, what depends on what) a large team's working
set would grow as robots x tasks, and the step would slow down from cache misses alone
(`docs/core-notes.md`). So the simulator builds one `MissionTables` and hands it to every
core; the per-capability views (and their grid layouts) are shared among robots with the
same capabilities. A deployment's agent holds its own. Nothing here is mutated after
construction.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.spatial import Cell, GridLayout


@dataclass(frozen=True, slots=True)
class CapableTasks:
    """What a robot with given capabilities can do, in mission order."""

    tasks: tuple[Task, ...]
    ids: frozenset[str]
    # task id -> the capable tasks that depend on it (hard or soft)
    dependents: dict[str, tuple[Task, ...]]


class MissionTables:
    def __init__(self, tasks: Iterable[Task]) -> None:
        self.tasks: dict[str, Task] = {t.id: t for t in tasks}
        # whether anything waits for a task to have *started* (a soft dependency)
        self.has_soft_deps = any(t.soft_deps for t in self.tasks.values())
        # whether a deadline may make a task cheaper than its travel (`cost.urgent`)
        self.has_deadlines = any(t.deadline is not None for t in self.tasks.values())
        # task id -> the tasks that depend on it (hard or soft), in mission order
        deps: dict[str, list[Task]] = {}
        for task in self.tasks.values():
            for d in {*task.hard_deps, *task.soft_deps}:
                deps.setdefault(d, []).append(task)
        self.dependents: dict[str, tuple[Task, ...]] = {d: tuple(ts) for d, ts in deps.items()}
        self._capable: dict[frozenset[str], CapableTasks] = {}
        self._layouts: dict[frozenset[str], GridLayout] = {}
        self._footprints: dict[frozenset[str], dict[str, tuple[Cell, ...]]] = {}

    def capable(self, spec: RobotSpec) -> CapableTasks:
        """The shared view for `spec`'s capabilities (can_do depends on nothing else)."""
        view = self._capable.get(spec.capabilities)
        if view is None:
            tasks = tuple(t for t in self.tasks.values() if spec.can_do(t))
            ids = frozenset(t.id for t in tasks)
            mine = {d: tuple(t for t in ts if t.id in ids) for d, ts in self.dependents.items()}
            view = CapableTasks(
                tasks,
                ids,
                {d: ts for d, ts in mine.items() if ts},
            )
            self._capable[spec.capabilities] = view
        return view

    def layout(self, spec: RobotSpec) -> GridLayout:
        """The spatial grid's cells over `spec`'s capable tasks (some must exist)."""
        layout = self._layouts.get(spec.capabilities)
        if layout is None:
            layout = self._layouts[spec.capabilities] = GridLayout(self.capable(spec).tasks)
        return layout

    def footprints(self, spec: RobotSpec) -> dict[str, tuple[Cell, ...]]:
        """Task id -> the grid cells (of `layout(spec)`) where learning of its completion
        or start changes something: its own cell if capable, its capable dependents'.
        A task with none is not a key."""
        out = self._footprints.get(spec.capabilities)
        if out is None:
            layout, view = self.layout(spec), self.capable(spec)
            out = {}
            for t in self.tasks:
                ids = [t] if t in view.ids else []
                ids += [d.id for d in view.dependents.get(t, ())]
                cells = tuple(dict.fromkeys(layout.where[i] for i in ids))
                if cells:
                    out[t] = cells
            self._footprints[spec.capabilities] = out
        return out
