"""Roles and per-task states, with their transitions written as tables.

Rules:
- A robot holds at most one of the exclusive roles auctioneer / leader / member at a time
  (bidding is not a role: a robot may bid in several auctions). Its role changes only
  through ROLE_TRANSITIONS; an event with no entry raises RoleTransitionError, so a bug
  that would put a robot in two roles fails loudly instead of corrupting a run.
- A task's state in a robot's knowledge is one of the eight TaskStates. It is derived from
  what the robot knows (see `RobotCore.task_state`), so it can never disagree with it;
  TASK_STATE_MEANING documents each state for the docs and the dashboard.
"""

from __future__ import annotations

from enum import StrEnum


class Role(StrEnum):
    AUCTIONEER = "auctioneer"
    LEADER = "leader"
    MEMBER = "member"


class TaskState(StrEnum):
    FREE = "free"
    AUCTIONED = "auctioned"
    SELECTED = "selected"
    READY = "ready"
    AWARDED = "awarded"
    OWN = "own"
    OTHERS = "others"
    ACHIEVED = "achieved"


TASK_STATE_MEANING: dict[TaskState, str] = {
    TaskState.FREE: "nobody is known to auction or execute it",
    TaskState.AUCTIONED: "another robot's auction for it is open",
    TaskState.SELECTED: "this robot selected it and is auctioning it",
    TaskState.READY: "this robot is in its coalition, travelling or waiting for members",
    TaskState.AWARDED: "an auctioneer awarded it to this robot; not yet accepted",
    TaskState.OWN: "executed by this robot's coalition, this robot at the site",
    TaskState.OTHERS: "executed (or awarded) by another coalition",
    TaskState.ACHIEVED: "completed",
}


class RoleEvent(StrEnum):
    OPEN_AUCTION = "open_auction"  # selected a free task
    CLOSE_AUCTION = "close_auction"  # awarded, cancelled, or yielded to another auction
    ACCEPT_LEAD = "accept_lead"  # accepted an award naming it leader
    ACCEPT_MEMBER = "accept_member"  # accepted an award as member
    JOIN = "join"  # joined a running coalition
    TAKE_OVER = "take_over"  # member becomes leader: the leader went silent
    STEP_DOWN = "step_down"  # leader yields to another coalition of the same task
    FINISH = "finish"  # task achieved
    TERMINATE = "terminate"  # leader ends a coalition that stayed short of members
    RELEASED = "released"  # member released by its leader
    LEAVE = "leave"  # left on its own (malfunction, better task, coalition gone)


class RoleTransitionError(RuntimeError):
    """The core tried a role change that the table does not allow (a bug, never input)."""


_A, _L, _M = Role.AUCTIONEER, Role.LEADER, Role.MEMBER
ROLE_TRANSITIONS: dict[tuple[Role | None, RoleEvent], Role | None] = {
    (None, RoleEvent.OPEN_AUCTION): _A,
    (_A, RoleEvent.CLOSE_AUCTION): None,
    (None, RoleEvent.ACCEPT_LEAD): _L,
    (None, RoleEvent.ACCEPT_MEMBER): _M,
    (None, RoleEvent.JOIN): _M,
    (_M, RoleEvent.TAKE_OVER): _L,
    (_L, RoleEvent.STEP_DOWN): _M,
    (_L, RoleEvent.FINISH): None,
    (_M, RoleEvent.FINISH): None,
    (_A, RoleEvent.FINISH): None,
    (_L, RoleEvent.TERMINATE): None,
    (_M, RoleEvent.TERMINATE): None,
    (_M, RoleEvent.RELEASED): None,
    (_M, RoleEvent.LEAVE): None,
    (_L, RoleEvent.LEAVE): None,
    (_A, RoleEvent.LEAVE): None,
}


def next_role(current: Role | None, event: RoleEvent) -> Role | None:
    try:
        return ROLE_TRANSITIONS[(current, event)]
    except KeyError:
        name = current.value if current else "idle"
        raise RoleTransitionError(f"no role transition from {name} on {event.value}") from None
