"""One robot's coordination core: `step(now, inbox) -> Outbox`, once every step.

Rules (the paper's framework, `docs/design.md` "Core"; mrcf's decisions are marked *):
- Every step the robot (1) takes in its executor's Observation and the messages heard,
  updating its world knowledge (`knowledge.py`, `bidding.py`, `status.py`); (2) performs
  the duties of its role (`auctioneer.py`, `leader.py`, `member.py`); (3) if it holds no
  role, selects an action (Figure 2, `action.py`); (4) sends its Status (`status.py`);
  (5) tells the executor where to go and whether to execute.
- The robot's duty (`duty.py`) is the one variable its role and task derive from. Roles
  are exclusive and change only through `states.ROLE_TRANSITIONS` (`change_role`).
  A message is handled by its generic handler, then by the duty's own, if any.
- Precautions (`docs/design.md` "Core") each have a name, emitted with every warning:
  1 invalid_offer, 2 duplicate_coalition / duplicate_auction, 3 missed_update,
  4 leader_silent, 5 member_silent / terminated, 6 auctioneer_silent / award_unclaimed,
  7 malfunction.
- (*) The large-team protocol, for teams of more than `CoreParams.broadcast_team`
  robots: deliveries per robot and step stay constant as the team grows, where the
  paper's broadcasts grow with it. Status goes to a few robots (`status.py`); task
  broadcasts are taken in only within the robot's neighbourhood (`neighbourhood.py`); a
  Status gossips a bounded part of the robot's knowledge (`gossip.py`). Missing
  knowledge is what lost messages cause anyway: precaution 1 corrects a robot that
  offers a task done. A team run by the plan strategy (`plan_scoped`) scopes by its plan
  instead of by distance: Status to the coalition and plan peers (`Planner.status_peers`)
  plus the gossip, task broadcasts for the tasks it is involved in or planned for next
  (`Planner.interest`) and every completion; deaths come from the driver's failure
  detector (`PeerLost`), not silence. A robot whose planner fell back runs the distance
  scoped protocol from then on (`_plan_given_up`).
- Planners (`core/domains/`) read the core through `planning.CoreView` only.
- Sets are always iterated sorted: the trace must not depend on the hash seed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from functools import lru_cache, partial
from typing import Any, Protocol

from robot_agent.core import action, auctioneer, bidding, knowledge, leader, member, status
from robot_agent.core.cost import CostFn, construction_cost, urgent
from robot_agent.core.duty import Auctioneering, Duty, Leading, Membership, RoleDriver
from robot_agent.core.effects import Effects
from robot_agent.core.gossip import Gossip
from robot_agent.core.knowledge import INF, NEVER, AwardInfo, TaskView
from robot_agent.core.messages import (
    Accept,
    Achieved,
    Award,
    Bid,
    Cancel,
    Join,
    Leave,
    Observation,
    Offer,
    Outbox,
    PeerLost,
    Release,
    Revision,
    Status,
    Terminate,
    Warning,
)
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.neighbourhood import SCOPED_BROADCASTS, Neighbourhood
from robot_agent.core.params import CoreParams
from robot_agent.core.planning import Planner
from robot_agent.core.selection import Candidate
from robot_agent.core.spatial import TaskGrid
from robot_agent.core.states import Role, RoleEvent, RoleTransitionError, TaskState, next_role
from robot_agent.core.tables import MissionTables

__all__ = ["SCOPED_BROADCASTS", "Planner", "Rng", "RobotCore"]


class Rng(Protocol):
    """The slice of `random.Random` the core uses (it is passed in, never imported)."""

    def randint(self, a: int, b: int) -> int: ...


@lru_cache(maxsize=8)
def _sorted_team(ids: frozenset[str]) -> tuple[str, ...]:
    return tuple(sorted(ids))


def _duty_only(core: RobotCore, m: object) -> None:
    """A message only a duty's handler takes (a bid, an accept, ...)."""


_HANDLERS: dict[type, Callable[[RobotCore, Any], None]] = {
    Observation: knowledge.on_observation,
    PeerLost: knowledge.on_peer_lost,
    Status: status.on_status,
    Offer: bidding.on_offer,
    Bid: _duty_only,
    Warning: bidding.on_warning,
    Cancel: bidding.on_cancel,
    Award: bidding.on_award,
    Accept: _duty_only,
    Join: _duty_only,
    Release: _duty_only,
    Leave: _duty_only,
    Achieved: knowledge.on_achieved,
    Terminate: knowledge.on_terminate,
}
JOIN_LISTEN = 3  # steps a joining robot hears the team before it acts (a Status a step)
# A large plan team forgets what a peer's Status said after this many steps unheard
# (`RobotCore._forget_peers`).
PEER_MEMORY = 5

# A duty on a task the mission cancelled ends as it ends when nobody wants it.
_CANCELLED = {
    Role.AUCTIONEER: RoleEvent.CLOSE_AUCTION,
    Role.LEADER: RoleEvent.TERMINATE,
    Role.MEMBER: RoleEvent.LEAVE,
}
_DRIVERS: dict[type, RoleDriver] = {
    Auctioneering: auctioneer.DRIVER,
    Leading: leader.DRIVER,
    Membership: member.DRIVER,
}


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
        self.version = 0  # the mission's version this core holds (`Revision`)
        self._take_tables(tables)
        # The team's capabilities (joint-skill tasks: auctions and coalitions must cover
        # `jointcap`); a robot missing from it is taken to hold no skill. Shared, not
        # copied, when it already names this robot as it is.
        if roster is not None and roster.get(spec.id) == spec.capabilities:
            self.roster: Mapping[str, frozenset[str]] = roster
        else:
            self.roster = {**(roster or {}), spec.id: spec.capabilities}
        # The whole team, sorted (me included): one tuple shared by the cores of a run.
        self.team = _sorted_team(frozenset(self.roster))
        self.rng = rng
        self.params = (params or CoreParams()).validate()
        self.cost_fn = cost_fn
        self.planner = planner
        # A large team (more than broadcast_team robots) runs the large-team protocol;
        # a team run by a planner without `status_peers` (the domain planners read every
        # peer's Status: positions, roles, liveness) keeps the broadcast protocol.
        self.large_team = len(self.team) > self.params.broadcast_team and planner is None
        # (*) A large plan team (`plan_scoped`) needs no Status from everyone either: who
        # is alive comes from the driver's failure detector (`PeerLost`: `lost`) and the
        # malfunctions heard of (`unhealthy`), a peer's progress from the Statuses of its
        # plan peers (`Planner.status_peers`) and the gossip; task broadcasts are taken
        # in only for the tasks it is involved in or planned for (`Planner.interest`),
        # completions always (`wants`).
        self.plan_scoped = (
            len(self.team) > self.params.broadcast_team
            and planner is not None
            and hasattr(planner, "status_peers")
        )
        self.lost: set[str] = set()  # peers the driver's failure detector took for dead
        self.unhealthy: set[str] = set()  # peers whose Status said they malfunction
        self.fallen_planner: Planner | None = None  # `_plan_given_up`
        # other robots' last known position, task, role, health (their Status; planner
        # only; a large plan team's for PEER_MEMORY steps)
        self.positions: dict[str, tuple[float, float]] = {}
        self.peer_task: dict[str, str | None] = {}
        self.peer_role: dict[str, str | None] = {}
        self.peer_healthy: dict[str, bool] = {}
        self.robots_last: dict[str, int] = {}
        self.now = 0
        self.position: tuple[float, float] = spec.start
        self.healthy = True
        self.at_site: str | None = None
        # world knowledge (`knowledge.py`)
        self.achieved: set[str] = set()
        self.started: set[str] = set()
        self.views: dict[str, TaskView] = {}
        self.progress: dict[str, int] = {}
        self.progress_heard = 0  # the progress learnt so far, summed over the tasks
        self.motion_heard = 0  # a large plan team: Statuses showing a peer moved
        # What my Status re-broadcasts: everything I know, or in a large team (scoped)
        # a bounded gossip of it (`gossip.py`), so a Status stays small.
        self.achieved_snap: frozenset[str] = frozenset()
        self.started_snap: frozenset[str] = frozenset()
        self.gossip_achieved = Gossip()
        self.gossip_started = Gossip()
        # own commitments: the duty (`duty.py`), awards and bids, back-off, cooldowns
        self.duty: Duty | None = None
        self.awards: dict[str, AwardInfo] = {}
        self.pending_bids: dict[str, int] = {}
        # After a cancelled auction of its own, no free task until this step has passed.
        self.backoff_until = NEVER
        self.cancelled_in_a_row = 0
        self.cooldown: dict[str, int] = {}
        self.announced: set[str] = set()
        self.deferred: tuple[str, int] | None = None  # task, since (`action.defers`)
        # Set by a driver that routes scoped broadcasts itself (the simulator): the inbox
        # then holds only what `wants` accepted, and is not filtered twice.
        self.prefiltered = False
        self.dropped = 0
        self.ignored = 0
        self.fx = Effects()
        # retiring (a revision said so): it finishes what it holds, then takes nothing new
        self.retiring = False
        # A robot that joins a running mission listens (Statuses: who auctions and leads
        # what) until this step before it selects an action of its own (`join`).
        self.listen_until = NEVER
        self._index(tables)

    def _take_tables(self, tables: MissionTables) -> None:
        """The mission's tables and what this robot reads off them."""
        self.tables = tables
        self.tasks: dict[str, Task] = tables.tasks
        capable = tables.capable(self.spec)
        self.capable: tuple[Task, ...] = capable.tasks
        self.capable_ids = capable.ids
        # `dependents`: which tasks to re-check as completions and starts are learnt.
        self.dependents = capable.dependents
        # Starts matter only to soft dependencies: without any, a large team's gossip
        # leaves them out altogether.
        self.starts_matter = tables.has_soft_deps

    def _index(self, tables: MissionTables) -> None:
        """The indexes over the capable tasks, built from what the robot knows."""
        # Large missions, and any large team (its neighbourhood): a grid over the capable
        # tasks' sites holds those ready (`knowledge.ready`) and prunes action selection.
        # Only for the construction cost, which is never below the travel time (the bound
        # the pruning needs); a planner's costs carry no such promise.
        self.grid: TaskGrid | None = None
        if (
            self.planner is None
            and self.cost_fn is construction_cost
            and self.capable
            and (len(self.capable) > action.GRID_MIN_TASKS or self.large_team)
        ):
            self.grid = TaskGrid(tables.layout(self.spec), holds=partial(knowledge.ready, self))
        self.footprints = tables.footprints(self.spec) if self.grid is not None else {}
        self.visited_cells = self.grid.visited_cells if self.grid is not None else {}
        # A large team scopes task broadcasts to the robot's neighbourhood (`wants`);
        # the rest of the team's progress reaches it by the Status gossip.
        self.scoped = self.large_team and self.grid is not None
        self.hood: Neighbourhood | None = None
        if self.scoped:
            assert self.grid is not None
            self.hood = Neighbourhood(self.grid, len(self.capable))
            self.hood.update(self)
            if self.starts_matter:
                self.hood.refresh_maybe_relevant(self)

    def _retire(self) -> None:
        """Take nothing new: an auction of its own is called off (its bidders hear the
        cancel), bids and awards are dropped; a coalition role is kept to its end."""
        self.retiring = True
        self.pending_bids.clear()
        self.awards.clear()
        duty = self.duty
        if isinstance(duty, Auctioneering):
            self.fx.send(Cancel(self.id, duty.task))
            self.change_role(RoleEvent.CLOSE_AUCTION, None)

    def join(self, now: int) -> None:
        """This core joins a mission under way at step `now` (driver API): it listens for
        JOIN_LISTEN steps before it takes anything up."""
        self.listen_until = now + JOIN_LISTEN

    @property
    def joined(self) -> bool:
        """Whether this core joined a mission under way (`join`)."""
        return self.listen_until != NEVER

    @property
    def retired(self) -> bool:
        """Retiring and holding no role any more: it may leave."""
        return self.retiring and self.duty is None

    def _revise(self, r: Revision) -> None:
        """A newer mission (module rules): take its tables; what was cancelled is
        forgotten, and a duty on it ends without a word (every robot gets the revision)."""
        if r.version <= self.version or not isinstance(r.tasks, MissionTables):
            self.ignored += 1
            return
        self.version = r.version
        self._take_tables(r.tasks)
        if r.team is not None:  # robots joined or retire: the team as it is now
            roster = {s.id: s.capabilities for s in r.team}
            roster[self.id] = self.spec.capabilities
            self.roster = roster
            self.team = _sorted_team(frozenset(roster))
            for rid in self.team:  # a robot new to me counts as heard now, not at step 0
                if rid != self.id and rid not in self.robots_last:
                    self.robots_last[rid] = self.now
        for t in sorted(r.achieved):  # the world's, so a newcomer starts where the team is
            knowledge.learn_achieved(self, t, "revision")
        self._index(r.tasks)
        if self.id in r.retiring and not self.retiring:
            self._retire()
        for t in sorted({*self.views, *self.awards, *self.pending_bids} - self.tasks.keys()):
            self.views.pop(t, None)  # what it knew of a cancelled task
            self.awards.pop(t, None)
            self.pending_bids.pop(t, None)
            self.cooldown.pop(t, None)
        duty = self.duty
        if duty is not None and duty.task not in self.tasks:
            self.change_role(_CANCELLED[duty.role], None)
        revise = getattr(self.planner, "revise", None)
        if revise is not None:
            revise(self, r)

    # ------------------------------------------------------------------ driver API

    def step(self, now: int, inbox: Iterable[object]) -> Outbox:
        self.now = now
        self.fx.begin()
        if self.plan_scoped and getattr(self.planner, "fallback", None) is not None:
            self._plan_given_up()
        hood = self.hood
        scoped = hood is not None
        if self.plan_scoped:
            self._forget_peers()
            scoped = not self.prefiltered
        if hood is not None:
            hood.update(self)
            if self.starts_matter:  # gossip of starts is all `relevant_facts` sorts
                hood.refresh_maybe_relevant(self)
            scoped = not self.prefiltered
        for item in inbox:
            if type(item) is Revision:
                self._revise(item)
                continue
            handler = _HANDLERS.get(type(item))
            if handler is None:
                self.dropped += 1
                continue
            if scoped and not self.wants(item):
                self.ignored += 1
                continue
            handler(self, item)
            duty = self.duty
            if duty is not None:
                own = _DRIVERS[type(duty)].handlers.get(type(item))
                if own is not None:
                    own(self, duty, item)
        duty = self.duty
        if self.healthy and duty is not None:
            _DRIVERS[type(duty)].step(self, duty)
        knowledge.expire(self)
        if self.duty is None and self.healthy and not self.retiring and now >= self.listen_until:
            action.select_action(self)
        self.fx.messages.extend(status.statuses(self))
        return self.fx.outbox(status.command(self))

    def wants(self, msg: object) -> bool:
        """Whether this robot takes in `msg`: always, unless the team scopes task
        broadcasts (`neighbourhood.py`; a large plan team: the tasks it is involved in
        or planned for, and every completion). Directed messages and statuses always are."""
        if self.plan_scoped:
            if type(msg) not in SCOPED_BROADCASTS or type(msg) is Achieved:
                return True
            if getattr(msg, "dst", None) is not None:
                return True
            t: str = getattr(msg, "task")  # noqa: B009 - every scoped type has one
            if t == self.task or t in self.pending_bids or t in self.awards:
                return True
            planned = self._planned()
            return planned is None or t in planned
        return self.hood is None or self.hood.wants(self, msg)

    def _planned(self) -> frozenset[str] | None:
        """A large plan team's planned tasks of interest (None: every task)."""
        interest = getattr(self.planner, "interest", None)
        return interest(self) if interest is not None else None

    def involved(self) -> set[str]:
        """The tasks this robot takes every broadcast of: its own, bid for, awarded (and
        in a large plan team, the ones it is planned for next)."""
        out = set(self.pending_bids) | set(self.awards)
        if self.task is not None:
            out.add(self.task)
        if self.plan_scoped:
            planned = self._planned()
            if planned is not None:
                out |= planned
        return out

    def _plan_given_up(self) -> None:
        """A large plan team's robot whose planner fell back (for good) runs the large
        team protocol of a team without a planner from now on: the paper's cost, its
        neighbourhood and hold-off. The planner is kept as `fallen_planner`."""
        self.fallen_planner = self.planner
        self.planner = None
        self.plan_scoped = False
        self.large_team = True
        self._index(self.tables)

    def _forget_peers(self) -> None:
        """A large plan team keeps what it heard of a peer for PEER_MEMORY steps: what a
        planner reads of its peers stays as small as the Statuses it hears."""
        last = self.robots_last
        old = self.now - PEER_MEMORY
        stale = [r for r, s in last.items() if s < old]
        for r in stale:
            del last[r]
            self.positions.pop(r, None)
            self.peer_task.pop(r, None)
            self.peer_role.pop(r, None)
            self.peer_healthy.pop(r, None)

    def task_state(self, task_id: str) -> TaskState:
        return knowledge.task_state(self, task_id)

    def task_states(self) -> dict[str, TaskState]:
        return knowledge.task_states(self)

    def candidates(self) -> list[Candidate]:
        return action.candidates(self)

    def best_candidate(self) -> Candidate | None:
        return action.best_candidate(self)

    # ------------------------------------------------------------------ derived state

    @property
    def role(self) -> Role | None:
        return self.duty.role if self.duty is not None else None

    @property
    def task(self) -> str | None:
        return self.duty.task if self.duty is not None else None

    @property
    def auction(self) -> Auctioneering | None:
        return self.duty if isinstance(self.duty, Auctioneering) else None

    @property
    def coalition(self) -> Leading | None:
        return self.duty if isinstance(self.duty, Leading) else None

    @property
    def membership(self) -> Membership | None:
        return self.duty if isinstance(self.duty, Membership) else None

    @property
    def leader(self) -> str | None:
        """The leader of my coalition (me, if I lead it); None outside one."""
        if isinstance(self.duty, Leading):
            return self.id
        return self.duty.leader if isinstance(self.duty, Membership) else None

    @property
    def near_radius(self) -> float:
        """A large team's neighbourhood radius (`neighbourhood.py`); inf otherwise (a
        large plan team: 0, it hears the regions of the tasks it is involved in)."""
        if self.hood is not None:
            return self.hood.radius
        return 0.0 if self.plan_scoped else INF

    @property
    def warnings(self) -> int:
        return self.fx.warnings

    # ------------------------------------------------------------------ for the modules

    def change_role(self, event: RoleEvent, duty: Duty | None) -> None:
        """The one way the duty changes: checked against `states.ROLE_TRANSITIONS`."""
        new = next_role(self.role, event)
        if (duty.role if duty is not None else None) is not new:
            raise RoleTransitionError(f"{event.value} gives {new}, not {duty}")
        self.fx.role_changed(self.role, self.task, new, duty.task if duty else None)
        self.duty = duty
        if isinstance(duty, Leading | Membership):
            self.views.pop(duty.task, None)  # my own coalition is not "executed by others"

    def driver(self, duty: Duty) -> RoleDriver:
        return _DRIVERS[type(duty)]

    def cost(self, task: Task) -> float:
        if self.planner is not None:
            return self.planner.cost(self, task)
        cost = self.cost_fn(self.spec, self.position, task, self.progress.get(task.id, 0))
        return cost if task.deadline is None else urgent(cost, task, self.now)

    def caps(self, robot: str) -> frozenset[str]:
        return self.roster.get(robot, frozenset())
