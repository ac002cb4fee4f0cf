"""The fault injector's REST API, one router per resource, mounted under /api/v1."""

from __future__ import annotations

from fastapi import APIRouter

from netem.api import agents, backends, faults, health

api_router = APIRouter()
api_router.include_router(health.router)
api_router.include_router(faults.router)
api_router.include_router(agents.router)
api_router.include_router(backends.router)
