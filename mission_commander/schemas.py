"""Response models of the REST API (what /docs shows and what clients may rely on).

Rules: times are epoch seconds (float) or durations in seconds; `last_seen` is seconds
ago; steps count the mission's coordination ticks from step 0. Fields are never removed
within API version v1; new optional ones may be added.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel

MissionStateName = Literal["distributing", "running", "completed", "failed", "aborted"]
TaskStateName = Literal["free", "auctioned", "executing", "achieved"]


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    zenoh: bool  # the session is open and connected to a router or peer
    robots_alive: int
    mission: str | None = None  # the active mission's id, if any


class Submitted(BaseModel):
    id: str
    state: MissionStateName
    team: list[str] = []
    seed: int = 0


class TaskOut(BaseModel):
    id: str
    kind: str
    reqno: int
    state: TaskStateName
    leader: str | None
    members: list[str]
    progress: int
    work: int


class MissionOut(BaseModel):
    id: str
    name: str
    state: MissionStateName
    reason: str = ""  # why it failed or was aborted; while it runs, why it is stalled
    stalled: str = ""  # while it runs: why it makes no progress ("" when it does)
    created_at: float
    start_at: float | None  # epoch seconds of step 0, once chosen
    finished_at: float | None
    seed: int
    tick_s: float
    team: list[str]
    tasks: list[TaskOut]
    achieved: int  # tasks achieved
    steps: int  # steps run: the world's step + 1, frozen at completion
    active_time: int  # robot-steps executing at task sites (WorldState.active_time)
    elapsed_s: float  # since step 0, frozen when the mission ends
    warnings: int  # sum of the robots' precaution warnings
    messages: int  # sum of coordination messages sent
    dropped: int  # sum of deliveries dropped (fault injection)


class RobotOut(BaseModel):
    id: str
    capabilities: list[str]
    alive: bool
    mission: str | None
    step: int | None
    role: Literal["auctioneer", "leader", "member"] | None
    task: str | None
    leader: str | None
    position: list[float] | None
    last_seen: float
    healthy: bool
    sent: int
    received: int
    dropped: int
    malformed: int
    warnings: int
    cost: float
    speed: float | None
    host: str | None
    pid: int | None


class CoalitionOut(BaseModel):
    task: str
    leader: str
    members: list[str]
    max_cost: float
    mission: str | None
    step: int


class EventOut(BaseModel):
    seq: int
    ts: float
    kind: str
    data: dict[str, Any]
