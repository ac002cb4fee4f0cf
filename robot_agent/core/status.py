"""The Status: taking in a peer's, and building this robot's own (and its Command).

Rules:
- Every robot sends a Status every step: liveness, the "under execution" heartbeat with
  its cost, and a re-broadcast of its knowledge of achieved and started tasks
  (precaution 3). A leader's also carries its coalition: members, max cost, released.
- A peer's Status, in order: is recorded for a planner (only planners read what peers
  do); voids its bid in my auction if it took up a role; has its knowledge merged; may
  show my leader left my task; then, for a task near me (a large team), tells of an
  auction (precaution 2 if it is mine) or of a coalition: my own coalition's member or
  rival leader, my leader or a rival, a fellow member, or another coalition to know of.
  A member following me as leader means an award naming me leader was lost. (A large
  plan team's near task: one it is involved in or planned for next.)
- (*) A large team's Status goes to the coalition peers, the auctioneers one bid to, and
  `status_fanout` robots drawn at random each step (gossip), instead of everyone, and
  re-broadcasts a bounded gossip of the robot's knowledge (`gossip.py`). A large plan
  team's (`RobotCore.plan_scoped`) goes to those and to its plan peers
  (`Planner.status_peers`: the robots planned with it on its next task), and gossips
  alike.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from robot_agent.core import auctioneer, leader, member
from robot_agent.core.duty import Auctioneering, Leading, Membership, auctions
from robot_agent.core.knowledge import AwardInfo, coalition_heard, deps_ok, merge, view
from robot_agent.core.messages import Command, Status
from robot_agent.core.states import Role

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore


def on_status(core: RobotCore, m: Status) -> None:
    src = m.src
    if core.planner is not None:  # only planners read what peers do
        if core.plan_scoped:  # a peer seen to move since it was last heard
            seen = core.positions.get(src)
            if seen is not None and seen != m.position:
                core.motion_heard += 1
        core.robots_last[src] = core.now
        core.positions[src] = m.position
        core.peer_task[src] = m.task
        core.peer_role[src] = m.role
        core.peer_healthy[src] = m.healthy
        if not m.healthy:
            core.unhealthy.add(src)
    if isinstance(core.duty, Auctioneering) and m.role is not None:
        auctioneer.void_bid(core.duty, src)
    merge(core, m)
    if isinstance(core.duty, Membership):
        member.follow(core, core.duty, m)
    t = m.task
    if t is None or t in core.achieved or t not in core.tasks:
        return
    if core.hood is not None and not core.hood.near(core, t):
        return  # gossip about a task elsewhere: its knowledge is merged, that is all
    if core.plan_scoped and not _planned_near(core, t):
        return  # likewise in a large plan team: a task neither mine nor planned for me
    was = core.progress.get(t, 0)
    if m.progress > was:
        core.progress[t] = m.progress
        core.progress_heard += m.progress - was
    role = m.role
    if role == Role.AUCTIONEER.value:
        if auctions(core.duty, t):
            auctioneer.duplicate_auction(core, src, t)
        elif core.task != t:
            v = view(core, t)
            if v.leader is None:
                v.auctioneer, v.auction_last = src, core.now
        return
    if role not in (Role.LEADER.value, Role.MEMBER.value):
        return
    lead = src if role == Role.LEADER.value else m.leader
    duty = core.duty
    if isinstance(duty, Leading) and duty.task == t:
        leader.on_status(core, duty, m, lead)
        return
    if isinstance(duty, Membership) and duty.task == t:
        member.on_status(core, duty, m)
        return
    if role == Role.LEADER.value:
        coalition_heard(core, t, src, m)
        return
    v = view(core, t)
    if v.leader != lead:
        v.members, v.maxcost = None, 0.0  # a new coalition: members unknown yet
    v.leader, v.heard, v.auctioneer = lead, core.now, None
    if lead == core.id and core.duty is None and core.healthy:
        # A member follows me as its leader, so an award naming me leader was lost.
        task = core.tasks[t]
        if core.spec.can_do(task) and deps_ok(core, task):
            if t not in core.awards:
                core.fx.warn("missed_update", t, f"{src} follows me as leader: award lost")
            core.awards[t] = AwardInfo(src, (core.id, src), (m.cost, m.cost), core.now + 1)


def _planned_near(core: RobotCore, t: str) -> bool:
    """A large plan team's near task: one it is involved in or planned for next."""
    if t == core.task or t in core.pending_bids or t in core.awards:
        return True
    planned = core._planned()
    return planned is None or t in planned


def statuses(core: RobotCore) -> list[Status]:
    """This step's Status: broadcast in a small team, else targeted plus gossip."""
    fields = _fields(core)
    if not core.large_team and not core.plan_scoped:
        return [Status(**fields)]
    team = core.team
    fanout = core.params.status_fanout
    targets = _targets(core)
    if core.plan_scoped:  # and the robots planned to work with me next
        peers = getattr(core.planner, "status_peers", None)
        if peers is not None:
            targets.update(peers(core))
        targets.discard(core.id)
    if core.plan_scoped and not core.joined and not _gossip_step(core):
        # A plan team gossips every `plan_gossip_every` steps (params). A robot that
        # joined a running mission gossips every step: the team it joined may be one that
        # started small and runs the broadcast protocol, whose robots take silence for
        # death (tests/test_team_changes.py).
        fanout = 0
    # Gossip: `fanout` distinct others drawn by rejection (fanout << team size, so
    # this stays O(fanout) per step; a few draws may come up short, which is fine).
    n, drawn, tries = len(team), 0, 0
    while drawn < fanout and tries < 4 * fanout:
        tries += 1
        r = team[core.rng.randint(0, n - 1)]
        if r not in targets and r != core.id:
            targets.add(r)
            drawn += 1
    return [Status(**fields, dst=r) for r in sorted(targets)]


def _gossip_step(core: RobotCore) -> bool:
    """Whether this robot gossips this step: every `plan_gossip_every` steps, each robot
    on a phase of its own (from its id's bytes: the same in every run and driver)."""
    every = core.params.plan_gossip_every
    return (core.now + sum(core.id.encode())) % every == 0


def _targets(core: RobotCore) -> set[str]:
    """The robots that need my Status every step: coalition peers, my auctioneers."""
    out: set[str] = set()
    duty = core.duty
    if isinstance(duty, Leading):
        out.update(duty.members)
    if isinstance(duty, Membership):
        out.add(duty.leader)
        out.update(duty.peers)
        out.update(duty.listed)
    for t in core.pending_bids:
        v = core.views.get(t)
        if v is not None and v.auctioneer is not None:
            out.add(v.auctioneer)
    out.discard(core.id)
    return out


def _fields(core: RobotCore) -> dict[str, Any]:
    role = core.role.value if core.role is not None else None
    t = core.task
    cost = core.cost(core.tasks[t]) if t is not None else 0.0
    progress = core.progress.get(t, 0) if t is not None else 0
    members: tuple[str, ...] = ()
    maxcost = 0.0
    released: tuple[str, ...] = ()
    c = core.duty
    if isinstance(c, Leading):
        members = (core.id, *sorted(r for r in c.members if r != core.id))
        maxcost = max((i.cost for r, i in c.members.items() if r != core.id), default=0.0)
        released = tuple(sorted(c.released))
    gossip = core.scoped or core.plan_scoped
    return dict(
        src=core.id,
        role=role,
        task=t,
        leader=core.leader,
        cost=cost,
        at_site=core.at_site is not None and core.at_site == t,
        healthy=core.healthy,
        position=core.position,
        achieved=core.gossip_achieved.snapshot() if gossip else core.achieved_snap,
        started=(core.gossip_started.snapshot() if core.starts_matter else frozenset())
        if gossip
        else core.started_snap,
        progress=progress,
        members=members,
        maxcost=maxcost,
        released=released,
    )


def command(core: RobotCore) -> Command:
    """Where the executor goes: my task's site to execute it, or a planner's standby."""
    duty = core.duty
    if isinstance(duty, Leading | Membership) and core.healthy:
        task = core.tasks[duty.task]
        return Command(task.id, task.location, execute=True)
    if core.planner is not None and core.healthy and core.role in (None, Role.AUCTIONEER):
        target = core.planner.standby(core)
        if target is not None:
            return Command(None, target, execute=False)
    return Command()
