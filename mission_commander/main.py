"""Builds the commander's FastAPI app; nothing else happens here.

`create_app(settings)` mounts one router per resource under /api/v1 and the dashboard at
`/`. Its lifespan owns the
resources: it opens the SQLite store and the Zenoh session, starts the Commander on them,
and on shutdown stops the commander and closes the session and the store, in that order.

Domain errors (mission_commander/errors.py) are answered by the handlers registered here,
once for every route: 404 for an unknown mission or robot, 409 for a conflict with a
mission's state, 422 for a rejected upload (`detail` as FastAPI's own 422), every detail
bounded as any other error's.

The settings are read once: `python -m mission_commander` builds them and passes them to
`create_app`, whose lifespan hands them to the store, the session and the Commander.

The OpenAPI document is at `/api/v1/openapi.json` and its pages at `/docs` (as the fault
injector's). Hostile input (services/protocol/http_limits.py): bodies over `max_body_bytes` are
refused with 413 before they are read, the token is checked before a body is parsed, a
JSON endpoint refuses other content types with 415, and no error echoes a huge value.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import zenoh
from fastapi import APIRouter, FastAPI, Request, status
from fastapi.responses import JSONResponse

from mission_commander.commander import Commander
from mission_commander.config import CommanderSettings
from mission_commander.errors import (
    MissionConflict,
    UnknownMission,
    UnknownRobot,
    UnknownTask,
    UploadRejected,
)
from mission_commander.routes import coalitions, dashboard, events, health, missions, robots
from mission_commander.store import Store
from services.protocol import http_limits
from services.protocol.fabric import open_session

API_PREFIX = "/api/v1"
OPENAPI_URL = f"{API_PREFIX}/openapi.json"
DOCS_URL = "/docs"


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: CommanderSettings = app.state.settings
    store = Store(settings.data_dir / "commander.sqlite")
    try:
        try:
            session = await asyncio.to_thread(open_session, settings)
        except zenoh.ZError as exc:
            raise RuntimeError(
                f"cannot join the Zenoh fabric at {settings.zenoh_endpoint} ({exc}): start the"
                " router (python -m services.router) or set MRCF_ZENOH_ENDPOINT"
            ) from exc
        try:
            commander = Commander(settings, session, store)
            await commander.start()
            try:
                app.state.commander = commander
                yield
            finally:
                app.state.commander = None
                await commander.stop()
        finally:
            await asyncio.to_thread(session.close)
    finally:
        store.close()


def _detail(code: int, detail: object) -> JSONResponse:
    """The answer an HTTPException(code, detail) gets: bounded (http_limits.clip_detail)."""
    return JSONResponse({"detail": http_limits.clip_detail(detail)}, status_code=code)


async def _not_found(_request: Request, exc: Exception) -> JSONResponse:
    return _detail(status.HTTP_404_NOT_FOUND, str(exc))


async def _conflict(_request: Request, exc: Exception) -> JSONResponse:
    return _detail(status.HTTP_409_CONFLICT, str(exc))


async def _rejected(_request: Request, exc: Exception) -> JSONResponse:
    errors = exc.errors if isinstance(exc, UploadRejected) else [str(exc)]
    return _detail(status.HTTP_422_UNPROCESSABLE_CONTENT, errors)


def install_error_handlers(app: FastAPI) -> None:
    """The domain errors' HTTP answers (see the module docstring)."""
    app.add_exception_handler(UnknownMission, _not_found)
    app.add_exception_handler(UnknownTask, _not_found)
    app.add_exception_handler(UnknownRobot, _not_found)
    app.add_exception_handler(MissionConflict, _conflict)
    app.add_exception_handler(UploadRejected, _rejected)


def create_app(settings: CommanderSettings | None = None) -> FastAPI:
    app = FastAPI(
        title="mrcf mission commander",
        summary="Mission upload and validation, reliable distribution, start/abort, status.",
        version="1.0.0",
        lifespan=lifespan,
        openapi_url=OPENAPI_URL,
        docs_url=DOCS_URL,
    )
    app.state.settings = cfg = settings or CommanderSettings()
    app.state.commander = None
    http_limits.install(app, cfg.max_body_bytes)
    install_error_handlers(app)
    api = APIRouter(prefix=API_PREFIX)
    for module in (health, missions, robots, coalitions, events):
        api.include_router(module.router)
    app.include_router(api)
    app.include_router(dashboard.router)
    return app
