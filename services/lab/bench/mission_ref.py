"""An exact reference for any mrcf mission (CP-SAT), its independent checker, and the
central open-loop baseline; never used by the robots.

The continuous model (the simulator's world with no coordination cost):
- Robot r drives straight at `speed`: from site a to site b takes |ab| / speed (float).
- Task t is done once, by a coalition of exactly `reqno` robots, each qualified
  (`RobotSpec.can_do`: capabilities >= reqcap, and a jointcap skill if jointcap is
  non-empty), that together cover `jointcap`. All members are at the site when it starts
  (start >= each member's arrival) and work together for `work` steps: end = start + work.
- Each robot does its tasks one after another: the start of its next task is at least the
  end of its previous one plus the travel between the two sites (from its start position
  to its first).
- Hard dependency d of t: start(t) >= end(d). Soft dependency: start(t) >= start(d).
- Makespan: the latest end. `priority` and `deadline` play no part.

In steps of the simulator: a robot that needs n moves to reach a site works there from
step n; a task worked from step s for `work` steps is achieved at step s + work - 1 and a
run's `steps` is the last achievement's step + 1. So the model's end times compare with
`steps` directly, and each leg only loses the rounding up of its travel time.

`solve_mission` (CP-SAT, the optional `bench` extra, ortools==9.15.6755). Booleans x[r, t]
per qualified robot (exactly reqno true, jointcap covered), per robot one add_circuit over
{depot} u its qualified tasks (self-loops for tasks it skips; the depot self-loop marks an
idle robot), arc literal i -> j => S_j >= S_i + work_i + travel_r(i, j), the start arc
=> S_j >= travel_r(start, j), redundant optional intervals in one no_overlap per robot,
the dependencies, makespan >= every end. Arcs i -> j where j is a (transitive) dependency
of i are left out: they can never be used.

Time scale and soundness (the choice made here): times are integers in 1/SCALE of a step
and travel times are rounded DOWN. So the integer model is a relaxation of the continuous
one: CP-SAT's objective bound / SCALE is a true lower bound of the continuous optimum
(`lower_bound`). The solution's coalitions and orders are then re-timed with the float
data (earliest starts: longest paths; they stay acyclic, every order arc and hard
dependency has a positive weight), which is a feasible continuous schedule: `makespan`
is its float value (an upper bound). `optimal` is CP-SAT's OPTIMAL status for the integer
model: then makespan - lower_bound is below the rounding (1/SCALE per leg of the critical
path), reported as `gap`. A greedy list schedule (earliest finish first, every covering
coalition tried) seeds the search as a hint and bounds the horizon; if CP-SAT finds
nothing better in the time limit, it is the answer (`solver` says which). Fixed
random_seed, num_workers 2 by default; with more than one worker CP-SAT is not
bit-deterministic when stopped by the time limit (see mrta_solvers), a proven optimum
always has the same makespan.

A `StartState` plans the rest of a run from step k: tasks achieved by then are gone, a
task in progress keeps its progress (the world keeps it) and counts as started, robots
start where they are, and only the robots listed (the survivors) take part. Times are
absolute (k added): the survivors' optimum from the kill step.

`check_mission_schedule` re-verifies every rule above from the schedule alone, without
the model. `open_loop_steps` executes a schedule in discrete steps with the simulator's
physics (`services.protocol.physics`): each robot drives to its next task's site, waits
there until its whole coalition is there and the dependencies hold, works, and moves on:
what a central planner would get with no coordination cost.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from robot_agent.core.model import MissionSpec, RobotSpec, Task, covers
from services.lab.bench.longest import longest_paths
from services.lab.bench.solvers import SolverUnavailable
from services.protocol.physics import reached, step_toward
from services.protocol.trace import Event

SCALE = 100  # CP-SAT time unit: 1/100 of a step
EPS = 1e-6  # tolerance of the checker, in steps
MAX_COMBOS = 5000  # coalitions tried per task by the greedy schedule

Point = tuple[float, float]


@dataclass(frozen=True)
class StartState:
    """Where a run stands at the start of step `step`: what is achieved, the progress of
    the tasks not achieved (0 if absent), and the position of each robot taking part (the
    survivors; a robot not listed is out)."""

    step: int
    achieved: frozenset[str]
    progress: Mapping[str, int]
    positions: Mapping[str, Point]


def initial_state(mission: MissionSpec) -> StartState:
    return StartState(0, frozenset(), {}, {r.id: r.start for r in mission.team})


def state_from_trace(
    mission: MissionSpec, trace: Iterable[Event], step: int, dead: Iterable[str] = ()
) -> StartState:
    """The state at the start of `step` from a trace recorded with poses
    (`SimConfig(record_poses=True)`): events of earlier steps; robots killed at or before
    `step`, and `dead`, are out."""
    pos: dict[str, Point] = {r.id: r.start for r in mission.team}
    progress: dict[str, int] = {}
    achieved: set[str] = set()
    out = set(dead)
    poses = 0
    for ev in trace:
        s = int(ev.get("step", 0))
        kind = ev.get("ev")
        if kind == "kill" and s <= step:
            out.add(str(ev["robot"]))
        if s >= step:
            continue
        if kind == "pose":
            poses += 1
            pos[str(ev["robot"])] = (float(ev["x"]), float(ev["y"]))
        elif kind == "work":
            progress[str(ev["task"])] = int(ev["progress"])
        elif kind == "achieved":
            achieved.add(str(ev["task"]))
    if step > 0 and not poses:
        raise ValueError("the trace has no pose events: record it with record_poses=True")
    return StartState(
        step,
        frozenset(achieved),
        {t: p for t, p in progress.items() if t not in achieved},
        {r: p for r, p in pos.items() if r not in out},
    )


@dataclass(frozen=True)
class MissionSchedule:
    """A schedule of the tasks left (all of them from the start): absolute start times,
    coalitions (sorted robot ids), each robot's tasks in order (every robot taking part,
    maybe empty)."""

    starts: Mapping[str, float]
    coalitions: Mapping[str, tuple[str, ...]]
    routes: Mapping[str, tuple[str, ...]]
    makespan: float
    lower_bound: float
    optimal: bool
    status: str
    solver: str
    wall_s: float
    offset: int = 0

    @property
    def gap(self) -> float:
        return self.makespan - self.lower_bound

    def to_json(self) -> dict[str, Any]:
        return {
            "solver": self.solver,
            "status": self.status,
            "makespan": round(self.makespan, 4),
            "lower_bound": round(self.lower_bound, 4),
            "optimal": self.optimal,
            "offset": self.offset,
            "wall_s": self.wall_s,
            "tasks": [
                {"task": t, "start": round(s, 4), "robots": list(self.coalitions[t])}
                for t, s in sorted(self.starts.items(), key=lambda kv: (kv[1], kv[0]))
            ],
            "routes": {r: list(rt) for r, rt in self.routes.items()},
        }


# --- the problem left from a state -------------------------------------------------------


@dataclass(frozen=True)
class _Problem:
    offset: int
    tasks: tuple[Task, ...]  # the tasks left, in mission order
    work: dict[str, int]  # work left
    hard: dict[str, tuple[str, ...]]  # hard deps among the tasks left
    soft: dict[str, tuple[str, ...]]  # soft deps among the tasks left and not started
    robots: tuple[RobotSpec, ...]  # the robots taking part, `start` = where they are
    qualified: dict[str, tuple[str, ...]] = field(default_factory=dict)


def _problem(mission: MissionSpec, state: StartState | None) -> _Problem:
    st = state or initial_state(mission)
    unknown = sorted(set(st.positions) - {r.id for r in mission.team})
    if unknown:
        raise ValueError(f"unknown robots in the state: {unknown}")
    left = tuple(t for t in mission.tasks if t.id not in st.achieved)
    ids = {t.id for t in left}
    started = set(st.achieved) | {t for t, p in st.progress.items() if p > 0}
    robots = tuple(
        RobotSpec(r.id, r.capabilities, r.speed, st.positions[r.id])
        for r in mission.team
        if r.id in st.positions
    )
    work = {t.id: t.work - min(st.progress.get(t.id, 0), t.work - 1) for t in left}
    hard = {t.id: tuple(d for d in t.hard_deps if d in ids) for t in left}
    soft = {t.id: tuple(d for d in t.soft_deps if d in ids and d not in started) for t in left}
    qualified = {t.id: tuple(r.id for r in robots if r.can_do(t)) for t in left}
    return _Problem(st.step, left, work, hard, soft, robots, qualified)


def _dist(a: Point, b: Point) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _ancestors(p: _Problem) -> dict[str, set[str]]:
    """Per task, every task it (transitively) depends on, hard or soft."""
    memo: dict[str, set[str]] = {}

    def up(t: str) -> set[str]:
        if t not in memo:
            memo[t] = set()
            acc: set[str] = set()
            for d in (*p.hard[t], *p.soft[t]):
                acc.add(d)
                acc |= up(d)
            memo[t] = acc
        return memo[t]

    for t in p.hard:
        up(t)
    return memo


def _retime(
    p: _Problem,
    routes: Mapping[str, Sequence[str]],
    travel: Callable[[RobotSpec, Point, Point], float],
    unit: float,
    direct: bool = False,
) -> dict[str, float]:
    """Earliest starts (relative to the offset) of these coalitions and orders: longest
    paths over the order arcs and the dependencies, with `travel` per leg and works
    multiplied by `unit`; with `direct`, also no earlier than each member's travel
    straight from its start (implied by the triangle inequality, except after rounding).
    ValueError on a cycle."""
    site = {t.id: t.location for t in p.tasks}
    spec = {r.id: r for r in p.robots}
    preds: dict[str, list[tuple[str | None, float]]] = {t.id: [] for t in p.tasks}
    for rid, rt in routes.items():
        r = spec[rid]
        prev: str | None = None
        for t in rt:
            if direct and prev is not None:
                preds[t].append((None, travel(r, r.start, site[t])))
            if prev is None:
                preds[t].append((None, travel(r, r.start, site[t])))
            else:
                preds[t].append((prev, p.work[prev] * unit + travel(r, site[prev], site[t])))
            prev = t
    for t in p.hard:
        preds[t] += [(d, p.work[d] * unit) for d in p.hard[t]]
        preds[t] += [(d, 0.0) for d in p.soft[t]]
    return longest_paths((t.id for t in p.tasks), preds)


def _static_bound(p: _Problem) -> float:
    """A lower bound (relative to the offset) that needs no search: the dependency chains,
    each task starting no earlier than the reqno-th arrival straight from the start."""
    est: dict[str, float] = {}
    spec = {r.id: r for r in p.robots}

    def earliest(t: Task) -> float:
        if t.id not in est:
            arr = sorted(
                _float_travel(spec[r], spec[r].start, t.location) for r in p.qualified[t.id]
            )
            e = arr[t.reqno - 1] if len(arr) >= t.reqno else math.inf
            for d in p.hard[t.id]:
                e = max(e, earliest(by_id[d]) + p.work[d])
            for d in p.soft[t.id]:
                e = max(e, earliest(by_id[d]))
            est[t.id] = e
        return est[t.id]

    by_id = {t.id: t for t in p.tasks}
    return max((earliest(t) + p.work[t.id] for t in p.tasks), default=0.0)


def _float_travel(r: RobotSpec, a: Point, b: Point) -> float:
    return _dist(a, b) / r.speed


def _int_travel(r: RobotSpec, a: Point, b: Point) -> float:
    """Travel in CP-SAT units, rounded down (the guard absorbs float noise such as
    4.999999999 for an exact 5)."""
    return float(math.floor(round(_dist(a, b) / r.speed * SCALE, 6)))


def _schedule(
    p: _Problem,
    routes: Mapping[str, Sequence[str]],
    lower_bound: float,
    optimal: bool,
    status: str,
    solver: str,
    wall_s: float,
) -> MissionSchedule:
    rel = _retime(p, routes, _float_travel, 1.0)
    coalitions: dict[str, list[str]] = {t.id: [] for t in p.tasks}
    for rid, rt in routes.items():
        for t in rt:
            coalitions[t].append(rid)
    starts = {t: p.offset + s for t, s in rel.items()}
    makespan = max((starts[t] + p.work[t] for t in starts), default=float(p.offset))
    return MissionSchedule(
        starts=starts,
        coalitions={t: tuple(sorted(c)) for t, c in coalitions.items()},
        routes={r.id: tuple(routes.get(r.id, ())) for r in p.robots},
        makespan=makespan,
        lower_bound=min(lower_bound, makespan),
        optimal=optimal,
        status=status,
        solver=solver,
        wall_s=round(wall_s, 3),
        offset=p.offset,
    )


# --- the greedy list schedule ------------------------------------------------------------


def _coalitions(p: _Problem, t: Task, order: Sequence[str]) -> Iterable[tuple[str, ...]]:
    """Covering coalitions of t's qualified robots (`order`: by arrival, first): all of
    them while there are at most MAX_COMBOS, else the first MAX_COMBOS found."""
    caps = {r.id: r.capabilities for r in p.robots}
    combos = itertools.combinations(order, t.reqno)
    ok = (c for c in combos if covers([caps[r] for r in c], t.jointcap))
    return itertools.islice(ok, MAX_COMBOS)


def greedy_schedule(mission: MissionSpec, state: StartState | None = None) -> MissionSchedule:
    """A feasible schedule: repeatedly, among the tasks whose dependencies are scheduled,
    the task and covering coalition that finish earliest (each member appended to its own
    sequence); ties by mission order, then robot ids."""
    t0 = time.perf_counter()
    p = _problem(mission, state)
    spec = {r.id: r for r in p.robots}
    free = {r.id: 0.0 for r in p.robots}
    at = {r.id: r.start for r in p.robots}
    routes: dict[str, list[str]] = {r.id: [] for r in p.robots}
    start: dict[str, float] = {}
    left = list(p.tasks)
    while left:
        ready = [t for t in left if all(d in start for d in (*p.hard[t.id], *p.soft[t.id]))]
        if not ready:
            raise ValueError(f"cyclic dependencies among {[t.id for t in left]}")
        best: tuple[float, int, tuple[str, ...], float, Task] | None = None
        for i, t in enumerate(ready):
            rel = max(
                [0.0]
                + [start[d] + p.work[d] for d in p.hard[t.id]]
                + [start[d] for d in p.soft[t.id]]
            )
            arrive = {
                r: free[r] + _float_travel(spec[r], at[r], t.location) for r in p.qualified[t.id]
            }
            order = sorted(arrive, key=lambda r: (arrive[r], r))
            for co in _coalitions(p, t, order):
                st = max(rel, *(arrive[r] for r in co))
                cand = (st + p.work[t.id], i, tuple(sorted(co)), st, t)
                if best is None or cand[:3] < best[:3]:
                    best = cand
        if best is None:
            raise ValueError(f"task {ready[0].id} cannot be staffed by the robots left")
        fin, _, co, st, t = best
        start[t.id] = st
        for r in co:
            routes[r].append(t.id)
            free[r], at[r] = fin, t.location
        left.remove(t)
    return _schedule(
        p, routes, float(p.offset), False, "GREEDY", "greedy", time.perf_counter() - t0
    )


# --- CP-SAT --------------------------------------------------------------------------------


def solve_mission(
    mission: MissionSpec,
    time_limit_s: float = 30.0,
    state: StartState | None = None,
    num_workers: int = 2,
    seed: int = 0,
    hints: Sequence[MissionSchedule] = (),
) -> MissionSchedule:
    """The CP-SAT reference of the module docstring (best schedule, lower bound). The
    best of the greedy schedule and `hints` (valid schedules of the same problem, e.g.
    `schedule_from_trace` of simulated runs) seeds the search."""
    try:
        from ortools.sat.python import cp_model
    except ImportError:
        raise SolverUnavailable(
            "OR-Tools is not installed: pip install 'mrcf[bench]' (ortools==9.15.6755)"
        ) from None
    t0 = time.perf_counter()
    p = _problem(mission, state)
    if not p.tasks:
        return _schedule(p, {}, float(p.offset), True, "EMPTY", "cpsat", 0.0)
    greedy = greedy_schedule(mission, state)
    for h in hints:
        if h.makespan < greedy.makespan and not check_mission_schedule(mission, h, state):
            greedy = h
    g_routes = {r.id: list(greedy.routes.get(r.id, ())) for r in p.robots}
    g_int = _retime(p, g_routes, _int_travel, SCALE, direct=True)
    horizon = int(max(g_int[t] + p.work[t] * SCALE for t in g_int)) + 1
    spec = {r.id: r for r in p.robots}
    site = {t.id: t.location for t in p.tasks}
    anc = _ancestors(p)

    def tr(r: str, a: Point, b: Point) -> int:
        return int(_int_travel(spec[r], a, b))

    m = cp_model.CpModel()
    start: dict[str, Any] = {}
    for task in p.tasks:
        # at least reqno qualified robots must have arrived
        arrivals = sorted(tr(r, spec[r].start, task.location) for r in p.qualified[task.id])
        if len(arrivals) < task.reqno:
            raise ValueError(f"task {task.id} cannot be staffed by the robots left")
        start[task.id] = m.new_int_var(arrivals[task.reqno - 1], horizon, f"S_{task.id}")
    makespan = m.new_int_var(0, horizon, "makespan")
    x: dict[tuple[str, str], Any] = {}
    for task in p.tasks:
        for r in p.qualified[task.id]:
            x[(r, task.id)] = m.new_bool_var(f"x_{r}_{task.id}")
            m.add(start[task.id] >= tr(r, spec[r].start, task.location)).only_enforce_if(
                x[(r, task.id)]
            )
        m.add(sum(x[(r, task.id)] for r in p.qualified[task.id]) == task.reqno)
        for s in sorted(task.jointcap):
            m.add_bool_or(
                [x[(r, task.id)] for r in p.qualified[task.id] if s in spec[r].capabilities]
            )
        end = start[task.id] + p.work[task.id] * SCALE
        m.add(makespan >= end)
        for d in p.hard[task.id]:
            m.add(start[task.id] >= start[d] + p.work[d] * SCALE)
        for d in p.soft[task.id]:
            m.add(start[task.id] >= start[d])
    arcs_of: dict[str, dict[tuple[int, int], Any]] = {}
    node_of: dict[str, list[str]] = {}
    for rob in p.robots:
        mine = [task.id for task in p.tasks if (rob.id, task.id) in x]
        if not mine:
            continue
        node_of[rob.id] = mine
        arcs: dict[tuple[int, int], Any] = {(0, 0): m.new_bool_var(f"idle_{rob.id}")}
        intervals = []
        for k, t in enumerate(mine, 1):
            lit = x[(rob.id, t)]
            arcs[(k, k)] = lit.negated()
            m.add_implication(arcs[(0, 0)], lit.negated())
            arcs[(0, k)] = m.new_bool_var(f"a_{rob.id}_0_{t}")
            arcs[(k, 0)] = m.new_bool_var(f"a_{rob.id}_{t}_0")
            intervals.append(
                m.new_optional_fixed_size_interval_var(
                    start[t], p.work[t] * SCALE, lit, f"i_{rob.id}_{t}"
                )
            )
        for i, ti in enumerate(mine, 1):
            for j, tj in enumerate(mine, 1):
                if i == j or tj in anc[ti]:
                    continue
                a = arcs[(i, j)] = m.new_bool_var(f"a_{rob.id}_{ti}_{tj}")
                gap = p.work[ti] * SCALE + tr(rob.id, site[ti], site[tj])
                m.add(start[tj] >= start[ti] + gap).only_enforce_if(a)
        m.add_circuit([(i, j, lit) for (i, j), lit in arcs.items()])
        m.add_no_overlap(intervals)
        # redundant, for the bound: the robot's works and its shortest way into each
        load = []
        for t in mine:
            into = [tr(rob.id, rob.start, site[t])]
            into += [tr(rob.id, site[u], site[t]) for u in mine if u != t and t not in anc[u]]
            load.append(x[(rob.id, t)] * (p.work[t] * SCALE + min(into)))
        m.add(makespan >= sum(load))
        arcs_of[rob.id] = arcs
    m.minimize(makespan)
    # the greedy schedule as a hint
    for (r, t), lit in x.items():
        m.add_hint(lit, t in g_routes[r])
    for t, v in g_int.items():
        m.add_hint(start[t], int(v))
    m.add_hint(makespan, horizon - 1)
    for r, arcs in arcs_of.items():
        idx = {t: k for k, t in enumerate(node_of[r], 1)}
        used = set(itertools.pairwise([0, *(idx[t] for t in g_routes[r]), 0]))
        for (i, j), lit in arcs.items():
            if i != j:
                m.add_hint(lit, (i, j) in used)
            elif i == 0:
                m.add_hint(lit, not g_routes[r])
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = time_limit_s
    solver.parameters.num_workers = num_workers
    solver.parameters.random_seed = seed
    status = solver.solve(m)
    name = solver.status_name(status)
    if status == cp_model.INFEASIBLE:  # cannot be: the greedy schedule is a solution
        raise SolverUnavailable(f"CP-SAT: the model is infeasible ({name})")
    bound = p.offset + max(_static_bound(p), solver.best_objective_bound / SCALE)
    wall = time.perf_counter() - t0
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return _schedule(p, g_routes, bound, False, name, greedy.solver, wall)
    routes: dict[str, list[str]] = {r.id: [] for r in p.robots}
    for r, arcs in arcs_of.items():
        succ = {i: j for (i, j), lit in arcs.items() if i != j and solver.boolean_value(lit)}
        node = succ.get(0, 0)
        while node != 0:
            routes[r].append(node_of[r][node - 1])
            node = succ[node]
    best = _schedule(p, routes, bound, status == cp_model.OPTIMAL, name, "cpsat", wall)
    if greedy.makespan < best.makespan - EPS:  # only by the rounding, when time ran out
        return _schedule(p, g_routes, bound, False, name, greedy.solver, wall)
    return best


def schedule_from_trace(
    mission: MissionSpec, trace: Iterable[Event], state: StartState | None = None
) -> MissionSchedule | None:
    """The schedule a completed run executed (from `state`'s step on), as a hint: per
    task left, reqno robots counted in the work event that achieved it (covering its
    jointcap), each robot's tasks in the order achieved, re-timed with the continuous
    model's earliest starts. None when the run did not complete or its orders cannot be
    re-timed (a robot that joined a task after it had left the task's soft dependant)."""
    t0 = time.perf_counter()
    p = _problem(mission, state)
    caps = {r.id: r.capabilities for r in p.robots}
    when: dict[str, int] = {}
    co: dict[str, tuple[str, ...]] = {}
    for ev in trace:
        if ev.get("ev") != "work" or int(ev["step"]) < p.offset:
            continue
        t = str(ev["task"])
        task = next((x for x in p.tasks if x.id == t), None)
        if task is None or t in co or int(ev["progress"]) < task.work:
            continue
        counted = sorted(str(r) for r in ev["counted"] if str(r) in caps)
        pick = next(
            (
                c
                for c in itertools.combinations(counted, task.reqno)
                if covers([caps[r] for r in c], task.jointcap)
            ),
            None,
        )
        if pick is None:
            return None
        co[t], when[t] = pick, int(ev["step"])
    if len(co) != len(p.tasks):
        return None
    routes = {
        r.id: sorted((t for t in co if r.id in co[t]), key=lambda t: (when[t], t)) for r in p.robots
    }
    try:
        return _schedule(
            p, routes, float(p.offset), False, "TRACE", "trace", time.perf_counter() - t0
        )
    except ValueError:
        return None


# --- the independent checker ---------------------------------------------------------------


def check_mission_schedule(
    mission: MissionSpec, schedule: MissionSchedule, state: StartState | None = None
) -> list[str]:
    """Why this schedule breaks the rules of the module docstring (empty: valid), from the
    schedule and the mission alone."""
    st = state or initial_state(mission)
    out: list[str] = []
    tasks = {t.id: t for t in mission.tasks}
    left = [t.id for t in mission.tasks if t.id not in st.achieved]
    robots = {r.id: r for r in mission.team if r.id in st.positions}
    started = set(st.achieved) | {t for t, pr in st.progress.items() if pr > 0}

    def work(t: str) -> int:
        return tasks[t].work - min(st.progress.get(t, 0), tasks[t].work - 1)

    if sorted(schedule.starts) != sorted(left) or sorted(schedule.coalitions) != sorted(left):
        return [f"the schedule covers {sorted(schedule.starts)}, the tasks left are {sorted(left)}"]
    for rid in schedule.routes:
        if rid not in robots:
            out.append(f"robot {rid} has a route but does not take part")
    on_route: dict[str, list[str]] = {t: [] for t in left}
    for rid, rt in schedule.routes.items():
        for t in rt:
            if t not in on_route:
                out.append(f"robot {rid}'s route has {t}, not a task left")
            elif rid in on_route[t]:
                out.append(f"robot {rid} visits task {t} twice")
            else:
                on_route[t].append(rid)
    for t in left:
        task, co = tasks[t], schedule.coalitions[t]
        s = schedule.starts[t]
        if not math.isfinite(s) or s < st.step - EPS:
            out.append(f"task {t} starts at {s}, before step {st.step}")
        if len(set(co)) != len(co) or len(co) != task.reqno:
            out.append(f"task {t}: coalition {list(co)} is not {task.reqno} distinct robots")
        for rid in co:
            if rid not in robots:
                out.append(f"task {t}: {rid} in the coalition does not take part")
            elif not task.reqcap <= robots[rid].capabilities:
                out.append(f"task {t}: {rid} lacks reqcap {sorted(task.reqcap)}")
            elif task.jointcap and not task.jointcap & robots[rid].capabilities:
                out.append(f"task {t}: {rid} holds no skill of jointcap {sorted(task.jointcap)}")
        held: set[str] = set()
        for rid in co:
            held |= robots[rid].capabilities if rid in robots else set()
        if not task.jointcap <= held:
            out.append(f"task {t}: coalition {list(co)} lacks {sorted(task.jointcap - held)}")
        if sorted(co) != sorted(on_route[t]):
            out.append(f"task {t}: coalition {sorted(co)}, on the routes of {sorted(on_route[t])}")
        for d in task.hard_deps:
            if d in st.achieved:
                continue
            if d not in schedule.starts:
                out.append(f"task {t}: hard dependency {d} is neither achieved nor scheduled")
            elif s < schedule.starts[d] + work(d) - EPS:
                out.append(
                    f"hard dependency {d} -> {t}: {t} starts at {s:.4f} before {d} ends"
                    f" ({schedule.starts[d] + work(d):.4f})"
                )
        for d in task.soft_deps:
            if d in started:
                continue
            if d not in schedule.starts:
                out.append(f"task {t}: soft dependency {d} is neither started nor scheduled")
            elif s < schedule.starts[d] - EPS:
                out.append(
                    f"soft dependency {d} -> {t}: {t} starts at {s:.4f} before {d} starts"
                    f" ({schedule.starts[d]:.4f})"
                )
    if out:
        return out
    for rid, rt in schedule.routes.items():
        r = robots[rid]
        where, ready, prev = st.positions[rid], float(st.step), "its position"
        for t in rt:
            arrive = (
                ready
                + math.hypot(where[0] - tasks[t].location[0], where[1] - tasks[t].location[1])
                / r.speed
            )
            if schedule.starts[t] < arrive - EPS:
                out.append(
                    f"robot {rid}: task {t} starts at {schedule.starts[t]:.4f}, before it can"
                    f" arrive from {prev} ({arrive:.4f})"
                )
            where, ready, prev = tasks[t].location, schedule.starts[t] + work(t), f"task {t}"
    ms = max((schedule.starts[t] + work(t) for t in left), default=float(st.step))
    if not math.isclose(schedule.makespan, ms, abs_tol=EPS):
        out.append(f"makespan {schedule.makespan:.4f} but the last task ends at {ms:.4f}")
    if schedule.lower_bound > schedule.makespan + EPS:
        out.append(f"lower bound {schedule.lower_bound:.4f} above the makespan {ms:.4f}")
    return out


# --- the central open-loop baseline ----------------------------------------------------------


def open_loop_steps(
    mission: MissionSpec,
    schedule: MissionSchedule,
    state: StartState | None = None,
    max_steps: int = 100_000,
) -> int:
    """The steps a run takes executing `schedule` open loop with the simulator's physics
    (module docstring): the last achievement's step + 1, like `SimResult.steps`. Raises
    RuntimeError if it does not finish in `max_steps` (a schedule that deadlocks)."""
    st = state or initial_state(mission)
    tasks = {t.id: t for t in mission.tasks}
    speed = {r.id: r.speed for r in mission.team}
    pos = dict(st.positions)
    routes = {r: list(rt) for r, rt in schedule.routes.items()}
    nxt = dict.fromkeys(routes, 0)
    progress = {t: st.progress.get(t, 0) for t in schedule.starts}
    achieved = set(st.achieved)
    started = achieved | {t for t, pr in progress.items() if pr > 0}
    left = sorted(schedule.starts, key=lambda t: (schedule.starts[t], t))
    last = st.step - 1
    step = st.step
    while left:
        if step >= st.step + max_steps:
            raise RuntimeError(f"open loop: {len(left)} tasks left after {max_steps} steps")

        def current(r: str) -> str | None:
            return routes[r][nxt[r]] if nxt[r] < len(routes[r]) else None

        working: set[str] = set()
        done: list[str] = []
        for t in left:  # by scheduled start: a soft dependency may start in the same step
            task = tasks[t]
            co = schedule.coalitions[t]
            if not all(current(r) == t and reached(pos[r], task.location) for r in co):
                continue
            if not all(d in achieved for d in task.hard_deps):
                continue
            if not all(d in started for d in task.soft_deps):
                continue
            working.update(co)
            started.add(t)
            progress[t] += 1
            if progress[t] >= task.work:
                done.append(t)
        for r in sorted(routes):
            cur = current(r)
            if r in working or cur is None:
                continue
            site = tasks[cur].location
            if not reached(pos[r], site):
                pos[r] = step_toward(pos[r], site, speed[r])
        for t in done:
            achieved.add(t)
            left.remove(t)
            last = step
            for r in schedule.coalitions[t]:
                nxt[r] += 1
        step += 1
    return last + 1
