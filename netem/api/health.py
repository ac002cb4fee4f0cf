"""`GET /health`: liveness for the compose healthcheck, with the rule-set version."""

from __future__ import annotations

from fastapi import APIRouter

from netem.deps import InjectorDep
from netem.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health")
def health(injector: InjectorDep) -> Health:
    return injector.health()
