"""Deterministic in-process simulator: all robot cores, a world and a lossy network.

(API fixed; implementation in progress.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from robot_agent.core.model import MissionSpec
from services.trace import Event


@dataclass(frozen=True)
class SimConfig:
    seed: int
    loss: float = 0.0
    delay: int = 1
    kills: tuple[tuple[str, int], ...] = ()
    malfunctions: tuple[tuple[str, int], ...] = ()
    max_steps: int = 5000
    record_trace: bool = True


@dataclass
class SimResult:
    completed: bool
    steps: int
    active_time: int
    messages: int
    warnings: int
    trace: list[Event] = field(default_factory=list)


def run_sim(mission: MissionSpec, config: SimConfig) -> SimResult:
    raise NotImplementedError
