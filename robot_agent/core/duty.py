"""A robot's duty: the one variable its role is derived from, as data.

Rules:
- A robot holds at most one duty: `Auctioneering` (it auctions a task), `Leading` (it
  leads a task's coalition) or `Membership` (it is a member of one), or none (idle).
  Each is a small dataclass of that role's state; `RobotCore.role` and `RobotCore.task`
  are the duty's `role` and `task`, never stored apart.
- A duty changes only through `RobotCore.change_role`, which checks the change against
  `states.ROLE_TRANSITIONS`. Each role's step function and message handlers are in its
  own module (`auctioneer.py`, `leader.py`, `member.py`): the core runs those of the
  duty it holds, as raft swaps its step function on a role change.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

from robot_agent.core.states import Role

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore


@dataclass(slots=True)
class Auctioneering:
    role: ClassVar[Role] = Role.AUCTIONEER
    task: str
    closes_at: int
    bids: dict[str, float]


@dataclass(slots=True)
class Member:
    """A leader's record of one member of its coalition."""

    cost: float
    last: int
    healthy: bool = True


@dataclass(slots=True)
class Leading:
    """The leader side of a coalition."""

    role: ClassVar[Role] = Role.LEADER
    task: str
    members: dict[str, Member]
    released: dict[str, int] = field(default_factory=dict)
    short_since: int | None = None


@dataclass(slots=True)
class Membership:
    """The member side of a coalition."""

    role: ClassVar[Role] = Role.MEMBER
    task: str
    leader: str
    last_leader: int
    leader_seen: bool = False
    peers: dict[str, int] = field(default_factory=dict)
    listed: tuple[str, ...] = ()  # the coalition as the leader's last Status listed it


Duty = Auctioneering | Leading | Membership


class RoleDriver(NamedTuple):
    """One role's behaviour (its module's functions): what the core runs for the duty."""

    step: Callable[[RobotCore, Any], None]  # the role's duties, once a step
    handlers: Mapping[type, Callable[[RobotCore, Any, Any], None]]  # messages for the role
    peer_lost: Callable[[RobotCore, Any, str], None]  # a peer's presence vanished
    abandon: Callable[[RobotCore, Any, str], None]  # a malfunction: before leaving


def auctions(duty: Duty | None, t: str) -> bool:
    """The duty is the auction of task `t`."""
    return isinstance(duty, Auctioneering) and duty.task == t


def executes(duty: Duty | None, t: str) -> bool:
    """The duty is in a coalition of task `t` (leading it or a member)."""
    return isinstance(duty, Leading | Membership) and duty.task == t
