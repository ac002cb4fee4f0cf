"""The trace of a deployment: the world's half and every agent's half, merged.

A deployment writes DATA_DIR/traces/{mission_id}/world.jsonl (work, achieved, kill, end:
see services/world.py) and one {robot}.jsonl per agent (role changes and warnings). All
use the mission's shared step numbering, so merging is a sort by step; within a step,
the world's revives come first, then agents' events, then the world's work and
achievements, then kills (a robot killed in a step did what it did in that step before
it died).
"""

from __future__ import annotations

import json
from pathlib import Path

from robot_agent.core.model import MissionSpec
from services.protocol.trace import Event

# A revive comes first: the world took the robot back before it began anything new.
_ORDER = {"revive": -1, "role": 0, "warning": 0, "pose": 1, "work": 1, "achieved": 2, "kill": 3}


def _read(path: Path) -> list[Event]:
    if not path.exists():
        return []
    out: list[Event] = []
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut short by a SIGKILL
    return out


def merge(mission: MissionSpec, trace_dir: Path, seed: int = 0, loss: float = 0.0) -> list[Event]:
    robots = sorted(r.id for r in mission.team)
    world = _read(trace_dir / "world.jsonl")
    body: list[tuple[int, int, int, int, Event]] = []
    for i, rid in enumerate(robots):
        for j, e in enumerate(_read(trace_dir / f"{rid}.jsonl")):
            body.append((int(e.get("step", 0)), 0, i, j, e))
    end: Event | None = None
    for j, e in enumerate(world):
        if e.get("ev") == "end":
            end = e
            continue
        body.append((int(e.get("step", 0)), _ORDER.get(str(e.get("ev")), 1), len(robots), j, e))
    body.sort(key=lambda t: t[:4])
    start: Event = {
        "ev": "start",
        "step": 0,
        "mission": mission.name,
        "seed": seed,
        "loss": loss,
        "robots": robots,
        "tasks": [t.id for t in mission.tasks],
    }
    trace = [start, *(t[4] for t in body)]
    last = body[-1][0] if body else 0
    if end is not None:
        # Agents see the last achievement a step after the world does and end their roles
        # then: the trace ends after their last event, the mission's `steps` stay as is.
        end = end | {"step": max(int(end.get("step", 0)), last)}
    trace.append(
        end
        if end is not None
        else {
            "ev": "end",
            "step": last,
            "completed": False,
            "steps": last,
            "active_time": 0,
            "messages": 0,
            "warnings": 0,
        }
    )
    return trace
