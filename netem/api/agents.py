"""`GET /agents`: the robots the injector knows (announcements and liveliness): kill targets."""

from __future__ import annotations

from fastapi import APIRouter

from netem.deps import InjectorDep
from netem.schemas import AgentView
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(tags=["agents"], route_class=GuardedRoute)


@router.get("/agents", responses=error_responses(503))
def list_agents(injector: InjectorDep) -> list[AgentView]:
    return injector.agents()
