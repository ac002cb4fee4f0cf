"""The MRTA solver: one team schedule that minimises the makespan, pure and deterministic.

Rules (multi-robot task allocation with coalitions and precedence, makespan objective):

- Planning (`plan_makespan`, pure and deterministic): from the mission (robots with their
  capabilities, start and speed; tasks with location, work, jointcap / reqcap, reqno,
  hard and soft dependencies) and the end depot, every robot computes the same team
  schedule. A serial schedule-generation scheme takes the tasks in a topological order;
  each task in turn gets a coalition (exactly `reqno` capable robots that jointly cover
  its jointcap) and the start
      max(max over members (free time + travel time),
          max(latest member free time, predecessors' finish) + overhead),
  where `overhead` (steps) stands for the coordination of a task: auction window, award
  and status delays. Time is in steps; travel time = ceil(distance / speed). The makespan
  is the time all robots are back at the end depot. Orders (and coalitions) are searched
  by an exact branch and bound when the mission is small (`exact_tasks`, with a node
  budget), then by a deterministic local search (a fixed budget, its pseudo-random
  sequence seeded from the inputs only). The result is cached (`functools.lru_cache`), so
  the robots of one process compute it once.
- `greedy_makespan` is the plain greedy's makespan (earliest-finishing task first): a
  baseline for benchmarks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations

from robot_agent.core.model import RobotSpec, Task, covers
from robot_agent.core.plan.release import released
from robot_agent.core.plan.search import fnv1a, improve_order

Point = tuple[float, float]

EXACT_TASKS = 12
NODE_BUDGET = 300_000
POOL = 10  # robots considered per task (the earliest to arrive) when coalitions abound
MAX_COALITIONS = 512  # more combinations than this: enumerate them per step from a pool


@dataclass(frozen=True, slots=True)
class TeamPlan:
    """A team schedule: tasks in the order the scheme placed them."""

    makespan: float
    order: tuple[str, ...]
    coalitions: tuple[tuple[str, ...], ...]  # per task of `order`, robot ids sorted
    starts: tuple[float, ...]
    finishes: tuple[float, ...]  # start + work: when the members are free again
    routes: tuple[tuple[str, tuple[str, ...]], ...]  # robot id -> its tasks in order
    exact: bool  # the branch and bound proved it optimal for the scheme's model

    def route(self, robot: str) -> tuple[str, ...]:
        for rid, tasks in self.routes:
            if rid == robot:
                return tasks
        return ()


# ---------------------------------------------------------------------------- planning


class _Problem:
    """Indices and travel tables of one planning problem."""

    def __init__(
        self,
        robots: tuple[RobotSpec, ...],
        tasks: tuple[Task, ...],
        end: Point | None,
        overhead: float,
    ) -> None:
        self.robots = robots
        self.tasks = tasks
        self.overhead = overhead
        n, m = len(tasks), len(robots)
        self.n, self.m = n, m
        index = {t.id: i for i, t in enumerate(tasks)}
        self.work = [float(t.work) for t in tasks]
        self.hard = [tuple(sorted({index[d] for d in t.hard_deps if d in index})) for t in tasks]
        self.soft = [tuple(sorted({index[d] for d in t.soft_deps if d in index})) for t in tasks]
        # places: tasks 0..n-1, then the robots' starts n..n+m-1
        places = [t.location for t in tasks] + [r.start for r in robots]
        e = end if end is not None else (0.0, 0.0)
        # per robot: travel[r][place][task] (ceil steps), home[r][place] (to the end depot)
        speeds = sorted({r.speed for r in robots})
        by_speed: dict[float, tuple[list[list[float]], list[float]]] = {}
        for s in speeds:
            tt = [
                [math.ceil(math.dist(p, q.location) / s - 1e-9) * 1.0 for q in tasks]
                for p in places
            ]
            home = [math.dist(p, e) / s if end is not None else 0.0 for p in places]
            by_speed[s] = (tt, home)
        self.travel = [by_speed[r.speed][0] for r in robots]
        self.home = [by_speed[r.speed][1] for r in robots]
        self.capable = [tuple(k for k, r in enumerate(robots) if r.can_do(t)) for t in tasks]
        self.static: list[list[tuple[int, ...]] | None] = []
        for i, t in enumerate(tasks):
            cap = self.capable[i]
            if t.reqno > len(cap):
                self.static.append([])
            elif math.comb(len(cap), t.reqno) <= MAX_COALITIONS:
                self.static.append([c for c in combinations(cap, t.reqno) if self._covers(i, c)])
            else:
                self.static.append(None)
        # robots in every coalition of a task (for the lower bound)
        self.forced: list[tuple[int, ...]] = []
        for i in range(n):
            cs = self.static[i]
            if cs:
                common = set(cs[0]).intersection(*cs[1:])
                self.forced.append(tuple(sorted(common)))
            else:
                self.forced.append(())
        self.min_home = [min(h[:n], default=0.0) for h in self.home]
        # every coalition enumerated: the branch and bound is exhaustive
        self.complete = all(cs is not None for cs in self.static)

    def _covers(self, i: int, combo: tuple[int, ...]) -> bool:
        return covers([self.robots[k].capabilities for k in combo], self.tasks[i].jointcap)

    def feasible(self) -> bool:
        for i in range(self.n):
            cs = self.static[i]
            if cs is not None and not cs:
                return False
            if cs is None and not self._covers(i, self.capable[i]):
                return False
        return self._topo() is not None

    def _topo(self) -> list[int] | None:
        indeg = [len(set(self.hard[i]) | set(self.soft[i])) for i in range(self.n)]
        succ: list[list[int]] = [[] for _ in range(self.n)]
        for i in range(self.n):
            for p in set(self.hard[i]) | set(self.soft[i]):
                succ[p].append(i)
        ready = [i for i in range(self.n) if indeg[i] == 0]
        out: list[int] = []
        while ready:
            i = ready.pop(0)
            out.append(i)
            for s in succ[i]:
                indeg[s] -= 1
                if indeg[s] == 0:
                    ready.append(s)
        return out if len(out) == self.n else None

    def coalitions(self, i: int, free: list[float], pos: list[int]) -> list[tuple[int, ...]]:
        cs = self.static[i]
        if cs is not None:
            return cs
        tt = self.travel
        cap = sorted(self.capable[i], key=lambda r: (free[r] + tt[r][pos[r]][i], r))[:POOL]
        reqno = self.tasks[i].reqno
        out = [c for c in combinations(sorted(cap), reqno) if self._covers(i, c)]
        if not out:  # the pool misses a skill: the earliest holder of each, then the rest
            ranked = sorted(self.capable[i], key=lambda r: (free[r] + tt[r][pos[r]][i], r))
            need = set(self.tasks[i].jointcap)
            pick: list[int] = []
            for r in ranked:
                if need & self.robots[r].capabilities:
                    pick.append(r)
                    need -= self.robots[r].capabilities
            pick += [r for r in ranked if r not in pick][: max(0, reqno - len(pick))]
            if len(pick) == reqno and self._covers(i, tuple(pick)):
                out = [tuple(sorted(pick))]
        return out

    def timing(
        self,
        i: int,
        c: tuple[int, ...],
        free: list[float],
        pos: list[int],
        fin: list[float],
        start: list[float],
    ) -> float:
        """Start of task i with coalition c in the current partial schedule."""
        tt = self.travel
        arrive = 0.0
        rel = 0.0
        for r in c:
            f = free[r]
            a = f + tt[r][pos[r]][i]
            if a > arrive:
                arrive = a
            if f > rel:
                rel = f
        deps = released(self.hard[i], self.soft[i], fin, start)
        if deps > rel:
            rel = deps
        rel += self.overhead
        return arrive if arrive > rel else rel

    def span(self, free: list[float], pos: list[int]) -> float:
        home = self.home
        return max(free[r] + home[r][pos[r]] for r in range(self.m))

    def initial(self) -> tuple[list[float], list[int], list[float], list[float]]:
        return [0.0] * self.m, [self.n + r for r in range(self.m)], [-1.0] * self.n, [0.0] * self.n

    def sgs(self, order: Sequence[int]) -> tuple[float, list[tuple[int, ...]]]:
        """The schedule of a task order: each task gets its earliest-finishing coalition
        (makespan inf when a task finds none)."""
        free, pos, fin, start = self.initial()
        chosen: list[tuple[int, ...]] = []
        for i in order:
            best: tuple[float, tuple[int, ...]] | None = None
            for c in self.coalitions(i, free, pos):
                s = self.timing(i, c, free, pos, fin, start)
                if best is None or (s, c) < best:
                    best = (s, c)
            if best is None:
                return math.inf, chosen
            s, c = best
            f = s + self.work[i]
            start[i], fin[i] = s, f
            for r in c:
                free[r], pos[r] = f, i
            chosen.append(c)
        return self.span(free, pos), chosen

    def greedy(self) -> tuple[float, list[int], list[tuple[int, ...]]] | None:
        """Repeatedly the eligible task and coalition that finish first (ties: task index);
        None when some task finds no coalition."""
        free, pos, fin, start = self.initial()
        done = [False] * self.n
        order: list[int] = []
        chosen: list[tuple[int, ...]] = []
        for _ in range(self.n):
            best: tuple[float, int, tuple[int, ...]] | None = None
            for i in range(self.n):
                if done[i] or not self._eligible(i, done):
                    continue
                for c in self.coalitions(i, free, pos):
                    f = self.timing(i, c, free, pos, fin, start) + self.work[i]
                    if best is None or (f, i, c) < best:
                        best = (f, i, c)
            if best is None:
                return None
            f, i, c = best
            start[i], fin[i], done[i] = f - self.work[i], f, True
            for r in c:
                free[r], pos[r] = f, i
            order.append(i)
            chosen.append(c)
        return self.span(free, pos), order, chosen

    def _eligible(self, i: int, done: list[bool]) -> bool:
        return all(done[p] for p in self.hard[i]) and all(done[p] for p in self.soft[i])

    def branch_and_bound(
        self, incumbent: float, budget: int
    ) -> tuple[float, list[int], list[tuple[int, ...]], bool]:
        """Exhaustive search over (task, coalition) sequences, pruned by a lower bound and
        by partial-order reduction (two adjacent independent placements commute, so only
        the one with the lower task index first is explored). Returns the best sequence
        strictly better than `incumbent` (empty when none) and whether it finished."""
        n, m = self.n, self.m
        free, pos, fin, start = self.initial()
        done = [False] * n
        oh = self.overhead
        # forced work per robot: (work + overhead) of the undone tasks it must do
        forced = [0.0] * m
        for i in range(n):
            for r in self.forced[i]:
                forced[r] += self.work[i] + oh
        best_val = incumbent
        best_seq: list[tuple[int, tuple[int, ...]]] = []
        seq: list[tuple[int, tuple[int, ...]]] = []
        nodes = 0
        finished = True
        home, min_home = self.home, self.min_home

        def bound() -> float:
            lb = 0.0
            for r in range(m):
                b = free[r] + home[r][pos[r]]
                if forced[r] > 0:
                    b = max(b, free[r] + forced[r] + min_home[r])
                if b > lb:
                    lb = b
            return lb

        def dfs(prev: int, prev_c: tuple[int, ...]) -> None:
            nonlocal best_val, best_seq, nodes, finished
            nodes += 1
            if nodes > budget:
                finished = False
                return
            if len(seq) == n:
                val = self.span(free, pos)
                if val < best_val - 1e-9:
                    best_val, best_seq = val, list(seq)
                return
            if bound() >= best_val - 1e-9:
                return
            moves: list[tuple[float, int, tuple[int, ...], float]] = []
            for i in range(n):
                if done[i] or not self._eligible(i, done):
                    continue
                indep_prev = prev >= 0 and prev not in self.hard[i] and prev not in self.soft[i]
                for c in self.coalitions(i, free, pos):
                    if indep_prev and i < prev and not set(c) & set(prev_c):
                        continue  # the same as placing i first: explored there
                    s = self.timing(i, c, free, pos, fin, start)
                    moves.append((s + self.work[i], i, c, s))
            moves.sort()
            for f, i, c, s in moves:
                saved = [(r, free[r], pos[r]) for r in c]
                start[i], fin[i], done[i] = s, f, True
                for r in c:
                    free[r], pos[r] = f, i
                for r in self.forced[i]:
                    forced[r] -= self.work[i] + oh
                seq.append((i, c))
                dfs(i, c)
                seq.pop()
                for r in self.forced[i]:
                    forced[r] += self.work[i] + oh
                for r, fr, ps in saved:
                    free[r], pos[r] = fr, ps
                start[i], fin[i], done[i] = 0.0, -1.0, False
                if not finished:
                    return

        dfs(-1, ())
        return best_val, [i for i, _ in best_seq], [c for _, c in best_seq], finished

    def local_search(
        self, order: list[int], value: float, iterations: int, seed: int
    ) -> tuple[float, list[int]]:
        """Move one task to another place its dependencies allow; keep the move when the
        makespan does not grow. A fixed number of moves, xorshift-driven (`plan.search`)."""
        n = self.n
        succ: list[set[int]] = [set() for _ in range(n)]
        for i in range(n):
            for p in (*self.hard[i], *self.soft[i]):
                succ[p].add(i)
        preds = [frozenset({*self.hard[i], *self.soft[i]}) for i in range(n)]
        return improve_order(order, value, iterations, seed, preds, succ, lambda o: self.sgs(o)[0])


def _seed(robots: tuple[RobotSpec, ...], tasks: tuple[Task, ...]) -> int:
    """FNV-1a over the inputs' text: the same seed in every process (no hash seed)."""
    return fnv1a(
        repr([(r.id, sorted(r.capabilities), r.start, r.speed) for r in robots])
        + repr([(t.id, t.location, t.work, t.reqno, sorted(t.jointcap)) for t in tasks])
    )


@lru_cache(maxsize=32)
def plan_makespan(
    robots: tuple[RobotSpec, ...],
    tasks: tuple[Task, ...],
    end: Point | None,
    overhead: float = 6.0,
    exact_tasks: int = EXACT_TASKS,
    node_budget: int = NODE_BUDGET,
    iterations: int | None = None,
) -> TeamPlan | None:
    """The team schedule of the module rules, or None when the mission has none."""
    robots = tuple(sorted(robots, key=lambda r: r.id))
    if not robots:
        return None
    prob = _Problem(robots, tasks, end, overhead)
    greedy = prob.greedy() if prob.feasible() else None
    if greedy is None:
        return None
    value, order, chosen = greedy
    exact = False
    if prob.n <= exact_tasks:
        val, seq, cs, finished = prob.branch_and_bound(value + 1e-6, node_budget)
        exact = finished and prob.complete
        if seq:
            value, order, chosen = val, seq, cs
    if not exact:
        budget = iterations if iterations is not None else max(200, 40_000 // max(1, prob.n))
        val, better = prob.local_search(order, value, budget, _seed(robots, tasks))
        if val < value - 1e-9:
            value, order, chosen = val, better, prob.sgs(better)[1]
    return _schedule(prob, order, chosen, exact)


def _schedule(
    prob: _Problem, order: list[int], chosen: list[tuple[int, ...]], exact: bool
) -> TeamPlan:
    """Replay a sequence of (task, coalition) placements through the scheme."""
    free, pos, fin, start = prob.initial()
    coals: list[tuple[str, ...]] = []
    routes: dict[str, list[str]] = {r.id: [] for r in prob.robots}
    for i, c in zip(order, chosen, strict=True):
        s = prob.timing(i, c, free, pos, fin, start)
        f = s + prob.work[i]
        start[i], fin[i] = s, f
        for r in c:
            free[r], pos[r] = f, i
            routes[prob.robots[r].id].append(prob.tasks[i].id)
        coals.append(tuple(prob.robots[r].id for r in c))
    return TeamPlan(
        makespan=prob.span(free, pos),
        order=tuple(prob.tasks[i].id for i in order),
        coalitions=tuple(coals),
        starts=tuple(start[i] for i in order),
        finishes=tuple(fin[i] for i in order),
        routes=tuple((rid, tuple(ts)) for rid, ts in routes.items()),
        exact=exact,
    )


def greedy_makespan(
    robots: Sequence[RobotSpec], tasks: Sequence[Task], end: Point | None, overhead: float = 6.0
) -> float | None:
    """The makespan of the plain greedy (earliest-finishing task first): a baseline."""
    prob = _Problem(tuple(sorted(robots, key=lambda r: r.id)), tuple(tasks), end, overhead)
    greedy = prob.greedy() if prob.feasible() else None
    return greedy[0] if greedy is not None else None
