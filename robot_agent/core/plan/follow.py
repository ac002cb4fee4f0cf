"""The plan strategy: every robot follows one team schedule, and repairs it.

Rules:
- Planning: every robot computes the same team schedule (`schedule.plan_team`) from the
  mission and the team. Execution follows it as the MRTA planner does
  (`domains.mrta.MrtaPlanner`, whose rules this class inherits): a robot bids only for
  the first task of its planned list not known achieved, the planned opener auctions it
  once the other planned members are ready, and idle robots pre-position at their next
  task's site, so the auction overlaps their travel.
- Repair: a robot not heard for `dead_after` steps, or whose Status says it malfunctions
  (or this robot itself, when it malfunctions), is gone for good. When the set of gone
  robots grows, the robot plans the tasks not known achieved for the robots not gone:
  each survivor starts at the site of the last task of its planned list known achieved
  (else its start), and the ready tasks (hard dependencies achieved: they may be running)
  keep their planned coalitions without the gone robots. Those inputs are the plan and
  facts every robot learns within a few steps (who is gone, what is achieved), not
  positions or progress heard by message, so robots that detect a death at about the same
  time compute the same repair. Planning the whole mission again from its start instead
  (a function of the deaths only, so always the same repair) did worse on average: it
  sends robots back to tasks the team is long past (docs/quality.md).
- Resync: robots that repaired from different knowledge follow different plans, and may
  wait for each other. A robot that has repaired and sees no progress for RESYNC_AFTER
  steps plans again from what it knows then (up to MAX_RESYNC times): in a stall nobody
  moves and nothing is achieved, so every robot knows the same positions and
  achievements, and they compute the same plan.
- Auctions (`auction_closes`): an auction of a planned task closes as soon as its planned
  coalition has bid (no other bidder would be chosen), and stays open up to `extend`
  steps past its window while it has not: a lost bid is sent again at the next Offer
  instead of the auction being cancelled and backed off (an exponential back-off that
  breaks the symmetry of rival auctioneers, which a plan's single opener does not have).
- Revisions (`revise`): tasks that arrive or are cancelled, changed deadlines or
  priorities, and robots that join or retire are planned over the mission's tasks as
  they now are and the team without the retiring robots, from inputs every robot that
  takes the revision shares, never its own view (what a robot has heard achieved or
  started differs between robots by latency and loss, and a joiner has no previous
  plan: robots that plan from their own views follow different plans, see each other
  off plan and fall back). Those inputs are the revision and the team's state it
  carries (`messages.TeamState`, from the driver, as of the step it takes effect): the
  tasks the world has not achieved (a task under way with the work the world has not
  counted), the robots the driver sees (not dead, not left) at their positions, and the
  roles robots hold: a task with role holders keeps them in its coalition (up to
  `reqno`: leaders, then members, then the auctioneer) and they do it before any other
  task (`schedule.plan_team`'s `pin`), and an auctioneer stays the task's opener, so
  nothing under way is off the new plan. Deadlines count from the revision's step. When
  the kept roles admit no plan, it plans without them. A revision without a state (a
  driver that has none) is planned as a repair is, from this robot's knowledge. A
  retiring robot finishes its coalition role, planned or not, and its planned place in
  it may be planned for another robot.
- (*) A large plan team (more than `CoreParams.broadcast_team` robots,
  `RobotCore.plan_scoped`) has no Status from everyone every step. A robot's Status goes
  to its coalition peers, to the robots planned with it on its next task
  (`status_peers`: the opener reads there that it is ready) and to a few at random; it
  takes in task broadcasts only for its next planned task (`interest`) and those it is
  involved in, and every completion. Who is gone is what the driver's failure detector
  says (`PeerLost`) and the malfunctions heard of, not silence; the stall signature
  watches the robots planned with it next, and a resync after a stall starts every
  robot where the plan last put it (positions are not known alike).
- Deadlines (`schedule.py`: lateness first, then the makespan) are mission steps; a
  repair counts them from its step rounded down to DEADLINE_CLOCK steps, a fact robots
  share even when they repair a few steps apart.
- Delays need no repair: the plan fixes orders and coalitions, not times; a late task
  delays its planned successors, which wait for it as the plan says.
- Off plan: a role held off plan must be seen `grace` checks in a row before the robot
  falls back (a teammate that detected a death first follows the repaired plan a few
  steps before this robot repairs too). Falling back (`cost.construction_cost`, for
  good), for the MRTA rules' other reasons (failed auctions, stalls) too, is the last
  resort: it keeps missions completing under any loss and failure.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import replace
from functools import lru_cache
from typing import TYPE_CHECKING

from robot_agent.core.domains.makespan import TeamPlan
from robot_agent.core.domains.mrta import MrtaPlanner
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.plan.schedule import DEFAULT_BUDGET, plan_team
from robot_agent.core.states import Role

if TYPE_CHECKING:
    from robot_agent.core.messages import Revision, TeamState
    from robot_agent.core.planning import CoreView


def _id(spec: RobotSpec) -> str:
    return spec.id


@lru_cache(maxsize=256)
def _plan(
    robots: tuple[RobotSpec, ...],
    tasks: tuple[Task, ...],
    overhead: float,
    budget: int,
    keep: tuple[tuple[str, tuple[str, ...]], ...] = (),
    now: int = 0,
    pin: bool = False,
) -> TeamPlan | None:
    return plan_team(robots, tasks, overhead, budget, dict(keep), now, pin)


REPAIR_BUDGET = 50_000  # a repair's search (`schedule.DEFAULT_BUDGET`): a mission is
# repaired in many states, planned first in one
MAX_RESYNC = 3  # replans after a stall, per robot
RESYNC_AFTER = 20  # steps of a stall after a repair before the robot replans
DEADLINE_CLOCK = 20  # steps: the grain of the clock a repair's deadlines count from


class TeamPlanner(MrtaPlanner):
    """One robot's strategy over the team schedule (each robot core its own instance)."""

    def __init__(
        self,
        me: str,
        team: Sequence[RobotSpec],
        tasks: Sequence[Task],
        overhead: float = 4.0,
        dead_after: int = 20,
        stall_after: int = 40,
        max_failed: int = 12,
        grace: int = 10,
        extend: int = 8,
        budget: int = DEFAULT_BUDGET,
    ) -> None:
        self._setup(me, team, dead_after, stall_after, max_failed)
        self.robots = tuple(sorted(team, key=lambda r: r.id))
        self.all_tasks = tuple(tasks)
        self.overhead = overhead
        self.grace = grace
        self.extend = extend
        self._due: dict[str, int] = {}  # task -> when my auction of it was first due
        self.gone: frozenset[str] = frozenset()
        self.retired: frozenset[str] = frozenset()  # robots told to retire, so far
        self.repair_log: list[tuple[int, frozenset[str]]] = []  # (step, gone) per repair
        self._off_for = 0  # consecutive checks that saw a role off plan
        self._resyncs = 0
        self.first = _plan(self.robots, self.all_tasks, overhead, budget)
        self._adopt(self.first)

    def auction_closes(
        self, core: CoreView, task: str, bidders: Collection[str], due: bool
    ) -> bool:
        """Close as soon as the planned coalition has bid (no one else would be chosen);
        until then keep the auction open up to `extend` steps past its window, so that
        lost bids are sent again rather than the auction cancelled and backed off."""
        if self.fallback is not None:
            return due
        members = self.coalition.get(task)
        if members is not None and set(members) <= set(bidders):
            self._due.pop(task, None)
            return True
        if not due:
            return False
        since = self._due.setdefault(task, core.now)
        if core.now - since < self.extend:
            return False
        del self._due[task]
        return True

    def _check(self, core: CoreView) -> None:
        """Once a step: repair when more robots are gone; fall back when the team keeps
        acting off plan."""
        if self.fallback is not None or self._checked == core.now:
            return
        self._checked = core.now
        gone = self._gone_now(core)
        if gone != self.gone:
            self._repair(core, gone)
            if self.fallback is not None:
                return
        reason = self._off_plan(core)
        self._off_for = self._off_for + 1 if reason is not None else 0
        if reason is not None and self._off_for >= self.grace:
            self._fall_back(core, reason)

    def _stall_limit(self, core: CoreView) -> int:
        if self.gone and self._resyncs < MAX_RESYNC:
            return RESYNC_AFTER
        return super()._stall_limit(core)

    def _stall(self, core: CoreView) -> str | None:
        reason = super()._stall(core)
        if reason is not None and self.gone and self._resyncs < MAX_RESYNC:
            self._resyncs += 1  # repaired plans that disagree deadlock: replan alike
            self._repair(core, self.gone, stalled=True)
            return None
        return reason

    # -- a large plan team (`RobotCore.plan_scoped`): no Status from everyone

    def status_peers(self, core: CoreView) -> tuple[str, ...]:
        """Who needs my Status every step besides my coalition peers: the robots planned
        with me on my next task (its opener tells from it that I am ready)."""
        if self.fallback is not None:
            return ()
        t = self._next(core)
        return self.coalition.get(t, ()) if t is not None else ()

    def interest(self, core: CoreView) -> frozenset[str] | None:
        """The tasks whose broadcasts (offers, awards, cancels, terminations) I take in
        besides those I am involved in: my next planned task. None (fallen back): all."""
        if self.fallback is not None:
            return None
        t = self._next(core)
        return frozenset((t,)) if t is not None else frozenset()

    def _why_gone(self, core: CoreView, r: str) -> str | None:
        """A large plan team hears a peer only now and then: the driver's failure
        detector (`PeerLost`) and the malfunctions heard of tell who is gone."""
        if not core.plan_scoped:
            return super()._why_gone(core, r)
        if r in core.lost:
            return f"{r} lost"
        if r in core.unhealthy:
            return f"{r} malfunctions"
        return None

    def _signature(self, core: CoreView) -> object:
        """A large plan team's progress as this robot knows it: completions, progress
        heard, peers heard to have moved, its own position, and the roles and positions
        of the robots planned with it next (another robot's Status comes by chance: who
        is heard is no progress, a peer heard again elsewhere is)."""
        if not core.plan_scoped:
            return super()._signature(core)
        nxt = self._next(core)
        watched = self.coalition.get(nxt, ()) if nxt is not None else ()
        peers = tuple(
            (r, core.peer_role.get(r), core.peer_task.get(r), core.positions.get(r))
            for r in watched
            if r != self.me
        )
        offers = self._planned_offers(core)
        return (
            len(core.achieved),
            core.progress_heard,
            core.motion_heard,
            core.position,
            peers,
            offers,
            (core.role, core.task) if core.task == nxt else (None, None),
        )

    def _gone_now(self, core: CoreView) -> frozenset[str]:
        """The robots gone so far: peers by the MRTA rule (`_why_gone`), this robot when it
        knows it malfunctions."""
        if core.plan_scoped:  # the few robots lost or unhealthy, not the whole team
            out = set(self.gone)
            out.update(r for r in sorted(core.lost | core.unhealthy) if r in self.team)
            if not core.healthy:
                out.add(self.me)
            return frozenset(out)
        gone = set(self.gone)
        for r in self.team:
            mine = r == self.me
            if (mine and not core.healthy) or (not mine and self._why_gone(core, r)):
                gone.add(r)
        return frozenset(gone)

    def revise(self, core: CoreView, revision: Revision) -> None:
        """The mission changed (tasks arrived or were cancelled, a deadline or priority
        moved, robots joined or retire): plan the new tasks and the team without the
        retiring robots from the team's state the revision carries (`_replan`), the same
        for every robot that takes it; without one (a driver that has none), as a repair
        does, from this robot's own knowledge (module rules)."""
        self.all_tasks = tuple(core.tasks.values())
        self.retired |= revision.retiring
        if revision.team is not None:
            self.robots = tuple(
                sorted((s for s in revision.team if s.id not in self.retired), key=_id)
            )
        if self.fallback is not None:
            return  # the paper's cost reads the tasks from the core
        if revision.state is not None:
            self._replan(core, revision.state)
        else:
            self._repair(core, self.gone)

    def _replan(self, core: CoreView, state: TeamState) -> None:
        """Plan a revision from the team's state it carries (module rules): the tasks the
        world has not achieved, for the robots not retiring nor gone, from where they are;
        a task whose robots hold roles on it keeps them, and they do it first (its work
        left is what the world has not counted); an auctioneer stays its opener."""
        achieved = state.achieved
        at = dict(state.positions)
        done = dict(state.progress)
        left = []
        for t in self.all_tasks:
            if t.id in achieved:
                continue
            p = done.get(t.id, 0)
            left.append(replace(t, work=max(1, t.work - p)) if p else t)
        alive = [  # the robots of the team the driver sees (not dead, not left)
            RobotSpec(r.id, r.capabilities, r.speed, at[r.id])
            for r in self.robots
            if r.id not in self.gone and r.id in at
        ]
        specs = {r.id: r for r in alive}
        tasks = {t.id: t for t in left}
        holders: dict[str, list[tuple[int, str]]] = {}
        openers: dict[str, str] = {}
        rank = {Role.LEADER.value: 0, Role.MEMBER.value: 1, Role.AUCTIONEER.value: 2}
        for rid, role, tid in state.roles:
            held, spec = tasks.get(tid), specs.get(rid)
            if held is None or spec is None or not spec.can_do(held) or role not in rank:
                continue  # a retiring or gone robot, an achieved task: not planned
            holders.setdefault(tid, []).append((rank[role], rid))
            if role == Role.AUCTIONEER.value:
                openers[tid] = rid
        keep = tuple(
            (tid, tuple(sorted(r for _, r in sorted(hs)[: tasks[tid].reqno])))
            for tid, hs in sorted(holders.items())
        )
        robots, ts = tuple(alive), tuple(left)
        new = _plan(robots, ts, self.overhead, REPAIR_BUDGET, keep, state.step, True)
        if new is None and keep:  # the kept roles admit no plan: plan without them
            new = _plan(robots, ts, self.overhead, REPAIR_BUDGET, (), state.step)
            openers = {}
        if new is None and left:
            self._fall_back(core, "no plan for the revision")
            return
        self.team = tuple(r.id for r in alive)
        self.repair_log.append((core.now, self.gone))
        if new is not None:
            self._adopt(new)
            for tid, rid in openers.items():  # its auction is the planned one
                if rid in self.coalition.get(tid, ()):
                    self.opener[tid] = rid
        self._still, self._sig, self._off_for = 0, None, 0
        self._failed, self._failed_task = 0, None
        self._openings = {}

    def _repair(self, core: CoreView, gone: frozenset[str], stalled: bool = False) -> None:
        """Plan the tasks not known achieved for the robots not gone (module rules)."""
        achieved = core.achieved
        left = tuple(t for t in self.all_tasks if t.id not in achieved)
        keep: tuple[tuple[str, tuple[str, ...]], ...] = ()
        if not stalled:  # the ready tasks keep their coalitions (they may be running)
            keep = tuple(
                (t.id, tuple(r for r in self.coalition[t.id] if r not in gone))
                for t in left
                if t.id in self.coalition and all(d in achieved for d in t.hard_deps)
            )
        alive = []
        for spec in self.robots:
            if spec.id in gone:
                continue
            at = spec.start  # where the plan last put it
            for t in self.routes.get(spec.id, ()):
                if t in achieved:
                    at = core.tasks[t].location
            if stalled and not core.plan_scoped:  # nobody moves: all know the same positions
                at = core.position if spec.id == self.me else core.positions.get(spec.id, at)
            alive.append(RobotSpec(spec.id, spec.capabilities, spec.speed, at))
        # Deadlines count from the step the repaired plan starts at, rounded down to
        # DEADLINE_CLOCK steps: robots that repair a few steps apart still plan alike.
        # Without deadlines it is always 0 (the same plan, cached, as before).
        dated = any(t.deadline is not None for t in left)
        now = core.now - core.now % DEADLINE_CLOCK if dated else 0
        new = _plan(tuple(alive), left, self.overhead, REPAIR_BUDGET, keep, now) if alive else None
        if new is None and left:
            self._fall_back(core, f"no plan without {', '.join(sorted(gone))}")
            return
        self.gone = gone
        self.team = tuple(r.id for r in alive)
        self.repair_log.append((core.now, gone))
        if new is not None:
            self._adopt(new)
        # the failure and stall counts start over under the new plan
        self._still, self._sig, self._off_for = 0, None, 0
        self._failed, self._failed_task = 0, None
        self._openings = {}
