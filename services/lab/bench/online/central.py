"""`central`: an omniscient central planner, re-planned at every arrival, join and retire,
its plan executed in the step world (`world.World`) with no coordination cost and no loss.

Rules:
- It knows a task from its release step (like the robots) and sees every robot's position
  and every task's progress, exactly; it sends no messages.
- At each event step (a release, a join, a retire) it plans every known task that has not
  started: a task in progress keeps its coalition (a re-plan can only fix what has not
  started), and its members are free once its work left is done, at its site. A retiring
  robot finishes the task it is working on, if any, takes nothing new, and then leaves.
- The plan (`plan`): list scheduling from several priority rules (earliest finish first,
  first released first, least slack first). Each rule repeatedly takes, among the tasks
  whose hard dependencies are achieved, running or already planned, the task it ranks
  first, staffed by its reqno qualified robots that can be there first (ties: id); a
  task starts when its whole coalition is there and its dependencies are done. Of the
  rules' plans the one with the fewest deadline misses, then the least total flow time
  (planned end - release) wins (ties: the rule's order). Then a local search: BUDGET
  times, one task of the winner's planning order moved earlier (seeded by the step and
  the number of tasks), the order planned by the same list scheduling (the first task
  of the order whose dependencies are planned goes next), kept when it is better.
  Travel is `world.travel_steps`.
- Execution: each robot drives to the first task of its route and waits at its site;
  the coalition works when all of it is there and the hard dependencies are achieved. The
  routes follow one global order (the planning order, running tasks first), so nobody
  waits on a robot that waits on it.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from robot_agent.core.model import RobotSpec, Task
from services.lab.bench.online.streams import Stream
from services.lab.bench.online.world import Executed, World, travel_steps
from services.protocol.physics import Point


@dataclass(frozen=True)
class Free:
    """A robot as the planner sees it: free from `ready`, at `at`."""

    spec: RobotSpec
    at: Point
    ready: int


@dataclass(frozen=True)
class Plan:
    routes: dict[str, list[str]]
    coalitions: dict[str, tuple[str, ...]]
    ends: dict[str, int]
    rule: str
    order: tuple[str, ...]  # the tasks in the order they were planned


BUDGET = 300  # plans tried by the local search per re-plan (its deterministic time limit)
Rank = Callable[[Task, int], tuple[float, ...]]
RULES: tuple[tuple[str, Rank], ...] = (
    ("earliest-finish", lambda t, end: (end, t.release)),
    ("first-released", lambda t, end: (t.release, end)),
    ("least-slack", lambda t, end: (t.deadline - end if t.deadline is not None else math.inf, end)),
)


def plan(
    tasks: Sequence[Task], robots: Sequence[Free], fixed_end: Mapping[str, int], now: int
) -> Plan:
    """The best plan found (module rules). `tasks`: those not started; `fixed_end`: the
    step each running or achieved dependency is done by."""
    best: tuple[tuple[int, int], Plan] | None = None
    for name, rank in RULES:
        p = _list_schedule(tasks, robots, fixed_end, now, rank, name)
        if best is None or _cost(tasks, p) < best[0]:
            best = (_cost(tasks, p), p)
    assert best is not None
    cost, found = best
    rng = random.Random(f"central:{now}:{len(tasks)}")
    order = list(found.order)
    for _ in range(BUDGET if len(order) > 1 else 0):
        i, j = sorted(rng.sample(range(len(order)), 2))
        trial = [*order[:i], order[j], *order[i:j], *order[j + 1 :]]  # j moved before i
        p = _list_schedule(tasks, robots, fixed_end, now, _in_order(trial), "search")
        c = _cost(tasks, p)
        if c < cost:
            cost, found, order = c, p, list(p.order)
    return found


def _in_order(order: Sequence[str]) -> Rank:
    place = {t: k for k, t in enumerate(order)}
    return lambda t, _end: (place[t.id],)


def _cost(tasks: Sequence[Task], p: Plan) -> tuple[int, int]:
    """(deadline misses, total flow) of a plan, as planned."""
    misses = sum(1 for t in tasks if t.deadline is not None and p.ends[t.id] - 1 > t.deadline)
    return misses, sum(p.ends[t.id] - t.release for t in tasks)


def _list_schedule(
    tasks: Sequence[Task],
    robots: Sequence[Free],
    fixed_end: Mapping[str, int],
    now: int,
    rank: Rank,
    name: str,
) -> Plan:
    free = {r.spec.id: r.ready for r in robots}
    at = {r.spec.id: r.at for r in robots}
    spec = {r.spec.id: r.spec for r in robots}
    routes: dict[str, list[str]] = {r: [] for r in spec}
    coalitions: dict[str, tuple[str, ...]] = {}
    ends: dict[str, int] = {}
    left = list(tasks)
    order: list[str] = []
    while left:
        choice: tuple[tuple[float, ...], int, Task, tuple[str, ...], int] | None = None
        for i, t in enumerate(left):
            deps = [fixed_end.get(d, ends.get(d)) for d in t.hard_deps]
            if any(e is None for e in deps):
                continue
            arrive = sorted(
                (free[r] + travel_steps(at[r], t.location, spec[r].speed), r)
                for r in sorted(spec)
                if t.reqcap <= spec[r].capabilities
            )
            if len(arrive) < t.reqno:
                continue  # cannot be staffed by these robots: left unplanned
            team = tuple(sorted(r for _, r in arrive[: t.reqno]))
            start = max([now, arrive[t.reqno - 1][0], *(e for e in deps if e is not None)])
            key = (*rank(t, start + t.work), i)
            if choice is None or key < choice[0]:
                choice = (key, i, t, team, start)
        if choice is None:
            break
        _, i, t, team, start = choice
        left.pop(i)
        order.append(t.id)
        ends[t.id] = start + t.work
        coalitions[t.id] = team
        for r in team:
            routes[r].append(t.id)
            free[r], at[r] = start + t.work, t.location
    for t in left:  # unstaffable now: planned at infinity (re-planned at the next event)
        ends[t.id] = 10**9
    return Plan(routes, coalitions, ends, name, tuple(order))


def run_central(stream: Stream, max_steps: int) -> Executed:
    world = World(stream)
    joins, retires = stream.team_changes()
    events = {t.release for t in stream.mission.tasks} | set(joins) | set(retires)
    routes: dict[str, list[str]] = {r: [] for r in world.present}
    coalition: dict[str, tuple[str, ...]] = {}
    retiring: set[str] = set()

    def may_work(tid: str, robots: list[str]) -> bool:
        task = world.tasks[tid]
        return (
            tid in coalition
            and set(coalition[tid]) <= set(robots)
            and all(d in world.achieved_at for d in task.hard_deps)
        )

    while not world.done and world.now < max_steps:
        s = world.now
        world.released(s)
        for spec in joins.get(s, ()):
            world.join(spec)
            routes[spec.id] = []
        retiring |= set(retires.get(s, ())) & world.present
        if s in events:
            _replan(world, routes, coalition, retiring)
        for r in sorted(retiring & world.present):
            if not routes[r]:
                world.leave(r)
        targets = {r: (rt[0] if rt else None) for r, rt in routes.items()}
        for t in world.step(targets, may_work):
            for r in coalition[t]:
                routes[r].remove(t)
    return Executed(world.log, world.achieved_at, world.now, 0)


def _replan(
    world: World,
    routes: dict[str, list[str]],
    coalition: dict[str, tuple[str, ...]],
    retiring: set[str],
) -> None:
    s = world.now
    left = [t for t in world.known(s) if t.id not in world.achieved_at]
    running = {t.id for t in left if world.progress[t.id] > 0}
    fixed_end = {t: a + 1 for t, a in world.achieved_at.items()}
    for t in running:
        fixed_end[t] = s + world.tasks[t].work - world.progress[t]
    free: list[Free] = []
    for r in sorted(world.present):
        cur = routes[r][0] if routes[r] and routes[r][0] in running else None
        routes[r] = [cur] if cur is not None else []
        if r in retiring:
            continue
        if cur is not None:
            free.append(Free(world.specs[r], world.tasks[cur].location, fixed_end[cur]))
        else:
            free.append(Free(world.specs[r], world.position[r], s))
    p = plan([t for t in left if t.id not in running], free, fixed_end, s)
    for r, rt in p.routes.items():
        routes[r].extend(rt)
    for t in [t for t in coalition if t not in running and t not in world.achieved_at]:
        del coalition[t]
    coalition.update(p.coalitions)
