"""The plan strategy's revisions keep one team plan (robot_agent/core/plan/follow.py,
`TeamPlanner.revise`; docs/design.md § 5.2):

1. A planner with no tasks plans nothing (the empty plan, not a crash nor a fallback),
   and tasks that arrive later get planned: a stream whose first task arrives after the
   start, and a join that comes while every known task is achieved.
2. Every robot that takes a revision computes the same plan, the joiner included: on a
   stream of arrivals with a join and a retire, after every revision every robot follows
   one plan, and none falls back to the paper's protocol.
"""

from __future__ import annotations

from dataclasses import replace

from robot_agent.core.model import MissionSpec, RobotSpec, Task
from robot_agent.core.plan.follow import TeamPlanner
from robot_agent.core.plan.schedule import plan_team
from robot_agent.core.strategy import planner_factory
from robot_agent.sim.runner import SimConfig, Simulation
from services.lab.bench.online.streams import Stream, generate_stream
from services.lab.validator import validate

TEAM = (
    RobotSpec.of("r1", ["a"], 1.0, (0.0, 0.0)),
    RobotSpec.of("r2", ["a", "b"], 1.0, (5.0, 0.0)),
)


def _run(mission: MissionSpec, stream: Stream, loss: float = 0.0) -> Simulation:
    factory = planner_factory("plan", mission.team, mission.tasks)
    config = SimConfig(seed=stream.seed, loss=loss, joins=stream.joins, retires=stream.retires)
    sim = Simulation(mission, config, planner=factory)
    while not sim.done and sim.now < 3000:
        sim.step()
    return sim


def test_no_tasks_is_the_empty_plan() -> None:
    plan = plan_team(TEAM, ())
    assert plan is not None and plan.order == () and plan.makespan == 0
    planner = TeamPlanner("r1", TEAM, ())
    assert planner.fallback is None and planner.plan == plan


def test_a_stream_whose_first_task_arrives_later() -> None:
    stream = generate_stream(1, 4.0)
    mission = stream.mission
    late = replace(mission, tasks=tuple(replace(t, release=t.release + 7) for t in mission.tasks))
    joins = tuple((r, s + 7) for r, s in stream.joins)
    retires = tuple((r, s + 7) for r, s in stream.retires)
    sim = _run(late, replace(stream, mission=late, joins=joins, retires=retires))
    result = sim.result()
    assert result.completed and validate(late, result.trace) == []


def test_a_join_while_every_known_task_is_achieved() -> None:
    stream = generate_stream(2, 4.0)
    ((joiner, _),) = stream.joins
    sim = _run(stream.mission, replace(stream, joins=((joiner, 100),)))
    result = sim.result()
    assert result.completed and validate(stream.mission, result.trace) == []
    assert any(e["ev"] == "join" and e["step"] == 100 for e in result.trace)


def test_every_robot_that_takes_a_revision_follows_one_plan() -> None:
    stream = generate_stream(0, 12.0)
    mission = stream.mission
    factory = planner_factory("plan", mission.team, mission.tasks)
    config = SimConfig(seed=0, joins=stream.joins, retires=stream.retires)
    sim = Simulation(mission, config, planner=factory)
    steps = sorted({t.release for t in mission.tasks if t.release > 0})
    checked = 0
    while not sim.done and sim.now < 3000:
        s = sim.now
        sim.step()
        if s in steps:
            plans = {
                rid: c.planner.plan  # type: ignore[union-attr]
                for rid, c in sim.cores.items()
                if rid in sim.alive and not c.retiring
            }
            assert len(set(plans.values())) == 1, f"plans differ after the revision at {s}"
            checked += 1
    assert checked == len(steps) and sim.result().completed
    assert [rid for rid, c in sim.cores.items() if c.planner.fallback is not None] == []  # type: ignore[union-attr]


def test_a_revision_keeps_the_roles_robots_hold() -> None:
    # the planner keeps a running task's coalition: its holders do it first
    tasks = (
        Task("t0", "w", frozenset({"a"}), 1, (10.0, 0.0), 5),
        Task("t1", "w", frozenset({"a"}), 1, (0.0, 1.0), 5, release=3),
    )
    keep = {"t0": ("r1",)}
    plan = plan_team(TEAM, tasks, keep=keep, pin=True)
    assert plan is not None
    assert plan.route("r1")[0] == "t0"
