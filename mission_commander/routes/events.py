"""GET /events: a server-sent-event stream of everything that changes.

The first event is "snapshot" (robots, coalitions, the current or latest mission); then
"robot", "mission", "coalition", "event" (agent and world trace events, commander acks)
and "warning" (precaution warnings, lost robots, failed deliveries) as they happen. Each
event's data is one JSON object. A client that falls far behind is cut off with a final
"warning" and should reconnect (it gets a fresh snapshot).
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator

from fastapi import APIRouter
from sse_starlette import EventSourceResponse

from mission_commander.deps import CommanderDep

router = APIRouter(tags=["events"])


@router.get("/events")
async def events(commander: CommanderDep) -> EventSourceResponse:
    async def stream() -> AsyncIterator[dict[str, str]]:
        # Subscribe and snapshot with no await in between: nothing falls in the gap.
        sub = commander.hub.subscribe()
        try:
            yield {"event": "snapshot", "data": json.dumps(commander.snapshot())}
            async for event, data in sub:
                yield {"event": event, "data": data}
        finally:
            commander.hub.unsubscribe(sub)

    return EventSourceResponse(stream(), ping=15)
