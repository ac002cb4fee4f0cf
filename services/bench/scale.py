"""`mrcf bench scale`: how the simulator's cost grows with the team and the mission.

Two series of generated missions (services.bench_deploy.generated_mission: three layers
of push tasks needing 1 to 3 robots, bounded fan-in of dependencies): the team grows at a
fixed 5 tasks per robot (10 to 200 robots, 50 to 1,000 tasks), and the mission grows at a
fixed 50 robots (250 to 2,000 tasks). Each size runs in a fresh process for at most
`steps` simulated steps and reports wall time per simulated step, messages sent and
deliveries per task (a directed message is one delivery, a broadcast one per recipient),
and the process's peak resident memory. The fit is the slope of log(wall time per step)
against log(robots) (1 = linear), by least squares over the team series. Teams of more
than 9 robots run the large-team protocol (targeted statuses with gossip, broadcasts
scoped to each robot's neighbourhood: see robot_agent/core/robot.py). Timings are noisy
on a shared machine: compare within one run.
"""

from __future__ import annotations

import json
import math
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from robot_agent.sim.runner import SimConfig, Simulation
from services.bench_deploy import generated_mission
from services.mission import parse_mission

TEAM_SERIES = [(10, 50), (25, 125), (50, 250), (100, 500), (200, 1000)]
TASK_SERIES = [(50, 250), (50, 500), (50, 1000), (50, 2000)]


def measure(robots: int, tasks: int, steps: int, seed: int = 1) -> dict[str, Any]:
    """One size, in the calling process (run it in a fresh one for the memory figure)."""
    spec = parse_mission(generated_mission(robots, tasks, seed)).to_spec()
    sim = Simulation(spec, SimConfig(seed=seed, loss=0.0, record_trace=False))
    start = time.perf_counter()
    while not sim.done and sim.now < steps:
        sim.step()
    wall = time.perf_counter() - start
    result = sim.result()
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "robots": robots,
        "tasks": tasks,
        "steps": sim.now,
        "completed": result.completed,
        "wall_s": round(wall, 3),
        "ms_per_step": round(wall / max(sim.now, 1) * 1e3, 3),
        "messages_per_task": round(result.messages / tasks, 1),
        "deliveries_per_task": round(result.delivered / tasks, 1),
        "peak_rss_mib": round(peak_kib / 1024, 1),
    }


def _slope(points: list[tuple[float, float]]) -> float:
    xs = [math.log(x) for x, _ in points]
    ys = [math.log(y) for _, y in points]
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum(
        (x - mx) ** 2 for x in xs
    )


def run(out: Path, steps: int) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    sizes = [*TEAM_SERIES, *TASK_SERIES]
    rows: list[dict[str, Any]] = []
    for robots, tasks in sizes:  # one fresh process per size: honest peak memory
        with ProcessPoolExecutor(max_workers=1) as pool:
            rows.append(pool.submit(measure, robots, tasks, steps).result())
    team = [r for r in rows[: len(TEAM_SERIES)]]
    mission = [r for r in rows[len(TEAM_SERIES) :]]
    report = {
        "steps_per_size": steps,
        "team_series": team,
        "task_series": mission,
        "fit": {
            "ms_per_step_vs_robots_loglog_slope": round(
                _slope([(r["robots"], r["ms_per_step"]) for r in team]), 2
            ),
            "ms_per_step_vs_tasks_loglog_slope": round(
                _slope([(r["tasks"], r["ms_per_step"]) for r in mission]), 2
            ),
        },
    }
    (out / "scale.json").write_text(json.dumps(report, indent=2) + "\n")
    _plot(report, out / "scale.png")
    return report


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    team, mission = report["team_series"], report["task_series"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, key, label in zip(
        axes,
        ("ms_per_step", "deliveries_per_task", "peak_rss_mib"),
        ("wall time per step (ms)", "deliveries per task", "peak memory (MiB)"),
        strict=True,
    ):
        ax.plot([r["robots"] for r in team], [r[key] for r in team], "o-", label="5 tasks/robot")
        ax.set_xlabel("robots (5 tasks per robot)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if key == "ms_per_step":
            ax.set_xscale("log")
            ax.set_yscale("log")
            r0 = team[0]
            xs = [r["robots"] for r in team]
            ax.plot(xs, [r0["ms_per_step"] * x / r0["robots"] for x in xs], "--", label="linear")
            ax.plot(
                xs,
                [r0["ms_per_step"] * (x / r0["robots"]) ** 2 for x in xs],
                ":",
                label="quadratic",
            )
            ax.legend(fontsize=8)
    axes[0].set_title(
        f"slope {report['fit']['ms_per_step_vs_robots_loglog_slope']} (log-log)", fontsize=9
    )
    fig.suptitle(
        f"simulator scaling, first {report['steps_per_size']} steps; at 50 robots, "
        f"2,000 tasks: {mission[-1]['ms_per_step']} ms/step",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
