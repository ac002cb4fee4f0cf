"""The names of states that cross process boundaries: missions, tasks as the fleet sees them,
roles. The one home of these literals; REST schemas, wire messages, the CLI and the
dashboard's data all use them.

Rules:
- A mission uploaded while another is active is `queued` (it waits its turn); a mission is
  `distributing` (its package is being acknowledged by the robots), then `running`, and
  ends `completed`, `failed` or `aborted`; ended states never change again
  (mission_commander/lifecycle.py holds the transition table).
- A task as the fleet sees it (the commander's view of the robots' reports) is `free`,
  `auctioned`, `executing` or `achieved`. A robot's own finer view of a task is the core's
  TaskState (robot_agent/core/states.py), mapped onto these by the commander's observer.
- A robot holds at most one exclusive role: the core's `Role` values, named here for the
  layers that must not import the core (tests/test_contracts.py keeps them equal).
"""

from __future__ import annotations

from typing import Literal, get_args

MissionState = Literal["queued", "distributing", "running", "completed", "failed", "aborted"]
MISSION_STATES: tuple[MissionState, ...] = get_args(MissionState)
ACTIVE_MISSION_STATES: frozenset[MissionState] = frozenset({"distributing", "running"})
ENDED_MISSION_STATES: frozenset[MissionState] = frozenset({"completed", "failed", "aborted"})

FleetTaskState = Literal["free", "auctioned", "executing", "achieved", "cancelled"]
FLEET_TASK_STATES: tuple[FleetTaskState, ...] = get_args(FleetTaskState)

RoleName = Literal["auctioneer", "leader", "member"]
ROLE_NAMES: tuple[RoleName, ...] = get_args(RoleName)
