"""The operator dashboard: GET / and /static/*, plus the few routes only the page needs.

The page (mission_commander/static/: index.html, app.js, style.css; plain JavaScript
modules and SVG, no build step, nothing fetched from the internet) draws the map, the task
DAG, the coalitions and robots, the event log, charts and the controls, all fed live by
`GET /api/v1/events` (see routes/events.py). `mrcf replay` (services/devtools/replay/)
serves the very same files over a recorded trace, with the same rows
(mission_commander/schemas.py).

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
- The injector's URL is the `faults_url` setting (mission_commander/config.py:
  MRCF_FAULTS_URL, which compose and `mrcf up` set; by default the injector's default
  port on this host), read once at the app's start.
- The proxy routes document what the injector may answer as well as their own codes
  (401 before the body, 413, 415, 502); their bodies are bounded by the commander's
  limit, then by the injector's own (64 KiB).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

import httpx
from fastapi import APIRouter, Body, HTTPException, Request, status
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from mission_commander.config import CommanderSettings
from mission_commander.deps import CommanderDep, MissionId, RuleId, SettingsDep, TokenDep
from mission_commander.lifecycle import distributed_mission
from mission_commander.schemas import DashboardConfig, MissionDefinition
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


@router.get(f"{DASHBOARD_API}/config", response_model_exclude_none=True)
async def config(settings: SettingsDep) -> DashboardConfig:
    """What the page may offer: mode, whether a token is needed, fault controls."""
    return DashboardConfig(
        mode="live", auth=bool(settings.api_token), faults=True, tick_s=settings.tick_s
    )


@router.get(f"{DASHBOARD_API}/missions/{{mission_id}}", responses=error_responses(404, 503))
async def mission_definition(commander: CommanderDep, mission_id: MissionId) -> MissionDefinition:
    """The mission as distributed (tasks with locations and dependencies, the roster),
    at its current version, with the cancelled tasks kept (shown as cancelled)."""
    rec = commander.get(mission_id)
    mission = distributed_mission(rec.mission, rec.roster)
    return MissionDefinition(id=rec.id, mission=mission, version=rec.version)


async def _forward(
    settings: CommanderSettings,
    request: Request,
    method: str,
    path: str,
    body: object = None,
) -> JSONResponse:
    base = settings.faults_url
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
