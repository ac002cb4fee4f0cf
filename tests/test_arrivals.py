"""Tasks that arrive and deadlines that count, in the mission model, the core and the
simulator (issue 21, first part):

1. A task's `release` is validated: >= 0, and no task depends on one released later
   (a 422-style error naming the task, the dependency and both steps).
2. In the simulator nobody begins a role on, bids for or works on a task before its
   release, with either strategy, under loss and a kill; each release is a `release`
   event at its step; the validator catches a run that starts a task early.
3. The core takes a revision only when it is newer, and a duty on a cancelled task ends.
4. Deadline misses and lateness are counted as the runner's rules say.
"""

from __future__ import annotations

import dataclasses
import json
import random
from pathlib import Path
from typing import Any

import pytest

from robot_agent.core.arrivals import Arrivals
from robot_agent.core.messages import Observation, Revision
from robot_agent.core.model import MissionSpec, RobotSpec, Task
from robot_agent.core.robot import RobotCore
from robot_agent.core.strategy import planner_factory
from robot_agent.core.tables import MissionTables
from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.validator import validate
from services.protocol.mission import MissionError, parse_mission
from services.protocol.physics import deadline_misses

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "construction-9.json"
LATE = 60


def _dynamic() -> dict[str, Any]:
    """construction-9 with find_d and everything depending on it arriving at step LATE."""
    doc: dict[str, Any] = json.loads(MISSION.read_text())
    late = {"find_d"}
    grew = True
    while grew:
        grew = False
        for t in doc["tasks"]:
            if t["id"] not in late and {*t["hard_deps"], *t["soft_deps"]} & late:
                late.add(t["id"])
                grew = True
    for t in doc["tasks"]:
        if t["id"] in late:
            t["release"] = LATE
    return doc


def test_a_task_depending_on_a_later_release_is_refused() -> None:
    doc = _dynamic()
    next(t for t in doc["tasks"] if t["id"] == "find_d")["release"] = LATE + 20
    with pytest.raises(MissionError) as err:
        parse_mission(doc)
    text = "\n".join(err.value.errors)
    assert "hard_deps" in text and "'push_d1' (released at step 60)" in text
    assert "'find_d' released later (step 80)" in text
    doc["tasks"][0]["release"] = -1
    with pytest.raises(
        MissionError, match=r"tasks\[0\]\.release: task .find_a.: release must be >= 0"
    ):
        parse_mission(doc)


@pytest.mark.parametrize("strategy", ["plan", "paper"])
@pytest.mark.parametrize(("seed", "loss", "kills"), [(1, 0.0, ()), (4, 0.4, (("r7", 70),))])
def test_nobody_acts_on_a_task_before_it_arrives(
    strategy: str, seed: int, loss: float, kills: tuple[tuple[str, int], ...]
) -> None:
    spec = parse_mission(_dynamic()).to_spec()
    late = {t.id for t in spec.tasks if t.release == LATE}
    config = SimConfig(seed=seed, loss=loss, kills=kills)
    result = run_sim(spec, config, planner=planner_factory(strategy, spec.team, spec.tasks))
    assert result.completed
    assert validate(spec, result.trace) == []
    releases = [e for e in result.trace if e["ev"] == "release"]
    assert sorted(e["task"] for e in releases) == sorted(late)
    assert {e["step"] for e in releases} == {LATE}
    early = [
        e
        for e in result.trace
        if e.get("task") in late and e["ev"] in ("role", "work") and e["step"] < LATE
    ]
    assert early == []
    # the same run's trace is refused when a task is said to arrive later than it started
    moved = tuple(
        dataclasses.replace(t, release=10_000) if t.id == "push_d1" else t for t in spec.tasks
    )
    rules = {v.rule for v in validate(dataclasses.replace(spec, tasks=moved), result.trace)}
    assert rules == {"release"}


def test_arrivals_share_one_table_per_release_step() -> None:
    spec = parse_mission(_dynamic()).to_spec()
    arrivals = Arrivals(spec.tasks)
    assert arrivals.dynamic and arrivals.steps == [LATE]
    assert arrivals.tables_at(0) is arrivals.tables_at(LATE - 1)
    assert arrivals.tables_at(LATE) is arrivals.tables_at(LATE + 500)
    assert len(arrivals.tables_at(LATE).tasks) == len(spec.tasks)
    assert {t.release for t in arrivals.known_at(LATE - 1)} == {0}


def _core(tasks: list[Task]) -> RobotCore:
    spec = RobotSpec("r1", frozenset({"push"}), 1.0, (0.0, 0.0))
    return RobotCore(spec, MissionTables(tasks), random.Random(1))


def test_a_revision_is_taken_only_when_newer_and_a_cancelled_duty_ends() -> None:
    a = Task("a", "push", frozenset({"push"}), 1, (0.0, 0.0), 5)
    b = Task("b", "push", frozenset({"push"}), 1, (3.0, 0.0), 5)
    core = _core([a])
    core.step(0, [Observation(position=(0.0, 0.0))])
    assert core.role is not None and core.task == "a"  # it auctions the only task
    core.step(1, [Revision(1, MissionTables([a, b])), Observation(position=(0.0, 0.0))])
    assert set(core.tasks) == {"a", "b"} and core.version == 1
    ignored = core.ignored
    core.step(2, [Revision(1, MissionTables([a])), Observation(position=(0.0, 0.0))])
    assert set(core.tasks) == {"a", "b"} and core.ignored == ignored + 1  # not newer
    held = core.task
    out = core.step(
        3,
        [Revision(2, MissionTables([t for t in (a, b) if t.id != held])), Observation((0, 0))],
    )
    ends = [e for e in out.events if e.ev == "role" and e.op == "end"]
    assert [e.task for e in ends] == [held]  # the duty on the cancelled task ended
    assert held not in core.tasks and core.task != held


def test_deadline_misses_and_lateness() -> None:
    def task(tid: str, deadline: int | None) -> Task:
        return Task(tid, "push", frozenset(), 1, (0.0, 0.0), 1, deadline=deadline)

    tasks = [task("on_time", 10), task("late", 10), task("never", 50), task("free", None)]
    achieved = {"on_time": 10, "late": 14, "free": 99}
    assert deadline_misses(tasks, achieved, 80, ended=True) == (2, 4 + 30)
    spec = parse_mission(json.loads(MISSION.read_text())).to_spec()
    assert isinstance(spec, MissionSpec)
    plain = run_sim(spec, SimConfig(seed=1), planner=planner_factory("plan", spec.team, spec.tasks))
    assert (plain.deadline_misses, plain.lateness) == (0, 0)  # no deadlines, no misses
