"""The fault injector's request and response models (REST bodies and schedule entries).

Rules:
- A fault request is one of four bodies, told apart by `type`: drop, delay, partition,
  kill. Unknown fields are rejected, so a typo never silently becomes a default.
- `targets` is always explicit: robot ids, or `["*"]` for every robot (drop and delay
  only: a partition of everyone isolates nobody, and a kill of everyone is refused as a
  foot-gun; name the robots). Duplicates are removed, order is kept.
- `kinds` names core message kinds (offer, bid, ..., status); null means every kind, an
  empty list is refused (it would match nothing); at most 64 names of at most 32
  characters (the kinds are a dozen).
- `duration_s` (seconds, MIN_DURATION_S = 0.1 .. a day) turns into the rule's
  `expires_at`; without it the rule stays until deleted or reset. The floor keeps a rule
  alive long enough to be listed and deleted (a 5e-324 s rule expired before anyone could
  see it). A kill is instantaneous and has no duration.
- The same models validate `POST /api/v1/faults` bodies and `--schedule` file entries.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from services.protocol.faults import MESSAGE_KINDS, FaultRule, Target

MAX_DURATION_S = 86_400.0
MIN_DURATION_S = 0.1

Targets = Annotated[list[Target], Field(min_length=1, max_length=256)]
Duration = Annotated[float, Field(ge=MIN_DURATION_S, le=MAX_DURATION_S, allow_inf_nan=False)]
Kinds = Annotated[list[Annotated[str, Field(max_length=32)]], Field(max_length=64)]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    targets: Targets

    @field_validator("targets")
    @classmethod
    def _dedupe(cls, targets: list[str]) -> list[str]:
        return list(dict.fromkeys(targets))


def _check_kinds(kinds: list[str] | None) -> list[str] | None:
    if kinds is None:
        return None
    if not kinds:
        raise ValueError("an empty list matches no message; use null for every kind")
    unknown = sorted(set(kinds) - set(MESSAGE_KINDS))
    if unknown:
        raise ValueError(f"unknown message kinds {unknown}; known: {list(MESSAGE_KINDS)}")
    return list(dict.fromkeys(kinds))


def _explicit(targets: list[str], what: str) -> list[str]:
    if "*" in targets:
        raise ValueError(f"a {what} needs explicit robot ids, not '*'")
    return targets


class _MessageFault(_Request):
    """A fault on the messages of some kinds (None: every kind), for a while or for good."""

    kinds: Kinds | None = None
    duration_s: Duration | None = None

    @field_validator("kinds")
    @classmethod
    def _kinds(cls, kinds: list[str] | None) -> list[str] | None:
        return _check_kinds(kinds)


class DropRequest(_MessageFault):
    """Lose each matching delivery with probability `rate` (0..1)."""

    type: Literal["drop"]
    rate: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


class DelayRequest(_MessageFault):
    """Each targeted robot holds every matching message it sends for `ms` milliseconds."""

    type: Literal["delay"]
    ms: Annotated[int, Field(ge=1, le=60_000)]


class PartitionRequest(_Request):
    """The targets form an island: nothing passes between them and the others."""

    type: Literal["partition"]
    duration_s: Duration | None = None

    @field_validator("targets")
    @classmethod
    def _not_everyone(cls, targets: list[str]) -> list[str]:
        return _explicit(targets, "partition")


class KillRequest(_Request):
    """SIGKILL each target's agent process (or order it to kill itself)."""

    type: Literal["kill"]

    @field_validator("targets")
    @classmethod
    def _not_everyone(cls, targets: list[str]) -> list[str]:
        return _explicit(targets, "kill")


FaultBody = DropRequest | DelayRequest | PartitionRequest | KillRequest
FaultRequest = Annotated[FaultBody, Field(discriminator="type")]
FAULT_TYPES: tuple[str, ...] = ("drop", "delay", "partition", "kill")


def to_rule(
    req: FaultBody,
    rule_id: str,
    created_at: float,
    expires_at: float | None = None,
) -> FaultRule:
    """The rule a request creates; `expires_at` defaults to `created_at + duration_s`."""
    duration = getattr(req, "duration_s", None)
    if expires_at is None and duration is not None:
        expires_at = created_at + duration
    return FaultRule(
        id=rule_id,
        type=req.type,
        targets=list(req.targets),
        rate=getattr(req, "rate", 0.0),
        kinds=getattr(req, "kinds", None),
        ms=getattr(req, "ms", 0),
        created_at=created_at,
        expires_at=expires_at,
    )


# --------------------------------------------------------------------- responses


KillMethod = Literal["docker", "sigkill", "kill_order"]


class KillOutcome(BaseModel):
    """What the injector did to one kill target."""

    rule_id: str
    robot: str
    at: float  # epoch seconds
    # docker: the robot's container SIGKILLed through the Docker Engine API; sigkill: os.kill
    # on this host; kill_order: KillOrder published
    method: KillMethod
    pid: int | None = None
    host: str | None = None
    detail: str


class CutOutcome(BaseModel):
    """What the Docker backend did to one partition target's container."""

    robot: str
    action: Literal["cut", "heal"]
    ok: bool
    detail: str


class FaultCreated(FaultRule):
    """The rule a POST created, with the rule-set version it went out in."""

    version: int
    kills: list[KillOutcome] | None = None
    cuts: list[CutOutcome] | None = None  # a partition with the Docker backend


class ResetDone(BaseModel):
    version: int
    cleared: int  # how many rules were active


class ScheduleItem(BaseModel):
    index: int
    at_s: float
    type: str
    state: Literal["pending", "applied", "skipped", "failed"] = "pending"
    rule_id: str | None = None
    detail: str = ""


class ScheduleView(BaseModel):
    source: str
    armed: bool  # a mission is running and the pending items will apply
    mission_id: str | None = None  # the run the items refer to (the last one armed for)
    start_at: float | None = None
    items: list[ScheduleItem]


class FaultsView(BaseModel):
    version: int
    rules: list[FaultRule]
    kills: list[KillOutcome]  # most recent last
    schedule: ScheduleView | None = None


class AgentView(BaseModel):
    id: str
    alive: bool  # the agent's liveliness token is present
    pid: int | None = None
    host: str | None = None
    announced_s_ago: float | None = None  # None: seen only through liveliness


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: int
    rules: int
    agents: int
    malformed: int  # payloads received on the fabric that failed to decode


class Backends(BaseModel):
    message: bool = True  # the agents' message-level layer (robot_agent/drop.py), always there
    tc_netem: bool
    nftables: bool
    # What a kill does: "docker" (the container, through the Engine API) or "local" (SIGKILL
    # of an agent on this host, else a KillOrder on the fabric, netem/killer.py).
    kill: Literal["docker", "local"] = "local"
    # What a partition does beside the message rule: "docker" (the containers are
    # disconnected from the network) or "message" (the agents' message layer only).
    partition: Literal["docker", "message"] = "message"
    docker: str = ""  # the Docker backend found, or why there is none
