"""The plan strategy's planner (`robot_agent.core.plan`): the solver's schedules hold the
mission's semantics (checked by the bench's independent checker), are deterministic, and
the planner repairs them when robots die or malfunction; the missions complete valid."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.plan.follow import TeamPlanner
from robot_agent.core.plan.schedule import plan_team
from robot_agent.core.strategy import check_strategy, planner_factory
from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.bench.mission_ref import MissionSchedule, check_mission_schedule
from services.lab.bench_deploy import generated_mission
from services.lab.validator import validate
from services.protocol.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parent.parent
CONSTRUCTION = ROOT / "missions" / "construction-9.json"
WAREHOUSE = ROOT / "missions" / "warehouse-5.json"


def as_schedule(plan, mission) -> MissionSchedule:  # type: ignore[no-untyped-def]
    starts = dict(zip(plan.order, plan.starts, strict=True))
    coalitions = dict(zip(plan.order, plan.coalitions, strict=True))
    return MissionSchedule(
        starts=starts,
        coalitions={t: tuple(sorted(c)) for t, c in coalitions.items()},
        routes=dict(plan.routes),
        makespan=plan.makespan,
        lower_bound=0.0,
        optimal=False,
        status="plan",
        solver="plan_team",
        wall_s=0.0,
    )


@pytest.mark.parametrize("path", [CONSTRUCTION, WAREHOUSE])
def test_the_schedule_holds_the_missions_semantics(path: Path) -> None:
    mission = load_mission(path).to_spec()
    plan = plan_team(mission.team, mission.tasks)
    assert plan is not None
    assert check_mission_schedule(mission, as_schedule(plan, mission)) == []
    assert plan.makespan == max(plan.finishes)


def test_a_large_mission_plans_and_holds_its_semantics() -> None:
    mission = parse_mission(generated_mission(60, 400, seed=3)).to_spec()
    plan = plan_team(mission.team, mission.tasks)
    assert plan is not None and len(plan.order) == 400
    assert check_mission_schedule(mission, as_schedule(plan, mission)) == []


def test_the_schedule_is_deterministic_and_more_search_is_never_worse() -> None:
    mission = load_mission(WAREHOUSE).to_spec()
    a = plan_team(mission.team, mission.tasks, budget=50_000)
    b = plan_team(tuple(reversed(mission.team)), mission.tasks, budget=50_000)
    more = plan_team(mission.team, mission.tasks, budget=200_000)
    none = plan_team(mission.team, mission.tasks, budget=0)
    assert a is not None and b is not None and more is not None and none is not None
    assert a == b  # the team's order does not matter
    assert more.makespan <= a.makespan <= none.makespan


def test_no_plan_when_no_coalition_can_do_a_task() -> None:
    team = (RobotSpec.of("a", ["push"], 1.0, (0, 0)),)
    task = Task("t", "lift", frozenset({"lift"}), 1, (1.0, 1.0), 3)
    assert plan_team(team, (task,)) is None
    two = Task("u", "push", frozenset({"push"}), 2, (1.0, 1.0), 3)
    assert plan_team(team, (two,)) is None


def test_numbers_beyond_a_floats_integers_give_no_plan_and_the_planner_falls_back() -> None:
    team = (RobotSpec.of("a", ["x"], 1.0, (-1e308, -1e308)),)
    far = (Task("t", "k", frozenset(), 1, (1e308, 1e308), 3),)
    assert plan_team(team, far) is None  # an overflow, not an exception
    assert TeamPlanner("a", team, far).fallback == "no plan"
    huge = (Task("t", "k", frozenset(), 1, (1.0, 1.0), 10**400),)
    assert plan_team((RobotSpec.of("a", ["x"], 1.0, (0, 0)),), huge) is None


def test_priority_breaks_ties() -> None:
    team = (RobotSpec.of("a", ["x"], 1.0, (0, 0)),)
    low = Task("low", "k", frozenset(), 1, (0.0, 0.0), 3)
    high = Task("high", "k", frozenset(), 1, (0.0, 0.0), 3, priority=5)
    for tasks in ((low, high), (high, low)):
        plan = plan_team(team, tasks, budget=0)
        assert plan is not None and plan.route("a") == ("high", "low")


def test_soft_and_hard_dependencies_and_joint_skills_are_planned() -> None:
    team = (
        RobotSpec.of("a", ["x"], 1.0, (0, 0)),
        RobotSpec.of("b", ["y"], 1.0, (0, 0)),
        RobotSpec.of("c", ["x"], 2.0, (10, 0)),
    )
    first = Task("first", "k", frozenset(), 1, (3.0, 4.0), 5)
    joint = Task("joint", "k", frozenset(), 2, (0.0, 0.0), 2, jointcap=frozenset({"x", "y"}))
    soft = Task("soft", "k", frozenset(), 1, (10.0, 0.0), 2, soft_deps=("first",))
    hard = Task("hard", "k", frozenset(), 1, (3.0, 4.0), 1, hard_deps=("first", "joint"))
    plan = plan_team(team, (first, joint, soft, hard), overhead=0.0)
    assert plan is not None
    start = dict(zip(plan.order, plan.starts, strict=True))
    end = dict(zip(plan.order, plan.finishes, strict=True))
    coal = dict(zip(plan.order, plan.coalitions, strict=True))
    assert "b" in coal["joint"] and len(coal["joint"]) == 2  # only b holds y
    assert start["soft"] >= start["first"] + 1
    assert start["hard"] >= max(end["first"], end["joint"])


def test_strategies() -> None:
    assert check_strategy("plan") == "plan"
    with pytest.raises(ValueError, match="plan, paper"):
        check_strategy("greedy")
    mission = load_mission(CONSTRUCTION).to_spec()
    assert planner_factory("paper", mission.team, mission.tasks) is None
    make = planner_factory("plan", mission.team, mission.tasks)
    assert make is not None and isinstance(make(mission.team[0]), TeamPlanner)


def _run(path: Path, **config: object) -> tuple[object, list[TeamPlanner]]:
    mission = load_mission(path).to_spec()
    planners: list[TeamPlanner] = []

    def make(spec: RobotSpec) -> TeamPlanner:
        planners.append(TeamPlanner(spec.id, mission.team, mission.tasks))
        return planners[-1]

    result = run_sim(mission, SimConfig(max_steps=4000, **config), planner=make)  # type: ignore[arg-type]
    assert result.completed
    assert validate(mission, result.trace) == []
    return result, planners


def test_lossless_the_plan_beats_the_papers_cost() -> None:
    mission = load_mission(CONSTRUCTION).to_spec()
    paper = run_sim(mission, SimConfig(seed=1))
    plan, planners = _run(CONSTRUCTION, seed=1)
    assert plan.steps < paper.steps  # type: ignore[attr-defined]
    assert all(p.fallback is None and not p.repair_log for p in planners)


def test_a_kill_is_repaired_by_every_survivor_alike() -> None:
    _, planners = _run(CONSTRUCTION, seed=2, kills=(("r7", 40),))
    survivors = [p for p in planners if p.me != "r7"]
    assert all(p.gone == frozenset({"r7"}) and p.fallback is None for p in survivors)
    plans = {p.plan for p in survivors}
    assert len(plans) == 1  # the same repaired schedule everywhere
    (plan,) = plans
    assert plan is not None and plan.route("r7") == ()
    # the robots detected the death within a few steps of each other
    steps = [p.repair_log[0][0] for p in survivors]
    assert min(steps) > 40 and max(steps) - min(steps) <= 3


def test_a_malfunctioning_robot_is_planned_out() -> None:
    _, planners = _run(WAREHOUSE, seed=1, malfunctions=(("w3", 10),))
    # the others learn it from w3's Status (w3 itself knows only once its work fails)
    for p in planners:
        if p.me == "w3":
            continue
        assert "w3" in p.gone, p.me
        assert p.plan is not None and p.plan.route("w3") == ()


def test_under_heavy_loss_and_two_kills_the_mission_completes_valid() -> None:
    for seed in range(3):
        _run(CONSTRUCTION, seed=seed, loss=0.5, kills=(("r6", 30), ("r2", 60)))
