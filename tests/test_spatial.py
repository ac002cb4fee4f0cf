"""The spatial grid of action selection: complete, valid bounds, and the same choice."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.core.model import Task
from robot_agent.core.robot import GRID_MIN_TASKS
from robot_agent.core.selection import select
from robot_agent.core.spatial import TaskGrid
from robot_agent.sim.runner import SimConfig, Simulation
from services.bench_deploy import generated_mission
from services.mission import parse_mission

coord = st.floats(min_value=-50, max_value=150, allow_nan=False)


def _task(i: int, x: float, y: float) -> Task:
    return Task(f"t{i}", "push", frozenset({"push"}), 1, (x, y), 5)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=1, max_size=80), coord, coord)
def test_rings_yield_every_task_once_with_a_valid_distance_bound(
    points: list[tuple[float, float]], x: float, y: float
) -> None:
    tasks = [_task(i, px, py) for i, (px, py) in enumerate(points)]
    grid = TaskGrid(tasks)
    seen: list[str] = []
    last = -1.0
    for bound, ring in grid.rings(x, y):
        assert bound >= last  # bounds never decrease outwards
        last = bound
        for t in ring:
            assert math.hypot(t.location[0] - x, t.location[1] - y) >= bound - 1e-9
            seen.append(t.id)
    assert sorted(seen) == sorted(t.id for t in tasks)


def test_removed_tasks_are_not_yielded() -> None:
    tasks = [_task(i, float(i), float(i % 7)) for i in range(30)]
    grid = TaskGrid(tasks)
    grid.remove("t3")
    grid.remove("t3")  # twice is harmless
    got = {t.id for _, ring in grid.rings(0.0, 0.0) for t in ring}
    assert got == {t.id for t in tasks} - {"t3"}
    assert len(grid) == 29


def test_grid_choice_equals_the_full_ranking_along_a_run() -> None:
    """At every step of a 30-robot, 300-task run, each idle robot's pruned choice is the
    full Figure 2 ranking's."""
    spec = parse_mission(generated_mission(30, 300, seed=3)).to_spec()
    sim = Simulation(spec, SimConfig(seed=3, loss=0.2, record_trace=False))
    compared = 0
    assert all(c._grid is not None for c in sim.cores.values())
    assert all(len(c.capable) > GRID_MIN_TASKS for c in sim.cores.values())
    while sim.now < 120 and not sim.done:
        sim.step()
        for core in sim.cores.values():
            if core.role is None:
                assert core.best_candidate() == select(core.candidates())
                compared += 1
    assert compared > 100
