"""GET /events: a server-sent-event stream of everything that changes.

The first event is "snapshot" (robots, coalitions, the current or latest mission); then
"robot", "mission", "coalition", "event" (agent and world trace events, commander acks)
and "warning" (precaution warnings, lost robots, failed deliveries) as they happen. Each
event's data is one JSON object: a row of mission_commander/schemas.py (Snapshot,
RobotOut, MissionOut, Coalitions, Notice) or a trace event. A client that falls far
behind is cut off with a final "warning" and should reconnect (it gets a fresh snapshot).
"""

from __future__ import annotations

from fastapi import APIRouter
from sse_starlette import EventSourceResponse

from mission_commander.deps import CommanderDep
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(tags=["events"], route_class=GuardedRoute)


@router.get(
    "/events",
    responses=error_responses(503),
)
async def events(commander: CommanderDep) -> EventSourceResponse:
    return EventSourceResponse(commander.hub.stream(commander.snapshot), ping=15)
