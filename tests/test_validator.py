"""Tests of the trace validator, on a hand-built mission and hand-written traces.

The mission: find_b (camera, 1 robot, 2 steps); push_b (arm, 2 robots, 2 steps, hard
dependency find_b); guard (camera, 1 robot, 1 step, soft dependency push_b). The team: r1
(camera, arm), r2 (arm), r3 (camera), r4 (arm).

Each rule has a trace that breaks only that rule; each test asserts the exact violations
(rule, task, robot), so a validator that misses the fault, or reports a neighbour's, fails.
"""

from __future__ import annotations

from typing import Any

import pytest

from robot_agent.core.model import MissionSpec, RobotSpec, Task
from services.lab.validator import RULES, Violation, format_violations, validate
from services.protocol.trace import Event

MISSION = MissionSpec(
    name="box-push",
    tasks=(
        Task("find_b", "search", frozenset({"camera"}), 1, (0.0, 0.0), 2),
        Task("push_b", "push", frozenset({"arm"}), 2, (5.0, 0.0), 2, hard_deps=("find_b",)),
        Task("guard", "watch", frozenset({"camera"}), 1, (5.0, 5.0), 1, soft_deps=("push_b",)),
    ),
    team=(
        RobotSpec("r1", frozenset({"camera", "arm"}), 1.0, (0.0, 0.0)),
        RobotSpec("r2", frozenset({"arm"}), 1.0, (1.0, 0.0)),
        RobotSpec("r3", frozenset({"camera"}), 1.0, (2.0, 0.0)),
        RobotSpec("r4", frozenset({"arm"}), 1.0, (3.0, 0.0)),
    ),
)

Key = tuple[str, str | None, str | None]


# --- event builders ----------------------------------------------------------------------


def start() -> Event:
    return {
        "ev": "start",
        "step": 0,
        "mission": MISSION.name,
        "seed": 1,
        "loss": 0.0,
        "robots": ["r1", "r2", "r3", "r4"],
        "tasks": ["find_b", "push_b", "guard"],
    }


def work(step: int, task: str, robots: list[str], counted: list[str], progress: int) -> Event:
    return {
        "ev": "work",
        "step": step,
        "task": task,
        "robots": robots,
        "counted": counted,
        "progress": progress,
    }


def achieved(step: int, task: str) -> Event:
    return {"ev": "achieved", "step": step, "task": task}


def role(step: int, robot: str, op: str, name: str, task: str) -> Event:
    return {"ev": "role", "step": step, "robot": robot, "op": op, "role": name, "task": task}


def kill(step: int, robot: str) -> Event:
    return {"ev": "kill", "step": step, "robot": robot}


def malfunction(step: int, robot: str) -> Event:
    return {"ev": "malfunction", "step": step, "robot": robot}


def end(step: int, completed: bool = True) -> Event:
    return {
        "ev": "end",
        "step": step,
        "completed": completed,
        "steps": step,
        "active_time": 7,
        "messages": 20,
        "warnings": 1,
    }


def find_b_done() -> list[Event]:
    """start, then find_b executed by r3 over steps 1-2 and achieved at step 2."""
    return [
        start(),
        work(1, "find_b", ["r3"], ["r3"], 1),
        work(2, "find_b", ["r3"], ["r3"], 2),
        achieved(2, "find_b"),
    ]


def guard_done(step: int) -> list[Event]:
    return [work(step, "guard", ["r3"], ["r3"], 1), achieved(step, "guard")]


def keys(vs: list[Violation]) -> list[Key]:
    return [(v.rule, v.task, v.robot) for v in vs]


def check(trace: list[Any], *expected: Key) -> list[Violation]:
    vs = validate(MISSION, trace)
    assert keys(vs) == list(expected), format_violations(vs)
    assert all(v.rule in RULES for v in vs)
    assert all(v.message.startswith(f"step {v.step}: ") for v in vs)
    return vs


# --- valid traces ------------------------------------------------------------------------


def test_valid_trace_has_no_violations() -> None:
    trace = [
        start(),
        role(1, "r3", "begin", "auctioneer", "find_b"),
        role(1, "r3", "end", "auctioneer", "find_b"),
        role(1, "r3", "begin", "leader", "find_b"),
        work(2, "find_b", ["r3"], ["r3"], 1),
        work(3, "find_b", ["r1", "r3"], ["r1", "r3"], 2),
        achieved(3, "find_b"),
        role(3, "r3", "end", "leader", "find_b"),
        role(4, "r1", "begin", "leader", "push_b"),
        role(4, "r2", "begin", "member", "push_b"),
        role(4, "r3", "begin", "leader", "guard"),
        # guard starts in the step its soft dependency push_b starts, listed before it.
        work(5, "guard", ["r3"], ["r3"], 1),
        achieved(5, "guard"),
        role(5, "r3", "end", "leader", "guard"),
        work(5, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        # r2 is away for a step: a lone member executes but does not count, no progress.
        work(6, "push_b", ["r1"], ["r1"], 1),
        {
            "ev": "warning",
            "step": 7,
            "robot": "r3",
            "precaution": "offer_check",
            "task": "push_b",
            "reason": "task is already executing",
        },
        work(7, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(7, "push_b"),
        role(7, "r1", "end", "leader", "push_b"),
        role(7, "r2", "end", "member", "push_b"),
        end(7),
    ]
    assert check(trace) == []
    assert format_violations([]) == "no violations"


def test_valid_trace_with_kill_and_malfunction() -> None:
    trace = [
        *find_b_done(),
        role(3, "r1", "begin", "leader", "push_b"),
        role(3, "r2", "begin", "member", "push_b"),
        work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        # r2 dies: its member role ends with it (an explicit end after the kill is accepted),
        # and a kill later in the same step than r2's work is fine.
        work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        kill(4, "r2"),
        role(4, "r2", "end", "member", "push_b"),
        achieved(4, "push_b"),
        role(4, "r1", "end", "leader", "push_b"),
        # r3 malfunctions: it may still execute, its work just does not count.
        malfunction(5, "r3"),
        work(5, "guard", ["r1", "r3"], ["r1"], 1),
        achieved(5, "guard"),
        end(5),
    ]
    check(trace)


def test_achieved_task_may_keep_executing_without_progress() -> None:
    trace = [
        *find_b_done(),
        work(3, "find_b", ["r3"], ["r3"], 2),  # the completion has not reached r3 yet
        work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(4, "push_b"),
        *guard_done(4),
        end(4),
    ]
    check(trace)


# --- hard_dep / soft_dep -----------------------------------------------------------------


def test_hard_dep_must_be_achieved_strictly_before_start() -> None:
    trace = [
        *find_b_done(),
        # find_b was achieved at step 2: push_b may not start at step 2.
        work(2, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(3, "push_b"),
        *guard_done(3),
        end(3),
    ]
    (v,) = check(trace, ("hard_dep", "push_b", None))
    assert v.step == 2
    assert "push_b executed before its hard dependency find_b was achieved" in v.message


def test_hard_dep_never_achieved() -> None:
    trace = [
        start(),
        work(1, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        work(2, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(2, "push_b"),
        end(2, completed=False),
    ]
    vs = check(trace, ("hard_dep", "push_b", None), ("complete", None, None))
    assert vs[0].message == (
        "step 1: push_b executed before its hard dependency find_b was achieved"
    )


def test_soft_dep_must_have_started() -> None:
    trace = [
        *find_b_done(),
        *guard_done(2),  # push_b only starts at step 3
        work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(4, "push_b"),
        end(4),
    ]
    (v,) = check(trace, ("soft_dep", "guard", None))
    assert v.step == 2


def test_soft_dep_same_step_is_fine_in_either_order() -> None:
    for push_first in (True, False):
        push = [work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1)]
        same_step = push + guard_done(3) if push_first else guard_done(3) + push
        trace = [
            *find_b_done(),
            *same_step,
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
            achieved(4, "push_b"),
            end(4),
        ]
        check(trace)


# --- capability --------------------------------------------------------------------------


def test_capability_robot_lacking_reqcap() -> None:
    trace = [
        start(),
        # r2 has no camera; its work does not count, but it may not execute find_b at all.
        work(1, "find_b", ["r2", "r3"], ["r3"], 1),
        work(2, "find_b", ["r2", "r3"], ["r3"], 2),
        achieved(2, "find_b"),
        work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(4, "push_b"),
        *guard_done(4),
        end(4),
    ]
    (v,) = check(trace, ("capability", "find_b", "r2"))  # reported once, not every step
    assert v.step == 1
    assert "camera" in v.message


def test_capability_robot_not_in_team() -> None:
    trace = [
        *find_b_done(),
        work(3, "push_b", ["r1", "r9"], ["r1", "r9"], 1),
        work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(4, "push_b"),
        *guard_done(4),
        end(4),
    ]
    (v,) = check(trace, ("capability", "push_b", "r9"))
    assert "not in the team" in v.message


# --- coalition_size ----------------------------------------------------------------------


def push_b_then_guard(events: list[Event], last: int) -> list[Event]:
    return [*find_b_done(), *events, achieved(last, "push_b"), *guard_done(last), end(last)]


def with_roles(*roles: Event) -> list[Event]:
    """A valid run with role events inserted at step 3."""
    return push_b_then_guard(
        [
            *roles,
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        ],
        4,
    )


def test_coalition_size_progress_with_too_few_counted() -> None:
    trace = push_b_then_guard(
        [
            work(3, "push_b", ["r1"], ["r1"], 1),  # reqno is 2
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        ],
        4,
    )
    (v,) = check(trace, ("coalition_size", "push_b", None))
    assert v.step == 3


def test_coalition_size_counted_robot_not_executing() -> None:
    trace = push_b_then_guard(
        [
            work(3, "push_b", ["r1"], ["r1", "r2"], 1),
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        ],
        4,
    )
    check(trace, ("coalition_size", "push_b", "r2"))


def test_coalition_size_counted_robot_malfunctioning() -> None:
    trace = push_b_then_guard(
        [
            malfunction(3, "r2"),
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(4, "push_b", ["r1", "r4"], ["r1", "r4"], 2),
        ],
        4,
    )
    check(trace, ("coalition_size", "push_b", "r2"))


# --- progress ----------------------------------------------------------------------------

PROGRESS_FAULTS: dict[str, tuple[list[Event], int]] = {
    "no progress although enough counted": (
        [
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 0),
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(5, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        ],
        5,
    ),
    "progress goes down": (
        [
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(4, "push_b", ["r1"], ["r1"], 0),
            work(5, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(6, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        ],
        6,
    ),
    "progress jumps": ([work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 2)], 3),
}


@pytest.mark.parametrize("case", sorted(PROGRESS_FAULTS))
def test_progress_must_follow_counted(case: str) -> None:
    events, last = PROGRESS_FAULTS[case]
    check(push_b_then_guard(events, last), ("progress", "push_b", None))


def test_progress_may_not_exceed_work() -> None:
    trace = [
        start(),
        work(1, "find_b", ["r3"], ["r3"], 1),
        work(2, "find_b", ["r3"], ["r3"], 2),
        work(3, "find_b", ["r3"], ["r3"], 3),
        achieved(3, "find_b"),  # achieved late, too
        work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        work(5, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(5, "push_b"),
        *guard_done(5),
        end(5),
    ]
    vs = check(trace, ("progress", "find_b", None), ("progress", "find_b", None))
    assert "no achieved event" in vs[0].message  # step 2: reached work, not achieved
    assert "exceeds its work 2" in vs[1].message


def test_progress_after_achievement() -> None:
    trace = push_b_then_guard(
        [
            work(3, "find_b", ["r3"], ["r3"], 3),
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        ],
        4,
    )
    (v,) = check(trace, ("progress", "find_b", None))
    assert "after achievement" in v.message


def test_achieved_before_progress_reached_work() -> None:
    trace = [
        *find_b_done(),
        work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        achieved(3, "push_b"),
        *guard_done(3),
        end(3),
    ]
    (v,) = check(trace, ("progress", "push_b", None))
    assert "progress 1 of its work 2" in v.message


def test_achieved_twice() -> None:
    trace = [
        *find_b_done(),
        achieved(3, "find_b"),
        work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
        work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        achieved(4, "push_b"),
        *guard_done(4),
        end(4),
    ]
    (v,) = check(trace, ("progress", "find_b", None))
    assert "achieved again" in v.message


def test_missing_achieved_event() -> None:
    trace = [
        start(),
        work(1, "find_b", ["r3"], ["r3"], 1),
        work(2, "find_b", ["r3"], ["r3"], 2),
        end(2, completed=False),
    ]
    vs = check(trace, ("progress", "find_b", None), ("complete", None, None))
    assert vs[0].step == 2


# --- dead_robot --------------------------------------------------------------------------


def test_dead_robot_in_later_work_event() -> None:
    trace = push_b_then_guard(
        [
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            kill(3, "r2"),
            work(4, "push_b", ["r1", "r2", "r4"], ["r1", "r4"], 2),
        ],
        4,
    )
    (v,) = check(trace, ("dead_robot", "push_b", "r2"))
    assert v.step == 4


def test_dead_robot_counted_is_also_a_coalition_fault() -> None:
    trace = push_b_then_guard(
        [
            kill(3, "r2"),
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(4, "push_b", ["r1", "r4"], ["r1", "r4"], 2),
        ],
        4,
    )
    check(trace, ("dead_robot", "push_b", "r2"), ("coalition_size", "push_b", "r2"))


def test_dead_robot_begins_role() -> None:
    trace = with_roles(kill(3, "r4"), role(3, "r4", "begin", "auctioneer", "push_b"))
    check(trace, ("dead_robot", "push_b", "r4"))


def revive(step: int, robot: str) -> Event:
    return {"ev": "revive", "step": step, "robot": robot, "incarnation": 1}


def test_a_revived_robot_works_and_takes_roles_again() -> None:
    """A robot presumed dead (its lease ran out) and back as a fresh member: its work
    after the revive counts, its old role stays ended, and it may begin a new one."""
    trace = push_b_then_guard(
        [
            role(2, "r2", "begin", "member", "push_b"),
            kill(2, "r2"),
            revive(3, "r2"),
            role(3, "r2", "end", "member", "push_b"),  # the old life's role, ended late
            role(3, "r2", "begin", "member", "push_b"),
            work(3, "push_b", ["r1", "r2"], ["r1", "r2"], 1),
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
            role(4, "r2", "end", "member", "push_b"),
        ],
        4,
    )
    check(trace)


def test_work_between_the_kill_and_the_revive_is_still_a_dead_robots() -> None:
    trace = push_b_then_guard(
        [
            kill(2, "r2"),
            work(3, "push_b", ["r1", "r2", "r4"], ["r1", "r4"], 1),
            role(3, "r2", "begin", "member", "push_b"),
            revive(4, "r2"),
            work(4, "push_b", ["r1", "r2"], ["r1", "r2"], 2),
        ],
        4,
    )
    check(trace, ("dead_robot", "push_b", "r2"), ("dead_robot", "push_b", "r2"))


def test_revive_of_a_robot_that_is_not_dead_is_a_format_fault() -> None:
    trace = with_roles(revive(3, "r2"))
    check(trace, ("format", None, "r2"))


# --- role --------------------------------------------------------------------------------


def test_role_begin_while_another_is_active() -> None:
    trace = with_roles(
        role(3, "r1", "begin", "member", "find_b"),
        role(3, "r1", "begin", "leader", "push_b"),
        role(3, "r1", "end", "member", "find_b"),
        role(3, "r1", "end", "leader", "push_b"),
    )
    (v,) = check(trace, ("role", "push_b", "r1"))  # one fault, no cascade on the ends
    assert "while still member of find_b" in v.message


def test_role_end_must_match_active_role() -> None:
    trace = with_roles(
        role(3, "r1", "begin", "leader", "push_b"),
        role(3, "r1", "end", "member", "push_b"),
        role(3, "r1", "end", "leader", "push_b"),
    )
    (v,) = check(trace, ("role", "push_b", "r1"))
    assert "its active role is leader of push_b" in v.message


def test_role_end_without_active_role() -> None:
    check(with_roles(role(3, "r2", "end", "member", "push_b")), ("role", "push_b", "r2"))


def test_role_kill_ends_active_role() -> None:
    # After the kill r4 holds nothing: ending another role is still a fault.
    trace = with_roles(
        role(3, "r4", "begin", "auctioneer", "guard"),
        kill(3, "r4"),
        role(3, "r4", "end", "auctioneer", "guard"),  # the role the kill ended: accepted
        role(3, "r4", "end", "leader", "guard"),
    )
    check(trace, ("role", "guard", "r4"))


def test_role_unknown_name() -> None:
    check(with_roles(role(3, "r1", "begin", "boss", "push_b")), ("role", "push_b", "r1"))


# --- complete ----------------------------------------------------------------------------


def test_complete_claimed_but_task_not_achieved() -> None:
    trace = [*find_b_done(), end(2)]
    (v,) = check(trace, ("complete", None, None))
    assert "mission not complete: 2 tasks not achieved: push_b, guard" in v.message


def test_complete_no_end_event() -> None:
    trace = with_roles()[:-1]
    (v,) = check(trace, ("complete", None, None))
    assert "0 tasks not achieved" in v.message
    assert "no end event" in v.message


def test_complete_end_says_not_completed() -> None:
    (v,) = check([*find_b_done(), end(2, completed=False)], ("complete", None, None))
    assert "2 tasks not achieved" in v.message


# --- format ------------------------------------------------------------------------------

MALFORMED: dict[str, Any] = {
    "not an object": ["work", 3],
    "unknown kind": {"ev": "teleport", "step": 3, "robot": "r1"},
    "no kind": {"step": 3},
    "no step": {"ev": "kill", "robot": "r1"},
    "bool step": {"ev": "kill", "step": True, "robot": "r1"},
    "missing field": {"ev": "role", "step": 3, "robot": "r1", "op": "begin", "task": "guard"},
    "wrong type": {"ev": "malfunction", "step": 3, "robot": 4},
    "robots not a list": work(3, "guard", "r3", [], 0),  # type: ignore[arg-type]
    "unhashable robot": work(3, "guard", [["r3"]], [], 0),  # type: ignore[list-item]
    "unknown task": work(3, "polish", ["r3"], [], 0),
    "unknown robot in kill": kill(3, "r9"),
    "unsorted robots": work(3, "find_b", ["r3", "r1"], [], 2),
    "no robots": work(3, "find_b", [], [], 2),
    "step backwards": malfunction(1, "r4"),
    "second start": {**start(), "step": 2},
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_format_malformed_event(case: str) -> None:
    trace = with_roles()
    trace.insert(len(find_b_done()), MALFORMED[case])  # at step 2-3, before push_b
    vs = validate(MISSION, trace)
    assert [v.rule for v in vs] == ["format"], format_violations(vs)
    assert f"event #{len(find_b_done())}" in vs[0].message


def test_format_trace_structure() -> None:
    trace = with_roles()
    trace.append(kill(9, "r1"))
    check(trace[1:], ("format", None, None), ("format", None, None))
    assert check([], ("format", None, None), ("complete", None, None))[0].step == 0


def test_format_start_differs_from_mission() -> None:
    trace = with_roles()
    trace[0] = {**start(), "robots": ["r1", "r2", "r3"]}
    (v,) = check(trace, ("format", None, None))
    assert "missing [r4]" in v.message


def test_garbage_never_raises() -> None:
    garbage: list[Any] = [None, 1, "x", [], {}, {"ev": None, "step": -1}, {"ev": "work"}]
    garbage += [{"ev": "end", "step": 1, "completed": "yes"}, {"ev": "warning", "step": 2}]
    vs = validate(MISSION, garbage)
    assert {v.rule for v in vs} == {"format", "complete"}


# --- report ------------------------------------------------------------------------------


def test_format_violations_report() -> None:
    trace = [*find_b_done(), role(3, "r1", "begin", "boss", "push_b"), end(3)]
    text = format_violations(validate(MISSION, trace))
    lines = text.splitlines()
    assert lines[0] == "2 violations (role: 1, complete: 1)"
    assert lines[1].startswith("  [role] step 3: r1 begins unknown role 'boss'")
    assert lines[2].startswith("  [complete] step 3: mission not complete")
