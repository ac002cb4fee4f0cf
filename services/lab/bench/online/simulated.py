"""`plan` and `paper`: mrcf itself on a stream, in the simulator (`robot_agent.sim.runner`).

Rules:
- One run is `run_sim` of the stream's mission (each task known from its `release`),
  with the stream's join and retire, at a loss rate and seed, with the strategy's planners
  (`planner_factory`, as `mrcf sim` picks them).
- A run is valid when the trace validator (`services.lab.validator.validate`) and the
  semantics check (`check.check_log`, the one applied to the yardsticks) find nothing.
- The step each task was achieved comes from the trace's `achieved` events.
- A diagnostic, not a measure: how many robots' plan-strategy planners gave up the team
  plan for the paper's protocol (`fallback`, robot_agent/core/plan/follow.py) by the end.
"""

from __future__ import annotations

from dataclasses import dataclass

from robot_agent.core.strategy import check_strategy, planner_factory
from robot_agent.sim.runner import SimConfig, Simulation
from services.lab.bench.online.check import check_log
from services.lab.bench.online.streams import Stream
from services.lab.validator import validate


@dataclass
class SimRun:
    achieved_at: dict[str, int]
    steps: int
    messages: int
    problems: list[str]
    fell_back: int = 0  # robots whose planner fell back to the paper's protocol


def run_mrcf(stream: Stream, strategy: str, loss: float, seed: int, max_steps: int) -> SimRun:
    mission = stream.mission
    factory = planner_factory(check_strategy(strategy), mission.team, mission.tasks)
    cfg = SimConfig(
        seed=seed, loss=loss, joins=stream.joins, retires=stream.retires, max_steps=max_steps
    )
    sim = Simulation(mission, cfg, planner=factory)
    while not sim.done and sim.now < cfg.max_steps:  # as `run_sim` does
        sim.step()
    res = sim.result()
    fell_back = sum(
        getattr(c.planner or c.fallen_planner, "fallback", None) is not None
        for c in sim.cores.values()
    )
    problems = [str(v) for v in validate(mission, res.trace)]
    problems += check_log(mission.tasks, stream.robots, res.trace)
    achieved_at = {
        str(ev["task"]): int(ev["step"]) for ev in res.trace if ev.get("ev") == "achieved"
    }
    return SimRun(achieved_at, res.steps, res.messages, problems, fell_back)
