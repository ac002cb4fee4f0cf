"""The spatial grid of action selection: complete, valid bounds, and the same choice."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.core.action import GRID_MIN_TASKS
from robot_agent.core.model import Task
from robot_agent.core.selection import select
from robot_agent.core.spatial import GridLayout, TaskGrid
from robot_agent.sim.runner import SimConfig, Simulation
from services.lab.bench_deploy import generated_mission
from services.protocol.mission import parse_mission

coord = st.floats(min_value=-50, max_value=150, allow_nan=False)
OPS = ["add", "remove", "search"]


def _task(i: int, x: float, y: float) -> Task:
    return Task(f"t{i}", "push", frozenset({"push"}), 1, (x, y), 5)


def _searched(grid: TaskGrid, x: float, y: float) -> list[str]:
    """The ids a whole search from (x, y) yields, checking its bounds on the way: they
    never decrease outwards and never exceed a yielded task's distance."""
    seen: list[str] = []
    last = -1.0
    for bound, group in grid.nearby(x, y):
        assert bound >= last
        last = bound
        for t in group:
            assert math.hypot(t.location[0] - x, t.location[1] - y) >= bound - 1e-9
            seen.append(t.id)
    return seen


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=1, max_size=80), coord, coord)
def test_nearby_yields_every_task_once_with_a_valid_distance_bound(
    points: list[tuple[float, float]], x: float, y: float
) -> None:
    tasks = [_task(i, px, py) for i, (px, py) in enumerate(points)]
    grid = TaskGrid(GridLayout(tasks), holds=lambda t: True)
    assert sorted(_searched(grid, x, y)) == sorted(t.id for t in tasks)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(coord, coord), min_size=40, max_size=120),
    st.sets(st.integers(0, 119), max_size=6),
    coord,
    coord,
)
def test_a_sparse_grid_yields_its_few_tasks_nearest_first_with_valid_bounds(
    points: list[tuple[float, float]], keep: set[int], x: float, y: float
) -> None:
    """Late in a mission: every cell seen, few holding a task. The search goes by those
    cells alone, and yields what the full search would, with bounds as valid."""
    tasks = [_task(i, px, py) for i, (px, py) in enumerate(points)]
    kept = {f"t{i}" for i in keep if i < len(tasks)}
    grid = TaskGrid(GridLayout(tasks), holds=lambda t: True)
    grid.held()  # visits every cell
    for t in tasks:
        if t.id not in kept:
            grid.remove(t.id)
    assert grid.sparse == (len({grid.layout.where[t] for t in kept}) * 4 < len(grid.layout.cells))
    assert sorted(_searched(grid, x, y)) == sorted(kept)
    grid.add(tasks[0])  # a task back: its cell is searched again
    assert tasks[0].id in {t.id for _, group in grid.nearby(x, y) for t in group}


def test_a_grid_is_searched_by_its_non_empty_cells_once_all_are_seen_and_few_hold_one() -> None:
    tasks = [_task(i, float(i % 10) * 10, float(i // 10) * 10) for i in range(100)]
    grid = TaskGrid(GridLayout(tasks), holds=lambda t: t.id in {"t5", "t77"})
    next(grid.nearby(0.0, 0.0))
    assert not grid.sparse  # cells not seen yet may hold tasks
    grid.held()
    assert grid.sparse
    groups = list(grid.nearby(0.0, 0.0))
    assert [[t.id for t in g] for _, g in groups] == [["t5"], ["t77"]]
    grid.add(tasks[0])
    assert grid.sparse
    assert [t.id for _, g in grid.nearby(0.0, 0.0) for t in g] == ["t0", "t5", "t77"]


def test_removed_tasks_are_not_yielded() -> None:
    tasks = [_task(i, float(i), float(i % 7)) for i in range(30)]
    grid = TaskGrid(GridLayout(tasks), holds=lambda t: True)
    assert len(grid.held()) == 30
    grid.remove("t3")
    grid.remove("t3")  # twice is harmless
    got = {t.id for _, group in grid.nearby(0.0, 0.0) for t in group}
    assert got == {t.id for t in tasks} - {"t3"}
    assert len(grid.held()) == 29


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(coord, coord), min_size=1, max_size=60),
    st.lists(st.tuples(st.booleans(), st.integers(0, 59), coord, coord), max_size=40),
)
def test_a_lazily_filled_grid_holds_what_its_rule_says_whenever_a_cell_is_seen(
    points: list[tuple[float, float]], ops: list[tuple[bool, int, float, float]]
) -> None:
    """Adds, removes and visits in any order: a cell first seen late is filled from the
    holding rule, and agrees with the cells kept up to date all along."""
    tasks = [_task(i, px, py) for i, (px, py) in enumerate(points)]
    held = {t.id for t in tasks if int(t.id[1:]) % 2 == 0}
    layout = GridLayout(tasks)
    lazy = TaskGrid(layout, holds=lambda t: t.id in held)
    for add, i, x, y in ops:
        task = tasks[i % len(tasks)]
        if add:
            held.add(task.id)
            lazy.add(task)
        else:
            held.discard(task.id)
            lazy.remove(task.id)
        next(lazy.nearby(x, y), None)  # visits the cells around (x, y) only
    assert sorted(t.id for t in lazy.held()) == sorted(held)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(coord, coord), min_size=1, max_size=80),
    st.lists(st.tuples(st.sampled_from(OPS), st.integers(0, 79), st.integers(0, 3)), max_size=40),
    st.lists(st.tuples(coord, coord), min_size=1, max_size=3),
)
def test_searches_that_skip_groups_known_empty_find_what_a_fresh_grid_finds(
    points: list[tuple[float, float]],
    ops: list[tuple[str, int, int]],
    origins: list[tuple[float, float]],
) -> None:
    """Searches from a few points, some stopped early, between adds and removes: each one
    run to its end yields the held tasks, with valid bounds, as a grid never searched
    before does (the groups a search skips as known empty hold nothing)."""
    tasks = [_task(i, px, py) for i, (px, py) in enumerate(points)]
    held = {t.id for t in tasks}
    layout = GridLayout(tasks)
    grid = TaskGrid(layout, holds=lambda t: t.id in held)
    for op, i, k in ops:
        task = tasks[i % len(tasks)]
        x, y = origins[k % len(origins)]
        if op == "add":
            held.add(task.id)
            grid.add(task)
        elif op == "remove":
            held.discard(task.id)
            grid.remove(task.id)
        else:
            for n, _ in enumerate(grid.nearby(x, y)):
                if n == i % 5:
                    break  # a caller that found what it sought
        seen = _searched(grid, x, y)
        fresh = TaskGrid(layout, holds=lambda t: t.id in held)
        assert sorted(seen) == sorted(t.id for _, g in fresh.nearby(x, y) for t in g)
        assert sorted(seen) == sorted(held)


def test_a_search_from_the_same_cell_skips_the_groups_found_empty_until_one_is_filled() -> None:
    tasks = [_task(i, float(i % 10) * 10, float(i // 10) * 10) for i in range(100)]
    far = {t.id for t in tasks if t.location[0] >= 60}  # the half away from (0, 0)
    grid = TaskGrid(GridLayout(tasks), holds=lambda t: t.id in far)
    first = [(b, [t.id for t in g]) for b, g in grid.nearby(0.0, 0.0)]
    assert not grid.sparse  # searched group by group, not by its non-empty cells
    again = [(b, [t.id for t in g]) for b, g in grid.nearby(0.0, 0.0)]
    assert again == [(b, g) for b, g in first if g]  # the empty groups are skipped
    grid.add(tasks[11])  # into a group skipped since
    got = [t.id for _, g in grid.nearby(0.0, 0.0) for t in g]
    assert got[0] == "t11" and sorted(got) == sorted(far | {"t11"})
    # from another cell, every group is searched afresh
    assert sorted(t.id for _, g in grid.nearby(50.0, 50.0) for t in g) == sorted(got)


def test_a_robot_of_a_large_team_fills_only_the_cells_near_its_path() -> None:
    spec = parse_mission(generated_mission(100, 500, seed=2, side=300.0)).to_spec()
    sim = Simulation(spec, SimConfig(seed=2, loss=0.0, record_trace=False))
    for _ in range(60):
        sim.step()
    grids = [c.grid for c in sim.cores.values() if c.grid is not None]
    assert len(grids) == 100
    filled = sorted(len(g.visited_cells) for g in grids)
    cells = max(len(g.layout.cells) for g in grids)
    # what a run gave is in docs/core-notes.md (spatial.py)
    assert filled[len(filled) // 2] < cells / 3, (filled, cells)
    assert filled[-1] < cells / 2, (filled, cells)


def test_grid_choice_equals_the_full_ranking_along_a_run() -> None:
    """At every step of a 30-robot, 300-task run, each idle robot's pruned choice is the
    full Figure 2 ranking's."""
    spec = parse_mission(generated_mission(30, 300, seed=3)).to_spec()
    sim = Simulation(spec, SimConfig(seed=3, loss=0.2, record_trace=False))
    compared = 0
    assert all(c.grid is not None for c in sim.cores.values())
    assert all(len(c.capable) > GRID_MIN_TASKS for c in sim.cores.values())
    while sim.now < 120 and not sim.done:
        sim.step()
        for core in sim.cores.values():
            if core.role is None:
                assert core.best_candidate() == select(core.candidates())
                compared += 1
    assert compared > 100
