"""`mrcf bench online`: every system on the same streams, aggregated into one row per
system, rate and loss.

Rules:
- Streams are `streams.generate_stream(seed, rate, duration)` for seeds 0..N-1; the runs'
  seeds are the stream's seed (the simulator's and the dispatcher's network draws).
- Systems (SYSTEMS): mrcf `plan` and `paper` (`simulated.run_mrcf`), `central`
  (`central.run_central`: lossless by definition, one run per stream, reported at every
  loss rate) and `dispatcher` (`dispatcher.run_dispatcher`, at each loss rate).
- A run is valid when it completed and its checks found nothing: the trace validator and
  `check.check_log` for mrcf, `check.check_log` for the others.
- Metrics (per row, over its seeds' runs): tasks arrived and achieved (sums); throughput =
  achieved per 100 steps of run (the runs' steps summed: to the last achievement, or the
  step cap); flow = achievement step + 1 - release, in steps, mean and p95 (numpy's
  linear percentile) over every achieved task; deadline-miss rate = misses
  (`physics.deadline_misses`, at the run's end) / tasks with a deadline; messages per
  task = messages sent / tasks; valid = every run valid.
- Streams run in parallel processes (one job per seed and rate); rows come out in the
  order system, rate, loss whatever the completion order.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from services.lab.bench.online.central import run_central
from services.lab.bench.online.check import check_log
from services.lab.bench.online.dispatcher import run_dispatcher
from services.lab.bench.online.simulated import run_mrcf
from services.lab.bench.online.streams import Stream, generate_stream
from services.protocol.physics import deadline_misses

SYSTEMS = ("plan", "paper", "central", "dispatcher")
MAX_STEPS = 5000
KEYS = (
    "system",
    "rate",
    "loss",
    "tasks",
    "completed",
    "throughput",
    "mean_flow",
    "p95_flow",
    "deadline_miss_rate",
    "messages_per_task",
    "valid",
)


def _record(
    system: str,
    stream: Stream,
    loss: float,
    achieved_at: dict[str, int],
    steps: int,
    messages: int,
    problems: list[str],
    fell_back: int = 0,
) -> dict[str, Any]:
    tasks = stream.mission.tasks
    if len(achieved_at) < len(tasks) and not problems:
        problems = [f"not complete: {len(tasks) - len(achieved_at)} tasks not achieved"]
    misses, _ = deadline_misses(tasks, achieved_at, steps, ended=True)
    return {
        "system": system,
        "seed": stream.seed,
        "rate": stream.rate,
        "loss": loss,
        "tasks": len(tasks),
        "completed": len(achieved_at),
        "steps": steps,
        "flows": [achieved_at[t.id] + 1 - t.release for t in tasks if t.id in achieved_at],
        "dated": sum(t.deadline is not None for t in tasks),
        "misses": misses,
        "messages": messages,
        "problems": problems[:5],
        "robots": len(stream.robots),
        "fell_back": fell_back,
    }


def run_stream(
    seed: int, rate: float, duration: int, losses: Sequence[float], max_steps: int = MAX_STEPS
) -> list[dict[str, Any]]:
    """Every system's runs on one stream (one record per system and loss rate)."""
    stream = generate_stream(seed, rate, duration)
    out: list[dict[str, Any]] = []
    c = run_central(stream, max_steps)
    c_problems = check_log(stream.mission.tasks, stream.robots, c.log)
    for loss in losses:
        for strategy in ("plan", "paper"):
            r = run_mrcf(stream, strategy, loss, seed, max_steps)
            rec = _record(strategy, stream, loss, r.achieved_at, r.steps, r.messages, r.problems)
            out.append(rec | {"fell_back": r.fell_back})
        out.append(_record("central", stream, loss, c.achieved_at, c.steps, 0, c_problems))
        d = run_dispatcher(stream, loss, seed, max_steps)
        d_problems = check_log(stream.mission.tasks, stream.robots, d.log)
        out.append(
            _record("dispatcher", stream, loss, d.achieved_at, d.steps, d.messages, d_problems)
        )
    return out


def run_all(
    seeds: int,
    rates: Sequence[float],
    losses: Sequence[float],
    duration: int = 300,
    workers: int | None = None,
) -> list[dict[str, Any]]:
    """Every run's record, in the order seed, rate (then system, loss within a stream)."""
    jobs = [(s, r) for s in range(seeds) for r in rates]
    n = min(workers or os.cpu_count() or 1, len(jobs))
    if n <= 1:
        return [rec for s, r in jobs for rec in run_stream(s, r, duration, losses)]
    with ProcessPoolExecutor(max_workers=n) as pool:
        futures = [pool.submit(run_stream, s, r, duration, tuple(losses)) for s, r in jobs]
        return [rec for f in futures for rec in f.result()]


def aggregate(
    records: Sequence[dict[str, Any]], rates: Sequence[float], losses: Sequence[float]
) -> list[dict[str, Any]]:
    """One row per system, rate and loss (module rules), with exactly KEYS."""
    rows = []
    for system in SYSTEMS:
        for rate in rates:
            for loss in losses:
                sel = [
                    r
                    for r in records
                    if r["system"] == system and r["rate"] == rate and r["loss"] == loss
                ]
                if sel:
                    rows.append(_row(system, rate, loss, sel))
    return rows


def fallback_note(records: Sequence[dict[str, Any]]) -> str:
    """The plan runs' diagnostic (`simulated.SimRun.fell_back`), one line per rate and
    loss: robots that ended the run on the paper's protocol, of the robots taking part."""
    cells: dict[tuple[float, float], list[int]] = {}
    for r in records:
        if r["system"] == "plan":
            c = cells.setdefault((r["rate"], r["loss"]), [0, 0, 0, 0])
            c[0] += r["fell_back"]
            c[1] += r["robots"]
            c[2] += r["fell_back"] > 0
            c[3] += 1
    parts = [
        f"rate {rate:g} loss {loss:g}: {fb} of {n} robots in {runs} of {total} runs"
        for (rate, loss), (fb, n, runs, total) in sorted(cells.items())
    ]
    return "plan robots that fell back to the paper's protocol: " + "; ".join(parts) + "."


def _row(system: str, rate: float, loss: float, sel: Sequence[dict[str, Any]]) -> dict[str, Any]:
    tasks = sum(r["tasks"] for r in sel)
    completed = sum(r["completed"] for r in sel)
    steps = sum(r["steps"] for r in sel)
    flows = [f for r in sel for f in r["flows"]]
    dated = sum(r["dated"] for r in sel)
    row = {
        "system": system,
        "rate": rate,
        "loss": loss,
        "tasks": tasks,
        "completed": completed,
        "throughput": round(100.0 * completed / steps, 3) if steps else 0.0,
        "mean_flow": round(float(np.mean(flows)), 2) if flows else None,
        "p95_flow": round(float(np.percentile(flows, 95)), 2) if flows else None,
        "deadline_miss_rate": round(sum(r["misses"] for r in sel) / dated, 4) if dated else 0.0,
        "messages_per_task": round(sum(r["messages"] for r in sel) / tasks, 2) if tasks else 0.0,
        "valid": all(not r["problems"] for r in sel),
    }
    assert tuple(row) == KEYS
    return row
