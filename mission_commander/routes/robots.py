"""Robots: every robot ever seen, live or not, with its role, task and counters."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from mission_commander.deps import CommanderDep, RobotId
from mission_commander.schemas import RobotOut
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(prefix="/robots", tags=["robots"], route_class=GuardedRoute)


@router.get("", responses=error_responses(503))
async def list_robots(commander: CommanderDep) -> list[RobotOut]:
    return [RobotOut.model_validate(r) for r in commander.robots()]


@router.get("/{robot_id}", responses=error_responses(404, 503))
async def get_robot(commander: CommanderDep, robot_id: RobotId) -> RobotOut:
    for row in commander.robots():
        if row["id"] == robot_id:
            return RobotOut.model_validate(row)
    raise HTTPException(
        status.HTTP_404_NOT_FOUND,
        f"no robot {robot_id!r} seen on the fabric; GET /api/v1/robots lists the known ones",
    )
