"""The strategy switch: which planner, if any, a robot's core runs with.

Rules:
- "paper": no planner; the core bids the paper's greedy cost (`cost.construction_cost`).
  Its traces are byte-identical to the ones before the switch existed.
- "plan": every robot follows the team schedule (`robot_agent.core.plan`), computed
  alike by every robot from the same mission, team and knowledge.
- Which one a run uses (`strategy_of`, the one home of the rule): the one asked for (a
  command line's), else the mission's `params.strategy`, else DEFAULT_STRATEGY.
- `planner_factory` is what the drivers (simulator, agent) call: one planner per robot.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from robot_agent.core.model import DEFAULT_STRATEGY, STRATEGIES, RobotSpec, Strategy, Task
from robot_agent.core.plan.follow import TeamPlanner
from robot_agent.core.planning import Planner

__all__ = [
    "DEFAULT_STRATEGY",
    "STRATEGIES",
    "Strategy",
    "check_strategy",
    "planner_factory",
    "strategy_of",
]


def check_strategy(name: str) -> Strategy:
    """The strategy named, or ValueError listing the valid ones."""
    for s in STRATEGIES:
        if s == name:
            return s
    raise ValueError(f"unknown strategy {name!r}: use one of {', '.join(STRATEGIES)}")


def strategy_of(named: str | None, asked: str | None = None) -> Strategy:
    """The strategy a run uses: `asked`, else `named` (the mission's `params.strategy`),
    else DEFAULT_STRATEGY. ValueError names the valid ones."""
    return check_strategy(asked if asked is not None else named or DEFAULT_STRATEGY)


def planner_factory(
    strategy: str, team: Sequence[RobotSpec], tasks: Sequence[Task]
) -> Callable[[RobotSpec], Planner] | None:
    """Each robot's planner for this strategy (None: the paper's protocol, no planner)."""
    if check_strategy(strategy) == "paper":
        return None
    # the tasks known at the start (`arrivals.py`): later ones come as revisions
    team_t, tasks_t = tuple(team), tuple(t for t in tasks if t.release <= 0)

    def make(spec: RobotSpec) -> Planner:
        return TeamPlanner(spec.id, team_t, tasks_t)

    return make
