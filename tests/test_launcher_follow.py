"""`mrcf up` follows each mission (services/devtools/launcher/follow.py): progress lines
while it runs, one outcome line when it ends, the newest mission first."""

from __future__ import annotations

from typing import Any

from services.devtools.launcher.follow import PROGRESS_S, MissionFollower


def _m(mid: str, state: str, achieved: int, **kw: Any) -> dict[str, Any]:
    tasks = [{"id": f"t{i}", "state": "achieved" if i < achieved else "free"} for i in range(4)]
    return {"id": mid, "state": state, "achieved": achieved, "tasks": tasks, "warnings": 2} | kw


def test_progress_then_one_outcome_per_mission() -> None:
    said: list[str] = []
    f = MissionFollower("http://unused", lambda who, line: said.append(f"{who} {line}"))
    f.show([_m("a", "distributing", 0)], 0.0)
    f.show([_m("a", "running", 0)], 1.0)
    f.show([_m("a", "running", 0)], 2.0)  # nothing new
    f.show([_m("a", "running", 1, warnings=5)], 3.0)
    f.show([_m("a", "running", 1, warnings=6)], 4.0)  # warnings only: throttled
    f.show([_m("a", "running", 1, warnings=7, version=2)], 3.0 + PROGRESS_S + 1)
    done = _m("a", "completed", 4, steps=115, elapsed_s=11.6)
    f.show([done], 20.0)
    f.show([done], 21.0)  # reported once
    assert said == [
        "mission a: distributing, 0 of 4 tasks achieved, 2 warnings",
        "mission a: running, 0 of 4 tasks achieved, 2 warnings",
        "mission a: running, 1 of 4 tasks achieved, 5 warnings",
        "mission a: running, 1 of 4 tasks achieved, version 2, 7 warnings",
        "mission a: completed after 115 steps (11.6 s), 4 tasks achieved",
    ]


def test_a_second_mission_is_followed_and_old_ones_are_not_reported() -> None:
    said: list[str] = []
    f = MissionFollower("http://unused", lambda who, line: said.append(line))
    old = _m("old", "completed", 4, steps=90, elapsed_s=9.0)
    f.show([old], 0.0)
    assert said == []  # ended before it was seen running
    tasks = _m("b", "running", 1)["tasks"]
    tasks[3]["state"] = "cancelled"
    f.show([_m("b", "running", 1, tasks=tasks, deadline_misses=1, lateness=7), old], 1.0)
    failed = _m("b", "failed", 1, steps=40, elapsed_s=4.0, reason="unstaffable")
    f.show([failed, old], 2.0)
    assert said == [
        "b: running, 1 of 3 tasks achieved, 1 cancelled, 1 deadline misses (7 steps late),"
        " 2 warnings",
        "b: failed after 40 steps (4.0 s), 1 tasks achieved: unstaffable",
    ]


def test_arrivals_are_counted_as_they_come() -> None:
    said: list[str] = []
    f = MissionFollower("http://unused", lambda who, line: said.append(line))
    tasks = _m("c", "running", 1)["tasks"]
    tasks[2]["release"], tasks[3]["release"] = 30, 80
    f.show([_m("c", "running", 1, tasks=tasks, steps=50)], 0.0)
    f.show([_m("c", "running", 2, tasks=tasks, steps=81)], 1.0)
    assert said == [
        "c: running, 1 of 4 tasks achieved, 1 arrived, 1 to come, 2 warnings",
        "c: running, 2 of 4 tasks achieved, 2 arrived, 2 warnings",
    ]
