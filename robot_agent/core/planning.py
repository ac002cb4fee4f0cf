"""What a planner (`core/domains/`) sees of a robot's core: a read-only protocol.

Rules:
- A `Planner` replaces the core's cost function. `cost(core, task)` and `standby(core)`
  read the core only through `CoreView`: the robot's own state, its knowledge of the
  tasks and of its peers (their Status, kept only when a planner runs). They never
  change it, and never see the core's internals (`docs/design.md`, "Core").
- (*) A planner may offer `status_peers(core)` (robots that need this robot's Status
  every step) and `interest(core)` (the tasks it may cost finitely, whose broadcasts it
  takes in; None for all): its large team then runs without a Status from everyone
  (`RobotCore.plan_scoped`), reading liveness from `lost` (the driver's `PeerLost`) and
  `unhealthy`, and peers' state only from the Statuses heard in the last steps.
- A cost of `math.inf` means "not mine": the task is then neither a candidate nor bid
  for. A planner must be deterministic.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from collections.abc import Set as AbstractSet
from typing import Protocol

from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.params import CoreParams
from robot_agent.core.states import Role


class TaskViewReader(Protocol):
    """What the robot knows of other robots' activity on one task (`knowledge.TaskView`)."""

    @property
    def auctioneer(self) -> str | None: ...
    @property
    def auction_last(self) -> int: ...
    @property
    def leader(self) -> str | None: ...


class CoreView(Protocol):
    """The core as a planner reads it."""

    @property
    def spec(self) -> RobotSpec: ...
    @property
    def params(self) -> CoreParams: ...
    @property
    def tasks(self) -> Mapping[str, Task]: ...
    @property
    def now(self) -> int: ...
    @property
    def position(self) -> tuple[float, float]: ...
    @property
    def healthy(self) -> bool: ...
    @property
    def role(self) -> Role | None: ...
    @property
    def task(self) -> str | None: ...
    @property
    def achieved(self) -> AbstractSet[str]: ...
    @property
    def progress(self) -> Mapping[str, int]: ...
    @property
    def views(self) -> Mapping[str, TaskViewReader]: ...
    @property
    def awards(self) -> Collection[str]: ...
    @property
    def robots_last(self) -> Mapping[str, int]: ...
    @property
    def positions(self) -> Mapping[str, tuple[float, float]]: ...
    @property
    def peer_task(self) -> Mapping[str, str | None]: ...
    @property
    def peer_role(self) -> Mapping[str, str | None]: ...
    @property
    def peer_healthy(self) -> Mapping[str, bool]: ...
    @property
    def plan_scoped(self) -> bool: ...
    @property
    def lost(self) -> AbstractSet[str]: ...
    @property
    def unhealthy(self) -> AbstractSet[str]: ...
    @property
    def progress_heard(self) -> int: ...
    @property
    def motion_heard(self) -> int: ...


class Planner(Protocol):
    """A pluggable cost/planning strategy (e.g. `domains.mtsp.MtspPlanner`)."""

    def cost(self, core: CoreView, task: Task) -> float: ...

    def standby(self, core: CoreView) -> tuple[float, float] | None:
        """Where the robot should wait, without executing, while it holds no role or
        auctions: e.g. its next planned task's site. None: stay where it is."""
        ...

    def auction_closes(
        self, core: CoreView, task: str, bidders: Collection[str], due: bool
    ) -> bool:
        """Whether this robot's open auction of `task` closes now. `due`: its window is
        over (the paper's rule: close then). A planner may close it sooner (the planned
        coalition has bid) or keep it open longer (it has not, yet)."""
        ...
