"""The MRTA makespan planner (robot_agent/core/domains/mrta.py): its schedule, and
missions driven by MrtaPlanner in the simulator, checked by the trace validator."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robot_agent.core.domains.makespan import TeamPlan, greedy_makespan, plan_makespan
from robot_agent.core.domains.mrta import MrtaPlanner
from robot_agent.core.messages import Command
from robot_agent.core.model import MissionSpec, RobotSpec, Task, covers
from robot_agent.executor import KinematicExecutor
from robot_agent.sim.runner import SimConfig, Simulation
from services.lab.bench.instances import BENCH_DIR, MrtaInstance, read_mrta
from services.lab.bench.mrta import mrta_mission, mrta_planner, run_mrta
from services.lab.validator import validate
from services.protocol.mission import load_mission

ROOT = Path(__file__).resolve().parent.parent
NAMES = ["000000", "000001", "000002"]
OVERHEAD = 6.0


def _inst(name: str) -> MrtaInstance:
    return read_mrta(BENCH_DIR / "mrta-precedence" / f"problem_instance_1p_{name}.json")


def _plan(inst: MrtaInstance) -> tuple[MissionSpec, TeamPlan]:
    mission = mrta_mission(inst)
    plan = plan_makespan(mission.team, mission.tasks, inst.locations[-1], OVERHEAD)
    assert plan is not None
    return mission, plan


def _check_schedule(mission: MissionSpec, plan: TeamPlan, end: tuple[float, float]) -> None:
    """Recompute the schedule from its routes and coalitions, independently of the planner."""
    tasks = {t.id: t for t in mission.tasks}
    robots = {r.id: r for r in mission.team}
    assert sorted(plan.order) == sorted(tasks), "every task exactly once"
    start = dict(zip(plan.order, plan.starts, strict=True))
    finish = dict(zip(plan.order, plan.finishes, strict=True))
    for tid, members in zip(plan.order, plan.coalitions, strict=True):
        t = tasks[tid]
        assert len(set(members)) == len(members) == t.reqno, tid
        assert all(robots[r].can_do(t) for r in members), tid
        assert covers([robots[r].capabilities for r in members], t.jointcap), tid
        assert finish[tid] == start[tid] + t.work
        for r in members:
            assert tid in plan.route(r)
        for d in t.hard_deps:  # precedence
            assert start[tid] >= finish[d] + OVERHEAD, (d, tid)
        assert plan.order.index(tid) > max((plan.order.index(d) for d in t.hard_deps), default=-1)
    # sync: a task starts once its last member arrived; routes follow the placement order
    free = {r: 0.0 for r in robots}
    pos = {r: robots[r].start for r in robots}
    for tid, members in zip(plan.order, plan.coalitions, strict=True):
        t = tasks[tid]
        arrive = max(
            free[r] + math.ceil(math.dist(pos[r], t.location) / robots[r].speed - 1e-9)
            for r in members
        )
        release = max([free[r] for r in members] + [finish[d] for d in t.hard_deps])
        assert start[tid] == max(arrive, release + OVERHEAD), tid
        for r in members:
            free[r], pos[r] = finish[tid], t.location
    for r, route in plan.routes:
        assert list(route) == [t for t in plan.order if r in plan.coalitions[plan.order.index(t)]]
    makespan = max(free[r] + math.dist(pos[r], end) / robots[r].speed for r in robots)
    assert makespan == pytest.approx(plan.makespan)


@pytest.mark.parametrize("name", NAMES)
def test_plan_is_valid_exact_and_beats_greedy(name: str) -> None:
    inst = _inst(name)
    plan_makespan.cache_clear()
    t0 = time.perf_counter()
    mission, plan = _plan(inst)
    assert time.perf_counter() - t0 < 2.0
    _check_schedule(mission, plan, inst.locations[-1])
    assert plan.exact
    greedy = greedy_makespan(mission.team, mission.tasks, inst.locations[-1], OVERHEAD)
    assert greedy is not None and plan.makespan <= greedy
    assert inst.optimum is not None and plan.makespan >= inst.optimum  # a sanity bound


def test_plan_is_deterministic_and_cached() -> None:
    inst = _inst("000001")
    plan_makespan.cache_clear()
    _, a = _plan(inst)
    _, b = _plan(inst)
    assert a is b  # cached: the robots of one simulation plan once
    plan_makespan.cache_clear()
    _, c = _plan(inst)
    assert c == a
    script = (
        "import sys; from services.lab.bench.instances import read_mrta;"
        "from services.lab.bench.mrta import mrta_mission;"
        "from robot_agent.core.domains.makespan import plan_makespan;"
        "i = read_mrta(sys.argv[1]); m = mrta_mission(i);"
        "print(plan_makespan(m.team, m.tasks, i.locations[-1]))"
    )
    path = str(BENCH_DIR / "mrta-precedence" / "problem_instance_1p_000001.json")
    outs = {
        subprocess.run(
            [sys.executable, "-c", script, path],
            env={**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(ROOT)},
            capture_output=True,
            text=True,
            check=True,
            cwd=ROOT,
        ).stdout
        for seed in ("1", "2")
    }
    assert len(outs) == 1 and "TeamPlan" in outs.pop()


def test_local_search_plan_on_a_larger_mission() -> None:
    spec = load_mission(ROOT / "missions" / "construction-9.json").to_spec()
    plan = plan_makespan(spec.team, spec.tasks, None)
    assert plan is not None and not plan.exact  # 16 tasks: beyond the exact search
    assert sorted(plan.order) == sorted(t.id for t in spec.tasks)
    greedy = greedy_makespan(spec.team, spec.tasks, None)
    assert greedy is not None and plan.makespan <= greedy


def test_no_plan_means_construction_cost() -> None:
    team = (RobotSpec("a", frozenset({"x"}), 1.0, (0.0, 0.0)),)
    task = Task("t", "j", frozenset(), 1, (3.0, 4.0), 2, jointcap=frozenset({"x", "y"}))
    assert plan_makespan(team, (task,), None) is None
    p = MrtaPlanner("a", team, (task,))
    assert p.fallback == "no plan"


def _sim(
    inst: MrtaInstance, loss: float, seed: int = 0, **faults: tuple[tuple[str, int], ...]
) -> tuple[Simulation, MissionSpec]:
    mission = mrta_mission(inst)
    cfg = SimConfig(seed=seed, loss=loss, max_steps=5000, **faults)  # type: ignore[arg-type]
    sim = Simulation(mission, cfg, planner=mrta_planner(inst, mission))
    while not sim.done and sim.now < cfg.max_steps:
        sim.step()
    return sim, mission


def _fallbacks(sim: Simulation) -> dict[str, str]:
    out = {}
    for rid, core in sim.cores.items():
        assert isinstance(core.planner, MrtaPlanner)
        if core.planner.fallback is not None:
            out[rid] = core.planner.fallback
    return out


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_planned_mission_completes_valid(name: str, loss: float) -> None:
    inst = _inst(name)
    for seed in (0, 1):
        r = run_mrta(inst, seed=seed, loss=loss)
        assert r["valid"], r["violations"]
        assert r["planner"] == "mrta"


def test_planned_mission_follows_the_plan() -> None:
    sim, mission = _sim(_inst("000000"), 0.3, seed=2)
    res = sim.result()
    assert res.completed and not validate(mission, res.trace)
    assert _fallbacks(sim) == {}
    plan = next(iter(sim.cores.values())).planner
    assert isinstance(plan, MrtaPlanner) and plan.plan is not None
    coalition = dict(zip(plan.plan.order, plan.plan.coalitions, strict=True))
    counted = {}
    for ev in res.trace:
        if ev["ev"] == "work" and ev["counted"]:
            counted[ev["task"]] = tuple(sorted(ev["counted"]))
    assert counted == coalition


def test_planner_beats_the_construction_cost() -> None:
    inst = _inst("000001")
    planned = run_mrta(inst, planner="mrta")
    plain = run_mrta(inst, planner="construction")
    assert planned["valid"] and plain["valid"]
    assert plain["planner"] == "construction"
    assert planned["makespan"] < plain["makespan"]


@pytest.mark.parametrize("name", ["000001", "000002"])  # r2's skills are covered by others
def test_robot_killed_mid_mission_falls_back_and_completes(name: str) -> None:
    for loss, seed in ((0.0, 0), (0.3, 1)):
        sim, mission = _sim(_inst(name), loss, seed, kills=(("r2", 150),))
        res = sim.result()
        assert res.completed and not validate(mission, res.trace)
        fb = _fallbacks(sim)
        assert set(fb) >= {"r0", "r1"}, fb


def test_malfunction_falls_back_and_completes() -> None:
    sim, mission = _sim(_inst("000002"), 0.3, malfunctions=(("r2", 50),))
    res = sim.result()
    assert res.completed and not validate(mission, res.trace)
    assert "malfunctions" in _fallbacks(sim).get("r0", "")


def test_standby_moves_without_executing() -> None:
    spec = RobotSpec("a", frozenset(), 1.0, (0.0, 0.0))
    ex = KinematicExecutor(spec)
    ex.apply(Command(None, (0.0, 2.0)))
    assert ex.position == (0.0, 1.0) and not ex.executing and ex.at_site() is None
    ex.apply(Command(None, (0.0, 2.0)))
    ex.apply(Command(None, (0.0, 2.0)))
    assert ex.position == (0.0, 2.0) and not ex.executing and ex.at_site() is None
    ex.apply(Command("t", (0.0, 2.0), execute=True))
    assert ex.executing and ex.at_site() == "t"
