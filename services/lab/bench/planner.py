"""`mrcf bench planner`: how long the plan strategy's solver takes, and what more search buys.

Rules:
- Missions: the generated missions of `bench scale` (`bench_deploy.generated_mission`,
  seed 1) at each (robots, tasks) size, on a field of constant density
  (`scale.dense_side`), plus the shipped missions.
- Each size is planned with `schedule.plan_team` at search budgets 0 (the construction
  alone), the default, and 4x the default (anytime: more search, never worse). Time is
  process CPU time, the fastest of `rounds` runs in this process, so another process on a
  shared machine adds little; compare sizes within one run.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from robot_agent.core.plan.schedule import DEFAULT_BUDGET, plan_team
from services.lab.bench.scale import dense_side
from services.lab.bench_deploy import generated_mission
from services.protocol.mission import load_mission, parse_mission

SIZES = [(10, 50), (50, 250), (100, 1000), (200, 2000)]
BUDGETS = (0, DEFAULT_BUDGET, 4 * DEFAULT_BUDGET)
MISSIONS = ("missions/construction-9.json", "missions/warehouse-5.json")


def _timed(robots: Any, tasks: Any, budget: int, rounds: int) -> tuple[float, float]:
    best = float("inf")
    makespan = float("nan")
    for _ in range(rounds):
        t0 = time.process_time()
        plan = plan_team(robots, tasks, budget=budget)
        best = min(best, time.process_time() - t0)
        if plan is None:
            raise ValueError("the mission has no plan")
        makespan = plan.makespan
    return best, makespan


def run(root: Path, sizes: list[tuple[int, int]] = SIZES, rounds: int = 3) -> list[dict[str, Any]]:
    specs = [
        (f"generated-{r}x{t}", parse_mission(generated_mission(r, t, 1, dense_side(r))).to_spec())
        for r, t in sizes
    ]
    specs += [(Path(m).stem, load_mission(root / m).to_spec()) for m in MISSIONS]
    rows = []
    for name, spec in specs:
        row: dict[str, Any] = {"mission": name, "robots": len(spec.team), "tasks": len(spec.tasks)}
        for budget in BUDGETS:
            cpu, makespan = _timed(spec.team, spec.tasks, budget, rounds)
            row[f"cpu_s@{budget}"] = round(cpu, 4)
            row[f"makespan@{budget}"] = makespan
        rows.append(row)
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    head = ["mission", "robots", "tasks"]
    for b in BUDGETS:
        head += [f"CPU s (budget {b:,})", f"planned makespan (budget {b:,})"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["mission"], str(r["robots"]), str(r["tasks"])]
        for b in BUDGETS:
            cells += [f"{r[f'cpu_s@{b}']:.3f}", f"{r[f'makespan@{b}']:g}"]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)
