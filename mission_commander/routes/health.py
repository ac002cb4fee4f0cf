"""GET /health: the process answers, whether its Zenoh session is connected, live robots.

It always answers 200 while the HTTP server runs (the compose healthcheck); `zenoh` tells
whether the fabric is reachable.
"""

from __future__ import annotations

from fastapi import APIRouter

from mission_commander.deps import CommanderDep
from mission_commander.schemas import Health
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(tags=["health"], route_class=GuardedRoute)


@router.get("/health", responses=error_responses(503))
async def health(commander: CommanderDep) -> Health:
    cur = commander.current
    return Health(
        zenoh=commander.zenoh_ok,
        robots_alive=len(commander.fleet.alive_ids()),
        mission=cur.id if cur is not None else None,
    )
