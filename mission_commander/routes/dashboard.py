"""The operator dashboard: GET / and /static/*, plus the few routes only the page needs.

The page (mission_commander/static/: index.html, app.js, style.css; plain JavaScript
modules and SVG, no build step, nothing fetched from the internet) draws the map, the task
DAG, the coalitions and robots, the event log, charts and the controls, all fed live by
`GET /api/v1/events` (see routes/events.py). `services/devtools/replay.py` serves the very same
files over a recorded trace.

Rules:
- `static_router` serves the page and its files from the package directory (shipped as
  package data); the replay server includes it too. `router` adds the dashboard's API and
  is what the commander mounts.
- `GET /api/v1/dashboard/config` says what the page may offer: `mode` "live", whether the
  commander requires a token for mutations, and whether fault controls are available.
- `GET /api/v1/dashboard/missions/{id}` is the mission as distributed (tasks with their
  locations and dependencies, the roster as team): the geometry the map and the DAG need,
  which the status messages of the event stream do not carry.
- Fault controls go through the commander (`/api/v1/dashboard/faults...` is a thin proxy
  to the fault injector's `/api/v1/faults` and `/api/v1/reset`), so the browser needs one
  origin only (no CORS, one port to expose or tunnel) and the injector's address is the
  one the commander sees, which also holds inside compose. The caller's Authorization
  header is forwarded; the injector decides, and its status code and body come back as is
  (502 when it cannot be reached). Mutations also pass the commander's own token check.
- The injector's URL: MRCF_FAULTS_URL if set (compose can give `http://faults:8001`), else
  the `faults_url` of a running `mrcf up` in DATA_DIR/launcher.json, else
  http://127.0.0.1:MRCF_FAULTS_PORT. It is resolved per request.
- The proxy routes document what the injector may answer as well as their own codes
  (401 before the body, 413, 415, 502); their bodies are bounded by the commander's
  limit, then by the injector's own (64 KiB).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

import httpx
from fastapi import APIRouter, Body, HTTPException, Request, status
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from mission_commander.commander import UnknownMission
from mission_commander.config import CommanderSettings
from mission_commander.deps import CommanderDep, MissionId, RuleId, SettingsDep, TokenDep
from services.devtools import launcher
from services.protocol.http_limits import GuardedRoute, error_responses

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
INDEX = STATIC_DIR / "index.html"
DASHBOARD_API = "/api/v1/dashboard"
PROXY_TIMEOUT_S = 10.0
NO_CACHE = {"Cache-Control": "no-cache"}
# What the injector answers besides success, passed on as it is (netem/api/faults.py).
PROXIED = error_responses(401, 404, 413, 415, 502, 503)

static_router = APIRouter(tags=["dashboard"])
static_router.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")


@static_router.get("/", include_in_schema=False)
async def index() -> FileResponse:
    return FileResponse(INDEX, media_type="text/html", headers=NO_CACHE)


router = APIRouter(tags=["dashboard"], route_class=GuardedRoute)
router.include_router(static_router)


def faults_url(settings: CommanderSettings) -> str:
    """Where the fault injector answers, seen from the commander (see the module rules)."""
    given = os.environ.get("MRCF_FAULTS_URL", "").strip()
    if given:
        return given.rstrip("/")
    state = launcher.read_state(settings.data_dir)
    if launcher.launcher_running(state) and state is not None:
        url = state.get("faults_url")
        if isinstance(url, str) and url:
            return url.rstrip("/")
    host = settings.bind if settings.bind not in ("0.0.0.0", "::", "[::]") else "127.0.0.1"
    return f"http://{host}:{settings.faults_port}"


@router.get(f"{DASHBOARD_API}/config")
async def config(settings: SettingsDep) -> dict[str, Any]:
    """What the page may offer: mode, whether a token is needed, fault controls."""
    return {
        "mode": "live",
        "auth": bool(settings.api_token),
        "faults": True,
        "tick_s": settings.tick_s,
    }


@router.get(f"{DASHBOARD_API}/missions/{{mission_id}}", responses=error_responses(404, 503))
async def mission_definition(commander: CommanderDep, mission_id: MissionId) -> dict[str, Any]:
    """The mission as distributed: tasks (locations, dependencies) and the roster."""
    try:
        rec = commander.get(mission_id)
    except UnknownMission:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"no mission {mission_id!r}; GET /api/v1/missions lists the known ones",
        ) from None
    return {"id": rec.id, "mission": rec.distributed_mission()}


async def _forward(
    settings: CommanderSettings,
    request: Request,
    method: str,
    path: str,
    body: object = None,
) -> JSONResponse:
    base = faults_url(settings)
    headers = {}
    auth = request.headers.get("authorization")
    if auth:
        headers["Authorization"] = auth
    try:
        async with httpx.AsyncClient(timeout=PROXY_TIMEOUT_S) as client:
            r = await client.request(method, base + path, json=body, headers=headers)
    except httpx.HTTPError as exc:
        raise HTTPException(
            status.HTTP_502_BAD_GATEWAY,
            f"fault injector not reachable at {base} ({type(exc).__name__}: {exc});"
            " is it running? (MRCF_FAULTS_URL tells the commander where it is)",
        ) from None
    try:
        content: Any = r.json() if r.content else None
    except ValueError:
        content = {"detail": r.text.strip()}
    return JSONResponse(content, status_code=r.status_code)


@router.get(f"{DASHBOARD_API}/faults", responses=error_responses(502, 503))
async def list_faults(settings: SettingsDep, request: Request) -> JSONResponse:
    """The injector's active rules and recent kills (GET /api/v1/faults there)."""
    return await _forward(settings, request, "GET", "/api/v1/faults")


@router.post(
    f"{DASHBOARD_API}/faults",
    dependencies=[TokenDep],
    responses=PROXIED | error_responses(success={201: "The rule the injector created."}),
)
async def create_fault(
    settings: SettingsDep,
    request: Request,
    fault: Annotated[dict[str, Any], Body(description="A fault body of netem/schemas.py.")],
) -> JSONResponse:
    """POST /api/v1/faults on the injector (drop, delay, partition, kill)."""
    return await _forward(settings, request, "POST", "/api/v1/faults", fault)


@router.delete(f"{DASHBOARD_API}/faults/{{rule_id}}", dependencies=[TokenDep], responses=PROXIED)
async def delete_fault(
    settings: SettingsDep,
    request: Request,
    rule_id: RuleId,
) -> JSONResponse:
    return await _forward(settings, request, "DELETE", f"/api/v1/faults/{quote(rule_id, safe='')}")


@router.post(
    f"{DASHBOARD_API}/faults/reset",
    dependencies=[TokenDep],
    responses=error_responses(401, 413, 502, 503),
)
async def reset_faults(settings: SettingsDep, request: Request) -> JSONResponse:
    return await _forward(settings, request, "POST", "/api/v1/reset")
