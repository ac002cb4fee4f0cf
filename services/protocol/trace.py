"""The trace format: what a run records, for the validator, replay and experiments.

Rules:
- A trace is a list of events, each a JSON object with "ev" (its kind) and "step".
- Events are appended in step order; within a step, in the order the driver produced them.
- A trace serialises with `dumps` to JSON lines, keys sorted: the same seed gives the same
  bytes (tests/test_determinism.py).

Event kinds (fields beyond "ev" and "step"):
- start:       mission (name), seed, loss, robots (list of ids), tasks (list of ids)
- role:        robot, op ("begin" | "end"), role ("auctioneer" | "leader" | "member"), task
- work:        task, robots (sorted ids executing the task at its site this step),
               counted (sorted ids whose work counted: alive, healthy, at site, holding the
               task's reqcap), progress (the task's progress after this step; it went up by
               one this step exactly when len(counted) >= reqno)
- achieved:    task (progress reached work this step)
- kill:        robot (crash-stop: sends nothing more from this step on; a deployment also
               says which `incarnation` died: a robot presumed dead by its lease)
- revive:      robot (a deployment's robot presumed dead is back as a fresh member, its
               next `incarnation`: it holds no role, and may begin roles and work again)
- malfunction: robot (alive and talking, its work no longer counts from this step on)
- pose:        robot, x, y (its position after this step; recorded when it changed, and
               for every robot at step 0; optional: only replays need them)
- warning:     robot, precaution (name of the routine that fired), task, reason
- end:         completed (bool), steps, active_time, messages, warnings
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

from robot_agent.core.messages import CoreEvent

Event = dict[str, Any]


def core_event_record(robot: str, step: int, e: CoreEvent) -> Event:
    """A robot core's `CoreEvent` as its trace event: a warning (the precaution that
    fired) or a role change. The one conversion, for the simulator and the agents."""
    if e.ev == "warning":
        return {
            "ev": "warning",
            "step": step,
            "robot": robot,
            "precaution": e.precaution or "unknown",
            "task": e.task,
            "reason": e.reason,
        }
    return {"ev": "role", "step": step, "robot": robot, "op": e.op, "role": e.role, "task": e.task}


def dumps(trace: Iterable[Event]) -> str:
    """One JSON object per line, keys sorted, no spaces: byte-stable for a given trace."""
    return "".join(json.dumps(e, sort_keys=True, separators=(",", ":")) + "\n" for e in trace)


def loads(text: str) -> list[Event]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]
