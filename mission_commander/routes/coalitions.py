"""Coalitions: per task under execution, its leader, members and their maximum cost.

Read from the live leaders' RobotState (role == "leader") of the active mission; two
entries for one task are a duplicate coalition that precaution 2 is about to resolve.
"""

from __future__ import annotations

from fastapi import APIRouter

from mission_commander.deps import CommanderDep
from mission_commander.schemas import CoalitionOut

router = APIRouter(prefix="/coalitions", tags=["coalitions"])


@router.get("")
async def list_coalitions(commander: CommanderDep) -> list[CoalitionOut]:
    return [CoalitionOut.model_validate(c) for c in commander.coalitions()]
