"""The rows the commander shows: a mission's status and measures, robots, coalitions.

Rules:
- A mission's status (schemas.MissionOut) is live while it is active: its tasks from the
  fleet's view (fleet.task_views), its counters from the mission's Tally, its steps and
  active time from its WorldState. Once it ended it is frozen: the summary saved with it.
- The summary (`measures`) is what the store keeps of a mission's measures (the store's
  `summary` column): the status's measures plus the tally itself, so that a reloaded
  mission's counters go on from where they were.
- A running mission's stall reason is what the observer last found (`stalled`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from mission_commander.fleet import Fleet, Tally, coalitions, task_views
from mission_commander.lifecycle import MissionRecord
from mission_commander.schemas import CoalitionOut, MissionOut, RobotOut
from services.protocol.physics import deadline_misses
from services.protocol.states import ENDED_MISSION_STATES

MEASURES = (
    "achieved",
    "steps",
    "active_time",
    "elapsed_s",
    "warnings",
    "messages",
    "dropped",
    "deadline_misses",
    "lateness",
)


class Views:
    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.tallies: dict[str, Tally] = {}  # per active mission
        self.stalled: dict[str, str] = {}  # running mission -> why it makes no progress
        # a queued mission's place in the queue (set by missions.Missions)
        self.position_of: Callable[[MissionRecord], int | None] = lambda _rec: None

    def status(self, rec: MissionRecord, now: float | None = None) -> MissionOut:
        """The mission as GET /missions/{id} shows it: frozen once it ended, live before."""
        now = time.time() if now is None else now
        ended = rec.state in ENDED_MISSION_STATES
        measures = rec.summary if ended and rec.summary else self.measures(rec, now)
        stalled = self.stalled.get(rec.id, "") if rec.state == "running" else ""
        tasks = measures.get("tasks") or [
            t.model_dump() for t in task_views(rec.mission, None, [], [], rec.cancelled)
        ]
        return MissionOut.model_validate(
            {
                "id": rec.id,
                "name": rec.name,
                "state": rec.state,
                # why it failed or was aborted; while it runs, why it is stalled
                "reason": rec.reason or stalled,
                "stalled": stalled,
                "created_at": rec.created_at,
                "start_at": rec.start_at,
                "finished_at": rec.finished_at,
                "seed": rec.seed,
                "tick_s": rec.tick_s,
                "team": rec.team,
                "version": rec.version,
                "queue_position": self.position_of(rec),
                "tasks": tasks,
                "late_tasks": measures.get("late_tasks", []),
            }
            | {name: measures.get(name, 0) for name in MEASURES}
        )

    def measures(self, rec: MissionRecord, now: float) -> dict[str, Any]:
        """The mission's summary as the store keeps it (see the module rules)."""
        saved = rec.summary
        world = self.fleet.worlds.get(rec.id)
        reported = self.fleet.mission_states(rec.id)
        if world is None and not reported and saved.get("tasks"):
            tasks: list[dict[str, Any]] = saved["tasks"]
        else:
            live = self.fleet.live_states(rec.id)
            views = task_views(rec.mission, world, reported, live, rec.cancelled)
            tasks = [v.model_dump() for v in views]
        tally = self.tallies.get(rec.id) or Tally(saved.get("tally"))
        end = rec.finished_at if rec.finished_at is not None else now
        elapsed = max(0.0, end - rec.start_at) if rec.start_at is not None else 0.0
        step = world.step if world is not None else int(saved.get("steps", 1)) - 1
        achieved_at = self.fleet.achieved_at.get(rec.id, {})
        misses, lateness = deadline_misses(
            rec.mission.tasks, achieved_at, step, cancelled=rec.cancelled
        )
        # the tasks that count as misses, by the same rule one at a time (the dashboard's)
        late = [
            t.id
            for t in rec.mission.tasks
            if deadline_misses([t], achieved_at, step, cancelled=rec.cancelled)[0]
        ]
        if world is None and "deadline_misses" in saved:  # frozen, or the world not heard yet
            misses, lateness = int(saved["deadline_misses"]), int(saved.get("lateness", 0))
            late = list(saved.get("late_tasks", late))
        return {
            "tasks": tasks,
            "achieved": sum(1 for t in tasks if t["state"] == "achieved"),
            "deadline_misses": misses,
            "lateness": lateness,
            "late_tasks": late,
            "steps": world.step + 1 if world is not None else int(saved.get("steps", 0)),
            "active_time": world.active_time
            if world is not None
            else int(saved.get("active_time", 0)),
            "elapsed_s": round(elapsed, 3),
            "warnings": tally.total("warnings"),
            "messages": tally.total("sent"),
            "dropped": tally.total("dropped"),
            "received": tally.total("received"),
            "malformed": tally.total("malformed"),
            "tally": tally.dump(),
        }

    def robots(self, now: float | None = None) -> list[RobotOut]:
        now = time.time() if now is None else now
        return [self.fleet.robots[r].row(now) for r in sorted(self.fleet.robots)]

    def robot(self, robot_id: str, now: float | None = None) -> RobotOut | None:
        view = self.fleet.robots.get(robot_id)
        return view.row(time.time() if now is None else now) if view is not None else None

    def coalitions(self, mission_id: str | None) -> list[CoalitionOut]:
        """The coalitions of `mission_id`'s live robots (of every live robot if None)."""
        return coalitions(self.fleet.live_states(mission_id))
