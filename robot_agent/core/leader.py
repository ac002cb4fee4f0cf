"""The leader's duties: keeping its coalition staffed, live and no larger than needed.

Rules:
- A member's Status is its "under execution" heartbeat (*): the leader treats it, an
  Accept or a Join as a join request and as liveness. A member not heard for
  `member_timeout` steps is dropped (precaution 5, member_silent).
- Members are locked in (*): the leader releases the dearest surplus members once more
  than `reqno` have joined (for a joint-skill task, only those whose leaving keeps the
  skills covered). A released member's last heartbeats are not a join request.
- A coalition that stays short of members (or skills) for `terminate_timeout` steps is
  terminated (precaution 5, terminated).
- Precaution 2: of two coalitions of one task, the lower leader id keeps it; the other
  leader steps down and joins it.
- On a malfunction, a leader with members hands over implicitly (they see its status drop
  the task and take over at once); with nobody to hand over to, the task is freed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from robot_agent.core.duty import Leading, Member, Membership, RoleDriver
from robot_agent.core.messages import Accept, Join, Leave, Release, Status, Terminate
from robot_agent.core.model import covers
from robot_agent.core.states import Role, RoleEvent

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore


def step(core: RobotCore, c: Leading) -> None:
    task = core.tasks[c.task]
    p = core.params
    c.members[core.id] = Member(core.cost(task), core.now)
    for r in sorted(c.members):
        if r != core.id and core.now - c.members[r].last > p.member_timeout:
            del c.members[r]
            core.fx.warn("member_silent", task.id, f"member {r} went silent: dropped")
    surplus = len(c.members) - task.reqno
    if surplus > 0 and task.jointcap:
        # Release the dearest surplus members whose leaving keeps the skills covered.
        others = sorted(
            ((info.cost, r) for r, info in c.members.items() if r != core.id), reverse=True
        )
        for _, r in others:
            if len(c.members) <= task.reqno:
                break
            rest = [core.caps(x) for x in c.members if x != r]
            if covers(rest, task.jointcap):
                del c.members[r]
                c.released[r] = core.now
                core.fx.send(Release(core.id, r, task.id))
    elif surplus > 0:
        others = sorted(
            ((info.cost, r) for r, info in c.members.items() if r != core.id), reverse=True
        )
        for _, r in others[:surplus]:
            del c.members[r]
            c.released[r] = core.now
            core.fx.send(Release(core.id, r, task.id))
    if len(c.members) < task.reqno or (
        task.jointcap and not covers([core.caps(x) for x in c.members], task.jointcap)
    ):
        if c.short_since is None:
            c.short_since = core.now
        elif core.now - c.short_since >= p.terminate_timeout:
            core.fx.warn("terminated", task.id, "coalition stayed short of members")
            core.fx.send(Terminate(core.id, task.id))
            core.change_role(RoleEvent.TERMINATE, None)
            return
    else:
        c.short_since = None
    for r in [r for r, s in c.released.items() if core.now - s > p.released_memory]:
        del c.released[r]


def add_member(core: RobotCore, c: Leading, robot: str, cost: float, healthy: bool) -> None:
    if robot in c.released and core.now - c.released[robot] <= core.params.released_memory:
        return  # a released member's last heartbeats are not a join request
    if not healthy:
        c.members.pop(robot, None)
        return
    info = c.members.get(robot)
    if info is None:
        c.members[robot] = Member(cost, core.now, healthy)
    else:
        info.cost, info.last, info.healthy = cost, core.now, healthy


def on_status(core: RobotCore, c: Leading, m: Status, leader: str | None) -> None:
    """A Status of a robot in a coalition of my task: a member's heartbeat, or another
    leader's (precaution 2)."""
    if m.role == Role.MEMBER.value and leader == core.id:
        add_member(core, c, m.src, m.cost, m.healthy)
    elif m.role == Role.LEADER.value:
        duplicate_coalition(core, m.src, c.task)


def duplicate_coalition(core: RobotCore, other: str, t: str) -> None:
    """Precaution 2: two coalitions execute one task; the lower leader id keeps it."""
    if other < core.id:
        core.fx.warn("duplicate_coalition", t, f"stepping down: {other} leads it too")
        core.change_role(RoleEvent.STEP_DOWN, Membership(t, other, core.now, leader_seen=True))
        core.fx.send(Join(core.id, other, t, core.cost(core.tasks[t])))


def on_join(core: RobotCore, c: Leading, m: Accept | Join) -> None:
    if c.task == m.task:
        add_member(core, c, m.src, m.cost, True)


def on_leave(core: RobotCore, c: Leading, m: Leave) -> None:
    if c.task == m.task:
        c.members.pop(m.src, None)


def _peer_lost(core: RobotCore, c: Leading, robot: str) -> None:
    if robot in c.members:
        del c.members[robot]
        core.fx.warn("member_silent", c.task, f"member {robot} is gone (presence lost)")


def _abandon(core: RobotCore, c: Leading, task_id: str) -> None:
    if not any(r != core.id for r in c.members):
        core.fx.send(Terminate(core.id, task_id))


DRIVER = RoleDriver(step, {Accept: on_join, Join: on_join, Leave: on_leave}, _peer_lost, _abandon)
