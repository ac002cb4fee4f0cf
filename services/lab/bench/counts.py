"""`mrcf bench counts`: the scaling series' work counted exactly, under Valgrind's cachegrind.

`mrcf bench scale` times the simulator; on a shared machine one point moves by up to 30%,
and one run's log-log slope by about 0.1. Counts do not move: cachegrind runs the same
program on a simulated CPU and counts what it executes. For each size of two of
`scale.py`'s series (constant density: 10 to 200 robots at 5 tasks per robot on a field
that grows with the team; the control: the same numbers of robots in independent 10-robot
missions), the simulation runs under cachegrind twice, for `warmup` and for `steps` steps
(same seed, same mission), and the difference, per robot-step, gives:
- `instructions`: machine instructions executed (the interpreter's and the C library's:
  the work the simulation asks for, in the units a CPU spends);
- `d1_misses`: data accesses missing a 48 KiB first-level cache;
- `ll_misses`: data accesses missing a 2 MiB last-level cache (one core's L2 on the
  machine this was developed on: what falls out of it costs a trip to the shared L3).
The caches are fixed here, not read from the host, so the counts are the same on any
machine that runs the same Python and the same packages. Subtracting the shorter run
removes the start-up (imports, mission set-up) from every figure; two start-ups are not
bit for bit the same (addresses differ), so a count near 0 can come out a little below
it, and a fit is left out where any count is not above 0. PYTHONHASHSEED is
fixed for the children: string hashing changes set and dict probing, so it moves counts
(not traces: the simulator sorts wherever order matters).
The fits are least-squares slopes of log(count per step) against log(robots) (1 =
linear). About 12 minutes at the default 150 steps on 2 cores: cachegrind runs a
program some 50 times slower.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from services.lab.bench.scale import TEAM_SERIES, _slope, dense_side

D1 = "49152,12,64"  # size, associativity, line: 48 KiB
LL = "2097152,16,64"  # 2 MiB
SERIES = ("team_series", "control_side_by_side")


class CountsError(RuntimeError):
    """Valgrind is missing, or a counted run failed."""


def _child_code(series: str, robots: int, tasks: int, steps: int) -> str:
    """The program a counted run executes: one size of `scale.py`, its row on stdout."""
    if series == "team_series":
        call = f"measure({robots}, {tasks}, {steps}, 1, {dense_side(robots)!r})"
    else:
        call = f"measure_side_by_side({robots}, {steps})"
    return (
        "import json\n"
        "from services.lab.bench.scale import measure, measure_side_by_side\n"
        f"print(json.dumps({call}))\n"
    )


def parse_cachegrind(text: str) -> dict[str, int]:
    """Totals of a cachegrind output file: its `events:` names with their `summary:` counts."""
    events = re.search(r"^events:\s*(.+)$", text, re.MULTILINE)
    summary = re.search(r"^summary:\s*(.+)$", text, re.MULTILINE)
    if events is None or summary is None:
        raise CountsError("cachegrind output has no events/summary lines")
    names, values = events.group(1).split(), summary.group(1).split()
    if len(names) != len(values):
        raise CountsError("cachegrind summary does not match its events")
    return dict(zip(names, (int(v) for v in values), strict=True))


def _counted_run(series: str, robots: int, tasks: int, steps: int) -> dict[str, Any]:
    """One counted run: the totals and the row the child printed (its steps)."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        raise CountsError("mrcf bench counts needs valgrind (Debian package: valgrind)")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cachegrind.out"
        cmd = [
            valgrind,
            "--tool=cachegrind",
            "--cache-sim=yes",
            f"--D1={D1}",
            f"--LL={LL}",
            f"--cachegrind-out-file={out}",
            sys.executable,
            "-c",
            _child_code(series, robots, tasks, steps),
        ]
        env = {**os.environ, "PYTHONHASHSEED": "0"}
        done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        if done.returncode != 0 or not out.exists():
            raise CountsError(
                f"counted run failed ({series}, {robots} robots, {steps} steps): "
                f"{done.stderr.strip().splitlines()[-1:] or done.returncode}"
            )
        totals = parse_cachegrind(out.read_text())
    row = json.loads(done.stdout.strip().splitlines()[-1])
    # the control runs whole 10-robot missions: its row says how many robots ran
    return {k: row[k] for k in ("robots", "tasks", "steps")} | {"totals": totals}


def per_robot_step(short: dict[str, Any], long: dict[str, Any]) -> dict[str, Any]:
    """The counts of the steps the longer run made beyond the shorter one, per robot-step."""
    robots: int = long["robots"]
    steps: int = long["steps"] - short["steps"]
    if steps <= 0:
        raise CountsError("the longer run made no more steps than the shorter one")
    a, b = short["totals"], long["totals"]

    def diff(*names: str) -> float:
        total: int = sum(b[n] - a[n] for n in names)
        return round(total / (robots * steps), 1)

    return {
        "robots": robots,
        "tasks": long["tasks"],
        "steps_counted": steps,
        "instructions": diff("Ir"),
        "d1_misses": diff("D1mr", "D1mw"),
        "ll_misses": diff("DLmr", "DLmw"),
    }


def run(
    out: Path, steps: int = 150, warmup: int = 30, sizes: list[tuple[int, int]] | None = None
) -> dict[str, Any]:
    if not 0 < warmup < steps:
        raise CountsError("need 0 < warmup < steps")
    out.mkdir(parents=True, exist_ok=True)
    sizes = sizes or TEAM_SERIES
    jobs = [(s, r, t, n) for s in SERIES for r, t in sizes for n in (warmup, steps)]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # each job: a process
        done = list(pool.map(lambda j: _counted_run(*j), jobs))
    counted = dict(zip(jobs, done, strict=True))
    report: dict[str, Any] = {"steps": steps, "warmup": warmup, "d1": D1, "ll": LL}
    for series in SERIES:
        rows = []
        for r, t in sizes:
            row = per_robot_step(counted[(series, r, t, warmup)], counted[(series, r, t, steps)])
            rows.append({"series": series, **row})
            print(json.dumps(rows[-1]), flush=True)
        report[series] = rows
    report["fit"] = {
        f"{key}_per_step_vs_robots_loglog_slope_{series}": round(
            # per step = per robot-step x robots
            _slope([(r["robots"], r[key] * r["robots"]) for r in report[series]]),
            3,
        )
        for series in SERIES
        for key in ("instructions", "d1_misses", "ll_misses")
        # a slope needs two sizes, and a log a count above 0 (a small team's working set
        # can fit the last-level cache: no misses beyond start-up)
        if len(report[series]) > 1 and all(r[key] > 0 for r in report[series])
    }
    (out / "counts.json").write_text(json.dumps(report, indent=2) + "\n")
    _plot(report, out / "counts.png")
    return report


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    panels = (
        ("instructions", "instructions per robot-step"),
        ("d1_misses", "48 KiB D1 misses per robot-step"),
        ("ll_misses", "2 MiB LL misses per robot-step"),
    )
    labels = {"team_series": "constant density", "control_side_by_side": "control"}
    for ax, (key, label) in zip(axes, panels, strict=True):
        for series, style in zip(SERIES, ("o-", "x--"), strict=True):
            rows = report[series]
            xs, ys = [r["robots"] for r in rows], [r[key] for r in rows]
            ax.plot(xs, ys, style, label=labels[series])
        ax.set_xscale("log")
        ax.set_xlabel("robots (5 tasks per robot)")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"simulator work counted by cachegrind, steps {report['warmup']} to {report['steps']}",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
