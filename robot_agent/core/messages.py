"""The coordination messages robots exchange, and what the driver feeds the core.

Rules:
- Messages are frozen dataclasses. `dst is None` means broadcast to the whole team.
- Wire encoding/validation (JSON, version field) lives in the drivers; the core only
  sees these objects. Anything the core does not recognise is counted and dropped.
- `Status` is sent by every robot every step: liveness, "under execution" heartbeat with
  the robot's cost, and re-broadcast of its knowledge of achieved and started tasks
  (precaution 3). A leader's status also carries its coalition: members, max cost,
  progress and the members it released.
"""

from __future__ import annotations

from dataclasses import dataclass

from robot_agent.core.model import RobotSpec


@dataclass(frozen=True, slots=True)
class Offer:
    src: str
    task: str
    closes_at: int
    dst: str | None = None
    kind: str = "offer"


@dataclass(frozen=True, slots=True)
class Bid:
    src: str
    dst: str | None
    task: str
    cost: float
    kind: str = "bid"


@dataclass(frozen=True, slots=True)
class Warning:
    """Sent to a robot whose message showed stale knowledge (precaution 1, 2)."""

    src: str
    dst: str | None
    task: str
    reason: str  # "achieved" | "executing" | "auctioned"
    detail: str | None = None  # leader or auctioneer id, when relevant
    kind: str = "warning"


@dataclass(frozen=True, slots=True)
class Cancel:
    src: str
    task: str
    dst: str | None = None
    kind: str = "cancel"


@dataclass(frozen=True, slots=True)
class Award:
    """The auction's result, broadcast: `coalition[0]` is the leader, then the members."""

    src: str
    task: str
    coalition: tuple[str, ...]
    costs: tuple[float, ...]
    dst: str | None = None
    kind: str = "award"


@dataclass(frozen=True, slots=True)
class Accept:
    src: str
    dst: str | None
    task: str
    cost: float
    kind: str = "accept"


@dataclass(frozen=True, slots=True)
class Join:
    src: str
    dst: str | None
    task: str
    cost: float
    kind: str = "join"


@dataclass(frozen=True, slots=True)
class Release:
    src: str
    dst: str | None
    task: str
    kind: str = "release"


@dataclass(frozen=True, slots=True)
class Leave:
    src: str
    dst: str | None
    task: str
    kind: str = "leave"


@dataclass(frozen=True, slots=True)
class Achieved:
    src: str
    task: str
    dst: str | None = None
    kind: str = "achieved"


@dataclass(frozen=True, slots=True)
class Terminate:
    src: str
    task: str
    dst: str | None = None
    kind: str = "terminate"


@dataclass(frozen=True, slots=True)
class Status:
    src: str
    role: str | None  # "auctioneer" | "leader" | "member" | None
    task: str | None
    leader: str | None
    cost: float
    at_site: bool
    healthy: bool
    position: tuple[float, float]
    achieved: frozenset[str]
    started: frozenset[str]
    progress: int = 0
    members: tuple[str, ...] = ()  # leader only: the coalition, leader first
    maxcost: float = 0.0  # leader only: highest cost among the members other than itself
    released: tuple[str, ...] = ()  # leader only
    dst: str | None = None
    kind: str = "status"


Message = (
    Offer
    | Bid
    | Warning
    | Cancel
    | Award
    | Accept
    | Join
    | Release
    | Leave
    | Achieved
    | Terminate
    | Status
)

MESSAGE_TYPES: dict[str, type] = {
    cls.__name__.lower(): cls
    for cls in (Offer, Bid, Warning, Cancel, Award, Accept, Join, Release, Leave, Achieved)
}
MESSAGE_TYPES.update({"terminate": Terminate, "status": Status})


@dataclass(frozen=True, slots=True)
class Revision:
    """A new version of the mission (from the driver): its tasks now, arrivals added and
    cancelled tasks gone (`RobotCore` takes one only when `version` is newer than its
    own). `tasks` is the mission's read-only `tables.MissionTables` (typed loosely here:
    messages know no tables).

    A revision that changes the team gives it whole (`team`: every robot's RobotSpec,
    joiners included), the robots that retire (`retiring`: they finish what they hold
    and take nothing new), and what the world has achieved (`achieved`), so that a robot
    that just joined plans from where the team is."""

    version: int
    tasks: object
    team: tuple[RobotSpec, ...] | None = None
    retiring: frozenset[str] = frozenset()
    achieved: frozenset[str] = frozenset()
    state: TeamState | None = None  # the team as the driver sees it (planners read it)
    kind: str = "revision"


@dataclass(frozen=True, slots=True)
class TeamState:
    """What the driver sees of the team at the step a revision takes effect, the same for
    every robot that takes the revision, so that a planner can plan from it rather than
    from its own view (which differs between robots by message latency and loss):

    - `step`: the step the revision takes effect at (before any robot steps);
    - `achieved`: the tasks the world has achieved;
    - `progress`: task -> steps of work the world has counted (tasks under way);
    - `positions`: robot -> where it is;
    - `roles`: (robot, role, task) for each robot holding a role (auctioneer, leader,
      member): what each robot reports of itself.

    The core itself does not learn from it (the paper strategy ignores it); only a
    planner's `revise` reads it (`plan.follow.TeamPlanner`)."""

    step: int
    achieved: frozenset[str] = frozenset()
    progress: tuple[tuple[str, int], ...] = ()
    positions: tuple[tuple[str, tuple[float, float]], ...] = ()
    roles: tuple[tuple[str, str, str], ...] = ()


@dataclass(frozen=True, slots=True)
class Observation:
    """What the robot's own executor and sensors report this step (from the driver).

    `progress` and `achieved` describe the task at whose site the robot stands (`at_site`),
    as the robot perceives it there. `effective` is the executor's self-check: False when
    the robot's own share of the work no longer has any effect (a malfunction).
    """

    position: tuple[float, float]
    at_site: str | None = None
    progress: int = 0
    achieved: bool = False
    effective: bool = True
    kind: str = "observation"


@dataclass(frozen=True, slots=True)
class PeerLost:
    """From the driver: `robot`'s presence vanished (in a deployment, its Zenoh liveliness
    token). Drivers without such a signal (the simulator, like the paper) never send it;
    the precautions' timeouts then detect the silence instead."""

    robot: str
    kind: str = "peer_lost"


@dataclass(frozen=True, slots=True)
class Command:
    """The core's order to the executor: go to `target` and, once there, execute `task`.

    With no `task` (a planner's standby), the robot only drives to `target`: it is never
    at a site nor executing."""

    task: str | None = None
    target: tuple[float, float] | None = None
    execute: bool = False


@dataclass(frozen=True, slots=True)
class CoreEvent:
    """Something the trace should record: a role change or a precaution that fired."""

    ev: str  # "role" | "warning"
    task: str | None
    op: str | None = None  # role: "begin" | "end"
    role: str | None = None
    precaution: str | None = None
    reason: str | None = None


@dataclass(slots=True)
class Outbox:
    messages: list[Message]
    command: Command
    events: list[CoreEvent]
