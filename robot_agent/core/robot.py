"""One robot's coordination core: `step(now, inbox) -> Outbox` and `next_deadline()`.

Rules (the paper's framework, DESIGN.md sections 3-5; mrcf's decisions are marked *):
- Every step the robot (1) takes in its executor's Observation and the messages heard,
  updating its world knowledge; (2) performs the duties of its role (auctioneer, leader,
  member); (3) if it holds no role, selects an action (Figure 2, `selection.py`);
  (4) broadcasts its Status; (5) tells the executor where to go and whether to execute.
- Roles are exclusive and change only through `states.ROLE_TRANSITIONS`.
- A task is a candidate only when the robot is capable, its hard dependencies are known
  achieved and (*) its soft dependencies are known started. Knowledge of "achieved" and
  "started" only ever comes from robots that observed it at the task's site, so a robot can
  never start a task too early, whatever messages are lost.
- (*) Accept messages go to the leader named in the award (the auctioneer's role ends
  when it awards). A member's Status is its "under execution" heartbeat: a leader treats
  it as a join request and as liveness.
- (*) Members are locked in their coalition: they leave only when released (the leader
  releases the highest-cost surplus once a cheaper robot has joined), when the task is
  achieved or terminated, when their leader is gone, or when they malfunction.
- (*) A robot with bids outstanding does not open an auction of its own until the award
  could have arrived; it may still join coalitions and accept awards.
- Precautions (DESIGN.md section 5) each have a name, emitted with every warning:
  1 invalid_offer, 2 duplicate_coalition / duplicate_auction, 3 missed_update,
  4 leader_silent, 5 member_silent / terminated, 6 auctioneer_silent / award_unclaimed,
  7 malfunction.
- (*) A coalition a robot only heard of from another robot's Warning (a rumour) keeps
  it from auctioning the task, but is never passed on: robots that kept auctioning a
  task re-told each other of a coalition none of them had seen, forever (100 robots).
- (*) The large-team protocol, for teams of more than `CoreParams.broadcast_team`
  robots run without a planner (a planner needs everyone's Status): deliveries per robot
  and step stay constant as the team grows, where the paper's broadcasts grow with it.
  - Status goes to the coalition peers, the auctioneers one bid to, and
    `status_fanout` robots drawn at random each step (gossip), instead of everyone.
  - Task broadcasts (offer, award, cancel, termination, completion: `SCOPED_BROADCASTS`)
    are taken in (`wants`) only for tasks the robot is involved in, or capable tasks
    within `near_radius` (the disc holding its NEAR_TASKS nearest ready tasks); a
    completion also where it unblocks such a task. Directed messages always are.
  - A Status re-broadcasts a bounded gossip of the robot's knowledge (`gossip.py`). A
    robot learns every completion it hears of, but a start only where it matters to it
    (`_matters`). Missing knowledge is what lost messages cause anyway: precaution 1
    corrects a robot that offers a task done. (Robots that learnt only the completions
    that mattered to them picked, late in a mission, far tasks long done: each such
    offer drew a warning from every robot near the task, 2.6 of 13.9 deliveries per
    robot and step at 200 robots, and the offers another 3.9.)
  - A robot holds off opening an auction for `CoreParams.auction_hold` of its travel
    time to the task: the nearest robots open first, the others bid.
  - Action selection searches a grid of the ready capable tasks (`spatial.py`) and
    stops at the first group of cells that cannot hold a cheaper task: the same choice as ranking
    every task (any mission of more than GRID_MIN_TASKS tasks, and any large team's).
- Sets are always iterated sorted: the trace must not depend on the hash seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, ClassVar, Protocol

from robot_agent.core.auction import select_covering, select_winners
from robot_agent.core.cost import CostFn, construction_cost
from robot_agent.core.gossip import Gossip
from robot_agent.core.messages import (
    Accept,
    Achieved,
    Award,
    Bid,
    Cancel,
    Command,
    CoreEvent,
    Join,
    Leave,
    Message,
    Observation,
    Offer,
    Outbox,
    PeerLost,
    Release,
    Status,
    Terminate,
    Warning,
)
from robot_agent.core.model import RobotSpec, Task, covers
from robot_agent.core.params import CoreParams
from robot_agent.core.selection import Candidate, Kind, rank_key, select
from robot_agent.core.spatial import TaskGrid
from robot_agent.core.states import Role, RoleEvent, TaskState, next_role
from robot_agent.core.tables import MissionTables

NEVER = -(10**9)


class Rng(Protocol):
    """The slice of `random.Random` the core uses (it is passed in, never imported)."""

    def randint(self, a: int, b: int) -> int: ...


@dataclass(slots=True)
class _Auction:
    task: str
    closes_at: int
    bids: dict[str, float]


@dataclass(slots=True)
class _Member:
    cost: float
    last: int
    healthy: bool = True


@dataclass(slots=True)
class _Coalition:
    """Leader side."""

    task: str
    members: dict[str, _Member]
    released: dict[str, int] = field(default_factory=dict)
    short_since: int | None = None
    progress: int = 0


@dataclass(slots=True)
class _Membership:
    """Member side."""

    task: str
    leader: str
    last_leader: int
    leader_seen: bool = False
    peers: dict[str, int] = field(default_factory=dict)
    listed: tuple[str, ...] = ()  # the coalition as the leader's last Status listed it


@dataclass(slots=True)
class _View:
    """What this robot knows of other robots' activity on one task."""

    auctioneer: str | None = None
    auction_last: int = NEVER
    leader: str | None = None
    # Last first-hand sign of the coalition (a Status of one of its robots, a Release),
    # and last second-hand one (an award, another robot's Warning). Hearsay alone keeps
    # a view for less time, and is never passed on as a warning once it is old.
    heard: int = NEVER
    told: int = NEVER
    # The last second-hand sign came from another robot's Warning (not an award seen
    # first-hand): it is acted on but never passed on, or robots that keep auctioning the
    # task would keep re-telling each other about a coalition none of them has seen.
    rumour: bool = False
    # None until the leader's own Status (or the award) tells who the members are.
    members: tuple[str, ...] | None = None
    # The highest cost among the members a cheaper robot could replace (not the leader).
    maxcost: float = 0.0
    bid: bool = False  # this robot bid in the current auction of the task


@dataclass(slots=True)
class _AwardInfo:
    auctioneer: str
    coalition: tuple[str, ...]
    costs: tuple[float, ...]
    expires: int


class Planner(Protocol):
    """A pluggable cost/planning strategy (e.g. `domains.mtsp.MtspPlanner`).

    When given, it replaces `cost_fn`: `cost(core, task)` may read the core's knowledge
    (achieved, views, robots_last, positions, peer_task, peer_role, peer_healthy). A cost
    of `math.inf` means "not mine": the task is then neither a candidate nor bid for. It
    must be deterministic. `standby(core)` may send an idle robot (or an auctioneer)
    toward a point, without executing: `Command(None, point)`."""

    def cost(self, core: RobotCore, task: Task) -> float: ...

    def standby(self, core: RobotCore) -> tuple[float, float] | None:
        """Where the robot should wait, without executing, while it holds no role or
        auctions: e.g. its next planned task's site. None: stay where it is."""
        ...


INF = float("inf")


@lru_cache(maxsize=8)
def _sorted_team(ids: frozenset[str]) -> tuple[str, ...]:
    return tuple(sorted(ids))


# The broadcasts a large team scopes to each robot's neighbourhood (`RobotCore.wants`).
SCOPED_BROADCASTS = (Offer, Award, Cancel, Achieved, Terminate)
# Above this many capable tasks, action selection searches a spatial grid (`spatial.py`).
GRID_MIN_TASKS = 64
# A large team's neighbourhood: the disc around a robot holding this many ready tasks.
NEAR_TASKS = 24
# A large team's robot sorts gossip through the tasks that may matter to it (`_may_matter`),
# drawn for its neighbourhood grown by this factor plus a grid cell's width, and drawn
# afresh when its neighbourhood has grown more or it has moved further.
MAY_MATTER_GROWTH = 1.25
# A neighbourhood a ready task's coming or going made stale is drawn afresh at most once
# per this many steps (unless the robot changed cells or roles): late in a mission the
# neighbourhood is wide, every completion heard falls within it, and drawing it anew
# for each was a large team's largest cost.
NEAR_REDRAW = 8
# An idle robot's neighbourhood is capped this many times further out than a busy one's
# (`_radius_cap`): it bids for tasks. At 1, missions of 30 to 120 robots took up to 14%
# more steps than uncapped; at 1.5 about as many (within the seeds' spread), with up to
# 19% fewer messages.
IDLE_REACH = 1.5


class RobotCore:
    def __init__(
        self,
        spec: RobotSpec,
        tasks: Iterable[Task] | MissionTables,
        rng: Rng,
        params: CoreParams | None = None,
        cost_fn: CostFn = construction_cost,
        planner: Planner | None = None,
        roster: Mapping[str, frozenset[str]] | None = None,
    ) -> None:
        self.spec = spec
        self.id = spec.id
        # Read-only mission tables, shared with the other cores of a simulation.
        tables = tasks if isinstance(tasks, MissionTables) else MissionTables(tasks)
        self.tasks: dict[str, Task] = tables.tasks
        view = tables.capable(spec)
        self.capable: tuple[Task, ...] = view.tasks
        # The team's capabilities (joint-skill tasks: auctions and coalitions must cover
        # `jointcap`); a robot missing from it is taken to hold no skill. Shared, not
        # copied, when it already names this robot as it is.
        if roster is not None and roster.get(spec.id) == spec.capabilities:
            self.roster: Mapping[str, frozenset[str]] = roster
        else:
            self.roster = {**(roster or {}), spec.id: spec.capabilities}
        # The whole team, sorted (me included): one tuple shared by the cores of a run.
        self._team = _sorted_team(frozenset(self.roster))
        self.rng = rng
        self.params = (params or CoreParams()).validate()
        self.cost_fn = cost_fn
        self.planner = planner
        # Large missions: a grid over the capable tasks' sites prunes action selection.
        # Only for the construction cost, which is never below the travel time (the bound
        # the pruning needs); a planner's costs carry no such promise.
        # It holds the capable tasks that are ready (dependencies met) and not achieved;
        # `_dependents` tells which tasks to re-check as completions and starts are learnt.
        self._grid: TaskGrid | None = None
        self._capable_ids = view.ids
        self._dependents = view.dependents
        # A large team (more than broadcast_team robots) runs the large-team protocol;
        # a planner reads every peer's Status (positions, roles, liveness), so a team run
        # by a planner keeps the broadcast protocol at any size.
        self.large_team = len(self._team) > self.params.broadcast_team and planner is None
        # A large team needs the grid for its neighbourhood, whatever the mission's size.
        if (
            planner is None
            and cost_fn is construction_cost
            and self.capable
            and (len(self.capable) > GRID_MIN_TASKS or self.large_team)
        ):
            self._grid = TaskGrid(tables.layout(spec), holds=self._holds)
        self._footprints = tables.footprints(spec) if self._grid is not None else {}
        self._visited_cells = self._grid.visited_cells if self._grid is not None else {}
        # other robots' last known position, task, role, health (their Status; planner only)
        self.positions: dict[str, tuple[float, float]] = {}
        self.peer_task: dict[str, str | None] = {}
        self.peer_role: dict[str, str | None] = {}
        self.peer_healthy: dict[str, bool] = {}
        self.now = 0
        self.position: tuple[float, float] = spec.start
        self.healthy = True
        self.at_site: str | None = None
        self.site_progress = 0
        # world knowledge
        self.achieved: set[str] = set()
        self.started: set[str] = set()
        # What my Status re-broadcasts: everything I know, or in a large team (scoped)
        # a bounded gossip of it (`gossip.py`), so a Status stays small.
        self._achieved_snap: frozenset[str] = frozenset()
        self._started_snap: frozenset[str] = frozenset()
        self._gossip_achieved = Gossip()
        self._gossip_started = Gossip()
        # Starts matter only to soft dependencies: without any, a large team's gossip
        # leaves them out altogether.
        self._starts_matter = tables.has_soft_deps
        self.views: dict[str, _View] = {}
        self.robots_last: dict[str, int] = {}
        self.progress: dict[str, int] = {}
        # own commitments
        self.role: Role | None = None
        self.task: str | None = None
        self.auction: _Auction | None = None
        self.coalition: _Coalition | None = None
        self.membership: _Membership | None = None
        self.awards: dict[str, _AwardInfo] = {}
        self.pending_bids: dict[str, int] = {}
        # After a cancelled auction of its own, no free task until this step has passed.
        self.backoff_until = NEVER
        self.cooldown: dict[str, int] = {}
        self.announced: set[str] = set()
        self.cancelled_in_a_row = 0
        # A large team scopes task broadcasts: this robot takes in offers, awards,
        # cancels, terminations and completions only for tasks it is involved in or that
        # lie in its neighbourhood (the disc holding its NEAR_TASKS nearest ready tasks);
        # the rest of the team's progress reaches it by the Status gossip. See `wants`.
        self.scoped = self.large_team and self._grid is not None
        self.near_radius = INF
        # Late in a mission few tasks are ready and the disc holding NEAR_TASKS of them
        # grew to the whole field: every robot wanted every broadcast again, and every
        # idle one bid for every task offered. It is capped where the mission's task
        # density would put twice as many (IDLE_REACH times further for an idle robot,
        # which bids). An idle robot still chooses its next task from all it knows ready
        # (selection is not bounded); it only no longer hears of auctions far away,
        # which nearer robots win.
        self._radius_cap = INF
        if self._grid is not None:
            g = self._grid
            area = g.nx * g.ny * g.cell * g.cell
            self._radius_cap = math.sqrt(2 * NEAR_TASKS * area / (math.pi * len(self.capable)))
        self._near_key: tuple[tuple[int, int], bool] | None = None  # cell, idle
        self._near_at: tuple[float, float, float] = (0.0, 0.0, INF)  # x, y, radius
        self._near_dirty = True  # a ready task came or went within it since
        self._near_drawn = NEVER  # the step it was drawn at
        # The tasks a start of which may matter to me (`_matters` is false for any
        # other), None for all; drawn for `_may_matter_key`: radius, x, y (only when a
        # task has soft dependencies: completions are all learnt).
        self._may_matter: frozenset[str] | None = None
        self._may_matter_key: tuple[float, float, float] | None = None
        # Facts among those judged not worth knowing since `_may_matter` was drawn.
        self._not_worth: set[str] = set()
        self._hold: tuple[str, int] | None = None  # see `_holding`
        # Set by a driver that routes scoped broadcasts itself (the simulator): the inbox
        # then holds only what `wants` accepted, and is not filtered twice.
        self.prefiltered = False
        if self.scoped:
            self._update_neighbourhood()
            if self._starts_matter:
                self._refresh_may_matter()
        # counters
        self.dropped = 0
        self.ignored = 0
        self.warnings = 0
        self._out: list[Message] = []
        self._events: list[CoreEvent] = []

    # ------------------------------------------------------------------ driver API

    def step(self, now: int, inbox: Iterable[object]) -> Outbox:
        self.now = now
        self._out = []
        self._events = []
        scoped = self.scoped
        if scoped:
            self._update_neighbourhood()
            if self._starts_matter:  # gossip of starts is all `_worth_knowing` sorts
                self._refresh_may_matter()
            scoped = not self.prefiltered
        for item in inbox:
            handler = self._handlers.get(type(item))
            if handler is None:
                self.dropped += 1
                continue
            if scoped and not self.wants(item):
                self.ignored += 1
                continue
            handler(self, item)
        if self.healthy:
            self._role_duties()
        self._expire()
        if self.role is None and self.healthy:
            self._select_action()
        self._out.extend(self._statuses())
        return Outbox(self._out, self._command(), self._events)

    def wants(self, msg: object) -> bool:
        """Whether this robot takes in `msg` (always, unless the team scopes broadcasts).

        Scoped: a task broadcast (offer, award, cancel, termination, completion) is taken
        in when its task is this robot's own, bid for, awarded to it, or a capable task
        within `near_radius` of it. Directed messages and statuses always are."""
        if not self.scoped or type(msg) not in SCOPED_BROADCASTS:
            return True
        if getattr(msg, "dst", None) is not None:
            return True
        t: str = getattr(msg, "task")  # noqa: B009 - every scoped type has one
        if t not in self.tasks:
            return True  # unknown: the handler counts it as dropped
        if type(msg) is Achieved:
            return self._matters(t)
        return self._relevant(t)

    def _worth_knowing(self, facts: frozenset[str]) -> frozenset[str]:
        """The facts of a gossip that `_matters`, at the cost of set operations for most.

        Only facts about tasks that may matter (or that I am involved in) and not
        already judged are looked at one by one; those judged not worth it are
        remembered until `_may_matter` is drawn afresh. Meanwhile a fact that came
        within reach is missed, as if its gossip had been lost."""
        maybe = self._may_matter
        if maybe is not None:
            near = facts & maybe
            if self.task in facts:
                near |= {self.task}
            if self.pending_bids:
                near |= facts.intersection(self.pending_bids)
            if self.awards:
                near |= facts.intersection(self.awards)
            facts = near
        facts = facts - self._not_worth
        if not facts:
            return facts
        keep = frozenset(t for t in facts if self._matters(t))
        self._not_worth |= facts - keep
        return keep

    def _matters(self, t: str) -> bool:
        """A fact about `t` (done, started) is worth knowing: `t` is relevant, or it
        unblocks a capable task in my neighbourhood. A large team knows only these."""
        if self._relevant(t):
            return True
        x, y = self.position
        near = self.near_radius
        for d in self._dependents.get(t, ()):
            if math.hypot(d.location[0] - x, d.location[1] - y) <= near:
                return True
        return False

    def _relevant(self, t: str) -> bool:
        """A task I am involved in, or a capable one in my neighbourhood."""
        if t == self.task or t in self.pending_bids or t in self.awards:
            return True
        if t not in self._capable_ids:
            return False
        loc = self.tasks[t].location
        x, y = self.position
        return math.hypot(loc[0] - x, loc[1] - y) <= self.near_radius

    def involved(self) -> set[str]:
        """The tasks this robot takes every broadcast of: its own, bid for, awarded."""
        out = set(self.pending_bids) | set(self.awards)
        if self.task is not None:
            out.add(self.task)
        return out

    def _update_neighbourhood(self) -> None:
        """`near_radius`: the distance from here to the NEAR_TASKS-th nearest ready task,
        at most `_radius_cap` (where the mission's density would put twice as many), or
        IDLE_REACH times that while idle."""
        grid = self._grid
        assert grid is not None
        x, y = self.position
        # Drawn afresh only when I change cells or become idle or busy, or a ready task
        # comes or goes within it (then at most every NEAR_REDRAW steps): while in one
        # cell, it is the radius where I entered.
        key = (grid.cell_of(x, y), self.role is None)
        if key == self._near_key and (
            not self._near_dirty or self.now < self._near_drawn + NEAR_REDRAW
        ):
            return
        self._near_key, self._near_dirty, self._near_drawn = key, False, self.now
        dists: list[float] = []
        cap = radius = self._radius_cap * (IDLE_REACH if self.role is None else 1.0)
        for bound, group in grid.nearby(x, y):
            if bound > cap:
                break  # the cap is the radius unless NEAR_TASKS tasks lie within it
            if len(dists) >= NEAR_TASKS:
                dists.sort()
                del dists[NEAR_TASKS:]
                if bound > dists[-1]:
                    break  # no task further out can be among the nearest
            dists.extend(math.hypot(t.location[0] - x, t.location[1] - y) for t in group)
        if len(dists) >= NEAR_TASKS:
            dists.sort()
            radius = min(dists[NEAR_TASKS - 1], cap)
        self._near_at = (x, y, radius)
        self.near_radius = radius

    def _grid_changed(self, task: Task) -> None:
        """A ready task came or went: the neighbourhood is stale if it lay within it."""
        if self.scoped and not self._near_dirty:
            x, y, radius = self._near_at
            if math.hypot(task.location[0] - x, task.location[1] - y) <= radius:
                self._near_dirty = True

    def _refresh_may_matter(self) -> None:
        """Keep `_may_matter` a superset of what `_matters` (run every step).

        Drawn at (x0, y0) for radius r0 it holds the capable tasks, and their
        prerequisites, within r0 * MAY_MATTER_GROWTH + cell of (x0, y0). While I am
        within a cell's width of (x0, y0) and my radius below r0 * MAY_MATTER_GROWTH,
        every task site within my radius lies in that disc, so it stays a superset."""
        grid = self._grid
        assert grid is not None
        x, y = self.position
        radius = self.near_radius
        ref = self._may_matter_key
        if (
            ref is not None
            and radius <= ref[0] * MAY_MATTER_GROWTH
            and math.hypot(x - ref[1], y - ref[2]) <= grid.cell
        ):
            return
        self._may_matter_key = (radius, x, y)
        self._not_worth.clear()
        if math.isinf(radius):
            self._may_matter = None
            return
        reach = radius * MAY_MATTER_GROWTH + grid.cell
        layout = grid.layout
        i0, j0 = layout.cell_of(x - reach, y - reach)
        i1, j1 = layout.cell_of(x + reach, y + reach)
        cells = layout.cells
        out: set[str] = set()
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for t in cells.get((i, j), ()):
                    out.add(t.id)
                    out.update(t.hard_deps)
                    out.update(t.soft_deps)
        self._may_matter = frozenset(out)

    def next_deadline(self) -> int:
        """The step at which the core must run again even if nothing arrives."""
        return self.now + 1

    def task_state(self, task_id: str) -> TaskState:
        if task_id in self.achieved:
            return TaskState.ACHIEVED
        if self.task == task_id and self.role is not None:
            if self.role is Role.AUCTIONEER:
                return TaskState.SELECTED
            return TaskState.OWN if self.at_site == task_id else TaskState.READY
        if task_id in self.awards:
            return TaskState.AWARDED
        v = self.views.get(task_id)
        if v is not None and v.leader is not None:
            return TaskState.OTHERS
        if v is not None and v.auctioneer is not None:
            return TaskState.AUCTIONED
        return TaskState.FREE

    def task_states(self) -> dict[str, TaskState]:
        """`task_state` of every task in a state other than free or achieved, by id: only
        my own task, my awards and my views of others' auctions and coalitions can be,
        so the mission is not walked (a robot's state is published every few ticks)."""
        ids = set(self.views) | set(self.awards)
        if self.task is not None:
            ids.add(self.task)
        out: dict[str, TaskState] = {}
        for t in sorted(ids):
            state = self.task_state(t)
            if state is not TaskState.FREE and state is not TaskState.ACHIEVED:
                out[t] = state
        return out

    # ------------------------------------------------------------------ helpers

    def _send(self, msg: Message) -> None:
        self._out.append(msg)

    def _warn(self, precaution: str, task: str | None, reason: str) -> None:
        self.warnings += 1
        self._events.append(CoreEvent("warning", task, precaution=precaution, reason=reason))

    def _set_role(self, event: RoleEvent, task: str | None) -> None:
        new = next_role(self.role, event)
        if self.role is not None:
            self._events.append(CoreEvent("role", self.task, op="end", role=self.role.value))
        if new is not None:
            self._events.append(CoreEvent("role", task, op="begin", role=new.value))
        self.role = new
        self.task = task if new is not None else None
        if new is Role.LEADER or new is Role.MEMBER:
            self.views.pop(task or "", None)  # my own coalition is not "executed by others"
        if new is not Role.AUCTIONEER:
            self.auction = None
        if new is not Role.LEADER:
            self.coalition = None
        if new is not Role.MEMBER:
            self.membership = None

    def _view(self, task_id: str) -> _View:
        v = self.views.get(task_id)
        if v is None:
            v = self.views[task_id] = _View()
        return v

    def _cost(self, task: Task) -> float:
        if self.planner is not None:
            return self.planner.cost(self, task)
        return self.cost_fn(self.spec, self.position, task, self.progress.get(task.id, 0))

    def _deps_ok(self, task: Task) -> bool:
        achieved, started = self.achieved, self.started
        return all(d in achieved for d in task.hard_deps) and all(
            d in started for d in task.soft_deps
        )

    def _learn_started(self, task_id: str) -> None:
        if self.scoped and not self._starts_matter:
            # No task waits on a start (no soft dependency): a large team keeps none, as
            # its Status gossips none (a set as large as `achieved` in every robot).
            return
        if task_id not in self.started:
            self.started.add(task_id)
            if self.scoped:
                self._gossip_started.add(task_id)
            else:
                self._started_snap = frozenset(self.started)
            self._unblock(task_id)

    def _holds(self, task: Task) -> bool:
        """What the grid holds: a capable task ready to be taken up, by my knowledge."""
        return task.id not in self.achieved and self._deps_ok(task)

    def _unblock(self, task_id: str) -> None:
        """Add the tasks that `task_id`'s start or completion made ready to the grid."""
        grid = self._grid
        if grid is None:
            return
        for task in self._dependents.get(task_id, ()):
            # A cell not visited yet is filled by the holding rule when it is: nothing to do.
            if (
                grid.visited(task)
                and task.id not in self.achieved
                and self._deps_ok(task)
                and grid.add(task)
            ):
                self._grid_changed(task)

    def _far(self, task_id: str) -> bool:
        """Nothing of mine hangs on `task_id`: I am not involved in it and neither it nor
        a task depending on it lies in a grid cell I have visited (a cell not visited is
        filled from what I know when it is)."""
        if (
            task_id == self.task
            or task_id in self.views
            or task_id in self.awards
            or task_id in self.pending_bids
        ):
            return False
        visited = self._visited_cells
        for c in self._footprints.get(task_id, ()):  # noqa: SIM110 - a loop: no generator
            if c in visited:
                return False
        return True

    def _learn_achieved(self, task_id: str, via: str) -> None:
        if task_id in self.achieved or task_id not in self.tasks:
            return
        self.achieved.add(task_id)
        if self.scoped:
            self._gossip_achieved.add(task_id)
            if self._far(task_id):
                # A large team hears of every completion, most of them far away: only
                # remember it (and its start), as the full path below would.
                if self._starts_matter and task_id not in self.started:
                    self.started.add(task_id)
                    self._gossip_started.add(task_id)
                return
        else:
            self._achieved_snap = frozenset(self.achieved)
        if self._grid is not None:
            if self._grid.remove(task_id):
                self._grid_changed(self.tasks[task_id])
            self._unblock(task_id)
        self._learn_started(task_id)
        if via == "rebroadcast" and not self.scoped:  # scoped: gossip is the normal way
            self._warn("missed_update", task_id, "completion learned from a re-broadcast")
        self.views.pop(task_id, None)
        self.awards.pop(task_id, None)
        self.pending_bids.pop(task_id, None)
        if self.task == task_id and self.role is not None:
            if self.role in (Role.LEADER, Role.MEMBER) and task_id not in self.announced:
                self.announced.add(task_id)
                self._send(Achieved(self.id, task_id))
            self._set_role(RoleEvent.FINISH, None)

    # ------------------------------------------------------------------ inputs

    def _on_observation(self, obs: Observation) -> None:
        self.position = obs.position
        self.at_site = obs.at_site
        if obs.at_site is None or obs.at_site != self.task:
            return
        task_id = obs.at_site
        if obs.progress > self.progress.get(task_id, 0):
            self.progress[task_id] = obs.progress
        if obs.progress > 0:
            self._learn_started(task_id)
        if obs.achieved:
            self._learn_achieved(task_id, via="observed")
            return
        if not obs.effective and self.healthy:
            self._malfunction(task_id)

    def _malfunction(self, task_id: str) -> None:
        """Precaution 7: my share has no effect any more. Leave, and never bid again."""
        self.healthy = False
        self._warn("malfunction", task_id, "own execution has no effect: leaving the task")
        if self.role is Role.MEMBER and self.membership is not None:
            self._send(Leave(self.id, self.membership.leader, task_id))
        # A leader with members hands over implicitly: they see my status drop the task
        # and take over at once. With nobody to hand over to, the task is freed.
        if (
            self.role is Role.LEADER
            and self.coalition is not None
            and not any(r != self.id for r in self.coalition.members)
        ):
            self._send(Terminate(self.id, task_id))
        if self.role is not None:
            self._set_role(RoleEvent.LEAVE, None)

    def _on_peer_lost(self, m: PeerLost) -> None:
        """A peer's presence vanished: act now instead of waiting out the silence timeouts
        (precautions 4, 5 and 6 with a faster detector)."""
        robot = m.robot
        if robot == self.id:
            return
        self.robots_last.pop(robot, None)
        a = self.auction
        if a is not None:
            a.bids.pop(robot, None)
        c = self.coalition
        if c is not None and robot in c.members:
            del c.members[robot]
            self._warn("member_silent", c.task, f"member {robot} is gone (presence lost)")
        ms = self.membership
        if ms is not None:
            ms.peers.pop(robot, None)
            if robot == ms.leader:
                ms.last_leader = NEVER  # take over at this step's duties
        for v in self.views.values():
            if v.auctioneer == robot:
                v.auctioneer = None

    def _on_status(self, m: Status) -> None:
        src = m.src
        if self.planner is not None:  # only planners read what peers do
            self.robots_last[src] = self.now
            self.positions[src] = m.position
            self.peer_task[src] = m.task
            self.peer_role[src] = m.role
            self.peer_healthy[src] = m.healthy
        a = self.auction
        if a is not None and m.role is not None and src in a.bids:
            del a.bids[src]  # the bidder took up another role since: its bid is void
        if not m.achieved <= self.achieved:
            unknown = m.achieved - self.achieved
            for done in sorted(unknown):
                self._learn_achieved(done, via="rebroadcast")
        if m.started and not m.started <= self.started:
            new = frozenset(m.started & self.tasks.keys()) - self.started
            if self.scoped:
                new = self._worth_knowing(new)
            for x in sorted(new):
                self._learn_started(x)
        ms = self.membership
        if ms is not None and src == ms.leader and ms.leader_seen:
            if m.task == ms.task and m.role == Role.MEMBER.value and m.leader not in (None, src):
                # My leader stepped down into another coalition of my task: follow it.
                ms.leader, ms.last_leader, ms.leader_seen = m.leader, self.now, False
            elif m.task != ms.task or m.role != Role.LEADER.value:
                # Precaution 4, fast path: my leader left my task; take over now.
                ms.last_leader = NEVER
        t = m.task
        if t is None or t in self.achieved or t not in self.tasks:
            return
        if self.scoped and not self._relevant(t):
            return  # gossip about a task elsewhere: its knowledge is merged, that is all
        if m.progress > self.progress.get(t, 0):
            self.progress[t] = m.progress
        role = m.role
        if role == Role.AUCTIONEER.value:
            if self.role is Role.AUCTIONEER and self.task == t:
                self._duplicate_auction(src, t)
            elif self.task != t:
                v = self._view(t)
                if v.leader is None:
                    v.auctioneer, v.auction_last = src, self.now
            return
        if role not in (Role.LEADER.value, Role.MEMBER.value):
            return
        leader = src if role == Role.LEADER.value else m.leader
        if self.task == t and self.role is Role.LEADER and self.coalition is not None:
            if role == Role.MEMBER.value and leader == self.id:
                self._add_member(src, m.cost, m.healthy)
            elif role == Role.LEADER.value:
                self._duplicate_coalition(src, t)
            return
        if self.task == t and self.role is Role.MEMBER and ms is not None:
            if role == Role.LEADER.value:
                if src == ms.leader:
                    ms.last_leader, ms.leader_seen = self.now, True
                    ms.listed = m.members
                    if self.id in m.released:
                        self._released(t, "release learned from the leader's re-broadcast")
                        self._coalition_heard(t, src, m)
                elif src < ms.leader or not ms.leader_seen:
                    self._warn("duplicate_coalition", t, f"following leader {src}, not {ms.leader}")
                    ms.leader, ms.last_leader, ms.leader_seen = src, self.now, True
            else:
                ms.peers[src] = self.now
            return
        if role == Role.LEADER.value:
            self._coalition_heard(t, src, m)
            return
        v = self._view(t)
        if v.leader != leader:
            v.members, v.maxcost = None, 0.0  # a new coalition: members unknown yet
        v.leader, v.heard, v.auctioneer = leader, self.now, None
        if leader == self.id and self.role is None and self.healthy:
            # A member follows me as its leader, so an award naming me leader was lost.
            task = self.tasks[t]
            if self.spec.can_do(task) and self._deps_ok(task):
                if t not in self.awards:
                    self._warn("missed_update", t, f"{src} follows me as leader: award lost")
                self.awards[t] = _AwardInfo(src, (self.id, src), (m.cost, m.cost), self.now + 1)

    def _auction_stale(self, v: _View) -> bool:
        """An auctioneer is known for the view's task, but not heard for too long."""
        return v.auctioneer is not None and self.now - v.auction_last > self.params.auction_timeout

    def _coalition_lapsed(self, v: _View) -> bool:
        """A coalition is known for the view's task, but no sign of it is recent enough."""
        return v.leader is not None and not self._view_alive(v)

    def _view_alive(self, v: _View) -> bool:
        p, now = self.params, self.now
        return now - v.heard <= p.coalition_timeout or now - v.told <= p.leader_timeout

    def _coalition_heard(self, t: str, leader: str, m: Status) -> None:
        v = self._view(t)
        v.leader, v.heard, v.auctioneer = leader, self.now, None
        v.members, v.maxcost = m.members, m.maxcost

    def _on_offer(self, m: Offer) -> None:
        src, t = m.src, m.task
        if t not in self.tasks:
            self.dropped += 1
            return
        if t in self.achieved:
            self._invalid_offer(src, t, "achieved", None)
            return
        if self.task == t and self.role in (Role.LEADER, Role.MEMBER):
            leader = self.id if self.role is Role.LEADER else self._my_leader()
            self._invalid_offer(src, t, "executing", leader)
            return
        v = self._view(t)
        if v.leader is not None:
            p = self.params
            if self.now - v.heard <= p.leader_timeout or (
                self.now - v.told <= p.award_timeout and not v.rumour
            ):
                self._invalid_offer(src, t, "executing", v.leader)
                return
            v.leader, v.members = None, None  # my knowledge is too old to contradict the offer
        if self.role is Role.AUCTIONEER and self.task == t:
            if not self._duplicate_auction(src, t):
                return
        elif v.auctioneer is not None and v.auctioneer != src and v.auctioneer < src:
            self._invalid_offer(src, t, "auctioned", v.auctioneer)
            return
        v.auctioneer, v.auction_last = src, self.now
        if self.role is None and self.healthy:
            task = self.tasks[t]
            cost = self._cost(task) if self.spec.can_do(task) else INF
            if cost != INF and self._deps_ok(task):
                self._send(Bid(self.id, src, t, cost))
                self.pending_bids[t] = m.closes_at + self.params.award_grace
                v.bid = True

    def _invalid_offer(self, auctioneer: str, t: str, reason: str, detail: str | None) -> None:
        """Precaution 1: the auctioneer's knowledge is stale: warn it."""
        self._warn("invalid_offer", t, f"offer by {auctioneer} for a task {reason}")
        self._send(Warning(self.id, auctioneer, t, reason, detail))

    def _duplicate_auction(self, other: str, t: str) -> bool:
        """Precaution 2 for auctions: the lower robot id keeps its auction.

        Returns True when this robot yielded (so it may bid in the other auction)."""
        if other < self.id:
            self._warn("duplicate_auction", t, f"yielding to the auction of {other}")
            self._send(Cancel(self.id, t))
            self._set_role(RoleEvent.CLOSE_AUCTION, None)
            return True
        self._send(Warning(self.id, other, t, "auctioned", self.id))
        return False

    def _duplicate_coalition(self, other: str, t: str) -> None:
        """Precaution 2: two coalitions execute one task; the lower leader id keeps it."""
        if other < self.id:
            self._warn("duplicate_coalition", t, f"stepping down: {other} leads it too")
            self._set_role(RoleEvent.STEP_DOWN, t)
            self.membership = _Membership(t, other, self.now, leader_seen=True)
            self._send(Join(self.id, other, t, self._cost(self.tasks[t])))

    def _caps(self, robot: str) -> frozenset[str]:
        return self.roster.get(robot, frozenset())

    def _my_leader(self) -> str | None:
        return self.membership.leader if self.membership is not None else None

    def _on_bid(self, m: Bid) -> None:
        a = self.auction
        if a is not None and a.task == m.task and self.now <= a.closes_at:
            a.bids[m.src] = m.cost

    def _on_warning(self, m: Warning) -> None:
        t = m.task
        if t not in self.tasks:
            self.dropped += 1
            return
        if m.reason == "achieved":
            self._learn_achieved(t, via="warning")
            return
        mine = self.role is Role.AUCTIONEER and self.task == t
        v = self._view(t)
        if m.reason == "executing" and m.detail is not None:
            v.leader, v.told, v.auctioneer = m.detail, self.now, None
            v.rumour = True
        elif m.reason == "auctioned" and m.detail is not None:
            if mine and m.detail > self.id:
                return  # I keep my auction; the other one yields
            v.auctioneer, v.auction_last = m.detail, self.now
        if mine:
            self._warn("invalid_offer", t, f"auction withdrawn: {m.src} says {m.reason}")
            self._send(Cancel(self.id, t))
            self._set_role(RoleEvent.CLOSE_AUCTION, None)

    def _on_cancel(self, m: Cancel) -> None:
        v = self.views.get(m.task)
        if v is not None and v.auctioneer == m.src:
            v.auctioneer, v.bid = None, False
        self.pending_bids.pop(m.task, None)

    def _on_award(self, m: Award) -> None:
        t = m.task
        if t not in self.tasks or t in self.achieved or not m.coalition:
            return
        self.pending_bids.pop(t, None)
        if self.task == t and self.role in (Role.LEADER, Role.MEMBER):
            return
        v = self._view(t)
        v.leader, v.told, v.auctioneer = m.coalition[0], self.now, None
        v.rumour = False
        v.members, v.maxcost, v.bid = m.coalition, max(m.costs[1:], default=0.0), False
        if self.id in m.coalition and self.role is None and self.healthy:
            self.awards[t] = _AwardInfo(
                m.src, m.coalition, m.costs, self.now + self.params.award_timeout
            )

    def _on_accept(self, m: Accept) -> None:
        if self.role is Role.LEADER and self.task == m.task:
            self._add_member(m.src, m.cost, True)

    def _on_join(self, m: Join) -> None:
        if self.role is Role.LEADER and self.task == m.task:
            self._add_member(m.src, m.cost, True)

    def _on_release(self, m: Release) -> None:
        if self.role is Role.MEMBER and self.task == m.task and m.src == self._my_leader():
            self._released(m.task, None)
            v = self._view(m.task)
            if v.leader != m.src:
                v.members, v.maxcost = None, 0.0
            v.leader, v.heard, v.auctioneer = m.src, self.now, None

    def _released(self, t: str, missed: str | None) -> None:
        if missed is not None:
            self._warn("missed_update", t, missed)
        self._set_role(RoleEvent.RELEASED, None)
        self.cooldown[t] = self.now + self.params.release_cooldown

    def _on_leave(self, m: Leave) -> None:
        c = self.coalition
        if c is not None and c.task == m.task:
            c.members.pop(m.src, None)

    def _on_achieved(self, m: Achieved) -> None:
        self._learn_achieved(m.task, via="message")

    def _on_terminate(self, m: Terminate) -> None:
        t = m.task
        v = self.views.get(t)
        if v is not None and v.leader == m.src:
            v.leader, v.members = None, None
        if self.role is Role.MEMBER and self.task == t and self._my_leader() == m.src:
            self._set_role(RoleEvent.TERMINATE, None)

    _handlers: ClassVar[dict[type, Callable[[RobotCore, Any], None]]] = {}

    # ------------------------------------------------------------------ role duties

    def _role_duties(self) -> None:
        if self.role is Role.AUCTIONEER:
            self._auctioneer_duties()
        elif self.role is Role.LEADER:
            self._leader_duties()
        elif self.role is Role.MEMBER:
            self._member_duties()

    def _auctioneer_duties(self) -> None:
        a = self.auction
        assert a is not None
        if self.now < a.closes_at:
            self._send(Offer(self.id, a.task, a.closes_at))
            return
        task = self.tasks[a.task]
        if task.jointcap:
            winners = select_covering(a.bids, task.reqno, task.jointcap, self.roster)
        else:
            winners = select_winners(a.bids, task.reqno)
        self._set_role(RoleEvent.CLOSE_AUCTION, None)
        if winners is None:
            # Exponential back-off over consecutive failed auctions breaks the symmetry of
            # robots that keep auctioning at the same time and so never bid for each other.
            self._send(Cancel(self.id, task.id))
            self.cancelled_in_a_row += 1
            spread = self.params.max_backoff * 2 ** min(self.cancelled_in_a_row - 1, 4)
            wait = 1 + self.rng.randint(0, spread)
            self.backoff_until = max(self.backoff_until, self.now + wait)
            return
        self.cancelled_in_a_row = 0
        costs = tuple(a.bids[r] for r in winners)
        self._send(Award(self.id, task.id, winners, costs))
        v = self._view(task.id)
        v.leader, v.told, v.auctioneer = winners[0], self.now, None
        v.rumour = False
        v.members, v.maxcost = winners, max(costs[1:], default=0.0)
        if self.id in winners:
            self.awards[task.id] = _AwardInfo(self.id, winners, costs, self.now + 1)

    def _add_member(self, robot: str, cost: float, healthy: bool) -> None:
        c = self.coalition
        assert c is not None
        if robot in c.released and self.now - c.released[robot] <= self.params.released_memory:
            return  # a released member's last heartbeats are not a join request
        if not healthy:
            c.members.pop(robot, None)
            return
        info = c.members.get(robot)
        if info is None:
            c.members[robot] = _Member(cost, self.now, healthy)
        else:
            info.cost, info.last, info.healthy = cost, self.now, healthy

    def _leader_duties(self) -> None:
        c = self.coalition
        assert c is not None
        task = self.tasks[c.task]
        p = self.params
        c.members[self.id] = _Member(self._cost(task), self.now)
        for r in sorted(c.members):
            if r != self.id and self.now - c.members[r].last > p.member_timeout:
                del c.members[r]
                self._warn("member_silent", task.id, f"member {r} went silent: dropped")
        surplus = len(c.members) - task.reqno
        if surplus > 0 and task.jointcap:
            # Release the dearest surplus members whose leaving keeps the skills covered.
            others = sorted(
                ((info.cost, r) for r, info in c.members.items() if r != self.id), reverse=True
            )
            for _, r in others:
                if len(c.members) <= task.reqno:
                    break
                rest = [self._caps(x) for x in c.members if x != r]
                if covers(rest, task.jointcap):
                    del c.members[r]
                    c.released[r] = self.now
                    self._send(Release(self.id, r, task.id))
        elif surplus > 0:
            others = sorted(
                ((info.cost, r) for r, info in c.members.items() if r != self.id), reverse=True
            )
            for _, r in others[:surplus]:
                del c.members[r]
                c.released[r] = self.now
                self._send(Release(self.id, r, task.id))
        if len(c.members) < task.reqno or (
            task.jointcap and not covers([self._caps(x) for x in c.members], task.jointcap)
        ):
            if c.short_since is None:
                c.short_since = self.now
            elif self.now - c.short_since >= p.terminate_timeout:
                self._warn("terminated", task.id, "coalition stayed short of members")
                self._send(Terminate(self.id, task.id))
                self._set_role(RoleEvent.TERMINATE, None)
                return
        else:
            c.short_since = None
        for r in [r for r, s in c.released.items() if self.now - s > p.released_memory]:
            del c.released[r]

    def _member_duties(self) -> None:
        ms = self.membership
        assert ms is not None
        p = self.params
        if self.now - ms.last_leader <= p.leader_timeout and ms.last_leader != NEVER:
            return
        # Precaution 4: the leader went silent (or never showed up). The lowest id among
        # the live members I know takes over; the others wait for its status.
        live = [
            r
            for r, last in ms.peers.items()
            if r != ms.leader and self.now - last <= p.member_timeout
        ]
        candidate = min([self.id, *live])
        if candidate == self.id:
            self._warn("leader_silent", ms.task, f"leader {ms.leader} silent: taking over")
            peers = {r: _Member(0.0, ms.peers[r]) for r in live}
            peers[self.id] = _Member(self._cost(self.tasks[ms.task]), self.now)
            self._set_role(RoleEvent.TAKE_OVER, ms.task)
            self.coalition = _Coalition(ms.task, peers)
        else:
            ms.last_leader, ms.leader, ms.leader_seen = self.now, candidate, False

    # ------------------------------------------------------------------ expiry

    def _expire(self) -> None:
        now = self.now
        due = [
            t for t, v in self.views.items() if self._auction_stale(v) or self._coalition_lapsed(v)
        ]
        for t in sorted(due):
            v = self.views[t]
            if self._auction_stale(v):
                v.auctioneer = None
                if v.bid:
                    v.bid = False
                    self._warn("auctioneer_silent", t, "auction never closed: task free again")
            if self._coalition_lapsed(v):
                v.leader, v.members = None, None
                self._warn("award_unclaimed", t, "no coalition heard: task free again")
        for t in [t for t, a in self.awards.items() if a.expires < now]:
            del self.awards[t]
        for d in (self.pending_bids, self.cooldown):
            for t in [t for t, until in d.items() if until < now]:
                del d[t]

    # ------------------------------------------------------------------ action selection

    def candidates(self) -> list[Candidate]:
        """Figure 2's priority queue: every task this robot could take up right now."""
        allow_free = self._free_allowed()
        out: list[Candidate] = []
        for task in self.capable:
            c = self._candidate(task, allow_free)
            if c is not None:
                out.append(c)
        return out

    def best_candidate(self) -> Candidate | None:
        """`select(self.candidates())`, without ranking every task of a large mission.

        With the construction cost (never below the travel time) and many tasks, tasks are
        visited outwards on a grid, group by group, and the search stops at the first group
        whose distance bound exceeds the best cost found: the choice is the same."""
        grid = self._grid
        if grid is None:
            return select(self.candidates())
        if not self._free_allowed():
            # Only awards and joins are possible: they are among the awards and the
            # coalitions this robot knows of, far fewer than the tasks.
            ids = set(self.awards) | {t for t, v in self.views.items() if v.leader is not None}
            found = (self._candidate(self.tasks[t], False) for t in sorted(ids & self._capable_ids))
            return select(c for c in found if c is not None)
        allow_free = True
        best: Candidate | None = None
        best_key: tuple[float, int, int, int, int, str] | None = None
        x, y = self.position
        speed = self.spec.speed
        for bound, group in grid.nearby(x, y):
            if best is not None and bound / speed > best.cost:
                break
            for task in group:
                c = self._candidate(task, allow_free)
                if c is not None:
                    k = rank_key(c)
                    if best_key is None or k < best_key:
                        best, best_key = c, k
        return best

    def _free_allowed(self) -> bool:
        """Free tasks are candidates unless bids are outstanding or a back-off runs."""
        return not self.pending_bids and self.backoff_until < self.now

    def _candidate(self, task: Task, allow_free: bool) -> Candidate | None:
        t = task.id
        if t in self.achieved or not self._deps_ok(task):
            return None
        cost = self._cost(task)
        if cost == INF:
            return None  # the planner says this task is not mine
        if t in self.awards:
            return Candidate(t, Kind.AWARD, cost, priority=task.priority)
        v = self.views.get(t)
        if v is not None and v.leader is not None:
            # Join a coalition known to be short, or one with a member dearer than me.
            short = v.members is not None and len(v.members) < task.reqno
            if task.jointcap and v.members is not None and not short:
                have = [self._caps(x) for x in v.members]
                short = not covers(have, task.jointcap) and not covers(
                    [*have, frozenset()], task.jointcap & self.spec.capabilities
                )
            if (
                v.leader != self.id
                and t not in self.cooldown
                and (short or cost < v.maxcost - self.params.join_margin)
            ):
                return Candidate(t, Kind.JOIN, cost, priority=task.priority)
            return None
        if v is not None and v.auctioneer is not None:
            return None
        if allow_free:
            return Candidate(
                t,
                Kind.FREE,
                cost,
                n_soft=len(task.soft_deps),
                reqno=task.reqno,
                priority=task.priority,
            )
        return None

    def _holding(self, t: str) -> bool:
        """Whether I still hold off auctioning free task `t` (`CoreParams.auction_hold`).

        The hold runs from the step `t` first became my choice, for `auction_hold` of my
        travel time to it; a nearer robot's offer heard meanwhile makes me a bidder."""
        hold = self._hold
        if hold is None or hold[0] != t:
            hold = self._hold = (t, self.now)
        loc = self.tasks[t].location
        x, y = self.position
        travel = math.hypot(loc[0] - x, loc[1] - y) / self.spec.speed
        if self.now < hold[1] + int(self.params.auction_hold * travel):
            return True
        self._hold = None
        return False

    def _select_action(self) -> None:
        choice = self.best_candidate()
        if choice is None:
            return
        t = choice.task
        if choice.kind is Kind.FREE and self.scoped and self._holding(t):
            return
        if choice.kind is Kind.FREE:
            self._set_role(RoleEvent.OPEN_AUCTION, t)
            self.auction = _Auction(
                t, self.now + self.params.auction_window, {self.id: choice.cost}
            )
            self._send(Offer(self.id, t, self.auction.closes_at))
            return
        if choice.kind is Kind.JOIN:
            v = self.views[t]
            assert v.leader is not None
            self._set_role(RoleEvent.JOIN, t)
            self.membership = _Membership(t, v.leader, self.now)
            self._send(Join(self.id, v.leader, t, choice.cost))
            return
        award = self.awards[t]
        self.awards.clear()
        leader = award.coalition[0]
        if leader == self.id:
            self._set_role(RoleEvent.ACCEPT_LEAD, t)
            # The other awardees count as members from the start (they have
            # member_timeout steps to show up), so the coalition does not look short
            # and attract needless joiners while their acceptances are on the way.
            members = {
                r: _Member(cost, self.now)
                for r, cost in zip(award.coalition, award.costs, strict=False)
                if r != self.id
            }
            members[self.id] = _Member(choice.cost, self.now)
            self.coalition = _Coalition(t, members)
        else:
            self._set_role(RoleEvent.ACCEPT_MEMBER, t)
            self.membership = _Membership(t, leader, self.now)
            self._send(Accept(self.id, leader, t, choice.cost))

    # ------------------------------------------------------------------ outputs

    def _statuses(self) -> list[Status]:
        """This step's Status: broadcast in a small team, else targeted plus gossip."""
        fields = self._status_fields()
        if not self.large_team:
            return [Status(**fields)]
        team = self._team
        fanout = self.params.status_fanout
        targets = self._status_targets()
        # Gossip: `fanout` distinct others drawn by rejection (fanout << team size, so
        # this stays O(fanout) per step; a few draws may come up short, which is fine).
        n, drawn, tries = len(team), 0, 0
        while drawn < fanout and tries < 4 * fanout:
            tries += 1
            r = team[self.rng.randint(0, n - 1)]
            if r not in targets and r != self.id:
                targets.add(r)
                drawn += 1
        return [Status(**fields, dst=r) for r in sorted(targets)]

    def _status_targets(self) -> set[str]:
        """The robots that need my Status every step: coalition peers, my auctioneers."""
        out: set[str] = set()
        if self.coalition is not None:
            out.update(self.coalition.members)
        ms = self.membership
        if ms is not None:
            out.add(ms.leader)
            out.update(ms.peers)
            out.update(ms.listed)
        for t in self.pending_bids:
            v = self.views.get(t)
            if v is not None and v.auctioneer is not None:
                out.add(v.auctioneer)
        out.discard(self.id)
        return out

    def _status_fields(self) -> dict[str, Any]:
        role = self.role.value if self.role is not None else None
        t = self.task
        cost = self._cost(self.tasks[t]) if t is not None else 0.0
        progress = self.progress.get(t, 0) if t is not None else 0
        members: tuple[str, ...] = ()
        maxcost = 0.0
        released: tuple[str, ...] = ()
        if self.role is Role.LEADER and self.coalition is not None:
            c = self.coalition
            members = (self.id, *sorted(r for r in c.members if r != self.id))
            maxcost = max((i.cost for r, i in c.members.items() if r != self.id), default=0.0)
            released = tuple(sorted(c.released))
        return dict(
            src=self.id,
            role=role,
            task=t,
            leader=self.id if self.role is Role.LEADER else self._my_leader(),
            cost=cost,
            at_site=self.at_site is not None and self.at_site == t,
            healthy=self.healthy,
            position=self.position,
            achieved=self._gossip_achieved.snapshot() if self.scoped else self._achieved_snap,
            started=(self._gossip_started.snapshot() if self._starts_matter else frozenset())
            if self.scoped
            else self._started_snap,
            progress=progress,
            members=members,
            maxcost=maxcost,
            released=released,
        )

    def _command(self) -> Command:
        if self.role in (Role.LEADER, Role.MEMBER) and self.healthy and self.task is not None:
            task = self.tasks[self.task]
            return Command(task.id, task.location, execute=True)
        if self.planner is not None and self.healthy and self.role in (None, Role.AUCTIONEER):
            target = self.planner.standby(self)
            if target is not None:
                return Command(None, target, execute=False)
        return Command()


RobotCore._handlers = {
    Observation: RobotCore._on_observation,
    PeerLost: RobotCore._on_peer_lost,
    Status: RobotCore._on_status,
    Offer: RobotCore._on_offer,
    Bid: RobotCore._on_bid,
    Warning: RobotCore._on_warning,
    Cancel: RobotCore._on_cancel,
    Award: RobotCore._on_award,
    Accept: RobotCore._on_accept,
    Join: RobotCore._on_join,
    Release: RobotCore._on_release,
    Leave: RobotCore._on_leave,
    Achieved: RobotCore._on_achieved,
    Terminate: RobotCore._on_terminate,
}
