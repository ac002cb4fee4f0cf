"""`mrcf bench scale`: how the simulator's cost grows with the team and the mission.

Generated missions (services.lab.bench_deploy.generated_mission: three layers of push tasks
needing 1 to 3 robots, bounded fan-in of dependencies), in five series:
- team, constant density: 10 to 200 robots at 5 tasks per robot, on a field that grows
  with the team (100 x 100 for 10 robots; side x sqrt(robots / 10)), so each robot has
  as many robots and tasks around it at every size;
- team, fixed field: the same teams and missions crowded on one 100 x 100 field;
- mission: 50 robots, 250 to 2,000 tasks, on the 100 x 100 field;
- team, constant density, whole missions: the first series run to completion (at most
  WHOLE_MAX_STEPS), end game included, where few tasks are left for many robots;
- control: as many robots as the first series, but in independent 10-robot missions
  (50 tasks on a 100 x 100 field each, seeds 1, 2, ...) stepped in turn in one process.
  Each robot does the work of a 10-robot team at every size, so what growth this series
  shows is the process's (a larger working set: memory caches, the allocator), not
  coordination work growing with the team.
Each size runs for at most `steps` simulated steps (the first three series and the
control) or to the end, once per round in a fresh process (an honest peak memory), in
ROUNDS rounds over all sizes: the fastest round counts, and every round's wall time is
kept (`wall_s_rounds`). A shared machine only ever adds time, in bursts that can last
seconds: a size timed several times in a row can lose all its runs to one burst, rounds
spread them. It reports wall time per simulated step and per robot-step, messages sent
and deliveries per task and per robot-step (a directed message is one delivery, a
broadcast one per recipient), and the process's peak resident memory. The fits are
least-squares slopes of log(wall time per step) against log(robots) or log(tasks)
(1 = linear), from the fastest round of each size; `fit_rounds` holds the same fits
from each round alone, whose spread shows the machine's noise.
Teams of more than 9 robots run the large-team protocol (see robot_agent/core/robot.py).
Timings are noisy on a shared machine: compare within one run.
"""

from __future__ import annotations

import json
import math
import resource
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from robot_agent.core.strategy import STRATEGIES, planner_factory
from robot_agent.sim.runner import SimConfig, Simulation
from services.lab.bench_deploy import generated_mission
from services.protocol.mission import parse_mission

TEAM_SERIES = [(10, 50), (25, 125), (50, 250), (100, 500), (200, 1000)]
TASK_SERIES = [(50, 250), (50, 500), (50, 1000), (50, 2000)]
FIELD = 100.0  # side of the field of the fixed-field series, and of 10 robots
ROUNDS = 3  # timed runs per size, one per round; the fastest counts
WHOLE_MAX_STEPS = 5000


def dense_side(robots: int) -> float:
    """The field side that keeps 10 robots per FIELD x FIELD."""
    return round(FIELD * math.sqrt(robots / 10), 1)


def measure(
    robots: int,
    tasks: int,
    steps: int,
    seed: int = 1,
    side: float = FIELD,
    strategy: str = "paper",
) -> dict[str, Any]:
    """One size, in the calling process (run it in a fresh one for the memory figure).
    `strategy` (robot_agent.core.strategy): "paper" (no planner) or "plan"; building the
    cores (and their planners) is timed apart, as `setup_s`."""
    spec = parse_mission(generated_mission(robots, tasks, seed, side=side)).to_spec()

    t0 = time.perf_counter()
    planner = planner_factory(strategy, spec.team, spec.tasks)
    sim = Simulation(spec, SimConfig(seed=seed, loss=0.0, record_trace=False), planner=planner)
    setup = time.perf_counter() - t0
    start = time.perf_counter()
    while not sim.done and sim.now < steps:
        sim.step()
    wall = time.perf_counter() - start
    result = sim.result()
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    robot_steps = max(sim.now, 1) * robots
    return {
        "robots": robots,
        "tasks": tasks,
        "side": side,
        "strategy": strategy,
        "setup_s": round(setup, 3),
        "steps": sim.now,
        "completed": result.completed,
        "wall_s": round(wall, 3),
        "ms_per_step": round(wall / max(sim.now, 1) * 1e3, 3),
        "us_per_robot_step": round(wall / robot_steps * 1e6, 1),
        "messages_per_task": round(result.messages / tasks, 1),
        "deliveries_per_task": round(result.delivered / tasks, 1),
        "deliveries_per_robot_step": round(result.delivered / robot_steps, 2),
        # completions a robot learnt (heard of or saw) per step: every robot learns every
        # completion, so this grows with the team
        "learnt_per_robot_step": round(
            sum(len(c.achieved) for c in sim.cores.values()) / robot_steps, 2
        ),
        "peak_rss_mib": round(peak_kib / 1024, 1),
    }


def measure_side_by_side(robots: int, steps: int) -> dict[str, Any]:
    """The control: robots / 10 independent 10-robot missions, stepped in turn."""
    teams = max(1, robots // 10)
    sims = [
        Simulation(
            parse_mission(generated_mission(10, 50, seed, side=FIELD)).to_spec(),
            SimConfig(seed=seed, loss=0.0, record_trace=False),
        )
        for seed in range(1, teams + 1)
    ]
    start = time.perf_counter()
    for _ in range(steps):
        for sim in sims:
            if not sim.done:
                sim.step()
    wall = time.perf_counter() - start
    robot_steps = sum(sim.now for sim in sims) * 10
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "robots": teams * 10,
        "tasks": teams * 50,
        "teams": teams,
        "steps": steps,
        "wall_s": round(wall, 3),
        "ms_per_step": round(wall / steps * 1e3, 3),
        "us_per_robot_step": round(wall / max(robot_steps, 1) * 1e6, 1),
        "peak_rss_mib": round(peak_kib / 1024, 1),
    }


def _slope(points: list[tuple[float, float]]) -> float:
    xs = [math.log(x) for x, _ in points]
    ys = [math.log(y) for _, y in points]
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum(
        (x - mx) ** 2 for x in xs
    )


Plan = dict[str, list[tuple[Callable[..., dict[str, Any]], tuple[Any, ...]]]]


def _timed(plan: Plan, rounds: int) -> dict[str, list[dict[str, Any]]]:
    """Every job of `plan` once per round, each in a fresh process: per series, the
    fastest round's row of each size with every round's wall time (`wall_s_rounds`)."""
    best: dict[tuple[str, int], dict[str, Any]] = {}
    walls: dict[tuple[str, int], list[float]] = {}
    for n in range(1, max(1, rounds) + 1):
        for name, jobs in plan.items():
            for i, (fn, args) in enumerate(jobs):
                with ProcessPoolExecutor(max_workers=1) as pool:  # fresh: honest peak memory
                    row = pool.submit(fn, *args).result()
                print(json.dumps({"round": n, "series": name, **row}), flush=True)
                key = (name, i)
                walls.setdefault(key, []).append(row["wall_s"])
                if key not in best or row["wall_s"] < best[key]["wall_s"]:
                    best[key] = row
    return {
        name: [{**best[(name, i)], "wall_s_rounds": walls[(name, i)]} for i in range(len(jobs))]
        for name, jobs in plan.items()
    }


def _fit(rows: list[dict[str, Any]], x: str) -> float:
    return round(_slope([(r[x], r["ms_per_step"]) for r in rows]), 2)


def _fit_round(rows: list[dict[str, Any]], x: str, n: int) -> float:
    # steps are the same in every round (seeded): a round's time per step is its own
    return round(_slope([(r[x], r["wall_s_rounds"][n] / r["steps"]) for r in rows]), 2)


def _with_fits(report: dict[str, Any], fits: dict[str, tuple[str, str]]) -> None:
    """Add to `report` each fit of `fits` (name -> series, x), from the fastest rounds
    (`fit`) and from each round alone (`fit_rounds`)."""
    report["fit"] = {k: _fit(report[name], x) for k, (name, x) in fits.items()}
    # The same fits from each round alone: their spread is the machine's noise, which
    # the fastest-of-rounds fit hides.
    report["fit_rounds"] = {
        k: [_fit_round(report[name], x, n) for n in range(report["rounds"])]
        for k, (name, x) in fits.items()
    }


def run_larger(out: Path, sizes: list[int], steps: int, rounds: int = 2) -> dict[str, Any]:
    """`mrcf bench scale --robots ...`: only the constant-density series, at the team
    sizes given (beyond the standard 10 to 200, e.g. 200,400,800), with its fit. Writes
    scale_larger.json and scale_larger.png."""
    out.mkdir(parents=True, exist_ok=True)
    plan: Plan = {
        "team_series": [(measure, (r, 5 * r, steps, 1, dense_side(r))) for r in sizes],
    }
    report: dict[str, Any] = {"steps_per_size": steps, "rounds": max(1, rounds)}
    report |= _timed(plan, rounds)
    _with_fits(report, {"ms_per_step_vs_robots_loglog_slope": ("team_series", "robots")})
    (out / "scale_larger.json").write_text(json.dumps(report, indent=2) + "\n")
    _plot_larger(report, out / "scale_larger.png")
    return report


def run_strategies(out: Path, steps: int, rounds: int, which: str = "both") -> dict[str, Any]:
    """`mrcf bench scale --strategy plan|paper|both`: the constant-density team series
    (10 to 200 robots) and the mission series (50 robots, 250 to 2,000 tasks) with each
    strategy, wall time per robot-step side by side (`us_per_robot_step`), with the fits.
    Writes scale_strategies.json and scale_strategies.png."""
    out.mkdir(parents=True, exist_ok=True)
    chosen = STRATEGIES if which == "both" else (which,)
    plan: Plan = {}
    fits: dict[str, tuple[str, str]] = {}
    for s in chosen:
        plan[f"team_series_{s}"] = [
            (measure, (r, t, steps, 1, dense_side(r), s)) for r, t in TEAM_SERIES
        ]
        plan[f"task_series_{s}"] = [(measure, (r, t, steps, 1, FIELD, s)) for r, t in TASK_SERIES]
        fits[f"ms_per_step_vs_robots_loglog_slope_{s}"] = (f"team_series_{s}", "robots")
        fits[f"ms_per_step_vs_tasks_loglog_slope_{s}"] = (f"task_series_{s}", "tasks")
    report: dict[str, Any] = {"steps_per_size": steps, "rounds": max(1, rounds)}
    report |= _timed(plan, rounds)
    _with_fits(report, fits)
    report["us_per_robot_step"] = {
        series: {
            f"{r['robots']}x{r['tasks']}": {
                s: report[f"{series}_{s}"][i]["us_per_robot_step"] for s in chosen
            }
            for i, r in enumerate(report[f"{series}_{chosen[0]}"])
        }
        for series in ("team_series", "task_series")
    }
    (out / "scale_strategies.json").write_text(json.dumps(report, indent=2) + "\n")
    _plot_strategies(report, chosen, out / "scale_strategies.png")
    return report


def _plot_strategies(report: dict[str, Any], chosen: tuple[str, ...], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, (series, x) in zip(
        axes, (("team_series", "robots"), ("task_series", "tasks")), strict=True
    ):
        for s in chosen:
            rows = report[f"{series}_{s}"]
            ax.plot([r[x] for r in rows], [r["us_per_robot_step"] for r in rows], "o-", label=s)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(x)
        ax.set_ylabel("wall time per robot-step (µs)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"plan beside paper, first {report['steps_per_size']} steps", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(out: Path, steps: int, rounds: int = ROUNDS) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    plan: Plan = {
        "team_series": [(measure, (r, t, steps, 1, dense_side(r))) for r, t in TEAM_SERIES],
        "team_series_fixed_field": [(measure, (r, t, steps, 1, FIELD)) for r, t in TEAM_SERIES],
        "task_series": [(measure, (r, t, steps, 1, FIELD)) for r, t in TASK_SERIES],
        "team_series_whole_mission": [
            (measure, (r, t, WHOLE_MAX_STEPS, 1, dense_side(r))) for r, t in TEAM_SERIES
        ],
        "control_side_by_side": [(measure_side_by_side, (r, steps)) for r, _ in TEAM_SERIES],
    }
    report: dict[str, Any] = {
        "steps_per_size": steps,
        "whole_max_steps": WHOLE_MAX_STEPS,
        "rounds": max(1, rounds),
    }
    report |= _timed(plan, rounds)
    fits = {
        "ms_per_step_vs_robots_loglog_slope": ("team_series", "robots"),
        "ms_per_step_vs_robots_fixed_field_loglog_slope": ("team_series_fixed_field", "robots"),
        "ms_per_step_vs_tasks_loglog_slope": ("task_series", "tasks"),
        "ms_per_step_vs_robots_whole_mission_loglog_slope": (
            "team_series_whole_mission",
            "robots",
        ),
        "ms_per_step_vs_robots_control_side_by_side_loglog_slope": (
            "control_side_by_side",
            "robots",
        ),
    }
    _with_fits(report, fits)
    (out / "scale.json").write_text(json.dumps(report, indent=2) + "\n")
    _plot(report, out / "scale.png")
    return report


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dense, crowded = report["team_series"], report["team_series_fixed_field"]
    whole = report["team_series_whole_mission"]
    control = report["control_side_by_side"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    xs = [r["robots"] for r in dense]
    panels = (
        ("ms_per_step", "wall time per step (ms)"),
        ("deliveries_per_robot_step", "deliveries per robot per step"),
        ("peak_rss_mib", "peak memory (MiB)"),
    )
    for ax, (key, label) in zip(axes, panels, strict=True):
        ax.plot(xs, [r[key] for r in dense], "o-", label="constant density")
        ax.plot(xs, [r[key] for r in crowded], "s-", label="fixed 100 x 100 field")
        ax.plot(xs, [r[key] for r in whole], "^-", label="constant density, whole mission")
        if key in control[0]:  # its own sizes: whole 10-robot missions (20 for 25)
            ax.plot(
                [r["robots"] for r in control],
                [r[key] for r in control],
                "x--",
                label="control: 10-robot missions",
            )
        ax.set_xlabel("robots (5 tasks per robot)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax = axes[0]
    ax.set_xscale("log")
    ax.set_yscale("log")
    r0 = dense[0]
    ax.plot(xs, [r0["ms_per_step"] * x / r0["robots"] for x in xs], "--", label="linear")
    ax.plot(xs, [r0["ms_per_step"] * (x / r0["robots"]) ** 2 for x in xs], ":", label="quadratic")
    ax.legend(fontsize=8)
    f = report["fit"]
    ax.set_title(
        f"log-log slope {f['ms_per_step_vs_robots_loglog_slope']} (constant density), "
        f"{f['ms_per_step_vs_robots_fixed_field_loglog_slope']} (fixed field),\n"
        f"{f['ms_per_step_vs_robots_whole_mission_loglog_slope']} (whole mission), "
        f"{f['ms_per_step_vs_robots_control_side_by_side_loglog_slope']} (control)",
        fontsize=8,
    )
    mission = report["task_series"]
    fig.suptitle(
        f"simulator scaling, first {report['steps_per_size']} steps or whole missions; "
        f"50 robots with 250 to 2,000 tasks: {mission[0]['ms_per_step']} to "
        f"{mission[-1]['ms_per_step']} ms/step "
        f"(slope {f['ms_per_step_vs_tasks_loglog_slope']})",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_larger(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["team_series"]
    xs = [r["robots"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    panels = (
        ("us_per_robot_step", "wall time per robot-step (µs)"),
        ("learnt_per_robot_step", "completions learnt per robot-step"),
    )
    for ax, (key, label) in zip(axes, panels, strict=True):
        ax.plot(xs, [r[key] for r in rows], "o-")
        ax.set_xscale("log")
        ax.set_xticks(xs, [str(x) for x in xs])
        ax.minorticks_off()
        ax.set_xlabel("robots (5 tasks per robot, constant density)")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"larger teams, first {report['steps_per_size']} steps: log-log slope of time per"
        f" step {report['fit']['ms_per_step_vs_robots_loglog_slope']}",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
