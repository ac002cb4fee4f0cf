"""The MRTA precedence benchmark as an mrcf mission with joint-skill coalition tasks.

Rules:
- Skill s becomes capability `k{s}`; robot r becomes `r{r}` starting at the start depot
  (task 0's location), speed 1 (T_t is the Euclidean distance between task locations).
- Task k (1..n-2) becomes `t{k}`: jointcap = its required skills, reqcap empty, reqno =
  the size of the smallest sub-team covering them, work = T_e rounded up (steps),
  hard_deps = the tasks that must finish before it (precedence [i, k]).
- Makespan (the benchmark's: all robots back at the end depot): for each robot, the step
  after its last work step plus its travel time from there to the end depot (a robot that
  never worked goes straight there), the maximum over robots. Steps include mrcf's
  coordination overhead (auction windows, one-step message delay).
- Each robot plans with `robot_agent.core.domains.mrta.MrtaPlanner`: the team schedule
  minimising that makespan (robots pre-position at their next task's site); with
  `planner="construction"` the robots use the plain construction cost instead.
"""

from __future__ import annotations

import math
import time
from typing import Any

from robot_agent.core.domains.mrta import MrtaPlanner
from robot_agent.core.model import MissionSpec, RobotSpec, Task
from robot_agent.sim.runner import PlannerFactory, SimConfig, run_sim
from services.lab.bench.instances import MrtaInstance
from services.lab.bench.mrta_solvers import minimal_covers
from services.lab.validator import validate


def min_cover(inst: MrtaInstance, need: frozenset[int]) -> int:
    """The size of the smallest sub-team that jointly holds `need`."""
    covers = minimal_covers(inst, need)
    if not covers:
        raise ValueError(f"skills {sorted(need)} cannot be covered by the team")
    return min(len(c) for c in covers)


def mrta_mission(inst: MrtaInstance) -> MissionSpec:
    n = inst.n_tasks
    preds: dict[int, list[int]] = {}
    for i, j in inst.precedence:
        preds.setdefault(j, []).append(i)
    tasks = tuple(
        Task(
            id=f"t{k}",
            kind="mrta",
            reqcap=frozenset(),
            reqno=min_cover(inst, inst.required[k]) if inst.required[k] else 1,
            location=inst.locations[k],
            work=max(1, math.ceil(inst.exec_time[k])),
            hard_deps=tuple(f"t{i}" for i in sorted(preds.get(k, []))),
            jointcap=frozenset(f"k{s}" for s in inst.required[k]),
        )
        for k in range(1, n - 1)
    )
    team = tuple(
        RobotSpec(f"r{r}", frozenset(f"k{s}" for s in sk), 1.0, inst.locations[0])
        for r, sk in enumerate(inst.skills)
    )
    return MissionSpec(inst.name, tasks, team)


def mrta_planner(inst: MrtaInstance, mission: MissionSpec) -> PlannerFactory:
    """Each robot's `MrtaPlanner` over the whole team, to the end depot."""
    end = inst.locations[-1]

    def planner(spec: RobotSpec) -> MrtaPlanner:
        return MrtaPlanner(spec.id, mission.team, mission.tasks, end)

    return planner


def run_mrta(
    inst: MrtaInstance,
    seed: int = 0,
    loss: float = 0.0,
    planner: str = "mrta",
    kills: tuple[tuple[str, int], ...] = (),
) -> dict[str, Any]:
    """One simulated run; `planner="construction"` runs without the planner (the plain
    construction cost), for comparison."""
    if planner not in ("mrta", "construction"):
        raise ValueError(f"unknown planner {planner!r}")
    mission = mrta_mission(inst)
    factory = mrta_planner(inst, mission) if planner == "mrta" else None
    t0 = time.perf_counter()
    cfg = SimConfig(seed=seed, loss=loss, kills=kills, max_steps=20000)
    res = run_sim(mission, cfg, planner=factory)
    wall = time.perf_counter() - t0
    violations = [str(v) for v in validate(mission, res.trace)]
    end = inst.locations[-1]
    last: dict[str, tuple[int, tuple[float, float]]] = {r.id: (0, r.start) for r in mission.team}
    tasks = {t.id: t for t in mission.tasks}
    for ev in res.trace:
        if ev.get("ev") == "work":
            for r in ev["robots"]:
                last[str(r)] = (int(ev["step"]) + 1, tasks[str(ev["task"])].location)
    makespan = max(s + math.hypot(p[0] - end[0], p[1] - end[1]) for s, p in last.values())
    ref = inst.optimum
    return {
        "instance": inst.name,
        "planner": planner,
        "seed": seed,
        "loss": loss,
        "makespan": round(makespan, 2),
        "valid": res.completed and not violations,
        "violations": violations[:10],
        "reference": ref,
        "ratio": round(makespan / ref, 4) if ref else None,
        "steps": res.steps,
        "wall_s": round(wall, 3),
    }
