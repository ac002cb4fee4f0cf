"""Robots: every robot ever seen, live or not, with its role, task and counters."""

from __future__ import annotations

from fastapi import APIRouter

from mission_commander.deps import CommanderDep, RobotId
from mission_commander.errors import UnknownRobot
from mission_commander.schemas import RobotOut
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(prefix="/robots", tags=["robots"], route_class=GuardedRoute)


@router.get("", responses=error_responses(503))
async def list_robots(commander: CommanderDep) -> list[RobotOut]:
    return commander.robots()


@router.get("/{robot_id}", responses=error_responses(404, 503))
async def get_robot(commander: CommanderDep, robot_id: RobotId) -> RobotOut:
    row = commander.views.robot(robot_id)
    if row is None:
        raise UnknownRobot(robot_id)
    return row
