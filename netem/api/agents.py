"""`GET /agents`: the robots the injector knows (announcements and liveliness): kill targets."""

from __future__ import annotations

from fastapi import APIRouter

from netem.deps import InjectorDep
from netem.schemas import AgentView

router = APIRouter(tags=["agents"])


@router.get("/agents")
def list_agents(injector: InjectorDep) -> list[AgentView]:
    return injector.agents()
