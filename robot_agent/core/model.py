"""The task and robot model the core works on.

Rules:
- These are plain frozen dataclasses: the core must not depend on pydantic or any I/O
  library. `services.protocol.mission` validates JSON into pydantic models and converts them here.
- Time is counted in steps (integers). A robot moves `speed` world units per step.
- A robot qualifies for a task when its capabilities are a superset of `reqcap` and,
  if the task has a `jointcap` (skills its coalition must cover jointly: each held by at
  least one member), it holds at least one of those skills.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True, slots=True)
class Task:
    id: str
    kind: str
    reqcap: frozenset[str]
    reqno: int
    location: tuple[float, float]
    work: int
    hard_deps: tuple[str, ...] = ()
    soft_deps: tuple[str, ...] = ()
    deadline: int | None = None
    priority: int = 0
    jointcap: frozenset[str] = frozenset()
    release: int = 0  # the step the team learns of the task (it arrives then)


def covers(caps: list[frozenset[str]] | tuple[frozenset[str], ...], need: frozenset[str]) -> bool:
    """Whether these members' capabilities jointly hold every skill of `need`."""
    if not need:
        return True
    have: set[str] = set()
    for c in caps:
        have |= c
    return need <= have


@dataclass(frozen=True, slots=True)
class RobotSpec:
    id: str
    capabilities: frozenset[str]
    speed: float
    start: tuple[float, float]

    @classmethod
    def of(
        cls, id: str, capabilities: Iterable[str], speed: float, start: Sequence[float]
    ) -> RobotSpec:
        """A spec from any description of a robot (a mission file's team member, a roster
        entry): capabilities as a set, numbers as floats."""
        return cls(id, frozenset(capabilities), float(speed), (float(start[0]), float(start[1])))

    def can_do(self, task: Task) -> bool:
        if not task.reqcap <= self.capabilities:
            return False
        return not task.jointcap or not task.jointcap.isdisjoint(self.capabilities)


@dataclass(frozen=True, slots=True)
class MissionSpec:
    """A validated mission as the core and the simulator see it (tasks in file order)."""

    name: str
    tasks: tuple[Task, ...]
    team: tuple[RobotSpec, ...]
    params: dict[str, float] = field(default_factory=dict)
    #: the mission's `params.strategy`; None when it names none (drivers then run
    #: DEFAULT_STRATEGY)
    strategy: Strategy | None = None

    def task(self, task_id: str) -> Task:
        for t in self.tasks:
            if t.id == task_id:
                return t
        raise KeyError(task_id)

    def robot(self, robot_id: str) -> RobotSpec:
        for r in self.team:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)


#: How a team coordinates (`robot_agent.core.strategy`): "plan" follows one team schedule
#: that every robot computes alike; "paper" is the paper's greedy cost, unchanged.
Strategy = Literal["plan", "paper"]
STRATEGIES: tuple[Strategy, ...] = ("plan", "paper")
DEFAULT_STRATEGY: Strategy = "plan"
