"""The rows the dashboard and REST clients see: one model per row type, for every producer.

The REST routes answer with these models, the SSE stream's payloads are built from them
(`payload()`), and the replay server (services/devtools/replay/) builds the very same rows
from a recorded trace, so the page (mission_commander/static/) reads one shape whatever
feeds it. `docs/design.md` describes the data flow.

Rules: times are epoch seconds (float) or durations in seconds; `last_seen` is seconds
ago; steps count the mission's coordination ticks from step 0. Fields are never removed
within API version v1; new optional ones may be added. A counter is null only where it
was not recorded (a replay of a deployment trace, which carries no message counters); the
live commander always knows it. State names come from services/protocol/states.py.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal, Protocol

from pydantic import BaseModel

from services.protocol.states import FleetTaskState, MissionState, RoleName

if TYPE_CHECKING:
    from mission_commander.lifecycle import MissionRecord


def payload(model: BaseModel) -> dict[str, Any]:
    """A row as the event stream carries it (the JSON the REST route would answer)."""
    return model.model_dump(mode="json")


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    zenoh: bool  # the session is open and connected to a router or peer
    robots_alive: int
    mission: str | None = None  # the active mission's id, if any


class Submitted(BaseModel):
    id: str
    state: MissionState
    team: list[str] = []
    seed: int = 0


class Revised(BaseModel):
    """A mission revision accepted (POST/DELETE/PATCH /missions/{id}/tasks...)."""

    id: str
    state: MissionState
    version: int  # the mission's version with this revision

    @classmethod
    def of(cls, rec: MissionRecord) -> Revised:
        """The answer for a mission record just revised."""
        return cls(id=rec.id, state=rec.state, version=rec.version)


class _Task(Protocol):
    @property
    def id(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def reqno(self) -> int: ...
    @property
    def work(self) -> int: ...
    @property
    def release(self) -> int: ...
    @property
    def deadline(self) -> int | None: ...


class TaskOut(BaseModel):
    """A task as the fleet sees it (mission_commander/fleet.py's rules)."""

    id: str
    kind: str
    reqno: int
    state: FleetTaskState
    leader: str | None
    members: list[str]
    progress: int
    work: int
    release: int = 0  # the step the team learns of it (an arrival: later than 0)
    deadline: int | None = None

    @classmethod
    def of(
        cls,
        task: _Task,
        state: FleetTaskState,
        leader: str | None,
        members: list[str],
        progress: int,
    ) -> TaskOut:
        """The row of `task` (a mission's or the core's): an achieved task has all its
        work done and no coalition; progress is bounded by the work."""
        done = state == "achieved"
        return cls(
            id=task.id,
            kind=task.kind,
            reqno=task.reqno,
            state=state,
            leader=None if done else leader,
            members=[] if done else members,
            progress=task.work if done else max(0, min(task.work, progress)),
            work=task.work,
            release=task.release,
            deadline=task.deadline,
        )


class MissionOut(BaseModel):
    """A mission's status: GET /missions/{id}, the stream's "mission" event."""

    id: str
    name: str
    state: MissionState
    reason: str = ""  # why it failed or was aborted; while it runs, why it is stalled
    stalled: str = ""  # while it runs: why it makes no progress ("" when it does)
    created_at: float
    start_at: float | None  # epoch seconds of step 0, once chosen
    finished_at: float | None
    seed: int
    tick_s: float
    team: list[str]
    version: int = 0  # one more per revision (tasks added, cancelled, changed)
    queue_position: int | None = None  # queued: 1 runs next; None when not queued
    tasks: list[TaskOut]
    achieved: int  # tasks achieved
    steps: int  # steps run: the world's step + 1, frozen at completion
    active_time: int  # robot-steps executing at task sites (WorldState.active_time)
    elapsed_s: float  # since step 0, frozen when the mission ends
    warnings: int  # sum of the robots' precaution warnings
    messages: int | None  # sum of coordination messages sent
    dropped: int | None  # sum of deliveries dropped (fault injection)
    deadline_misses: int = 0  # tasks with a deadline achieved after it, or late so far
    lateness: int = 0  # steps past the deadlines, summed over those
    late_tasks: list[str] = []  # the ids of those tasks (the dashboard marks them)


class RobotOut(BaseModel):
    """A robot: GET /robots, the stream's "robot" event."""

    id: str
    capabilities: list[str]
    alive: bool
    mission: str | None
    mission_version: int = 0  # the version of its mission it echoes (revisions)
    # active, retiring (finishing its role, taking nothing new), retired, or dead (its
    # liveliness token is gone), as the robot reports it
    state: Literal["active", "retiring", "retired", "dead"] = "active"
    step: int | None
    role: RoleName | None
    task: str | None
    leader: str | None
    position: list[float] | None
    last_seen: float
    healthy: bool
    sent: int | None
    received: int | None
    dropped: int | None
    malformed: int
    warnings: int
    cost: float
    speed: float | None
    host: str | None
    pid: int | None


class ReplayRobotOut(RobotOut):
    """A robot of a replay: the step it died at, so the map marks where (null while alive)."""

    died_step: int | None = None


class CoalitionOut(BaseModel):
    """A coalition: GET /coalitions, one entry of the stream's "coalition" event."""

    task: str
    leader: str
    members: list[str]
    max_cost: float
    mission: str | None
    step: int


class Coalitions(BaseModel):
    """The stream's "coalition" event: every coalition at once."""

    coalitions: list[CoalitionOut]


class Notice(BaseModel):
    """A warning of the commander's own on the stream and in the mission's log."""

    source: Literal["commander"] = "commander"
    mission: str | None = None
    kind: str
    detail: str

    def data(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)


class Snapshot(BaseModel):
    """The stream's first event: the whole view at once."""

    robots: Sequence[RobotOut]
    coalitions: list[CoalitionOut]
    mission: MissionOut | None
    zenoh: bool


class LogItem(BaseModel):
    """One streamed event a replay snapshot carries again, as it was streamed."""

    event: str
    data: dict[str, Any]


class ReplaySnapshot(Snapshot):
    """A replay's snapshot: its robots, its clock, chart samples so far, recent events."""

    robots: Sequence[ReplayRobotOut]
    replay: dict[str, Any]
    history: list[dict[str, Any]]
    log: list[LogItem]


class EventOut(BaseModel):
    seq: int
    ts: float
    kind: str
    data: dict[str, Any]


class DashboardConfig(BaseModel):
    """GET /api/v1/dashboard/config: what the page may offer."""

    mode: Literal["live", "replay"]
    auth: bool  # mutations need a token
    faults: bool  # fault controls are available
    tick_s: float
    replay: dict[str, Any] | None = None  # a replay's status


class MissionDefinition(BaseModel):
    """GET /api/v1/dashboard/missions/{id}: the mission as distributed (tasks with their
    locations and dependencies, the roster as team)."""

    id: str
    mission: dict[str, Any]
    version: int = 0  # the mission's version (revisions): reload when it changes
