"""The paper's experiment grid: seeded simulator runs over message loss x robot failures.

Rules:
- A run is one `run_sim` call, fixed by (mission, strategy, seed, loss, failures). Seeds
  are listed explicitly; `seeds=N` means seeds 0..N-1.
- Every run of a grid uses one strategy (`robot_agent.core.strategy.strategy_of`): the
  one asked for, else the mission's `params.strategy`, else DEFAULT_STRATEGY. "paper"
  passes no planner to `run_sim`; each run builds its own planners.
- Per seed, the lossless run with no failures goes first: its step count fixes the failure
  schedule of every other cell of that seed, and its result is reused for the (0.0, 0)
  cell instead of being simulated twice.
- `failure_schedule` is a pure function of (team, seed, failures, lossless steps): it kills
  `failures` distinct robots, sampled from the sorted robot ids by
  `random.Random(f"failures:{seed}")`, each at a step drawn uniformly from
  [1, max(1, lossless_steps // 2)] (the first half of the lossless run). The same seed
  kills the same robots at the same steps at every loss rate, so loss cells are comparable.
- Every run records its trace and is checked by `services.lab.validator.validate`; only the
  violation count and the first few messages are kept, the trace is dropped (memory).
- `run_grid` runs seeds in parallel processes; its records are ordered by seed (as given),
  then failures, then loss (as given), whatever the completion order.
- Statistics (median, mean, p10, p90; numpy's linear percentiles) are over completed runs
  only; a setting with no completed run has `None` statistics. `violations`,
  `deadline_misses` and `lateness` (`robot_agent/sim/runner.py`) count all runs.
- `write_results(grid, DIR)` writes DIR/results.json (with the strategy), DIR/results.csv
  (one row per run), DIR/steps.png (paper Figure 3) and DIR/active_time.png (Figure 4).
"""

from __future__ import annotations

import csv
import json
import os
import random
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from robot_agent.core.model import DEFAULT_STRATEGY, MissionSpec, Strategy
from robot_agent.core.strategy import planner_factory, strategy_of
from robot_agent.sim.runner import SimConfig, SimResult, run_sim

#: The per-run measures that get median/mean/p10/p90 statistics, in output order.
MEASURES = ("steps", "active_time", "messages", "warnings")
#: Statistics kept per measure internally (plots use p10); results.json keeps JSON_STATS.
STATS = ("median", "mean", "p10", "p90")
JSON_STATS = ("median", "mean", "p90")
#: Columns of results.csv, one row per run.
CSV_COLUMNS = (
    "seed",
    "loss",
    "failures",
    "completed",
    "steps",
    "active_time",
    "messages",
    "warnings",
    "violations",
    "deadline_misses",
    "lateness",
)
#: How many violation messages a record keeps (the count is always exact).
MAX_VIOLATION_MESSAGES = 3

Setting = dict[str, Any]


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid for one seed."""

    mission_path: str
    seed: int
    loss: float
    failures: int


@dataclass(frozen=True)
class RunRecord:
    """What a run leaves behind once its trace is validated and dropped."""

    loss: float
    failures: int
    seed: int
    completed: bool
    steps: int
    active_time: int
    messages: int
    warnings: int
    violations: int
    violation_messages: tuple[str, ...] = ()
    kills: tuple[tuple[str, int], ...] = ()
    deadline_misses: int = 0  # tasks achieved after their deadline, or never
    lateness: int = 0  # steps, summed over those


@dataclass(frozen=True)
class GridResult:
    """All records of a grid, in deterministic order, and how long the grid took."""

    mission_path: str
    mission: str
    seeds: tuple[int, ...]
    losses: tuple[float, ...]
    failures_list: tuple[int, ...]
    records: tuple[RunRecord, ...]
    wall_s: float
    strategy: Strategy = DEFAULT_STRATEGY

    @property
    def runs_per_s(self) -> float:
        return len(self.records) / max(self.wall_s, 1e-9)


def failure_schedule(
    spec: MissionSpec, seed: int, failures: int, lossless_steps: int
) -> tuple[tuple[str, int], ...]:
    """The kills of a run: `failures` distinct (robot id, step) pairs, sorted by step then id.

    Robots are sampled from the sorted team ids and steps drawn uniformly from
    [1, max(1, lossless_steps // 2)], both by `random.Random(f"failures:{seed}")`.
    """
    robot_ids = sorted(r.id for r in spec.team)
    if not 0 <= failures <= len(robot_ids):
        raise ValueError(
            f"failures must be between 0 and the team size {len(robot_ids)}, got {failures}"
        )
    if failures == 0:
        return ()
    rng = random.Random(f"failures:{seed}")
    victims = rng.sample(robot_ids, failures)
    last = max(1, lossless_steps // 2)
    kills = [(robot, rng.randint(1, last)) for robot in victims]
    return tuple(sorted(kills, key=lambda k: (k[1], k[0])))


def _record(
    spec: MissionSpec, seed: int, loss: float, failures: int, config: SimConfig, result: SimResult
) -> RunRecord:
    # Imported here so that the pure parts of this module (schedules, statistics, output)
    # do not depend on the mission loader and the validator.
    from services.lab.validator import validate

    violations = validate(spec, result.trace)
    messages = tuple(str(v) for v in violations[:MAX_VIOLATION_MESSAGES])
    result.trace.clear()  # the trace is only needed for validation
    return RunRecord(
        loss=loss,
        failures=failures,
        seed=seed,
        completed=result.completed,
        steps=result.steps,
        active_time=result.active_time,
        messages=result.messages,
        warnings=result.warnings,
        violations=len(violations),
        violation_messages=messages,
        kills=config.kills,
        deadline_misses=result.deadline_misses,
        lateness=result.lateness,
    )


def run_seed(
    mission_path: str,
    seed: int,
    losses: Sequence[float],
    failures_list: Sequence[int],
    strategy: str | None = None,
) -> list[RunRecord]:
    """Every (loss, failures) cell of one seed, ordered by failures then loss (as given)."""
    from services.protocol.mission import load_mission

    spec = load_mission(mission_path).to_spec()
    planner = planner_factory(strategy_of(spec.strategy, strategy), spec.team, spec.tasks)
    base_config = SimConfig(seed=seed, loss=0.0, kills=(), record_trace=True)
    base = _record(spec, seed, 0.0, 0, base_config, run_sim(spec, base_config, planner=planner))
    records: list[RunRecord] = []
    for failures in failures_list:
        kills = failure_schedule(spec, seed, failures, base.steps)
        for loss in losses:
            if loss == 0.0 and failures == 0:
                records.append(base)
                continue
            config = SimConfig(seed=seed, loss=loss, kills=kills, record_trace=True)
            result = run_sim(spec, config, planner=planner)
            records.append(_record(spec, seed, loss, failures, config, result))
    return records


def _check_grid(
    losses: Sequence[float], failures_list: Sequence[int], seeds: Sequence[int]
) -> None:
    if not losses or not failures_list or not seeds:
        raise ValueError("losses, failures and seeds must each be non-empty")
    for name, values in (("losses", losses), ("failures", failures_list), ("seeds", seeds)):
        if len(set(values)) != len(values):
            raise ValueError(f"{name} contain duplicates: {list(values)}")
    if any(not 0.0 <= loss <= 1.0 for loss in losses):
        raise ValueError(f"loss rates must be in [0, 1], got {list(losses)}")
    if any(f < 0 for f in failures_list):
        raise ValueError(f"failure counts must be >= 0, got {list(failures_list)}")


def run_grid(
    mission_path: str,
    losses: Sequence[float],
    failures_list: Sequence[int],
    seeds: int | Sequence[int],
    workers: int | None = None,
    progress: bool = True,
    strategy: str | None = None,
) -> GridResult:
    """Run every (seed, loss, failures) cell, seeds in parallel over `workers` processes,
    every run with `strategy` (None: the mission's, else the default: `strategy_of`).

    `workers` defaults to os.cpu_count() (capped at the number of seeds); `workers=1` runs
    in this process. The progress bar (stderr) counts runs and advances a seed at a time.
    """
    seed_list = tuple(range(seeds)) if isinstance(seeds, int) else tuple(seeds)
    loss_t, fail_t = tuple(float(x) for x in losses), tuple(int(f) for f in failures_list)
    _check_grid(loss_t, fail_t, seed_list)
    from services.protocol.mission import load_mission

    # Load once here to fail fast (bad path, invalid mission, too many failures).
    spec = load_mission(mission_path).to_spec()
    chosen = strategy_of(spec.strategy, strategy)
    if max(fail_t) > len(spec.team):
        raise ValueError(f"cannot fail {max(fail_t)} robots of a team of {len(spec.team)}")

    n_workers = min(workers or os.cpu_count() or 1, len(seed_list))
    per_seed = len(loss_t) * len(fail_t)
    by_seed: dict[int, list[RunRecord]] = {}
    start = time.perf_counter()
    with tqdm(
        total=per_seed * len(seed_list), unit="run", file=sys.stderr, disable=not progress
    ) as bar:
        if n_workers <= 1:
            for seed in seed_list:
                by_seed[seed] = run_seed(mission_path, seed, loss_t, fail_t, chosen)
                bar.update(per_seed)
        else:
            with ProcessPoolExecutor(max_workers=n_workers) as pool:
                futures: dict[Future[list[RunRecord]], int] = {
                    pool.submit(run_seed, mission_path, seed, loss_t, fail_t, chosen): seed
                    for seed in seed_list
                }
                for fut in as_completed(futures):
                    if fut.exception() is not None:
                        pool.shutdown(wait=False, cancel_futures=True)
                    by_seed[futures[fut]] = fut.result()  # re-raises a worker's error
                    bar.update(per_seed)
    wall_s = time.perf_counter() - start
    return GridResult(
        mission_path=mission_path,
        mission=spec.name,
        seeds=seed_list,
        losses=loss_t,
        failures_list=fail_t,
        records=tuple(r for seed in seed_list for r in by_seed[seed]),
        wall_s=wall_s,
        strategy=chosen,
    )


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return dict.fromkeys(STATS)
    a = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(a)),
        "mean": float(np.mean(a)),
        "p10": float(np.percentile(a, 10)),
        "p90": float(np.percentile(a, 90)),
    }


def summarize(records: Iterable[RunRecord]) -> list[Setting]:
    """One dict per (loss, failures) setting, sorted by failures then loss.

    Keys: loss, failures, runs, completed (count), violations, deadline_misses and
    lateness (totals over all runs), and per measure in MEASURES a dict of STATS over the
    completed runs.
    """
    groups: dict[tuple[int, float], list[RunRecord]] = {}
    for r in records:
        groups.setdefault((r.failures, r.loss), []).append(r)
    settings: list[Setting] = []
    for (failures, loss), runs in sorted(groups.items()):
        done = [r for r in runs if r.completed]
        setting: Setting = {
            "loss": loss,
            "failures": failures,
            "runs": len(runs),
            "completed": len(done),
            "violations": sum(r.violations for r in runs),
            # every run's, completed or not (a run that never finished misses the most)
            "deadline_misses": sum(r.deadline_misses for r in runs),
            "lateness": sum(r.lateness for r in runs),
        }
        for measure in MEASURES:
            setting[measure] = _stats([getattr(r, measure) for r in done])
        settings.append(setting)
    return settings


def _json_setting(setting: Setting) -> Setting:
    keys = ("loss", "failures", "runs", "completed", "violations", "deadline_misses", "lateness")
    out = {k: setting[k] for k in keys}
    for measure in MEASURES:
        out[measure] = {s: setting[measure][s] for s in JSON_STATS}
    return out


def write_results(grid: GridResult, out_dir: str | os.PathLike[str]) -> Path:
    """Write results.json, results.csv, steps.png and active_time.png into out_dir."""
    from services.lab.plots import plot_active_time, plot_steps

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settings = summarize(grid.records)
    doc = {
        "wall_s": round(grid.wall_s, 3),
        "mission": grid.mission,
        "strategy": grid.strategy,
        "seeds": len(grid.seeds),
        "runs_per_s": round(grid.runs_per_s, 3),
        "settings": [_json_setting(s) for s in settings],
    }
    (out / "results.json").write_text(json.dumps(doc, indent=2) + "\n")
    with (out / "results.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        for r in grid.records:
            writer.writerow([getattr(r, c) for c in CSV_COLUMNS])
    plot_steps(settings, out / "steps.png")
    plot_active_time(settings, out / "active_time.png")
    return out


def _fmt(value: float | None, digits: int = 0) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def print_summary(grid: GridResult) -> None:
    """Print one line per setting, then wall time, throughput and any violations."""
    print(
        f"mission {grid.mission} ({grid.mission_path}), strategy {grid.strategy},"
        f" {len(grid.seeds)} seeds"
    )
    header = (
        f"{'loss':>5} {'fail':>4} {'runs':>5} {'done':>5} {'viol':>5} "
        f"{'steps med':>9} {'steps p90':>9} {'active med':>10} {'msgs med':>9}"
    )
    print(header)
    print("-" * len(header))
    for s in summarize(grid.records):
        print(
            f"{s['loss']:>5.2f} {s['failures']:>4d} {s['runs']:>5d} {s['completed']:>5d} "
            f"{s['violations']:>5d} {_fmt(s['steps']['median'], 1):>9} "
            f"{_fmt(s['steps']['p90'], 1):>9} {_fmt(s['active_time']['median'], 1):>10} "
            f"{_fmt(s['messages']['median'], 1):>9}"
        )
    print(f"{len(grid.records)} runs in {grid.wall_s:.2f} s ({grid.runs_per_s:.1f} runs/s)")
    bad = [r for r in grid.records if r.violations]
    if bad:
        print(f"INVARIANT VIOLATIONS in {len(bad)} runs; first ones:")
        for r in bad[:5]:
            print(f"  seed {r.seed} loss {r.loss} failures {r.failures} kills {list(r.kills)}:")
            for m in r.violation_messages:
                print(f"    {m}")
