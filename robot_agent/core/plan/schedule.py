"""The team-schedule solver for any mission: pure, deterministic, fast enough to rerun.

Rules (the mission's semantics, as the simulator executes them):

- A task needs a coalition of exactly `reqno` robots, each qualified (`RobotSpec.can_do`:
  its reqcap, and one skill of the jointcap if any), jointly covering `jointcap`. The
  members start it together at its site and are busy for `work` steps.
- Hard dependency: start after the dependency's end. Soft: start after its start (one
  step later: the start is learnt by message).
- Travel time is ceil(distance / speed) steps (the simulator moves `speed` per step).
- A robot free at `free` (at its last site) reaches task i at `free + travel`. The start
  of a task is max(every member's arrival, max(members' free times, the dependencies'
  release) + `overhead`): `overhead` (steps) stands for the coordination of a task (the
  auction and the award), which overlaps the members' travel. Makespan = the last end.
- Construction (`sgs`): a serial schedule-generation scheme over a task order (each task
  after its dependencies). Each task takes its earliest-starting coalition; between equal
  starts, the robots with fewer capabilities (so versatile robots stay free for the tasks
  only they can do), then the lower id.
- Orders: the priority rule (longest remaining path first: `work + overhead` along hard
  dependencies to the mission's end; then the task's `priority`) and, for missions small
  enough, four greedy dispatches (the ready task that starts or finishes first; ties by
  the remaining path or not, then `priority`); the best of them, then a local search that
  moves one task to another place its dependencies allow, kept when the makespan does not
  grow. Its moves come from a xorshift seeded from the inputs only, and its budget is a
  count of candidate robots scanned (`budget`), never a clock, so every robot computes
  the same schedule. More budget never gives a worse schedule (anytime: the search only
  keeps improvements). `priority` only breaks ties.
- Objective: deadlines first, then the makespan. A task's lateness is how far its end
  passes its `deadline` (deadlines are mission steps; `now` is the step the plan starts
  at, its time 0); an order is valued `makespan + LATE_WEIGHT * total lateness`, so a
  schedule that is later in all is never preferred for being shorter. With a deadline
  in the mission, an earliest-deadline-first order is tried as a start too. A mission
  without deadlines is planned exactly as before.
- Cost: one evaluation is O(tasks x qualified robots); distances are computed when
  needed, never as a full table, so 2,000 tasks and 200 robots plan in well under a second
  (`docs/quality.md`).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

from robot_agent.core.domains.makespan import TeamPlan
from robot_agent.core.model import RobotSpec, Task, covers
from robot_agent.core.plan.release import released
from robot_agent.core.plan.search import fnv1a, improve_order

Point = tuple[float, float]

POOL = 3  # robots beyond reqno considered for a joint-skill task (by their start)
MAX_COMBOS = 64  # coalitions tried per joint-skill task
# the local search's effort: candidate robots scanned, summed over the evaluations (one
# evaluation scans every qualified robot of every task)
DEFAULT_BUDGET = 400_000
MAX_WORK = 10**15  # steps of work a plan can count (a float's exact integers)
GREEDY_MAX = 4_000  # tasks x robots up to which the greedy orders are tried too
LATE_WEIGHT = 1e6  # a step of lateness outweighs any makespan a plan can have here


@dataclass(frozen=True, slots=True)
class Problem:
    """A mission's tasks and team, indexed for the scheme (robots sorted by id)."""

    robots: tuple[RobotSpec, ...]
    tasks: tuple[Task, ...]
    overhead: float
    hard: tuple[tuple[int, ...], ...]
    soft: tuple[tuple[int, ...], ...]
    preds: tuple[frozenset[int], ...]  # hard and soft predecessors
    succ: tuple[tuple[int, ...], ...]  # hard and soft successors
    capable: tuple[tuple[int, ...], ...]  # per task: qualified robots, fewest skills first
    # per task: robots its coalition must include (what a repair keeps of a plan)
    keep: tuple[tuple[int, ...], ...]
    topo: tuple[int, ...]  # a topological order (empty: the dependencies have a cycle)
    tail: tuple[float, ...]  # longest remaining path from each task's start to the end
    # per task: its deadline in plan time (inf: none); `dated`: some task has one
    due: tuple[float, ...] = ()
    dated: bool = False
    # `pin`: a robot a task keeps does that task before any other (a revision's running
    # tasks); `held`: per robot, the index of the task that keeps it (-1: none)
    pin: bool = False
    held: tuple[int, ...] = ()

    @classmethod
    def of(
        cls,
        robots: Sequence[RobotSpec],
        tasks: Sequence[Task],
        overhead: float,
        keep: Mapping[str, Sequence[str]] | None = None,
        now: int = 0,
        pin: bool = False,
    ) -> Problem:
        """`keep`: task id -> robot ids its coalition must include; `now`: the mission step
        that is the plan's time 0 (deadlines are mission steps); `pin`: a kept robot does
        its kept task first."""
        rs = tuple(sorted(robots, key=lambda r: r.id))
        kept = keep or {}
        ts = tuple(tasks)
        rid = {r.id: k for k, r in enumerate(rs)}
        keep_t = tuple(tuple(sorted(rid[r] for r in kept.get(t.id, ()) if r in rid)) for t in ts)
        index = {t.id: i for i, t in enumerate(ts)}
        hard = tuple(tuple(sorted({index[d] for d in t.hard_deps if d in index})) for t in ts)
        soft = tuple(tuple(sorted({index[d] for d in t.soft_deps if d in index})) for t in ts)
        preds = tuple(frozenset({*hard[i], *soft[i]}) for i in range(len(ts)))
        succ_l: list[list[int]] = [[] for _ in ts]
        for i in range(len(ts)):
            for p in preds[i]:
                succ_l[p].append(i)
        succ = tuple(tuple(sorted(x)) for x in succ_l)
        # robots ordered by (number of capabilities, id): the tie-break of `sgs`
        rank = sorted(range(len(rs)), key=lambda k: (len(rs[k].capabilities), rs[k].id))
        capable = tuple(tuple(k for k in rank if rs[k].can_do(t)) for t in ts)
        topo = _topological(preds, succ)
        tail = _tails(ts, hard, succ, topo, overhead)
        due = tuple(math.inf if t.deadline is None else float(t.deadline - now) for t in ts)
        dated = any(t.deadline is not None for t in ts)
        held = [-1] * len(rs)
        if pin:
            for i, ks in enumerate(keep_t):
                for k in ks:
                    held[k] = i
        return cls(
            rs,
            ts,
            overhead,
            hard,
            soft,
            preds,
            succ,
            capable,
            keep_t,
            topo,
            tail,
            due,
            dated,
            pin,
            tuple(held),
        )

    @property
    def n(self) -> int:
        return len(self.tasks)

    def feasible(self) -> bool:
        if len(self.topo) != self.n:
            return False
        if any(t.work > MAX_WORK for t in self.tasks):
            return False  # beyond what a float counts exactly: no plan (robots fall back)
        for i, t in enumerate(self.tasks):
            cap = self.capable[i]
            caps = [self.robots[k].capabilities for k in cap]
            if len(cap) < t.reqno or not covers(caps, t.jointcap):
                return False
            if not set(self.keep[i]) <= set(cap) or len(self.keep[i]) > t.reqno:
                return False
        return True

    def priority_order(self, by_due: bool = False) -> list[int]:
        """Dependencies first; among the ready tasks the longest remaining path first (the
        earliest deadline first, `by_due`), then the higher `priority`."""
        n = self.n
        indeg = [len(p) for p in self.preds]
        key = [
            (
                self._later(i),
                self.due[i] if by_due else 0.0,
                -self.tail[i],
                -self.tasks[i].priority,
                i,
            )
            for i in range(n)
        ]
        heap = [key[i] for i in range(n) if indeg[i] == 0]
        heapq.heapify(heap)
        out: list[int] = []
        while heap:
            i = heapq.heappop(heap)[-1]
            out.append(i)
            for s in self.succ[i]:
                indeg[s] -= 1
                if indeg[s] == 0:
                    heapq.heappush(heap, key[s])
        return out

    def _later(self, i: int) -> int:
        """0 for a task placed first (a kept task, when `pin`), else 1."""
        return 0 if self.pin and self.keep[i] else 1

    # ------------------------------------------------------------------ the scheme

    def sgs(self, order: Sequence[int]) -> tuple[float, list[tuple[int, ...]], list[float]]:
        """The objective's value (the makespan, plus LATE_WEIGHT per step of lateness),
        coalitions (per task index) and starts of a task order (inf when a task finds no
        coalition)."""
        state = _State(self)
        for i in order:
            if not state.place(i):
                return math.inf, state.chosen, state.start
        return state.span + LATE_WEIGHT * state.late, state.chosen, state.start

    def dispatch(self, by_finish: bool, by_tail: bool) -> list[int]:
        """The greedy order: repeatedly the ready task that starts (or finishes) first
        (ties: the longest remaining path if `by_tail`, the higher `priority`, the index).
        [] when a task finds no coalition."""
        n = self.n
        state = _State(self)
        indeg = [len(p) for p in self.preds]
        ready = {i for i in range(n) if indeg[i] == 0}
        out: list[int] = []
        while ready:
            best: tuple[int, float, float, int, int] | None = None
            for i in sorted(ready):
                at = state.earliest(i)
                if at is None:
                    return []
                key = (
                    self._later(i),
                    at[0] + (self.tasks[i].work if by_finish else 0.0),
                    -self.tail[i] if by_tail else 0.0,
                    -self.tasks[i].priority,
                    i,
                )
                if best is None or key < best:
                    best = key
            assert best is not None
            i = best[-1]
            state.place(i)
            out.append(i)
            ready.discard(i)
            for x in self.succ[i]:
                indeg[x] -= 1
                if indeg[x] == 0:
                    ready.add(x)
        return out if len(out) == n else []

    # ------------------------------------------------------------------ the search

    def improve(
        self, order: list[int], value: float, evaluations: int, seed: int
    ) -> tuple[float, list[int]]:
        """The shared local search (`plan.search`) over this problem's orders."""
        succ = [frozenset(x) for x in self.succ]
        sgs = self.sgs
        return improve_order(order, value, evaluations, seed, self.preds, succ, lambda o: sgs(o)[0])

    def team_plan(
        self,
        order: Sequence[int],
        scheduled: tuple[float, list[tuple[int, ...]], list[float]] | None = None,
    ) -> TeamPlan:
        """The plan of this order (`scheduled`: its `sgs` result, if at hand)."""
        _, chosen, start = scheduled if scheduled is not None else self.sgs(order)
        span = max((start[i] + self.tasks[i].work for i in order), default=0.0)
        routes: dict[str, list[str]] = {r.id: [] for r in self.robots}
        for i in order:
            for k in chosen[i]:
                routes[self.robots[k].id].append(self.tasks[i].id)
        return TeamPlan(
            makespan=span,
            order=tuple(self.tasks[i].id for i in order),
            coalitions=tuple(tuple(self.robots[k].id for k in chosen[i]) for i in order),
            starts=tuple(start[i] for i in order),
            finishes=tuple(start[i] + self.tasks[i].work for i in order),
            routes=tuple((rid, tuple(ts)) for rid, ts in routes.items()),
            exact=False,
        )


class _State:
    """A partial schedule: each robot's free time and place, each placed task's times."""

    __slots__ = (
        "chosen",
        "fin",
        "free",
        "late",
        "placed",
        "pos",
        "prob",
        "span",
        "speed",
        "start",
    )

    def __init__(self, prob: Problem) -> None:
        self.prob = prob
        m, n = len(prob.robots), prob.n
        self.free = [0.0] * m
        self.pos: list[Point] = [r.start for r in prob.robots]
        self.speed = [r.speed for r in prob.robots]
        self.start = [0.0] * n
        self.fin = [0.0] * n
        self.chosen: list[tuple[int, ...]] = [()] * n
        self.span = 0.0
        self.late = 0.0  # total lateness (steps past deadlines)
        self.placed = [False] * n

    def earliest(self, i: int) -> tuple[float, tuple[int, ...]] | None:
        """Task i's earliest start and its coalition, in this partial schedule."""
        prob = self.prob
        t = prob.tasks[i]
        loc = t.location
        oh = prob.overhead
        rel = released(prob.hard[i], prob.soft[i], self.fin, self.start) + oh
        free, pos, speed = self.free, self.pos, self.speed
        dist, ceil = math.dist, math.ceil
        # each robot's earliest start here: its arrival, and its free time + overhead
        ready: list[tuple[float, int, int]] = []
        held, placed = prob.held, self.placed
        for k in prob.capable[i]:
            if prob.pin and held[k] >= 0 and held[k] != i and not placed[held[k]]:
                continue  # k does its kept task first
            f = free[k]
            d = dist(pos[k], loc) / speed[k]
            # a distance too large for an integer (coordinates near the float limit):
            # infinite, and the plan with it (no plan: the robots fall back)
            a = f + (ceil(d - 1e-9) if d < 1e15 else math.inf)
            ready.append((a if a > f + oh else f + oh, len(ready), k))
        best = _coalition(prob, t, ready, prob.keep[i])
        if best is None:
            return None
        return (best[0] if best[0] > rel else rel), best[1]

    def place(self, i: int) -> bool:
        at = self.earliest(i)
        if at is None:
            return False
        s, c = at
        f = s + self.prob.tasks[i].work
        self.start[i], self.fin[i], self.chosen[i] = s, f, c
        self.placed[i] = True
        loc = self.prob.tasks[i].location
        for k in c:
            self.free[k], self.pos[k] = f, loc
        if f > self.span:
            self.span = f
        due = self.prob.due[i] if self.prob.dated else math.inf
        if f > due:
            self.late += f - due
        return True


def _coalition(
    prob: Problem, t: Task, ready: list[tuple[float, int, int]], keep: tuple[int, ...]
) -> tuple[float, tuple[int, ...]] | None:
    """The earliest-starting coalition from (earliest start, rank, robot) candidates that
    includes the robots of `keep`."""
    if keep:
        kept = [c for c in ready if c[2] in keep]
        others = [c for c in ready if c[2] not in keep]
        need = t.reqno - len(kept)
        if len(kept) != len(keep) or need < 0 or len(others) < need:
            return None
        first = heapq.nsmallest(need + (POOL if t.jointcap else 0), others)
        pool = kept + first
        fixed = len(kept)
    else:
        if len(ready) < t.reqno:
            return None
        pool = heapq.nsmallest(t.reqno + (POOL if t.jointcap else 0), ready)
        fixed, need = 0, t.reqno
    if not t.jointcap:
        c = pool[: fixed + need]
        return max(x[0] for x in c), tuple(sorted(x[2] for x in c))
    caps = [prob.robots[x[2]].capabilities for x in pool]
    best: tuple[float, tuple[int, ...]] | None = None
    head = tuple(range(fixed))
    for tried, rest in enumerate(combinations(range(fixed, len(pool)), need)):
        if tried >= MAX_COMBOS:
            break
        combo = head + rest
        if covers([caps[j] for j in combo], t.jointcap):
            s = max(pool[j][0] for j in combo)
            if best is None or s < best[0]:
                best = (s, tuple(sorted(pool[j][2] for j in combo)))
    if best is not None:
        return best
    # the earliest pool misses a skill: the earliest holder of each missing skill
    pick = pool[:fixed]
    missing = set(t.jointcap)
    for x in pick:
        missing -= prob.robots[x[2]].capabilities
    for x in sorted(ready):
        if x not in pick and missing & prob.robots[x[2]].capabilities:
            pick.append(x)
            missing -= prob.robots[x[2]].capabilities
    pick += [x for x in sorted(ready) if x not in pick][: max(0, t.reqno - len(pick))]
    if len(pick) != t.reqno or missing:
        return None
    return max(x[0] for x in pick), tuple(sorted(x[2] for x in pick))


def _topological(
    preds: tuple[frozenset[int], ...], succ: tuple[tuple[int, ...], ...]
) -> tuple[int, ...]:
    left = [len(p) for p in preds]
    topo = [i for i in range(len(preds)) if left[i] == 0]
    k = 0
    while k < len(topo):
        for s in succ[topo[k]]:
            left[s] -= 1
            if left[s] == 0:
                topo.append(s)
        k += 1
    return tuple(topo) if len(topo) == len(preds) else ()


def _tails(
    tasks: tuple[Task, ...],
    hard: tuple[tuple[int, ...], ...],
    succ: tuple[tuple[int, ...], ...],
    topo: tuple[int, ...],
    overhead: float,
) -> tuple[float, ...]:
    """Longest path from a task's start to the mission's end: work + overhead along hard
    dependencies, one step along soft ones."""
    tail = [0.0] * len(tasks)
    for i in reversed(topo):
        w = min(tasks[i].work, MAX_WORK) + overhead  # (no plan beyond MAX_WORK anyway)
        best = w
        for s in succ[i]:
            best = max(best, w + tail[s] if i in hard[s] else 1 + tail[s])
        tail[i] = best
    return tuple(tail)


def input_seed(robots: Sequence[RobotSpec], tasks: Sequence[Task]) -> int:
    """The search's seed, from the inputs' text only."""
    return fnv1a(
        repr(sorted((r.id, sorted(r.capabilities), r.start, r.speed) for r in robots))
        + repr(
            [
                (t.id, t.location, t.work, t.reqno, sorted(t.jointcap), sorted(t.reqcap))
                for t in tasks
            ]
        )
    )


def plan_team(
    robots: Sequence[RobotSpec],
    tasks: Sequence[Task],
    overhead: float = 4.0,
    budget: int = DEFAULT_BUDGET,
    keep: Mapping[str, Sequence[str]] | None = None,
    now: int = 0,
    pin: bool = False,
) -> TeamPlan | None:
    """The team schedule of the module rules, or None when the mission has none (a task no
    coalition of this team can do, or cyclic dependencies). `budget` bounds the local
    search (`DEFAULT_BUDGET`). `keep`: robots a task's coalition must include. `now`: the
    mission step the plan starts at (its deadlines are mission steps). `pin`: a kept robot
    does its kept task before any other. No tasks: the empty plan (tasks that arrive later
    are planned by a revision)."""
    prob = Problem.of(robots, tasks, overhead, keep, now, pin)
    if not prob.tasks:
        return prob.team_plan([])
    if not prob.robots or not prob.feasible():
        return None
    starts = [prob.priority_order()]
    if prob.dated:
        starts.append(prob.priority_order(by_due=True))
    if prob.n * len(prob.robots) <= GREEDY_MAX:
        starts += [prob.dispatch(f, t) for f in (True, False) for t in (True, False)]
    scored = [(prob.sgs(o), k, o) for k, o in enumerate(starts) if o]
    best, _, order = min(scored, key=lambda x: (x[0][0], x[1]))
    if math.isinf(best[0]):
        return None
    evaluations = budget // max(1, sum(len(c) for c in prob.capable))
    if evaluations < 2:  # no room to search: the construction's schedule
        return prob.team_plan(order, best)
    _, order = prob.improve(order, best[0], evaluations, input_seed(robots, tasks))
    return prob.team_plan(order)
