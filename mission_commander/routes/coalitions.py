"""Coalitions: per task under execution, its leader, members and their maximum cost.

Read from the live leaders' RobotState (role == "leader") of the active mission; two
entries for one task are a duplicate coalition that precaution 2 is about to resolve.
"""

from __future__ import annotations

from fastapi import APIRouter

from mission_commander.deps import CommanderDep
from mission_commander.schemas import CoalitionOut
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(prefix="/coalitions", tags=["coalitions"], route_class=GuardedRoute)


@router.get("", responses=error_responses(503))
async def list_coalitions(commander: CommanderDep) -> list[CoalitionOut]:
    return commander.coalitions()
