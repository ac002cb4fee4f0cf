"""The MTSP cost strategy: a robot bids for a target by its place in a planned team route.

Dynamic task selection (after Sariel-Talay et al.'s multiple traveling robot work): every
robot keeps a plan of the whole team's routes over the free targets it knows, computed
deterministically from shared knowledge (the mission, the team's start poses, what is
achieved or taken, other robots' positions from their Status, who went silent):

- At the first step, every robot computes the same plan from the depot
  (`routes.plan_from_depot`), so the team starts coordinated without any message.
- Each time its knowledge changes the robot repairs its plan: targets achieved or taken
  (auctioned or executed by someone, or by itself) leave the plan; the routes of robots not
  heard for `dead_after` steps are dissolved; targets in no route (orphans: freed by a
  terminated coalition, a dead robot's) are inserted where the objective grows least, from
  each live robot's anchor (its known position, or the site of the task it is doing).
- Cost of a target in the robot's own route: the distance along the planned route to it
  (the first target is cheapest, so the robot auctions the head of its route and bids the
  marginal place of a target in its route). A target in another live robot's route costs
  `math.inf`: the core neither selects it nor bids for it. The robot's current task costs
  the remaining distance to it.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from functools import lru_cache
from typing import TYPE_CHECKING

from robot_agent.core.domains.routes import (
    Point,
    improve_route,
    insert_cheapest,
    plan_from_depot,
)
from robot_agent.core.model import Task

if TYPE_CHECKING:
    from robot_agent.core.planning import CoreView


@lru_cache(maxsize=64)
def _initial_plan(
    depot: Point, pts: tuple[Point, ...], m: int, objective: str
) -> tuple[tuple[int, ...], ...]:
    routes = plan_from_depot(depot, pts, list(range(len(pts))), m, objective)
    return tuple(tuple(r) for r in routes)


class MtspPlanner:
    """One robot's route planner (give each robot core its own instance)."""

    def __init__(
        self,
        me: str,
        team: Sequence[tuple[str, Point]],
        targets: Sequence[Task],
        depot: Point,
        objective: str,
        dead_after: int = 30,
    ) -> None:
        if objective not in ("minsum", "minmax"):
            raise ValueError(f"unknown objective {objective!r}")
        self.me = me
        self.team = tuple(sorted(team))
        self.ids = [rid for rid, _ in self.team]
        self.depot = depot
        self.objective = objective
        self.dead_after = dead_after
        self.order = [t.id for t in targets]
        self.index = {tid: i for i, tid in enumerate(self.order)}
        self.pts: tuple[Point, ...] = tuple(t.location for t in targets)
        self.routes: dict[str, list[int]] | None = None
        self._key: object = None
        self._step_key: object = None
        self._cost: dict[str, float] = {}

    # -- the strategy API the core calls

    def cost(self, core: CoreView, task: Task) -> float:
        if core.task == task.id:
            return math.hypot(
                task.location[0] - core.position[0], task.location[1] - core.position[1]
            )
        self._refresh(core)
        return self._cost.get(task.id, math.inf)

    def standby(self, core: CoreView) -> Point | None:
        """An idle robot stays where it is."""
        return None

    def observe(self, core: CoreView) -> None:
        """Nothing to do eagerly: the plan is repaired lazily when a cost is asked."""

    def auction_closes(
        self, core: CoreView, task: str, bidders: Collection[str], due: bool
    ) -> bool:
        return due

    # -- planning

    def _taken(self, core: CoreView) -> frozenset[str]:
        out = set(core.achieved)
        me = self.me
        for t, v in core.views.items():
            if (v.leader is not None and v.leader != me) or (
                v.auctioneer is not None and v.auctioneer != me
            ):
                out.add(t)
        if core.task is not None:
            out.add(core.task)
        return frozenset(out)

    def _alive(self, core: CoreView) -> tuple[str, ...]:
        return tuple(
            rid
            for rid in self.ids
            if rid == self.me or core.now - core.robots_last.get(rid, 0) <= self.dead_after
        )

    def _anchor(self, core: CoreView, rid: str) -> Point:
        if rid == self.me:
            if core.task is not None and core.task in self.index:
                return core.tasks[core.task].location
            return core.position
        t = core.peer_task.get(rid)
        if t is not None and t in core.tasks and t not in core.achieved:
            return core.tasks[t].location
        return core.positions.get(rid, dict(self.team)[rid])

    def _refresh(self, core: CoreView) -> None:
        step_key = (core.now, core.task, core.role)
        if step_key == self._step_key:
            return
        self._step_key = step_key
        taken = self._taken(core)
        alive = self._alive(core)
        key = (taken, alive, core.task)
        if key == self._key:
            return
        self._key = key
        if self.routes is None:
            init = _initial_plan(self.depot, self.pts, len(self.ids), self.objective)
            self.routes = {rid: list(r) for rid, r in zip(self.ids, init, strict=True)}
        routes = self.routes
        taken_idx = {self.index[t] for t in taken if t in self.index}
        for rid in list(routes):
            if rid not in alive:
                del routes[rid]
            else:
                routes[rid] = [i for i in routes[rid] if i not in taken_idx]
        placed = {i for r in routes.values() for i in r}
        orphans = [i for i in range(len(self.pts)) if i not in taken_idx and i not in placed]
        live = sorted(routes)
        anchors = [self._anchor(core, rid) for rid in live]
        if orphans:
            lists = [routes[rid] for rid in live]
            insert_cheapest(anchors, self.depot, self.pts, lists, orphans, self.objective)
            k = live.index(self.me)
            routes[self.me] = improve_route(anchors[k], self.depot, self.pts, lists[k])
        mine = routes[self.me]
        cost: dict[str, float] = {}
        here = anchors[live.index(self.me)]
        acc = 0.0
        for i in mine:
            p = self.pts[i]
            acc += math.hypot(p[0] - here[0], p[1] - here[1])
            here = p
            cost[self.order[i]] = acc
        self._cost = cost
