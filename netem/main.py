"""The fault injector's FastAPI app: built here, served by `python -m netem`.

The lifespan owns the Zenoh session (netem/service.py): it opens it before the first
request and closes it at shutdown. Routes live in netem/api/, one router per resource.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError

from netem import packet
from netem.api import api_router
from netem.api.errors import validation_error
from netem.schedule import Schedule
from netem.service import InjectorService
from services.config import DeploymentSettings

API_PREFIX = "/api/v1"


def create_app(
    settings: DeploymentSettings | None = None,
    schedule: Schedule | None = None,
    connect_timeout_s: float = 30.0,
) -> FastAPI:
    cfg = settings or DeploymentSettings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        service = await asyncio.to_thread(InjectorService, cfg, schedule, connect_timeout_s)
        app.state.service = service
        try:
            yield
        finally:
            app.state.service = None
            await asyncio.to_thread(service.close)

    app = FastAPI(title="mrcf fault injector", version="1", lifespan=lifespan)
    app.state.settings = cfg
    app.state.service = None
    app.state.backends = functools.cache(packet.detect)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.include_router(api_router, prefix=API_PREFIX)
    return app
