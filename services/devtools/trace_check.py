"""`mrcf trace check DIR`: validate a deployment's trace directory.

A deployment writes DATA_DIR/traces/<mission id>/ (the world's world.jsonl and one
<robot>.jsonl per agent). The check finds the mission and the roster that ran it the way
`mrcf replay` does (services.devtools.replay.load_source: --mission, else the commander's store
beside the directory, DATA_DIR/commander.sqlite, else the missions/ file named like the
directory without its 8-hex-digit suffix), merges the halves with
services.protocol.deploy_trace.merge and runs services.lab.validator.validate.

Rules:
- Output: "ok" when there is no violation, else services.lab.validator.format_violations;
  for a mission with deadlines, then a line with the deadline misses counted from the
  trace (services/protocol/physics.py `deadline_misses`, over the world's `achieved`
  steps, cancelled tasks left out, at the end step or the last one). `--json` prints
  {"mission", "name", "violations": [{step, rule, task, robot, message}], "completed",
  "steps", "deadline_misses", "lateness"} instead. `mission` is the mission id (the
  directory's name), `completed` and `steps` come from the merged trace's end event (a
  trace without one, a mission that never ended, is not completed, its steps are its
  last step).
- Exit 0 when there is no violation, 1 when there are (an incomplete mission is one, the
  validator's `complete` rule), 2 when the directory cannot be checked: not a trace
  directory, no mission found, a mission or store that cannot be read.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.lab.validator import Violation, format_violations, validate
from services.protocol.physics import deadline_misses

__all__ = ["TraceCheck", "TraceCheckError", "check_dir", "run"]


class TraceCheckError(Exception):
    """The directory cannot be checked (usage error); the message says why."""


@dataclass(frozen=True, slots=True)
class TraceCheck:
    mission: str  # the mission id: the trace directory's name
    name: str  # the mission's name
    violations: list[Violation]
    completed: bool
    steps: int
    deadline_misses: int = 0
    lateness: int = 0  # steps past the deadlines, summed over the misses
    has_deadlines: bool = False

    @property
    def ok(self) -> bool:
        return not self.violations

    def to_json(self) -> dict[str, Any]:
        return {
            "mission": self.mission,
            "name": self.name,
            "violations": [dataclasses.asdict(v) for v in self.violations],
            "completed": self.completed,
            "steps": self.steps,
            "deadline_misses": self.deadline_misses,
            "lateness": self.lateness,
        }


def check_dir(path: str | Path, mission_file: str | Path | None = None) -> TraceCheck:
    """Merge and validate the trace directory `path` (see the module rules)."""
    from services.devtools.replay import ReplayError, load_source

    path = Path(path)
    if not path.is_dir():
        raise TraceCheckError(f"{path}: not a directory (DATA_DIR/traces/<mission id>/)")
    try:
        source = load_source(path, mission_file)
    except ReplayError as exc:
        raise TraceCheckError(str(exc)) from None
    violations = validate(source.spec, source.trace)
    end = source.trace[-1] if source.trace else {}
    completed = end.get("ev") == "end" and end.get("completed") is True
    steps = end.get("steps", end.get("step", 0))
    steps = int(steps) if isinstance(steps, int | float) else 0
    achieved_at = {
        str(e["task"]): int(e["step"]) for e in reversed(source.trace) if e.get("ev") == "achieved"
    }  # reversed: the first achievement of a task wins
    cancelled = {str(e["task"]) for e in source.trace if e.get("ev") == "cancel"}
    misses, lateness = deadline_misses(
        source.spec.tasks, achieved_at, steps, ended=completed, cancelled=cancelled
    )
    return TraceCheck(
        mission=source.mission_id,
        name=source.spec.name,
        violations=violations,
        completed=completed,
        steps=steps,
        deadline_misses=misses,
        lateness=lateness,
        has_deadlines=any(t.deadline is not None for t in source.spec.tasks),
    )


def run(directory: str, mission_file: str | None = None, as_json: bool = False) -> int:
    """`mrcf trace check`: print the verdict, return the exit code."""
    try:
        result = check_dir(directory, mission_file)
    except TraceCheckError as exc:
        print(f"mrcf trace check: {exc}", file=sys.stderr)
        return 2
    if as_json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        print("ok" if result.ok else format_violations(result.violations))
        if result.has_deadlines:
            print(f"deadline misses {result.deadline_misses} ({result.lateness} steps late)")
    return 0 if result.ok else 1
