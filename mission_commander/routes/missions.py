"""Missions: upload (validated against the live fleet, then distributed), status, abort.

Rules:
- POST first waits (at most 3 s) for live robots that have not announced their spec yet,
  then validates. It answers 202 as soon as the mission is accepted; distribution runs in
  the background and GET shows its progress (distributing -> running -> completed | failed
  | aborted).
- 422 lists every problem as FastAPI does (`loc`, `msg`, `type`); 409 when another mission
  is active or the mission already ended; 404 for an unknown id.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Query, status

from mission_commander.commander import MissionConflict, UnknownMission
from mission_commander.deps import CommanderDep, TokenDep
from mission_commander.lifecycle import MissionRecord, UploadRejected
from mission_commander.schemas import EventOut, MissionOut, Submitted

router = APIRouter(prefix="/missions", tags=["missions"])

MISSION_EXAMPLE: dict[str, Any] = {
    "name": "push-one",
    "tasks": [
        {
            "id": "find",
            "kind": "find",
            "reqcap": ["sense"],
            "reqno": 1,
            "location": [5, 5],
            "work": 3,
        },
        {
            "id": "push",
            "kind": "push",
            "reqcap": ["push"],
            "reqno": 2,
            "location": [8, 5],
            "work": 4,
            "hard_deps": ["find"],
        },
    ],
}


def _find(commander: CommanderDep, mission_id: str) -> MissionRecord:
    try:
        return commander.get(mission_id)
    except UnknownMission:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            f"no mission {mission_id!r}; GET /api/v1/missions lists the known ones",
        ) from None


@router.post("", status_code=status.HTTP_202_ACCEPTED, dependencies=[TokenDep])
async def submit_mission(
    commander: CommanderDep,
    mission: Annotated[
        dict[str, Any],
        Body(
            description="A mission file (services/mission.py). Without `team`, the live"
            " robots are the team.",
            examples=[MISSION_EXAMPLE],
        ),
    ],
    seed: Annotated[
        int | None,
        Query(ge=0, le=2**31 - 1, description="Run seed sent to every robot; random if unset."),
    ] = None,
) -> Submitted:
    await commander.settle_specs()
    try:
        rec = commander.submit(mission, seed)
    except UploadRejected as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, exc.errors) from None
    except MissionConflict as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return Submitted(id=rec.id, state=rec.state, team=rec.team, seed=rec.seed)


@router.get("")
async def list_missions(commander: CommanderDep) -> list[MissionOut]:
    """Every mission, newest first."""
    recs = list(commander.missions.values())[::-1]
    return [MissionOut.model_validate(commander.status(r)) for r in recs]


@router.get("/{mission_id}")
async def get_mission(commander: CommanderDep, mission_id: str) -> MissionOut:
    return MissionOut.model_validate(commander.status(_find(commander, mission_id)))


@router.get("/{mission_id}/events")
async def mission_events(
    commander: CommanderDep,
    mission_id: str,
    after: Annotated[int, Query(ge=0, description="Only events with a larger seq.")] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> list[EventOut]:
    """The mission's persisted event log (state changes, acks, agent and world events)."""
    rec = _find(commander, mission_id)
    rows = commander.store.events(rec.id, after=after, limit=limit)
    return [EventOut(seq=r.seq, ts=r.ts, kind=r.kind, data=r.data) for r in rows]


@router.post("/{mission_id}/abort", status_code=status.HTTP_202_ACCEPTED, dependencies=[TokenDep])
async def abort_mission(commander: CommanderDep, mission_id: str) -> Submitted:
    """Abort now; Control(abort) goes to the world and every robot in the background."""
    rec = _find(commander, mission_id)
    try:
        commander.abort(rec.id)
    except MissionConflict as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return Submitted(id=rec.id, state=rec.state, team=rec.team, seed=rec.seed)
