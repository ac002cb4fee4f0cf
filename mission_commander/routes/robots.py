"""Robots: every robot ever seen, live or not, with its role, task, counters and state
(active, retiring, retired, dead); POST /robots/{id}/retire tells a robot of the running
mission to retire: it finishes the coalition role it holds, takes nothing new and leaves
the mission (202 with the mission's new version; 404 unknown robot; 409 a robot not in
the running mission, or retiring already). A robot started while a mission runs joins
it by itself (the commander gives it the mission: mission_commander/observer.py)."""

from __future__ import annotations

from fastapi import APIRouter, status

from mission_commander.deps import CommanderDep, RobotId, TokenDep
from mission_commander.errors import UnknownRobot
from mission_commander.schemas import Revised, RobotOut
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(prefix="/robots", tags=["robots"], route_class=GuardedRoute)


@router.get("", responses=error_responses(503))
async def list_robots(commander: CommanderDep) -> list[RobotOut]:
    return commander.robots()


@router.post(
    "/{robot_id}/retire",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[TokenDep],
    responses=error_responses(401, 404, 409, 503),
)
async def retire_robot(commander: CommanderDep, robot_id: RobotId) -> Revised:
    if commander.views.robot(robot_id) is None:
        raise UnknownRobot(robot_id)
    rec = commander.missions.retire_robot(robot_id)
    return Revised.of(rec)


@router.get("/{robot_id}", responses=error_responses(404, 503))
async def get_robot(commander: CommanderDep, robot_id: RobotId) -> RobotOut:
    row = commander.views.robot(robot_id)
    if row is None:
        raise UnknownRobot(robot_id)
    return row
