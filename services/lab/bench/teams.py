"""`mrcf bench teams`: completion, validity and mission steps of large teams under faults.

Generated missions (services.lab.bench_deploy.generated_mission, 5 tasks per robot, one
mission per team size, seed MISSION_SEED) on a 100 x 100 field, for each team size, loss
and seed: robot r3 is killed at step KILL_STEP when the loss is above 0. Every run's trace
goes through the validator. Per cell it reports how many runs completed, the invariant
violations, the median steps and messages per task, and each seed's steps. This is the
large-team protocol's quality check next to `mrcf bench scale`'s cost check.
"""

from __future__ import annotations

import statistics
from typing import Any

from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.bench_deploy import generated_mission
from services.lab.validator import validate
from services.protocol.mission import parse_mission

MISSION_SEED = 7
KILL_STEP = 80
MAX_STEPS = 8_000


def cell(robots: int, loss: float, seeds: int) -> dict[str, Any]:
    """One team size at one loss, over seeds 0 .. seeds - 1."""
    tasks = robots * 5
    spec = parse_mission(generated_mission(robots, tasks, seed=MISSION_SEED)).to_spec()
    steps: list[int] = []
    per_task: list[float] = []
    completed = violations = 0
    for seed in range(seeds):
        kills = (("r3", KILL_STEP),) if loss > 0 else ()
        res = run_sim(spec, SimConfig(seed=seed, loss=loss, kills=kills, max_steps=MAX_STEPS))
        violations += len(validate(spec, res.trace))
        completed += res.completed
        steps.append(res.steps)
        per_task.append(res.messages / tasks)
    return {
        "robots": robots,
        "tasks": tasks,
        "loss": loss,
        "killed": 1 if loss > 0 else 0,
        "runs": seeds,
        "completed": completed,
        "violations": violations,
        "median_steps": statistics.median(steps),
        "steps": steps,
        "median_messages_per_task": round(statistics.median(per_task), 1),
    }


def run(robots: list[int], losses: list[float], seeds: int) -> list[dict[str, Any]]:
    return [cell(r, loss, seeds) for r in robots for loss in losses]
