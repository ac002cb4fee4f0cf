"""The plan strategy: every robot follows one team schedule, and repairs it.

Rules:
- Planning: every robot computes the same team schedule (`schedule.plan_team`) from the
  mission and the team. Execution follows it as the MRTA planner does
  (`domains.mrta.MrtaPlanner`, whose rules this class inherits): a robot bids only for
  the first task of its planned list not known achieved, the planned opener auctions it
  once the other planned members are ready, and idle robots pre-position at their next
  task's site, so the auction overlaps their travel.
- Repair: a robot not heard for `dead_after` steps, or whose Status says it malfunctions
  (or this robot itself, when it malfunctions), is gone for good. When the set of gone
  robots grows, the robot repairs the plan (`schedule.repair_plan`): a function of the
  first plan and the gone robots only, so every robot computes the same repair whenever
  it learns the same deaths, and no two robots disagree for longer than their detections
  differ. When the survivors cannot do the rest, the robot falls back.
- Delays need no repair: the plan fixes orders and coalitions, not times; a late task
  delays its planned successors, which wait for it as the plan says.
- Off plan: a role held off plan must be seen `grace` checks in a row before the robot
  falls back (a teammate that detected a death first follows the repaired plan a few
  steps before this robot repairs too). Falling back (`cost.construction_cost`, for
  good), for the MRTA rules' other reasons (failed auctions, stalls) too, is the last
  resort: it keeps missions completing under any loss and failure.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import TYPE_CHECKING

from robot_agent.core.domains.makespan import TeamPlan
from robot_agent.core.domains.mrta import MrtaPlanner
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.plan.schedule import DEFAULT_BUDGET, plan_team

if TYPE_CHECKING:
    from robot_agent.core.planning import CoreView



REPAIR_BUDGET = 12_000  # a repair's search effort (tasks x evaluations)


@lru_cache(maxsize=256)
def _plan(
    robots: tuple[RobotSpec, ...],
    tasks: tuple[Task, ...],
    overhead: float,
    budget: int,
    keep: tuple[tuple[str, tuple[str, ...]], ...] = (),
) -> TeamPlan | None:
    return plan_team(robots, tasks, overhead, budget, dict(keep))


class TeamPlanner(MrtaPlanner):
    """One robot's strategy over the team schedule (each robot core its own instance)."""

    def __init__(
        self,
        me: str,
        team: Sequence[RobotSpec],
        tasks: Sequence[Task],
        overhead: float = 4.0,
        dead_after: int = 20,
        stall_after: int = 40,
        max_failed: int = 12,
        grace: int = 10,
        budget: int = DEFAULT_BUDGET,
    ) -> None:
        self._setup(me, team, dead_after, stall_after, max_failed)
        self.robots = tuple(sorted(team, key=lambda r: r.id))
        self.all_tasks = tuple(tasks)
        self.overhead = overhead
        self.grace = grace
        self.gone: frozenset[str] = frozenset()
        self.repair_log: list[tuple[int, frozenset[str]]] = []  # (step, gone) per repair
        self._off_for = 0  # consecutive checks that saw a role off plan
        self.first = _plan(self.robots, self.all_tasks, overhead, budget)
        self._adopt(self.first)

    def _check(self, core: CoreView) -> None:
        """Once a step: repair when more robots are gone; fall back when the team keeps
        acting off plan."""
        if self.fallback is not None or self._checked == core.now:
            return
        self._checked = core.now
        gone = self._gone_now(core)
        if gone != self.gone:
            self._repair(core, gone)
            if self.fallback is not None:
                return
        reason = self._off_plan(core)
        self._off_for = self._off_for + 1 if reason is not None else 0
        if reason is not None and self._off_for >= self.grace:
            self._fall_back(core, reason)

    def _gone_now(self, core: CoreView) -> frozenset[str]:
        now, last = core.now, core.robots_last
        gone = set(self.gone)
        for r in self.team:
            if r == self.me:
                if not core.healthy:
                    gone.add(r)
            elif now - last.get(r, 0) > self.dead_after or not core.peer_healthy.get(r, True):
                gone.add(r)
        return frozenset(gone)

    def _repair(self, core: CoreView, gone: frozenset[str]) -> None:
        """Plan the tasks not known achieved for the robots not gone (module rules)."""
        achieved = core.achieved
        left = tuple(t for t in self.all_tasks if t.id not in achieved)
        started = {
            t.id
            for t in left
            if core.progress.get(t.id, 0) > 0
            or (t.id in core.views and core.views[t.id].leader is not None)
        }
        keep = tuple(
            (t, tuple(r for r in self.coalition.get(t, ()) if r not in gone))
            for t in sorted(started)
        )
        survivors = []
        for spec in self.robots:
            if spec.id in gone:
                continue
            at = spec.start
            for t in self.routes.get(spec.id, ()):
                if t in achieved or t in started:
                    at = core.tasks[t].location
            survivors.append(RobotSpec(spec.id, spec.capabilities, spec.speed, at))
        new = _plan(tuple(survivors), left, self.overhead, REPAIR_BUDGET, keep) if left else None
        if new is None:
            self._fall_back(core, f"no plan without {', '.join(sorted(gone))}")
            return
        self.gone = gone
        self.team = tuple(r.id for r in survivors)
        self.repair_log.append((core.now, gone))
        self._adopt(new)
        # the failure and stall counts start over under the new plan
        self._still, self._sig, self._off_for = 0, None, 0
        self._failed, self._failed_task = 0, None
        self._openings = {}
