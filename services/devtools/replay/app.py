"""The replay's HTTP app: the commander's dashboard files and its API's shapes, over a Player.

Rules:
- GET /api/v1/events is the Player's stream; GET /api/v1/dashboard/config says `mode`
  "replay" (no token, no fault controls) with the replay's status;
  GET /api/v1/dashboard/missions/{id} is the mission as replayed (schemas.MissionDefinition).
- POST /api/v1/replay takes {"action": "play" | "pause" | "seek" | "speed", "step": n,
  "speed": x} and answers the replay status, as GET /api/v1/replay does. Nothing here
  needs a token: a replay changes no robot.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any, Literal

import uvicorn
from fastapi import APIRouter, FastAPI, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field
from sse_starlette import EventSourceResponse

from mission_commander.routes.dashboard import static_router
from mission_commander.schemas import DashboardConfig, MissionDefinition
from services.devtools.replay.player import CLOCK_S, Player
from services.devtools.replay.sources import ReplayError, load_source
from services.protocol.ports import LOOPBACK, REPLAY_PORT

DEFAULT_PORT = REPLAY_PORT


class ReplayControl(BaseModel):
    """Body of POST /api/v1/replay."""

    model_config = ConfigDict(extra="forbid")

    action: Literal["play", "pause", "seek", "speed"]
    step: int | None = Field(default=None, ge=0, description="seek: the step to show")
    speed: float | None = Field(
        default=None, gt=0, le=1000, description="play, speed: x real time at the trace's tick"
    )


def create_app(player: Player) -> FastAPI:
    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        async def clock() -> None:
            while True:
                player.tick()
                await asyncio.sleep(CLOCK_S)

        task = asyncio.get_running_loop().create_task(clock(), name="replay clock")
        try:
            yield
        finally:
            task.cancel()
            player.hub.close()

    app = FastAPI(
        title="mrcf replay",
        summary="The operator dashboard over a recorded trace.",
        version="1.0.0",
        lifespan=lifespan,
        openapi_url="/api/v1/openapi.json",
    )
    api = APIRouter(prefix="/api/v1")

    @api.get("/health")
    async def health() -> dict[str, Any]:
        return {"status": "ok", "replay": player.status()}

    @api.get("/dashboard/config")
    async def config() -> DashboardConfig:
        return DashboardConfig(
            mode="replay",
            auth=False,
            faults=False,
            tick_s=player.source.tick_s,
            replay=player.status(),
        )

    @api.get("/dashboard/missions/{mission_id}")
    async def definition(mission_id: str) -> MissionDefinition:
        if mission_id != player.source.mission_id:
            raise HTTPException(
                status.HTTP_404_NOT_FOUND,
                f"this replay shows mission {player.source.mission_id!r}, not {mission_id!r}",
            )
        return MissionDefinition(id=mission_id, mission=player.source.definition())

    @api.get("/replay")
    async def replay_status() -> dict[str, Any]:
        return player.status()

    @api.post("/replay")
    async def replay_control(body: ReplayControl) -> dict[str, Any]:
        if body.action == "play":
            player.play(body.speed)
        elif body.action == "pause":
            player.pause()
        elif body.action == "seek":
            if body.step is None:
                raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "seek needs 'step'")
            player.seek(body.step)
        else:
            if body.speed is None:
                raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "speed needs 'speed'")
            player.set_speed(body.speed)
        return player.status()

    @api.get("/events")
    async def events() -> EventSourceResponse:
        return EventSourceResponse(player.hub.stream(player.snapshot), ping=15)

    app.include_router(api)
    app.include_router(static_router)
    return app


def run(
    trace: str,
    mission: str | None = None,
    port: int = DEFAULT_PORT,
    speed: float = 1.0,
    tick_s: float | None = None,
    paused: bool = False,
    bind: str = LOOPBACK,
) -> int:
    """`mrcf replay`: load, print where to look, serve until Ctrl-C."""
    if tick_s is not None and not 0.005 < tick_s <= 5.0:
        print(f"mrcf replay: --tick must be in (0.005, 5] seconds, got {tick_s}", file=sys.stderr)
        return 2
    try:
        source = load_source(trace, mission, tick_s)
        player = Player(source, speed, playing=not paused)
    except ReplayError as exc:
        print(f"mrcf replay: {exc}", file=sys.stderr)
        return 1
    counters = "re-simulated" if source.counters is not None else "not recorded"
    print(f"replay     {source.origin}: mission {source.spec.name}, {player.last} steps")
    print(f"counters   messages {counters}; tick {source.tick_s:g} s, speed x{speed:g}")
    print(f"dashboard  http://{bind}:{port}/", flush=True)
    uvicorn.run(create_app(player), host=bind, port=port, log_level="warning")
    return 0
