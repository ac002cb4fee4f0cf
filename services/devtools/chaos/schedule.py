"""The fault kinds and their parameters, `Fault`, and the seed's schedule: `make_schedule`
(a pure function), `parse_count`, the simulated duration and the window the faults fall in.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Final

from robot_agent.core.model import MissionSpec

ROBOT_KINDS: Final = ("robot_kill", "robot_stop", "partition")
RULE_KINDS: Final = ("drop", "delay")
# Infrastructure faults and the launcher service each one SIGKILLs.
INFRA: Final = {
    "router_kill": "router",
    "world_kill": "world",
    "commander_kill": "commander",
    "faults_kill": "faults",
}
KINDS: Final = (*ROBOT_KINDS, *RULE_KINDS, *INFRA)

# A robot fault's target may name a role instead of a robot: the run gives the fault to a
# robot holding that role when it is due (run.py `_role_holder`).
ROLE_TARGETS: Final = {"@leader": "leader", "@member": "member", "@auctioneer": "auctioneer"}

MIN_GAP_S = 3.0
STOP_S = (5.0, 20.0)
PARTITION_S = 15.0
DROP_RATE = (0.2, 0.5)
DELAY_MS = (50, 300)
RULE_S = (10.0, 20.0)
WINDOW = (0.1, 0.6)  # of the expected duration
MIN_AT_S = 2.0


@dataclass(frozen=True, slots=True)
class Fault:
    """One scheduled fault; `at_s` is seconds after the mission's step 0."""

    kind: str
    # a robot id, a role (ROLE_TARGETS: whoever holds it when the fault is due), "*"
    # (every robot) or the infrastructure service
    target: str
    at_s: float
    duration_s: float | None = None
    rate: float | None = None
    ms: int | None = None

    @property
    def end_s(self) -> float:
        return self.at_s + (self.duration_s or 0.0)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "target": self.target, "at_s": self.at_s}
        for key in ("duration_s", "rate", "ms"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        return out


def make_schedule(
    seed: int,
    robots: Sequence[str],
    window: tuple[float, float],
    kinds: Iterable[str] = KINDS,
    count: tuple[int, int] = (2, 4),
    min_gap_s: float = MIN_GAP_S,
) -> tuple[Fault, ...]:
    """The seed's fault schedule (see the rules in services/devtools/chaos/__init__.py). Pure: no
    I/O, no global state."""
    wanted = set(kinds)
    unknown = wanted - set(KINDS)
    if unknown:
        raise ValueError(f"unknown fault kinds {sorted(unknown)}; known: {', '.join(KINDS)}")
    pool = [k for k in KINDS if k in wanted]
    low, high = count
    if not pool or not 1 <= low <= high:
        raise ValueError(f"need at least one kind and 1 <= min <= max faults, got {count}")
    start, stop = window
    if not 0 <= start <= stop:
        raise ValueError(f"window must be 0 <= start <= stop, got {window}")
    rng = random.Random(seed)
    n = min(rng.randint(low, high), len(pool))
    chosen = rng.sample(pool, n)
    on_robots = [k for k in chosen if k in ROBOT_KINDS]
    team = sorted(robots)
    if len(on_robots) > len(team):
        raise ValueError(f"{len(on_robots)} robot faults need as many robots, got {team}")
    targets = iter(rng.sample(team, len(on_robots)))
    gap = min(min_gap_s, (stop - start) / (n - 1)) if n > 1 else 0.0
    offsets = sorted(rng.uniform(start, stop - gap * (n - 1)) for _ in range(n))
    faults: list[Fault] = []
    for i, (kind, offset) in enumerate(zip(chosen, offsets, strict=True)):
        at = round(offset + gap * i, 1)
        if kind == "robot_kill":
            faults.append(Fault(kind, next(targets), at))
        elif kind == "robot_stop":
            faults.append(Fault(kind, next(targets), at, round(rng.uniform(*STOP_S), 1)))
        elif kind == "partition":
            faults.append(Fault(kind, next(targets), at, PARTITION_S))
        elif kind == "drop":
            rate = round(rng.uniform(*DROP_RATE), 2)
            faults.append(Fault(kind, "*", at, round(rng.uniform(*RULE_S), 1), rate=rate))
        elif kind == "delay":
            ms = rng.randint(*DELAY_MS)
            faults.append(Fault(kind, "*", at, round(rng.uniform(*RULE_S), 1), ms=ms))
        else:
            faults.append(Fault(kind, INFRA[kind], at))
    return tuple(faults)


def parse_count(text: str) -> tuple[int, int]:
    """`N` or `MIN-MAX` faults per run."""
    low, sep, high = text.partition("-")
    try:
        pair = (int(low), int(high)) if sep else (int(low), int(low))
    except ValueError:
        raise ValueError(f"--count expects N or MIN-MAX, got {text!r}") from None
    if not 1 <= pair[0] <= pair[1]:
        raise ValueError(f"--count expects 1 <= MIN <= MAX, got {text!r}")
    return pair


def expected_duration_s(spec: MissionSpec, seed: int, tick_s: float) -> float:
    """The seed's lossless simulated mission with the strategy the deployment runs it with
    (the mission's, else the default), in seconds at `tick_s` (docs/results.md: the
    deployment's steps against the simulator's)."""
    from robot_agent.core.strategy import planner_factory, strategy_of
    from robot_agent.sim.runner import SimConfig, run_sim

    planner = planner_factory(strategy_of(spec.strategy), spec.team, spec.tasks)
    result = run_sim(spec, SimConfig(seed=seed, record_trace=False), planner=planner)
    return result.steps * tick_s


def schedule_window(expected_s: float) -> tuple[float, float]:
    return (max(MIN_AT_S, WINDOW[0] * expected_s), max(MIN_AT_S, WINDOW[1] * expected_s))
