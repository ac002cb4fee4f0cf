"""MRTA reference solvers: the checker catches each broken rule; SSI and CP-SAT give valid
schedules, CP-SAT the published optima; OR-Tools routing on an mTSPLib instance."""

from __future__ import annotations

import dataclasses
import json
from functools import cache

import pytest

from services.lab.bench.instances import (
    BENCH_DIR,
    MrtaInstance,
    minsum_reference,
    read_mrta,
    read_tsplib,
    tours_cost,
    tours_problems,
)
from services.lab.bench.mrta_solvers import (
    MrtaSchedule,
    check_schedule,
    cpsat_mrta,
    minimal_covers,
    ssi_mrta,
)
from services.lab.bench.solvers import ortools_mtsp

INSTANCES = [f"problem_instance_1p_00000{i}" for i in range(3)]


@cache
def instance(name: str) -> MrtaInstance:
    return read_mrta(BENCH_DIR / "mrta-precedence" / f"{name}.json")


@cache
def cpsat(name: str) -> MrtaSchedule:
    return cpsat_mrta(instance(name), time_limit_s=20.0)


# --- the checker, on a hand-made line instance -----------------------------------------
# Locations on a line x = 0 (start depot), 10, 20, 30, 40 (end depot); travel = distance.
# Robot 0 has skill 0, robot 1 skill 1, robot 2 skill 2 (never needed: it stays idle).
# Task 1 needs {0}, task 2 {1}, task 3 {0, 1}; each takes 5. Task 1 precedes 2 and 3.

XS = (0.0, 10.0, 20.0, 30.0, 40.0)
LINE = MrtaInstance(
    name="line",
    skills=(frozenset({0}), frozenset({1}), frozenset({2})),
    required=(frozenset(), frozenset({0}), frozenset({1}), frozenset({0, 1}), frozenset()),
    exec_time=(0.0, 5.0, 5.0, 5.0, 0.0),
    travel=tuple(tuple(abs(a - b) for b in XS) for a in XS),
    locations=tuple((x, 0.0) for x in XS),
    precedence=((1, 2), (1, 3)),
    optimum=None,
)
# robot 0: depot -> 1 (start 10, done 15) -> 3 (arrives 35); robot 1: depot -> 2 (start 20,
# done 25) -> 3 (arrives 35); task 3 done at 40, end depot at 50; robot 2 idle: 40.
GOOD = MrtaSchedule(
    coalitions=((), (0,), (1,), (0, 1), ()),
    starts=(0.0, 10.0, 20.0, 35.0, 0.0),
    routes=((1, 3), (2, 3), ()),
    makespan=50.0,
    optimal=False,
    solver="hand",
    wall_s=0.0,
)


def test_good_schedule_passes() -> None:
    assert check_schedule(LINE, GOOD) == []
    assert json.loads(json.dumps(GOOD.to_json()))["tasks"][2] == {
        "task": 3,
        "robots": [0, 1],
        "start": 35.0,
    }


def bad(**changes: object) -> MrtaSchedule:
    return dataclasses.replace(GOOD, **changes)  # type: ignore[arg-type]


def only(problems: list[str], needle: str) -> None:
    assert len(problems) == 1 and needle in problems[0], problems


def test_task_not_scheduled() -> None:
    s = bad(coalitions=((), (0,), (), (0, 1), ()), routes=((1, 3), (3,), ()))
    only(check_schedule(LINE, s), "task 2 is not scheduled")


def test_task_visited_twice() -> None:
    only(check_schedule(LINE, bad(routes=((1, 1, 3), (2, 3), ()))), "visits task 1 twice")


def test_coalition_disagrees_with_routes() -> None:
    s = bad(coalitions=((), (0, 1), (1,), (0, 1), ()))
    only(check_schedule(LINE, s), "on the routes of [0]")


def test_coalition_lacks_a_skill() -> None:
    s = bad(coalitions=((), (0,), (1,), (0,), ()), routes=((1, 3), (2,), ()))
    only(check_schedule(LINE, s), "lacks skills [1]")


def test_start_before_arrival_from_a_task() -> None:
    # robot 0 starts task 1 one unit late and cannot be at task 3 by 35; robot 1 can
    s = bad(starts=(0.0, 11.0, 20.0, 35.0, 0.0))
    only(check_schedule(LINE, s), "robot 0: task 3 starts at 35.000000, before it can arrive")


def test_start_before_arrival_from_the_depot() -> None:
    s = bad(starts=(0.0, 9.0, 20.0, 35.0, 0.0))
    only(check_schedule(LINE, s), "from the start depot")


def test_precedence_broken() -> None:
    # robot 0 waits: task 1 runs 16..21, but task 2 starts at 20; task 3 late enough
    s = bad(starts=(0.0, 16.0, 20.0, 41.0, 0.0), makespan=56.0)
    only(check_schedule(LINE, s), "precedence 1 -> 2")


def test_makespan_wrong() -> None:
    only(check_schedule(LINE, bad(makespan=49.0)), "robots are back at 50.000000")
    # the idle robot's direct trip counts: with nothing to do, the makespan is 40
    idle = bad(coalitions=((),) * 5, starts=(0.0,) * 5, routes=((), (), ()), makespan=0.0)
    assert any("not scheduled" in p for p in check_schedule(LINE, idle))
    assert check_schedule(LINE, bad(makespan=50.0 * (1 + 1e-8))) == []


def test_solvers_on_the_line() -> None:
    assert minimal_covers(LINE, frozenset({0, 1})) == [(0, 1)]
    assert check_schedule(LINE, ssi_mrta(LINE)) == []
    c = cpsat_mrta(LINE, time_limit_s=5.0)
    assert check_schedule(LINE, c) == [] and c.optimal and c.makespan == pytest.approx(50.0)


# --- the benchmark instances -----------------------------------------------------------


@pytest.mark.parametrize("name", INSTANCES)
def test_ssi_valid_and_deterministic(name: str) -> None:
    inst = instance(name)
    a, b = ssi_mrta(inst), ssi_mrta(inst)
    assert check_schedule(inst, a) == []
    assert dataclasses.replace(a, wall_s=0.0) == dataclasses.replace(b, wall_s=0.0)
    assert inst.optimum is not None and a.makespan >= inst.optimum * (1 - 1e-6)


@pytest.mark.parametrize("name", INSTANCES)
def test_cpsat_reaches_published_optimum(name: str) -> None:
    inst = instance(name)
    s = cpsat(name)
    assert check_schedule(inst, s) == []
    assert s.optimal and s.solver == "cpsat"
    assert inst.optimum is not None
    assert abs(s.makespan / inst.optimum - 1) <= 0.005, (s.makespan, inst.optimum)
    assert s.makespan <= ssi_mrta(inst).makespan + 1e-6


def test_ortools_mtsp_eil51() -> None:
    inst = read_tsplib(BENCH_DIR / "mtsplib" / "eil51.tsp")
    tours = ortools_mtsp(inst, 3, "minsum", time_limit_s=2.0)
    assert tours_problems(inst, tours, 3) == []
    assert all(t[0] == 0 and t[-1] == 0 for t in tours)
    cities = sorted(c for t in tours for c in t[1:-1])
    assert cities == list(range(1, inst.n))
    assert minsum_reference("eil51", 3) == 445.97
    assert tours_cost(inst, tours, "minsum") <= 1.10 * 445.97
