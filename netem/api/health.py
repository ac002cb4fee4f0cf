"""`GET /health`: liveness for the compose healthcheck, with the rule-set version."""

from __future__ import annotations

from fastapi import APIRouter

from netem.deps import InjectorDep
from netem.schemas import Health
from services.protocol.http_limits import GuardedRoute, error_responses

router = APIRouter(tags=["health"], route_class=GuardedRoute)


@router.get("/health", responses=error_responses(503))
def health(injector: InjectorDep) -> Health:
    return injector.health()
