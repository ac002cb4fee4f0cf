"""The campaign: the schedules of every seed, each run and its baseline, OUT/chaos.json
and OUT/chaos.md written after each run."""

from __future__ import annotations

import json
import shutil
import signal
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from services.devtools.chaos.report import _rules, render_markdown, summarize, summary_lines
from services.devtools.chaos.run import Config, _Run, say
from services.devtools.chaos.schedule import (
    Fault,
    expected_duration_s,
    make_schedule,
    schedule_window,
)
from services.protocol.mission import MissionError, load_mission


def _fresh(path: Path) -> Path:
    if path.exists():
        shutil.rmtree(path)
    return path


def campaign(config: Config) -> int:
    """Run the campaign, write OUT/chaos.json and OUT/chaos.md, print the summary."""
    if config.runs < 1:
        print("mrcf chaos: --runs must be at least 1", file=sys.stderr)
        return 2
    if not 0.005 < config.tick <= 5.0:
        print(
            f"mrcf chaos: --tick must be in (0.005, 5] seconds, got {config.tick}", file=sys.stderr
        )
        return 2
    try:
        mission = load_mission(config.mission)
        body = json.loads(config.mission.read_text(encoding="utf-8"))
        spec = mission.to_spec()
    except MissionError as exc:
        print(f"{config.mission}: invalid mission", file=sys.stderr)
        for err in exc.errors:
            print(f"  - {err}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"mrcf chaos: {config.mission}: {exc}", file=sys.stderr)
        return 2
    robots = [r.id for r in spec.team]
    try:
        schedules: dict[int, tuple[Fault, ...]] = {}
        for i in range(config.runs):
            seed = config.seed + i
            expected = expected_duration_s(spec, seed, config.tick)
            window = schedule_window(expected)
            schedules[seed] = make_schedule(seed, robots, window, config.kinds, config.count)
    except ValueError as exc:
        print(f"mrcf chaos: {exc}", file=sys.stderr)
        return 2
    config.out.mkdir(parents=True, exist_ok=True)
    # A SIGTERM unwinds like Ctrl-C, so the run's `finally` stops its deployment.
    signal.signal(signal.SIGTERM, _terminated)
    runs: list[dict[str, Any]] = []
    for i, (seed, schedule) in enumerate(schedules.items()):
        say(f"run {i + 1}/{config.runs}  seed {seed}: {len(schedule)} faults")
        for f in schedule:
            say(f"    {f.at_s:6.1f} s  {f.kind} {f.target} (scheduled)")
        workdir = _fresh(config.out / "runs" / f"{seed}-faults")
        result = _Run(config, seed, schedule, workdir, body, robots).execute()
        say(
            f"  faults    {'completed' if result['completed'] else 'NOT completed'}"
            f" ({result['state']}{'; ' + result['reason'] if result['reason'] else ''}),"
            f" steps {result['steps']}, violations {_rules(result['violations'])},"
            f" lost {len(result['lost'])}, {result['elapsed_s']} s"
        )
        if config.baseline:
            base_dir = _fresh(config.out / "runs" / f"{seed}-baseline")
            base = _Run(config, seed, (), base_dir, body, robots).execute()
            result["baseline_steps"] = base["steps"]
            result["baseline_completed"] = base["completed"]
            result["baseline"] = {
                k: base[k]
                for k in (
                    "completed", "state", "reason", "steps", "violations", "lost",
                    "mission_id", "trace_dir", "trace_checked", "elapsed_s", "leftovers",
                )
            }  # fmt: skip
            say(
                f"  baseline  {'completed' if base['completed'] else 'NOT completed'},"
                f" steps {base['steps']}, violations {_rules(base['violations'])},"
                f" {base['elapsed_s']} s"
            )
        runs.append(result)
        _write(config.out, runs)
    summary = _write(config.out, runs)
    for line in summary_lines(summary):
        say(line)
    say(f"results in {config.out / 'chaos.json'} and {config.out / 'chaos.md'}")
    clean = all(r["completed"] and not r["violations"] and not r["lost"] for r in runs)
    return 0 if clean else 1


def _terminated(signum: int, _frame: types.FrameType | None) -> None:
    raise SystemExit(128 + signum)


def _write(out: Path, runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    summary = summarize(runs)
    (out / "chaos.json").write_text(
        json.dumps({"runs": list(runs), "summary": summary}, indent=2) + "\n"
    )
    (out / "chaos.md").write_text(render_markdown(runs, summary))
    return summary
