"""The fault injector's FastAPI app: built here, served by `python -m netem`.

The lifespan owns the Zenoh session (netem/service.py): it opens it before the first
request and closes it at shutdown. Routes live in netem/api/, one router per resource.

The OpenAPI document is at `/api/v1/openapi.json` and its pages at `/docs`, as the
commander's. Hostile input (services/protocol/http_limits.py): bodies over
MRCF_FAULTS_MAX_BODY_BYTES (64 KiB; a fault body is a few hundred bytes) are refused with
413 before they are read, the token is checked before a body is parsed, `POST /faults`
refuses other content types than JSON with 415, and no error echoes a huge value.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from netem import packet
from netem.api import api_router
from netem.api.errors import validation_error
from netem.schedule import Schedule
from netem.service import InjectorService
from services.protocol import http_limits
from services.protocol.config import DeploymentSettings

API_PREFIX = "/api/v1"
OPENAPI_URL = f"{API_PREFIX}/openapi.json"
DOCS_URL = "/docs"


class InjectorLimits(BaseSettings):
    """The injector's own knobs, beside the deployment's settings (MRCF_FAULTS_*)."""

    model_config = SettingsConfigDict(env_prefix="MRCF_FAULTS_", extra="ignore")

    # Largest request body in bytes; larger ones are refused with 413. 1 KiB .. 8 MiB.
    max_body_bytes: int = Field(default=64 * 1024, ge=1024, le=8 * 1024 * 1024)


def create_app(
    settings: DeploymentSettings | None = None,
    schedule: Schedule | None = None,
    connect_timeout_s: float = 30.0,
    limits: InjectorLimits | None = None,
) -> FastAPI:
    cfg = settings or DeploymentSettings()
    lim = limits or InjectorLimits()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        service = await asyncio.to_thread(InjectorService, cfg, schedule, connect_timeout_s)
        app.state.service = service
        try:
            yield
        finally:
            app.state.service = None
            await asyncio.to_thread(service.close)

    app = FastAPI(
        title="mrcf fault injector",
        version="1",
        lifespan=lifespan,
        openapi_url=OPENAPI_URL,
        docs_url=DOCS_URL,
    )
    app.state.settings = cfg
    app.state.service = None
    app.state.backends = functools.cache(packet.detect)
    http_limits.install(app, lim.max_body_bytes, validation_handler=False)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.include_router(api_router, prefix=API_PREFIX)
    return app
