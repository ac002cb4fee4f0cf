"""Action selection (the paper's Figure 2): what an idle robot takes up next.

Rules:
- The candidates are the tasks the robot is capable of and could take up now
  (`knowledge.deps_ok`, not achieved, a finite cost): an award to accept, a running
  coalition to join (short of members or skills, or with a member dearer than me by
  `join_margin`; not within a release cooldown), or a free task nobody is known to
  auction or execute. Free tasks are candidates only with no bids outstanding and no
  back-off running. `selection.py` ranks them.
- A free task chosen opens an auction; a coalition chosen is joined; an award chosen is
  accepted, as leader when it names this robot first (the other awardees count as
  members from the start: they have `member_timeout` steps to show up).
- (*) A large team's robot defers opening an auction for `CoreParams.auction_hold` of
  its travel time to the task: the nearest robots open first, the others bid.
- With a grid (`spatial.py`: any mission of more than GRID_MIN_TASKS tasks, and any large
  team's), the search visits the ready capable tasks outwards and stops at the first
  group of cells that cannot hold a cheaper task: the same choice as ranking them all
  (the construction cost is never below the travel time). A large plan team's robot
  ranks only the tasks its planner may cost finitely (`Planner.interest`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from robot_agent.core.duty import Auctioneering, Leading, Member, Membership
from robot_agent.core.knowledge import INF, deps_ok
from robot_agent.core.messages import Accept, Join, Offer
from robot_agent.core.model import Task, covers
from robot_agent.core.selection import Candidate, Kind, rank_key, select
from robot_agent.core.states import RoleEvent

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore

# Above this many capable tasks, action selection searches a spatial grid (`spatial.py`).
GRID_MIN_TASKS = 64


def candidates(core: RobotCore) -> list[Candidate]:
    """Figure 2's priority queue: every task this robot could take up right now."""
    allow_free = free_allowed(core)
    out: list[Candidate] = []
    for task in core.capable:
        c = candidate(core, task, allow_free)
        if c is not None:
            out.append(c)
    return out


def best_candidate(core: RobotCore) -> Candidate | None:
    """`select(candidates(core))`, without ranking every task of a large mission."""
    grid = core.grid
    if grid is None:
        shortlist = _shortlist(core)
        if shortlist is not None:
            found = (candidate(core, core.tasks[t], free_allowed(core)) for t in shortlist)
            return select(c for c in found if c is not None)
        return select(candidates(core))
    if not free_allowed(core):
        # Only awards and joins are possible: they are among the awards and the
        # coalitions this robot knows of, far fewer than the tasks.
        ids = set(core.awards) | {t for t, v in core.views.items() if v.leader is not None}
        found = (candidate(core, core.tasks[t], False) for t in sorted(ids & core.capable_ids))
        return select(c for c in found if c is not None)
    allow_free = True
    best: Candidate | None = None
    best_key: tuple[float, int, int, int, int, str] | None = None
    x, y = core.position
    # the cheapest a task of a farther group can be: its travel time, half of it when a
    # deadline may discount it (`cost.urgent`)
    speed = core.spec.speed * (2.0 if core.tables.has_deadlines else 1.0)
    for bound, group in grid.nearby(x, y):
        if best is not None and bound / speed > best.cost:
            break
        for task in group:
            c = candidate(core, task, allow_free)
            if c is not None:
                k = rank_key(c)
                if best_key is None or k < best_key:
                    best, best_key = c, k
    return best


def _shortlist(core: RobotCore) -> list[str] | None:
    """A large plan team's candidates: the capable tasks its planner may cost finitely
    (`Planner.interest`, the others cost `math.inf`), sorted; None: every capable task."""
    if not core.plan_scoped:
        return None
    planned = core._planned()
    if planned is None:
        return None
    ids = set(planned) | set(core.awards)
    if core.task is not None:
        ids.add(core.task)
    return sorted(ids & core.capable_ids)


def free_allowed(core: RobotCore) -> bool:
    """Free tasks are candidates unless bids are outstanding or a back-off runs."""
    return not core.pending_bids and core.backoff_until < core.now


def candidate(core: RobotCore, task: Task, allow_free: bool) -> Candidate | None:
    t = task.id
    if t in core.achieved or not deps_ok(core, task):
        return None
    cost = core.cost(task)
    if cost == INF:
        return None  # the planner says this task is not mine
    if t in core.awards:
        return Candidate(t, Kind.AWARD, cost, priority=task.priority)
    v = core.views.get(t)
    if v is not None and v.leader is not None:
        # Join a coalition known to be short, or one with a member dearer than me.
        short = v.members is not None and len(v.members) < task.reqno
        if task.jointcap and v.members is not None and not short:
            have = [core.caps(x) for x in v.members]
            short = not covers(have, task.jointcap) and not covers(
                [*have, frozenset()], task.jointcap & core.spec.capabilities
            )
        if (
            v.leader != core.id
            and t not in core.cooldown
            and (short or cost < v.maxcost - core.params.join_margin)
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


def defers(core: RobotCore, t: str) -> bool:
    """Whether I still defer auctioning free task `t` (`CoreParams.auction_hold`).

    The deferral runs from the step `t` first became my choice, for `auction_hold` of my
    travel time to it; a nearer robot's offer heard meanwhile makes me a bidder."""
    since = core.deferred
    if since is None or since[0] != t:
        since = core.deferred = (t, core.now)
    loc = core.tasks[t].location
    x, y = core.position
    travel = math.hypot(loc[0] - x, loc[1] - y) / core.spec.speed
    if core.now < since[1] + int(core.params.auction_hold * travel):
        return True
    core.deferred = None
    return False


def select_action(core: RobotCore) -> None:
    choice = best_candidate(core)
    if choice is None:
        return
    t = choice.task
    if choice.kind is Kind.FREE and core.scoped and defers(core, t):
        return
    if choice.kind is Kind.FREE:
        a = Auctioneering(t, core.now + core.params.auction_window, {core.id: choice.cost})
        core.change_role(RoleEvent.OPEN_AUCTION, a)
        core.fx.send(Offer(core.id, t, a.closes_at))
        return
    if choice.kind is Kind.JOIN:
        v = core.views[t]
        assert v.leader is not None
        core.change_role(RoleEvent.JOIN, Membership(t, v.leader, core.now))
        core.fx.send(Join(core.id, v.leader, t, choice.cost))
        return
    award = core.awards[t]
    core.awards.clear()
    leader = award.coalition[0]
    if leader == core.id:
        # The other awardees count as members from the start (they have
        # member_timeout steps to show up), so the coalition does not look short
        # and attract needless joiners while their acceptances are on the way.
        members = {
            r: Member(cost, core.now)
            for r, cost in zip(award.coalition, award.costs, strict=False)
            if r != core.id
        }
        members[core.id] = Member(choice.cost, core.now)
        core.change_role(RoleEvent.ACCEPT_LEAD, Leading(t, members))
    else:
        core.change_role(RoleEvent.ACCEPT_MEMBER, Membership(t, leader, core.now))
        core.fx.send(Accept(core.id, leader, t, choice.cost))
