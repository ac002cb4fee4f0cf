"""The MTSP as an mrcf mission: targets are single-robot tasks, robots start at the depot.

Rules:
- City k (TSPLIB node k+1, k >= 1) becomes task `n{k+1}` (reqcap empty, reqno 1, work 1)
  at its coordinates; salesman i becomes robot `s{i}` starting at the depot. Robots move
  `speed` units per step, with speed = (bounding-box diagonal) / 100 so that a crossing
  takes about 100 steps whatever the instance's units.
- Each robot plans with `robot_agent.core.domains.mtsp.MtspPlanner` for the objective.
- The tours of a run come from its trace: a target belongs to the lowest-id robot counted
  in the work event that achieved it; each robot's targets in the order achieved, from the
  depot and back, is its tour. `cost` is the objective on those closed tours (what the
  team's allocation and sequencing achieved). `traveled` is the distance the robots really
  drove (pose events) plus their way home: it also counts detours (a robot that headed for
  a target another one took, after a lost message), so traveled >= cost.
- Every run is checked by the trace validator and by `instances.tours_problems`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from robot_agent.core.domains.mtsp import MtspPlanner
from robot_agent.core.model import MissionSpec, RobotSpec, Task
from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.bench.instances import TspInstance, tours_cost, tours_problems
from services.lab.validator import validate
from services.protocol.trace import Event


def mtsp_mission(inst: TspInstance, m: int) -> tuple[MissionSpec, float]:
    if m < 1 or m > inst.n - 1:
        raise ValueError(f"need 1 <= m <= {inst.n - 1} salesmen, got {m}")
    xs = [c[0] for c in inst.coords]
    ys = [c[1] for c in inst.coords]
    speed = max(math.hypot(max(xs) - min(xs), max(ys) - min(ys)) / 100.0, 1e-6)
    depot = inst.coords[0]
    tasks = tuple(
        Task(f"n{k + 1}", "visit", frozenset(), 1, inst.coords[k], 1) for k in range(1, inst.n)
    )
    team = tuple(RobotSpec(f"s{i}", frozenset(), speed, depot) for i in range(1, m + 1))
    return MissionSpec(f"{inst.name}-m{m}", tasks, team), speed


@dataclass
class MtspRun:
    seed: int
    cost: float
    traveled: float
    valid: bool
    problems: list[str]
    tours: list[list[int]]
    steps: int
    messages: int
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "cost": round(self.cost, 2),
            "traveled": round(self.traveled, 2),
            "valid": self.valid,
            "problems": self.problems,
            "tours": self.tours,
            "steps": self.steps,
            "messages": self.messages,
            "wall_s": round(self.wall_s, 3),
        }


def tours_from_trace(
    mission: MissionSpec, trace: list[Event]
) -> tuple[dict[str, list[int]], dict[str, float]]:
    """(robot -> cities in visit order, robot -> distance driven) from a run's trace."""
    seq: dict[str, list[int]] = {r.id: [] for r in mission.team}
    driven: dict[str, float] = dict.fromkeys(seq, 0.0)
    last_pos: dict[str, tuple[float, float]] = {r.id: r.start for r in mission.team}
    last_counted: dict[str, list[str]] = {}
    for ev in trace:
        kind = ev.get("ev")
        if kind == "pose":
            rid = str(ev["robot"])
            x, y = float(ev["x"]), float(ev["y"])
            px, py = last_pos[rid]
            driven[rid] += math.hypot(x - px, y - py)
            last_pos[rid] = (x, y)
        elif kind == "work":
            last_counted[str(ev["task"])] = [str(r) for r in ev["counted"]]
        elif kind == "achieved":
            tid = str(ev["task"])
            who = min(last_counted.get(tid, []) or ["?"])
            if who in seq:
                seq[who].append(int(tid[1:]) - 1)
    depot = mission.team[0].start
    for rid, (x, y) in last_pos.items():
        driven[rid] += math.hypot(x - depot[0], y - depot[1])
    return seq, driven


def run_mtsp(
    inst: TspInstance,
    m: int,
    objective: str,
    seed: int = 0,
    loss: float = 0.0,
    kills: tuple[tuple[str, int], ...] = (),
    max_steps: int = 20000,
) -> MtspRun:
    mission, _ = mtsp_mission(inst, m)
    team = [(r.id, r.start) for r in mission.team]
    depot = inst.coords[0]

    def planner(spec: RobotSpec) -> MtspPlanner:
        return MtspPlanner(spec.id, team, mission.tasks, depot, objective)

    t0 = time.perf_counter()
    cfg = SimConfig(seed=seed, loss=loss, kills=kills, max_steps=max_steps, record_poses=True)
    res = run_sim(mission, cfg, planner=planner)
    wall = time.perf_counter() - t0
    seq, driven = tours_from_trace(mission, res.trace)
    tours = [[0, *seq[r.id], 0] for r in mission.team]
    problems = [str(v) for v in validate(mission, res.trace)]
    dead = {rid for rid, _ in kills}
    live_tours = [
        t for r, t in zip(mission.team, tours, strict=True) if r.id not in dead or len(t) > 2
    ]
    problems += tours_problems(inst, live_tours, len(live_tours))
    return MtspRun(
        seed=seed,
        cost=tours_cost(inst, [t for t in tours if len(t) > 2], objective),
        traveled=sum(driven.values()) if objective == "minsum" else max(driven.values()),
        valid=res.completed and not problems,
        problems=problems[:20],
        tours=tours,
        steps=res.steps,
        messages=res.messages,
        wall_s=wall,
    )
