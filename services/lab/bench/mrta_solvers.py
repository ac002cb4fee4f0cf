"""Centralised reference solvers for the MRTA precedence benchmark, never used by the robots.

The problem (Bichler's MRTA set, `benchmarks/README.md`):
- Robot r holds the skills Q[r] and starts at task 0's location (the start depot); the last
  task index is the end depot. Tasks 1..n-2 are the real tasks.
- Task k is executed once, by a coalition: a non-empty set of robots whose skills jointly
  cover R[k] (every required skill held by at least one member). All members are at the
  task's location when it starts and stay for T_e[k]; a robot may arrive early and wait.
- A robot visits its tasks in order: the start of task j is at least the start of its
  previous task i plus T_e[i] plus T_t[i][j] (from the start depot: at least T_t[0][j]).
- Precedence [i, j]: task i finishes (start + T_e[i]) before task j starts.
- Makespan: the time all robots are back at the end depot, i.e. the maximum over robots of
  (finish of its last task + T_t[last][end]); a robot that does nothing travels start ->
  end directly and contributes T_t[0][end].

Solvers (yardsticks of `mrcf bench mrta` and `mrcf bench quality`):
- `cpsat_mrta`: an exact CP-SAT model (the optional `bench` extra). Booleans x[r, k]
  (robot r works on task k), per-skill coverage, per robot one add_circuit over {depot 0} u
  tasks (self-loops for skipped tasks; arc 0->k leaves the start depot, arc k->0 goes to
  the end depot; the depot self-loop marks an idle robot), one integer start S_k per task
  shared by the coalition, arc literal => S_j >= S_i + T_e[i] + T_t[i][j], precedence, and
  makespan >= S_k + T_e[k] + T_t[k][end] when robot r ends at k. Times are scaled by 1000
  and rounded UP, so every integer solution is feasible with the float data; the reported
  schedule is the solution's coalitions and orders re-timed with the float data (earliest
  starts), and the reported makespan is that float value. `optimal` is CP-SAT's OPTIMAL
  status (for the integer model, which over-estimates each time by < 0.001 per term).
  The search uses a fixed seed and a fixed number of workers (default 2) and starts from
  the SSI schedule as a hint. With more than one worker CP-SAT is not bit-deterministic:
  which worker finds what first depends on thread timing, so a run stopped by the time
  limit may return a different makespan, and even a proven-optimal run may return a
  different one of several optimal schedules (same makespan). num_workers=1 is
  deterministic. A robot that holds none of a task's skills is not offered that task
  (it could only add a detour) when the travel times obey the triangle inequality.
- `ssi_mrta`: a sequential single-item auction (Koenig et al.'s SSI market rule adapted to
  coalitions), centralised and lossless, deterministic: in each round, among unallocated
  tasks whose predecessors are all allocated, every minimal covering coalition bids the
  task's finish time if the task is appended to the end of every member's current
  schedule (start = the maximum over members of their free time + travel from their last
  location, and no earlier than the finish of the task's predecessors); the earliest
  finish wins (ties: lower task index, then the lexicographically smaller robot tuple).
  Myopic and greedy: it shows what the market rule achieves, not an optimum. A task that
  needs no skill is bid on by single robots.
- `check_schedule`: an independent checker of all the rules above, used on both.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

from services.lab.bench.instances import MrtaInstance
from services.lab.bench.longest import longest_paths
from services.lab.bench.solvers import SolverUnavailable

SCALE = 1000  # CP-SAT time unit: 1/1000 of the instance's time unit
REL_TOL = 1e-6


@dataclass(frozen=True)
class MrtaSchedule:
    """A complete schedule. Indices follow the instance: depots 0 and n-1 have no
    coalition (empty tuple) and start 0.0; `routes[r]` is robot r's ordered task list
    (real tasks only, without the depots)."""

    coalitions: tuple[tuple[int, ...], ...]  # per task index, sorted robot indices
    starts: tuple[float, ...]  # per task index
    routes: tuple[tuple[int, ...], ...]  # per robot
    makespan: float
    optimal: bool
    solver: str
    wall_s: float

    def to_json(self) -> dict[str, Any]:
        n = len(self.coalitions)
        return {
            "solver": self.solver,
            "makespan": self.makespan,
            "optimal": self.optimal,
            "wall_s": self.wall_s,
            "tasks": [
                {"task": k, "robots": list(self.coalitions[k]), "start": self.starts[k]}
                for k in range(1, n - 1)
            ],
            "routes": [list(rt) for rt in self.routes],
        }


def robot_makespan(inst: MrtaInstance, route: Sequence[int], starts: Sequence[float]) -> float:
    """When this robot is back at the end depot."""
    end = inst.n_tasks - 1
    if not route:
        return inst.travel[0][end]
    last = route[-1]
    return starts[last] + inst.exec_time[last] + inst.travel[last][end]


def schedule_makespan(
    inst: MrtaInstance, routes: Sequence[Sequence[int]], starts: Sequence[float]
) -> float:
    return max(robot_makespan(inst, rt, starts) for rt in routes)


def check_schedule(inst: MrtaInstance, sched: MrtaSchedule) -> list[str]:
    """Why this schedule breaks the rules of the module docstring (empty: valid)."""
    n, nr = inst.n_tasks, inst.n_robots
    out: list[str] = []
    if len(sched.coalitions) != n or len(sched.starts) != n:
        return [f"{len(sched.coalitions)} coalitions, {len(sched.starts)} starts for {n} tasks"]
    if len(sched.routes) != nr:
        return [f"{len(sched.routes)} routes for {nr} robots"]
    real = range(1, n - 1)
    for k in (0, n - 1):
        if sched.coalitions[k]:
            out.append(f"depot {k} has a coalition {list(sched.coalitions[k])}")
    for k, st in enumerate(sched.starts):
        if not math.isfinite(st) or st < 0:
            out.append(f"task {k} has start {st}")
    on_route: dict[int, list[int]] = {k: [] for k in real}
    for r, rt in enumerate(sched.routes):
        for k in rt:
            if k not in on_route:
                out.append(f"robot {r} route has {k}, not a task in 1..{n - 2}")
            elif r in on_route[k]:
                out.append(f"robot {r} visits task {k} twice")
            else:
                on_route[k].append(r)
    for k in real:
        co = sched.coalitions[k]
        if not co:
            out.append(f"task {k} is not scheduled (empty coalition)")
            continue
        if len(set(co)) != len(co) or any(not 0 <= r < nr for r in co):
            out.append(f"task {k} has a bad coalition {list(co)}")
            continue
        if sorted(co) != sorted(on_route[k]):
            out.append(
                f"task {k}: coalition {sorted(co)} but on the routes of {sorted(on_route[k])}"
            )
        have = frozenset().union(*(inst.skills[r] for r in co))
        if not inst.required[k] <= have:
            out.append(
                f"task {k}: coalition {sorted(co)} lacks skills {sorted(inst.required[k] - have)}"
            )
    if out:
        return out
    s, te, tt = sched.starts, inst.exec_time, inst.travel
    eps = 1e-9
    for r, rt in enumerate(sched.routes):
        prev = 0
        ready = 0.0
        for k in rt:
            earliest = ready + tt[prev][k]
            if s[k] < earliest - eps * max(1.0, earliest):
                where = "the start depot" if prev == 0 else f"task {prev}"
                out.append(
                    f"robot {r}: task {k} starts at {s[k]:.6f}, before it can arrive from "
                    f"{where} ({earliest:.6f})"
                )
            prev, ready = k, s[k] + te[k]
    for i, j in inst.precedence:
        if s[j] < s[i] + te[i] - eps * max(1.0, s[i] + te[i]):
            out.append(
                f"precedence {i} -> {j}: task {j} starts at {s[j]:.6f} before task {i} "
                f"finishes ({s[i] + te[i]:.6f})"
            )
    ms = schedule_makespan(inst, sched.routes, s)
    if not math.isclose(sched.makespan, ms, rel_tol=REL_TOL, abs_tol=REL_TOL):
        out.append(f"makespan {sched.makespan:.6f} but the robots are back at {ms:.6f}")
    return out


def earliest_starts(inst: MrtaInstance, routes: Sequence[Sequence[int]]) -> list[float]:
    """Earliest start times (float data) for these coalitions and orders: the longest
    paths over the robots' order arcs and the precedence arcs. Raises ValueError on a
    cycle (orders that contradict each other or the precedence)."""
    n = inst.n_tasks
    te, tt = inst.exec_time, inst.travel
    # task 0 is the start depot: an arc from it is an arc from the origin (None)
    preds: dict[int, list[tuple[int | None, float]]] = {k: [] for k in range(1, n - 1)}
    for rt in routes:
        prev = 0
        for k in rt:
            preds[k].append((prev or None, (te[prev] if prev else 0.0) + tt[prev][k]))
            prev = k
    for i, j in inst.precedence:
        preds[j].append((i or None, te[i]))
    starts = [0.0] * n
    for k, at in longest_paths(range(1, n - 1), preds).items():
        starts[k] = at
    return starts


def _schedule(
    inst: MrtaInstance,
    routes: Sequence[Sequence[int]],
    starts: Sequence[float],
    optimal: bool,
    solver: str,
    wall_s: float,
) -> MrtaSchedule:
    n = inst.n_tasks
    co: list[list[int]] = [[] for _ in range(n)]
    for r, rt in enumerate(routes):
        for k in rt:
            co[k].append(r)
    return MrtaSchedule(
        coalitions=tuple(tuple(sorted(c)) for c in co),
        starts=tuple(float(x) for x in starts),
        routes=tuple(tuple(rt) for rt in routes),
        makespan=schedule_makespan(inst, routes, starts),
        optimal=optimal,
        solver=solver,
        wall_s=round(wall_s, 3),
    )


def minimal_covers(inst: MrtaInstance, need: frozenset[int]) -> list[tuple[int, ...]]:
    """Robot tuples (sorted) covering `need` with no covering proper subset, in
    lexicographic order; single robots if `need` is empty."""
    if not need:
        return [(r,) for r in range(inst.n_robots)]
    covers: list[tuple[int, ...]] = []
    for size in range(1, inst.n_robots + 1):
        for combo in combinations(range(inst.n_robots), size):
            if not need <= frozenset().union(*(inst.skills[r] for r in combo)):
                continue
            if any(set(c) <= set(combo) for c in covers):
                continue
            covers.append(combo)
    return sorted(covers)


# --- SSI auction -----------------------------------------------------------------------


def ssi_mrta(inst: MrtaInstance) -> MrtaSchedule:
    """The sequential single-item coalition auction of the module docstring."""
    t0 = time.perf_counter()
    n, nr = inst.n_tasks, inst.n_robots
    te, tt = inst.exec_time, inst.travel
    preds: dict[int, list[int]] = {k: [] for k in range(1, n - 1)}
    for i, j in inst.precedence:
        preds[j].append(i)
    covers = {k: minimal_covers(inst, inst.required[k]) for k in range(1, n - 1)}
    routes: list[list[int]] = [[] for _ in range(nr)]
    free = [0.0] * nr  # when the robot finishes its last task
    at = [0] * nr  # where it is then
    starts = [0.0] * n
    left = set(range(1, n - 1))
    while left:
        open_tasks = sorted(k for k in left if not any(p in left for p in preds[k]))
        if not open_tasks:
            raise ValueError(f"{inst.name}: cyclic precedence among tasks {sorted(left)}")
        best: tuple[float, int, tuple[int, ...], float] | None = None
        for k in open_tasks:
            ready = max((starts[p] + te[p] for p in preds[k]), default=0.0)
            for co in covers[k]:
                start = max([ready, *(free[r] + tt[at[r]][k] for r in co)])
                cand = (start + te[k], k, co, start)
                if best is None or cand[:3] < best[:3]:
                    best = cand
        assert best is not None
        finish, k, co, start = best
        starts[k] = start
        for r in co:
            routes[r].append(k)
            free[r], at[r] = finish, k
        left.discard(k)
    return _schedule(inst, routes, starts, False, "ssi", time.perf_counter() - t0)


# --- CP-SAT ----------------------------------------------------------------------------


def _up(x: float) -> int:
    """x in CP-SAT units, rounded up (a tiny guard against float noise such as 61.0000001
    from an exact 61)."""
    return math.ceil(round(x * SCALE, 6))


def cpsat_mrta(
    inst: MrtaInstance,
    time_limit_s: float = 30.0,
    num_workers: int = 2,
    seed: int = 0,
    hint: MrtaSchedule | None = None,
) -> MrtaSchedule:
    """The exact CP-SAT model of the module docstring; `hint` (default: the SSI
    schedule) seeds the search."""
    try:
        from ortools.sat.python import cp_model
    except ImportError:
        raise SolverUnavailable(
            "OR-Tools is not installed: pip install 'mrcf[bench]' (ortools==9.15.6755)"
        ) from None
    t0 = time.perf_counter()
    n, nr = inst.n_tasks, inst.n_robots
    end = n - 1
    tasks = list(range(1, n - 1))
    te = [_up(x) for x in inst.exec_time]
    tt = [[_up(x) for x in row] for row in inst.travel]
    # a safe horizon: every task done one after another, each reached by its longest arc
    horizon = 1 + max(tt[0][end], sum(te[k] + max(tt[i][k] for i in range(n)) for k in tasks))
    horizon += max(tt[k][end] for k in tasks)
    # A robot lacking every skill a task needs never helps by joining it (it only adds a
    # detour) when travel obeys the triangle inequality, which rounding up preserves.
    metric = all(
        inst.travel[i][j] <= inst.travel[i][h] + inst.travel[h][j] + 1e-9
        for i in range(n)
        for j in range(n)
        for h in range(n)
    )
    m = cp_model.CpModel()
    true = m.new_constant(1)
    start = {k: m.new_int_var(0, horizon, f"S{k}") for k in tasks}
    makespan = m.new_int_var(0, horizon, "makespan")
    x: dict[tuple[int, int], Any] = {}  # only for the (robot, task) pairs that may be true
    idle: dict[int, Any] = {}
    arcs_of: dict[int, dict[tuple[int, int], Any]] = {}
    for r in range(nr):
        useful = [
            k
            for k in tasks
            if not metric or not inst.required[k] or inst.skills[r] & inst.required[k]
        ]
        arcs: dict[tuple[int, int], Any] = {}
        idle[r] = arcs[(0, 0)] = m.new_bool_var(f"idle{r}")
        for k in tasks:
            if k not in useful:
                arcs[(k, k)] = true
                continue
            x[(r, k)] = m.new_bool_var(f"x{r}_{k}")
            arcs[(k, k)] = x[(r, k)].negated()
            m.add_implication(idle[r], x[(r, k)].negated())
            a_in = arcs[(0, k)] = m.new_bool_var(f"a{r}_0_{k}")
            a_out = arcs[(k, 0)] = m.new_bool_var(f"a{r}_{k}_0")
            m.add(start[k] >= tt[0][k]).only_enforce_if(a_in)
            m.add(makespan >= start[k] + te[k] + tt[k][end]).only_enforce_if(a_out)
        for i in useful:
            for j in useful:
                if i != j:
                    a = arcs[(i, j)] = m.new_bool_var(f"a{r}_{i}_{j}")
                    m.add(start[j] >= start[i] + te[i] + tt[i][j]).only_enforce_if(a)
        m.add_circuit([(i, j, lit) for (i, j), lit in arcs.items()])
        m.add(makespan >= tt[0][end]).only_enforce_if(idle[r])
        arcs_of[r] = arcs
    for k in tasks:
        team = [r for r in range(nr) if (r, k) in x]
        m.add_bool_or([x[(r, k)] for r in team])
        for s in inst.required[k]:
            m.add_bool_or([x[(r, k)] for r in team if s in inst.skills[r]])
    for i, j in inst.precedence:
        m.add(start[j] >= start[i] + te[i])
    m.minimize(makespan)
    if hint is None:
        hint = ssi_mrta(inst)
    for r, hrt in enumerate(hint.routes):
        used = set(itertools.pairwise([0, *hrt, 0]))
        m.add_hint(idle[r], not hrt)
        for k in tasks:
            if (r, k) in x:
                m.add_hint(x[(r, k)], k in hrt)
        for (i, j), lit in arcs_of[r].items():
            if i != j:
                m.add_hint(lit, (i, j) in used)
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = time_limit_s
    solver.parameters.num_workers = num_workers
    solver.parameters.random_seed = seed
    status = solver.solve(m)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        raise SolverUnavailable(f"CP-SAT found no schedule ({solver.status_name(status)})")
    routes: list[list[int]] = []
    for r in range(nr):
        arcs = arcs_of[r]
        succ = {i: j for (i, j), lit in arcs.items() if i != j and solver.boolean_value(lit)}
        rt: list[int] = []
        node = succ.get(0, 0)
        while node != 0:
            rt.append(node)
            node = succ[node]
        routes.append(rt)
    starts = earliest_starts(inst, routes)
    return _schedule(
        inst,
        routes,
        starts,
        status == cp_model.OPTIMAL,
        "cpsat",
        time.perf_counter() - t0,
    )
