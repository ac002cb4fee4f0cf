"""The MRTA cost strategy: robots follow one team schedule that minimises the makespan.

Rules (multi-robot task allocation with coalitions and precedence, makespan objective):

- Planning: every robot computes the same team schedule (`makespan.plan_makespan`).
- Execution (`MrtaPlanner.cost`): a task costs `math.inf` ("not mine") unless it is the
  first task of the robot's planned list not known achieved. That task is finite when
  a planned coalition already works on it (then the cost is negative, so that a planned
  member whose award was lost joins at once), when a planned member auctions it, or when
  this robot is the task's opener (the planned member expected to be free last) and
  every other planned member is ready: all the tasks before it in that member's list
  are known achieved, and the member is idle, on this task, or on a task known achieved
  as far as this robot knows (its Status). The finite cost is the travel time, so the
  only bidders of an auction are the planned members and `select_covering` picks the
  planned coalition. The robot's current task costs the travel time to it.
- Pre-positioning (`MrtaPlanner.standby`): an idle robot (or the auctioneer of its next
  task) drives to its next planned task's site while it waits, without executing.
- Fallback, for good, to `cost.construction_cost` (no standby), so missions always
  complete under loss and failures, only less efficiently:
  - no plan exists (a task no coalition can do, cyclic dependencies);
  - a team robot has not been heard for `dead_after` steps, or its Status says it
    malfunctions;
  - a robot auctions or leads a task it is not planned for (it fell back: the fallback
    spreads);
  - the robot's auctions of its next task failed `max_failed` times, or it saw another
    robot open more than `max_failed + 1` auctions of one task (a planned member never
    bids; the opener fell back);
  - the robot has been waiting (idle or auctioning, the mission not done) for
    `stall_after` steps (at least the core's longest back-off plus an auction window)
    without the team's progress changing: achievements, task progress, positions, and
    the roles robots hold on their own next planned task and the offers of planned
    openers (a retried auction is progress; a fallen-back robot's roles off plan are not).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from functools import lru_cache
from typing import TYPE_CHECKING

from robot_agent.core.cost import construction_cost
from robot_agent.core.domains.makespan import Point, TeamPlan, plan_makespan
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.states import Role

if TYPE_CHECKING:
    from robot_agent.core.planning import CoreView


@lru_cache(maxsize=64)
def _as_set(team: tuple[str, ...]) -> frozenset[str]:
    return frozenset(team)


class MrtaPlanner:
    """One robot's strategy over the team plan (give each robot core its own instance)."""

    def __init__(
        self,
        me: str,
        team: Sequence[RobotSpec],
        tasks: Sequence[Task],
        end: Point | None = None,
        overhead: float = 6.0,
        dead_after: int = 30,
        stall_after: int = 40,
        max_failed: int = 12,
    ) -> None:
        self._setup(me, team, dead_after, stall_after, max_failed)
        self._adopt(plan_makespan(tuple(team), tuple(tasks), end, overhead))

    def _setup(
        self, me: str, team: Sequence[RobotSpec], dead_after: int, stall_after: int, max_failed: int
    ) -> None:
        self.me = me
        self.dead_after = dead_after
        self.stall_after = stall_after
        self.max_failed = max_failed
        self.team = tuple(sorted(r.id for r in team))
        self._checked = -1
        self._ticked = -1
        self._sig: object = None
        self._still = 0
        self._was: tuple[Role | None, str | None] = (None, None)
        self._failed = 0
        self._failed_task: str | None = None
        self._auctioned: set[str] = set()  # tasks seen auctioned by others at the last tick
        self._openings: dict[str, int] = {}  # auctions of each task seen opened by others

    def _adopt(self, plan: TeamPlan | None) -> None:
        """Follow this plan: routes, coalitions and openers (None: fall back, no plan)."""
        self.plan = plan
        self.fallback: str | None = None if self.plan is not None else "no plan"
        self.fallback_at: int | None = None if self.plan is not None else 0
        self.routes: dict[str, tuple[str, ...]] = {}
        self.coalition: dict[str, tuple[str, ...]] = {}
        self.opener: dict[str, str] = {}
        if self.plan is not None:
            self.routes = dict(self.plan.routes)
            self.coalition = dict(zip(self.plan.order, self.plan.coalitions, strict=True))
            fin = dict(zip(self.plan.order, self.plan.finishes, strict=True))
            for tid, members in self.coalition.items():
                # the member expected to be free last: it knows first that all are ready
                def free_at(r: str, tid: str = tid) -> float:
                    route = self.routes[r]
                    k = route.index(tid)
                    return fin[route[k - 1]] if k > 0 else 0.0

                self.opener[tid] = max(members, key=lambda r: (free_at(r), r))
        self.mine = self.routes.get(self.me, ())

    # -- the strategy API the core calls

    def cost(self, core: CoreView, task: Task) -> float:
        self._check(core)
        if self.fallback is not None:
            return construction_cost(core.spec, core.position, task, core.progress.get(task.id, 0))
        if core.task == task.id and core.role is not None:
            return self._travel(core, task)
        t = task.id
        if t != self._next(core):
            return math.inf
        if t in core.awards:
            return self._travel(core, task)
        v = core.views.get(t)
        if v is not None and v.leader is not None:
            # my planned coalition runs without me (my award was lost): join it now
            return -(core.params.join_margin + 1.0)
        if v is not None and v.auctioneer is not None:
            return self._travel(core, task)
        if self.opener.get(t) == self.me and all(
            self._ready(core, m, t) for m in self.coalition[t] if m != self.me
        ):
            return self._travel(core, task)
        return math.inf

    def standby(self, core: CoreView) -> Point | None:
        """Where to wait without executing: the site of my next planned task."""
        self._check(core)
        self._tick(core)
        if self.fallback is not None:
            return None
        if core.role is Role.AUCTIONEER and core.task is not None:
            return core.tasks[core.task].location
        if core.role is not None:
            return None
        t = self._next(core)
        return core.tasks[t].location if t is not None else None

    def auction_closes(
        self, core: CoreView, task: str, bidders: Collection[str], due: bool
    ) -> bool:
        return due

    # -- helpers

    def _travel(self, core: CoreView, task: Task) -> float:
        return math.dist(core.position, task.location) / core.spec.speed

    def _next(self, core: CoreView) -> str | None:
        achieved = core.achieved
        for t in self.mine:
            if t not in achieved:
                return t
        return None

    def _ready(self, core: CoreView, m: str, t: str) -> bool:
        task = core.peer_task.get(m)
        return self._done_before(core, m, t) and (
            core.peer_role.get(m) is None or task == t or task in core.achieved
        )

    def _done_before(self, core: CoreView, m: str, t: str) -> bool:
        """Whether every task before t in m's planned list is known achieved."""
        achieved = core.achieved
        for before in self.routes.get(m, ()):
            if before == t:
                return True
            if before not in achieved:
                return False
        return False

    def _fall_back(self, core: CoreView, reason: str) -> None:
        if self.fallback is None:
            self.fallback, self.fallback_at = reason, core.now

    def _check(self, core: CoreView) -> None:
        """Once a step: fall back when a robot is gone or does not follow the plan."""
        if self.fallback is not None or self._checked == core.now:
            return
        self._checked = core.now
        reason = self._gone(core) or self._off_plan(core)
        if reason is not None:
            self._fall_back(core, reason)

    def _gone(self, core: CoreView) -> str | None:
        """Why some team robot counts as gone (`_why_gone`), the first in id order."""
        for r in self.team:
            reason = self._why_gone(core, r)
            if reason is not None:
                return reason
        return None

    def _why_gone(self, core: CoreView, r: str) -> str | None:
        """Why robot r counts as gone: not heard for dead_after steps, or malfunctions."""
        if r != self.me and core.now - core.robots_last.get(r, 0) > self.dead_after:
            return f"{r} not heard for {self.dead_after} steps"
        if not core.peer_healthy.get(r, True):
            return f"{r} malfunctions"
        return None

    def _off_plan(self, core: CoreView) -> str | None:
        """Why the team does not follow the plan: a role held off plan by a team robot
        (a robot left out of the plan is gone: its last known roles do not count)."""
        team = _as_set(self.team)
        for t in sorted(core.views):
            v = core.views[t]
            members = self.coalition.get(t, ())
            a, lead = v.auctioneer, v.leader
            if a is not None and a in team and a != self.opener.get(t):
                return f"{a} auctions {t} off plan"
            if lead is not None and lead in team and lead not in members:
                return f"{lead} leads {t} off plan"
        for r in sorted(core.peer_role):
            if r not in team:
                continue
            role, peer_t = core.peer_role[r], core.peer_task.get(r)
            if role is None or peer_t is None or peer_t in core.achieved:
                continue
            if peer_t not in self.coalition:
                continue
            if r not in self.coalition[peer_t] or (
                role == Role.AUCTIONEER.value and r != self.opener.get(peer_t)
            ):
                return f"{r} is {role} of {peer_t} off plan"
        return None

    def _tick(self, core: CoreView) -> None:
        """Once a step (while idle or auctioning): failed auctions and stalls."""
        if self.fallback is not None or self._ticked == core.now:
            return
        self._ticked = core.now
        reason = self._failures(core) or self._stall(core)
        if reason is not None:
            self._fall_back(core, reason)

    def _failures(self, core: CoreView) -> str | None:
        """My auctions of my next task failed max_failed times; or another robot opened
        more than max_failed + 1 auctions of one task (its opener gave up: it fell back,
        or a member never bids)."""
        nxt = self._next(core)
        was_role, was_task = self._was
        self._was = (core.role, core.task)
        if nxt != self._failed_task:
            self._failed_task, self._failed = nxt, 0
        if was_role is Role.AUCTIONEER and core.role is None and was_task == nxt:
            self._failed += 1  # my auction closed and I hold no role in the task
            if self._failed >= self.max_failed:
                return f"{self._failed} auctions of {nxt} failed"
        auctioned = {t for t, v in core.views.items() if v.auctioneer is not None}
        for t in sorted(auctioned - self._auctioned):
            self._openings[t] = n = self._openings.get(t, 0) + 1
            if n > self.max_failed + 1:
                return f"{n} auctions of {t} seen"
        self._auctioned = auctioned
        return None

    def _stall(self, core: CoreView) -> str | None:
        """Steps spent waiting while the team makes no progress."""
        # Waiting: holding no role in an execution while the mission is not done (even
        # with my own list done: a stuck teammate's tasks may need me after a fallback).
        waiting = core.role in (None, Role.AUCTIONEER) and len(core.achieved) < len(core.tasks)
        sig = self._signature(core)
        if waiting and sig == self._sig:
            self._still += 1
        else:
            self._still = 0
        self._sig = sig
        limit = self._stall_limit(core)
        return f"no progress for {limit} steps" if self._still >= limit else None

    def _stall_limit(self, core: CoreView) -> int:
        # never shorter than the core's longest back-off after cancelled auctions
        # (1 + 16 * max_backoff) plus an auction: a retried auction is not a stall
        p = core.params
        return max(self.stall_after, 2 + 16 * p.max_backoff + p.auction_window)

    def _planned_offers(self, core: CoreView) -> tuple[tuple[str, int], ...]:
        """The offers of the planned openers whose earlier tasks are done: (task, the
        step of the auction's last offer), an auction retried after a cancel shows."""
        return tuple(
            (t, v.auction_last)
            for t, v in sorted(core.views.items())
            if v.auctioneer is not None
            and v.auctioneer == self.opener.get(t)
            and self._done_before(core, v.auctioneer, t)
        )

    def _signature(self, core: CoreView) -> object:
        """The team's progress as this robot knows it. Roles held on one's next planned
        task and planned openers' offers count (an auction retried after a cancel); roles
        off plan do not, so a robot that fell back cannot hide a stall."""
        roles = []
        for r in sorted(core.peer_role):
            pt = core.peer_task.get(r)
            on_plan = pt is not None and self._done_before(core, r, pt)
            roles.append((r, core.peer_role[r], pt) if on_plan else (r, None, None))
        offers = self._planned_offers(core)
        nxt = self._next(core)
        return (
            len(core.achieved),
            sum(core.progress.values()),
            core.position,
            tuple(sorted(core.positions.items())),
            tuple(roles),
            offers,
            (core.role, core.task) if core.task == nxt else (None, None),
        )
