"""Fault rules: what the fault injector publishes and every agent's netem layer applies.

Rules:
- drop: each delivery of a coordination message is lost with probability `rate` when its
  sender or its receiver is a target ("*" = every robot) and its kind is listed in
  `kinds` (None = every kind). Several drop rules compound: keep = product of (1 - rate).
- delay: a targeted robot holds each message it sends for `ms` milliseconds.
- partition: the targets form an island: deliveries between a target and a non-target
  are lost, both ways.
- kill: a real SIGKILL of each target's agent process (handled by the injector; the rule
  itself is kept only as a record).
- A rule with `expires_at` (epoch seconds) stops applying at that time.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from robot_agent.core.messages import MESSAGE_TYPES
from services.protocol.wire import Id, WireModel

# The coordination message kinds a drop or delay rule may name (`kinds`).
MESSAGE_KINDS: tuple[str, ...] = tuple(sorted(MESSAGE_TYPES))

# How far ahead of a receiver's clock a rule set's version (its injector's clock in ms)
# may be: clocks of one deployment agree within seconds; beyond is a forgery.
MAX_AHEAD_MS = 10_000

FaultType = Literal["drop", "delay", "partition", "kill"]
Target = Annotated[str, Field(pattern=r"^(\*|[A-Za-z0-9][A-Za-z0-9_.\-]*)$", max_length=64)]


class FaultRule(WireModel):
    id: Id
    type: FaultType
    targets: Annotated[list[Target], Field(min_length=1, max_length=256)] = Field(
        default_factory=lambda: ["*"]
    )
    rate: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    kinds: list[Id] | None = None
    ms: Annotated[int, Field(ge=0, le=60_000)] = 0
    created_at: float = 0.0
    expires_at: float | None = None

    def active(self, now_s: float) -> bool:
        return self.expires_at is None or now_s < self.expires_at

    def targets_robot(self, robot: str) -> bool:
        return "*" in self.targets or robot in self.targets


class FaultRules(WireModel):
    """The complete current rule set; `version` grows with every change."""

    version: int = 0
    rules: list[FaultRule] = Field(default_factory=list)
