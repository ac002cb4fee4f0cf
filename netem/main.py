"""The fault injector's FastAPI app: built here, served by `python -m netem`.

The lifespan owns the Zenoh session (netem/service.py): it opens it before the first
request and closes it at shutdown. Before that it looks for the Docker backend of kills
and partitions (netem/docker.py) at MRCF_FAULTS_DOCKER_SOCKET (empty: never).
Routes live in netem/api/, one router per resource.

The OpenAPI document is at `/api/v1/openapi.json` and its pages at `/docs`, as the
commander's. Hostile input (services/protocol/http_limits.py): bodies over
MRCF_FAULTS_MAX_BODY_BYTES (64 KiB; a fault body is a few hundred bytes) are refused with
413 before they are read, the token is checked before a body is parsed, `POST /faults`
refuses other content types than JSON with 415, and no error echoes a huge value.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import ClassVar

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from pydantic import Field

from netem import docker, packet
from netem.api import api_router
from netem.api.errors import validation_error
from netem.schedule import Schedule
from netem.service import InjectorService
from services.protocol import http_limits
from services.protocol.config import DeploymentSettings, EnvSettings

log = logging.getLogger("netem")

API_PREFIX = "/api/v1"
OPENAPI_URL = f"{API_PREFIX}/openapi.json"
DOCS_URL = "/docs"


class InjectorLimits(EnvSettings):
    """The injector's own knobs, beside the deployment's settings (MRCF_FAULTS_*)."""

    env_prefix: ClassVar[str] = "MRCF_FAULTS_"

    # Largest request body in bytes; larger ones are refused with 413. 1 KiB .. 8 MiB.
    max_body_bytes: int = Field(default=64 * 1024, ge=1024, le=8 * 1024 * 1024)
    # The Docker Engine's socket, for kills and partitions of containers; "" disables.
    docker_socket: str = docker.DEFAULT_SOCKET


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
        found = docker.Found(None, "disabled (MRCF_FAULTS_DOCKER_SOCKET is empty)")
        if lim.docker_socket:
            found = await asyncio.to_thread(docker.connect, lim.docker_socket)
        log.info("docker backend: %s", found.detail)
        app.state.docker = found
        try:
            service = await asyncio.to_thread(
                InjectorService, cfg, schedule, connect_timeout_s, found.containers
            )
        except BaseException:
            if found.containers is not None:
                found.containers.close()
            raise
        app.state.service = service
        try:
            yield
        finally:
            app.state.service = None
            await asyncio.to_thread(service.close)
            if found.containers is not None:
                found.containers.close()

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
    app.state.docker = docker.Found(None, "not looked for yet (the injector is starting)")
    http_limits.install(app, lim.max_body_bytes, validation_handler=False)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.include_router(api_router, prefix=API_PREFIX)
    return app
