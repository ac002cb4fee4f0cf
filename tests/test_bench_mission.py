"""The mission reference (services/lab/bench/mission_ref.py): CP-SAT on hand-made missions
whose optimum is worked out below, the independent checker catching each broken rule,
the open-loop baseline, the start state after a kill."""

from __future__ import annotations

import dataclasses
import math
from functools import cache

import pytest

from robot_agent.core.model import MissionSpec, RobotSpec, Task
from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.bench.mission_ref import (
    MissionSchedule,
    StartState,
    check_mission_schedule,
    greedy_schedule,
    open_loop_steps,
    solve_mission,
    state_from_trace,
)
from services.protocol.mission import load_mission

LIMIT = 5.0  # CP-SAT seconds: these missions are proven optimal in well under that


def task(
    tid: str,
    loc: tuple[float, float],
    work: int,
    reqno: int = 1,
    reqcap: tuple[str, ...] = (),
    hard: tuple[str, ...] = (),
    soft: tuple[str, ...] = (),
    jointcap: tuple[str, ...] = (),
) -> Task:
    return Task(
        tid,
        "k",
        frozenset(reqcap),
        reqno,
        loc,
        work,
        hard,
        soft,
        jointcap=frozenset(jointcap),
    )


# A line. r1 (skill a, speed 1) starts at x = 0, r2 (a, speed 2) at x = 10. t1 at x = 5
# (1 robot, 3 steps), t2 at x = 20 (2 robots, 4 steps) after t1 (hard).
# Both must do t2; r1 cannot be there before 20, so t2 ends at 24 at the earliest. That is
# reached by r2 doing t1 (arrives 2.5, done 5.5, at t2 at 5.5 + 7.5 = 13) while r1 drives
# straight to t2 (20): optimum 24. (r1 doing t1 instead: done 8, at t2 at 23, ends 27.)
LINE = MissionSpec(
    "line",
    (
        task("t1", (5, 0), 3, reqcap=("a",)),
        task("t2", (20, 0), 4, 2, reqcap=("a",), hard=("t1",)),
    ),
    (
        RobotSpec("r1", frozenset({"a"}), 1.0, (0.0, 0.0)),
        RobotSpec("r2", frozenset({"a"}), 2.0, (10.0, 0.0)),
    ),
)


# Joint skills. A (b), B (c), C (b), all at the origin, speed 1. j at (3, 4) (distance 5)
# needs 2 robots jointly holding {b, c}: B and one of A, C; it runs 5..7. k at (0, 6),
# needs b, 1 step, soft after j: the other b robot is there at 6 >= start(j) = 5, done at
# 7: optimum 7. With k hard after j it starts at 7 and ends at 8.
def joint(hard: bool) -> MissionSpec:
    dep = ("j",)
    return MissionSpec(
        "joint",
        (
            task("j", (3, 4), 2, 2, jointcap=("b", "c")),
            task("k", (0, 6), 1, reqcap=("b",), hard=dep if hard else (), soft=() if hard else dep),
        ),
        (
            RobotSpec("A", frozenset({"b"}), 1.0, (0.0, 0.0)),
            RobotSpec("B", frozenset({"c"}), 1.0, (0.0, 0.0)),
            RobotSpec("C", frozenset({"b"}), 1.0, (0.0, 0.0)),
        ),
    )


@cache
def solved(name: str) -> MissionSchedule:
    mission = {"line": LINE, "soft": joint(False), "hard": joint(True)}[name]
    return solve_mission(mission, LIMIT, num_workers=1)


@pytest.mark.parametrize(("name", "optimum"), [("line", 24.0), ("soft", 7.0), ("hard", 8.0)])
def test_cpsat_finds_the_hand_computed_optimum(name: str, optimum: float) -> None:
    s = solved(name)
    assert s.optimal and s.solver == "cpsat"
    assert math.isclose(s.makespan, optimum, abs_tol=1e-9)
    assert s.lower_bound <= s.makespan and s.lower_bound > optimum - 0.05
    mission = {"line": LINE, "soft": joint(False), "hard": joint(True)}[name]
    assert check_mission_schedule(mission, s) == []


def test_the_line_schedule_is_the_one_worked_out() -> None:
    s = solved("line")
    assert s.coalitions == {"t1": ("r2",), "t2": ("r1", "r2")}
    assert s.routes == {"r1": ("t2",), "r2": ("t1", "t2")}
    assert math.isclose(s.starts["t1"], 2.5) and math.isclose(s.starts["t2"], 20.0)


def test_the_joint_coalition_covers_the_skills() -> None:
    s = solved("soft")
    assert "B" in s.coalitions["j"] and len(s.coalitions["j"]) == 2
    assert s.coalitions["k"][0] not in s.coalitions["j"]


def broken(s: MissionSchedule, **changes: object) -> MissionSchedule:
    return dataclasses.replace(s, **changes)  # type: ignore[arg-type]


def test_checker_rejects_a_broken_hard_dependency() -> None:
    s = solved("line")
    # t2 before t1 ends: every robot could still be there (r1 arrives at 20)
    bad = broken(s, starts={**s.starts, "t1": 18.0}, makespan=24.0)
    problems = check_mission_schedule(LINE, bad)
    assert any("hard dependency t1 -> t2" in p for p in problems), problems


def test_checker_rejects_a_broken_soft_dependency() -> None:
    s = solved("soft")
    bad = broken(s, starts={**s.starts, "k": 4.0}, makespan=7.0)
    problems = check_mission_schedule(joint(False), bad)
    assert any("soft dependency j -> k" in p for p in problems), problems


def test_checker_rejects_a_coalition_missing_a_joint_skill() -> None:
    s = solved("soft")
    a_c = ("A", "C")
    routes = {"A": ("j",), "B": (), "C": ("j", "k")}
    bad = broken(s, coalitions={**s.coalitions, "j": a_c, "k": ("C",)}, routes=routes)
    problems = check_mission_schedule(joint(False), bad)
    assert any("lacks ['c']" in p for p in problems), problems


def test_checker_rejects_a_coalition_of_the_wrong_size_or_skills() -> None:
    s = solved("soft")
    routes = {"A": (), "B": ("j", "k"), "C": ("j",)}
    bad = broken(s, coalitions={**s.coalitions, "k": ("B",)}, routes=routes)
    problems = check_mission_schedule(joint(False), bad)
    assert any("B lacks reqcap ['b']" in p for p in problems), problems
    bad = broken(s, coalitions={**s.coalitions, "j": ("B",)}, routes={**s.routes, "A": ()})
    problems = check_mission_schedule(joint(False), bad)
    assert any("is not 2 distinct robots" in p for p in problems), problems


def test_checker_rejects_impossible_travel() -> None:
    s = solved("line")
    # r1 cannot reach x = 20 by 19
    bad = broken(s, starts={**s.starts, "t2": 19.0}, makespan=23.0)
    problems = check_mission_schedule(LINE, bad)
    assert any("robot r1: task t2 starts at 19.0000, before it can arrive" in p for p in problems)
    assert not any("r2" in p for p in problems)  # r2 is there at 13
    # a wrong makespan is caught too
    problems = check_mission_schedule(LINE, broken(s, makespan=20.0))
    assert any("makespan" in p for p in problems)


def test_greedy_is_valid_and_no_better_than_the_optimum() -> None:
    for name, mission in (("line", LINE), ("soft", joint(False)), ("hard", joint(True))):
        g = greedy_schedule(mission)
        assert check_mission_schedule(mission, g) == []
        assert g.makespan >= solved(name).makespan - 1e-9


@pytest.mark.parametrize("name", ["line", "soft", "hard"])
def test_open_loop_takes_at_least_the_reference(name: str) -> None:
    mission = {"line": LINE, "soft": joint(False), "hard": joint(True)}[name]
    s = solved(name)
    steps = open_loop_steps(mission, s)
    assert steps >= s.makespan - 1e-9
    # every leg loses at most the rounding up of one step
    assert steps <= s.makespan + 2 * len(mission.tasks)


def test_open_loop_on_the_line_is_exact() -> None:
    # r2: 3 moves (2.5 rounded up), works t1 at steps 3..5, 8 moves (7.5 up) to t2, there
    # at 14; r1 there after 20 moves; t2 worked at steps 20..23: steps = 24
    assert open_loop_steps(LINE, solved("line")) == 24


@cache
def construction() -> MissionSpec:
    return load_mission("missions/construction-9.json").to_spec()


def test_construction_reference_is_valid_and_bounded() -> None:
    mission = construction()
    s = solve_mission(mission, 3.0)
    assert check_mission_schedule(mission, s) == []
    assert s.lower_bound <= s.makespan
    assert open_loop_steps(mission, s) >= s.makespan - 1e-9


def test_state_from_a_kill_and_the_survivors_optimum() -> None:
    mission = construction()
    k = 30
    cfg = SimConfig(seed=0, kills=(("r7", k),), record_poses=True)
    res = run_sim(mission, cfg)
    state = state_from_trace(mission, res.trace, k)
    assert state.step == k and "r7" not in state.positions and len(state.positions) == 8
    assert state.achieved  # some finds are done by step 30
    s = solve_mission(mission, 3.0, state=state)
    assert check_mission_schedule(mission, s, state) == []
    assert set(s.starts) == {t.id for t in mission.tasks} - state.achieved
    assert min(s.starts.values()) >= k and s.makespan >= k
    assert "r7" not in {r for co in s.coalitions.values() for r in co}
    assert open_loop_steps(mission, s, state) >= s.makespan - 1e-9
    # the run with the kill cannot beat the survivors' optimum from the kill step
    assert res.completed and res.steps >= s.lower_bound


def test_a_state_with_work_in_progress_keeps_it() -> None:
    # r2 has done 2 of t1's 3 steps and stands at its site at step 5
    state = StartState(5, frozenset(), {"t1": 2}, {"r1": (0.0, 0.0), "r2": (5.0, 0.0)})
    s = solve_mission(LINE, LIMIT, state=state, num_workers=1)
    # t1: 1 step left, 5..6; r2 then at x = 20 at 6 + 7.5; r1 there at 5 + 20 = 25: ends 29
    assert math.isclose(s.makespan, 29.0) and s.optimal
    assert check_mission_schedule(LINE, s, state) == []
    assert open_loop_steps(LINE, s, state) == 29


def test_state_from_trace_needs_poses() -> None:
    res = run_sim(LINE, SimConfig(seed=0))
    with pytest.raises(ValueError, match="record_poses"):
        state_from_trace(LINE, res.trace, 3)
