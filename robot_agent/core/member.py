"""The member's duties: following its leader, and taking over when the leader is gone.

Rules:
- A member's Status is its heartbeat to its leader; the leader's Status (or a Release)
  is the member's sign of it. Members are locked in their coalition (*): they leave only
  when released, when the task is achieved or terminated, when their leader is gone, or
  when they malfunction (then telling the leader with a Leave).
- Precaution 4: a leader not heard for `leader_timeout` steps (or never heard), or whose
  Status shows it left the task, is replaced by the lowest id among the live members the
  member knows; the others wait for its Status. A leader that stepped down into another
  coalition of the task is followed.
- Precaution 2: of two leaders of the member's task, it follows the lower id.
- A released member stays away from the task for `release_cooldown` steps; a release
  learnt from the leader's Status (its Release lost) is a missed update (precaution 3).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from robot_agent.core.duty import Leading, Member, Membership, RoleDriver
from robot_agent.core.knowledge import NEVER, coalition_heard, view
from robot_agent.core.messages import Leave, Release, Status, Terminate
from robot_agent.core.states import Role, RoleEvent

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore


def step(core: RobotCore, ms: Membership) -> None:
    p = core.params
    if core.now - ms.last_leader <= p.leader_timeout and ms.last_leader != NEVER:
        return
    # Precaution 4: the leader went silent (or never showed up). The lowest id among
    # the live members I know takes over; the others wait for its status.
    live = [
        r for r, last in ms.peers.items() if r != ms.leader and core.now - last <= p.member_timeout
    ]
    candidate = min([core.id, *live])
    if candidate == core.id:
        core.fx.warn("leader_silent", ms.task, f"leader {ms.leader} silent: taking over")
        peers = {r: Member(0.0, ms.peers[r]) for r in live}
        peers[core.id] = Member(core.cost(core.tasks[ms.task]), core.now)
        core.change_role(RoleEvent.TAKE_OVER, Leading(ms.task, peers))
    else:
        ms.last_leader, ms.leader, ms.leader_seen = core.now, candidate, False


def follow(core: RobotCore, ms: Membership, m: Status) -> None:
    """Any Status of my leader: it may have left my task (precaution 4, fast path)."""
    src = m.src
    if src == ms.leader and ms.leader_seen:
        if m.task == ms.task and m.role == Role.MEMBER.value and m.leader not in (None, src):
            # My leader stepped down into another coalition of my task: follow it.
            ms.leader, ms.last_leader, ms.leader_seen = m.leader, core.now, False
        elif m.task != ms.task or m.role != Role.LEADER.value:
            # Precaution 4, fast path: my leader left my task; take over now.
            ms.last_leader = NEVER


def on_status(core: RobotCore, ms: Membership, m: Status) -> None:
    """A Status of a robot in a coalition of my task: my leader's, another leader's
    (precaution 2), or a fellow member's."""
    src, t = m.src, ms.task
    if m.role == Role.LEADER.value:
        if src == ms.leader:
            ms.last_leader, ms.leader_seen = core.now, True
            ms.listed = m.members
            if core.id in m.released:
                released(core, t, "release learned from the leader's re-broadcast")
                coalition_heard(core, t, src, m)
        elif src < ms.leader or not ms.leader_seen:
            core.fx.warn("duplicate_coalition", t, f"following leader {src}, not {ms.leader}")
            ms.leader, ms.last_leader, ms.leader_seen = src, core.now, True
    else:
        ms.peers[src] = core.now


def released(core: RobotCore, t: str, missed: str | None) -> None:
    if missed is not None:
        core.fx.warn("missed_update", t, missed)
    core.change_role(RoleEvent.RELEASED, None)
    core.cooldown[t] = core.now + core.params.release_cooldown


def on_release(core: RobotCore, ms: Membership, m: Release) -> None:
    if ms.task == m.task and m.src == ms.leader:
        released(core, m.task, None)
        v = view(core, m.task)
        if v.leader != m.src:
            v.members, v.maxcost = None, 0.0
        v.leader, v.heard, v.auctioneer = m.src, core.now, None


def on_terminate(core: RobotCore, ms: Membership, m: Terminate) -> None:
    if ms.task == m.task and ms.leader == m.src:
        core.change_role(RoleEvent.TERMINATE, None)


def _peer_lost(core: RobotCore, ms: Membership, robot: str) -> None:
    ms.peers.pop(robot, None)
    if robot == ms.leader:
        ms.last_leader = NEVER  # take over at this step's duties


def _abandon(core: RobotCore, ms: Membership, task_id: str) -> None:
    core.fx.send(Leave(core.id, ms.leader, task_id))


DRIVER = RoleDriver(step, {Release: on_release, Terminate: on_terminate}, _peer_lost, _abandon)
