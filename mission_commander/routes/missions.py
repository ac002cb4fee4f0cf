"""Missions: upload (validated against the live fleet, then distributed), status, abort.

Rules:
- POST first waits (at most 3 s) for live robots that have not announced their spec yet,
  then validates. It answers 202 as soon as the mission is accepted; distribution runs in
  the background and GET shows its progress (distributing -> running -> completed | failed
  | aborted).
- An upload while another mission is active is queued (202, state `queued`; its status
  says its `queue_position`): it runs when the ones before it have ended.
- 422 lists every problem as FastAPI does (`loc`, `msg`, `type`); 409 when the mission
  already ended; 404 for an unknown id. Routes raise the domain
  errors (mission_commander/errors.py); the app's handlers answer them.
- Hostile input (services/protocol/http_limits.py): the upload is at most MRCF_MAX_BODY_BYTES (413
  before it is read), needs `application/json` (415) and the token before it is parsed
  (401); `after` is bounded to SQLite's integers (0 .. 2**63-1) and `limit` to 1 .. 10,000,
  so a query parameter is a 422 naming it, never a 500.
- A running (or distributing) mission changes by revisions (mission_commander/
  revisions.py): POST /{id}/tasks adds tasks, DELETE /{id}/tasks/{task} cancels one not
  started, PATCH /{id}/tasks/{task} changes its priority or deadline. Each answers 202
  with the mission's new version once it is saved; the robots get it in the background
  (the commander resends until each live robot echoes it). 422 names the bad task and
  field (nothing of the request is applied), 409 a task that has started or that others
  depend on, or a mission that ended; 404 an unknown mission or task.
- GET /{id}/trace says what the recorder holds of the mission's trace.
- Validation stays off the event loop: a mission of more than MAX_TASKS tasks is refused
  at once (the fabric's limit, checked before the per-task checks, whose cost grows faster
  than the tasks), and the upload is first validated in a worker thread against a
  snapshot of the fleet (an invalid upload of a few MiB can take seconds to explain);
  only one that passes goes on to `Commander.submit`, which validates it again against
  the fleet of that moment.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Query, status

from mission_commander.commander import Commander
from mission_commander.deps import CommanderDep, MissionId, TokenDep
from mission_commander.errors import UploadRejected
from mission_commander.lifecycle import validate_upload
from mission_commander.schemas import EventOut, MissionOut, Revised, Submitted
from services.protocol.http_limits import GuardedRoute, error_responses
from services.protocol.wire import MAX_TASKS, fabric_limits

router = APIRouter(prefix="/missions", tags=["missions"], route_class=GuardedRoute)

SQLITE_MAX_INT = 2**63 - 1
TaskId = Annotated[str, Path(min_length=1, max_length=64, description="A task's id.")]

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


async def _prevalidate(commander: Commander, mission: dict[str, Any]) -> None:
    """Refuse off the event loop what `Commander.submit` would refuse (see the rules)."""
    tasks = mission.get("tasks")
    if isinstance(tasks, list) and len(tasks) > MAX_TASKS:
        limits = fabric_limits([("t", 1)] * len(tasks), 0)  # the fabric's own wording
        errors = [
            {"loc": ["body", "tasks"], "msg": msg, "type": kind}
            for _where, kind, msg in limits
            if kind == "too_many_tasks"
        ]
        raise UploadRejected(errors)
    await asyncio.to_thread(validate_upload, mission, commander.live_robots())


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[TokenDep],
    responses=error_responses(401, 409, 413, 415, 503),
)
async def submit_mission(
    commander: CommanderDep,
    mission: Annotated[
        dict[str, Any],
        Body(
            description="A mission file (services/protocol/mission.py). Without `team`, the live"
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
    await _prevalidate(commander, mission)
    rec = commander.submit(mission, seed)
    return Submitted(id=rec.id, state=rec.state, team=rec.team, seed=rec.seed)


@router.get("", responses=error_responses(503))
async def list_missions(commander: CommanderDep) -> list[MissionOut]:
    """Every mission, newest first."""
    return [commander.status(r) for r in commander.all_missions()]


@router.get("/{mission_id}", responses=error_responses(404, 503))
async def get_mission(commander: CommanderDep, mission_id: MissionId) -> MissionOut:
    return commander.status(commander.get(mission_id))


@router.get("/{mission_id}/events", responses=error_responses(404, 503))
async def mission_events(
    commander: CommanderDep,
    mission_id: MissionId,
    after: Annotated[
        int, Query(ge=0, le=SQLITE_MAX_INT, description="Only events with a larger seq.")
    ] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000, description="At most this many events.")] = 1000,
) -> list[EventOut]:
    """The mission's persisted event log (state changes, acks, agent and world events)."""
    rec = commander.get(mission_id)
    rows = commander.store.events(rec.id, after=after, limit=limit)
    return [EventOut(seq=r.seq, ts=r.ts, kind=r.kind, data=r.data) for r in rows]


@router.get("/{mission_id}/trace", responses=error_responses(404, 503))
async def mission_trace(commander: CommanderDep, mission_id: MissionId) -> dict[str, Any]:
    """What the recorder holds of the mission's trace (mission_commander/recorder.py):
    per source (each robot and the world) the events recorded, known to exist, come by a
    pull and dropped as duplicates; `complete` when every known event is recorded. The
    merged trace is DATA_DIR/recorded/<mission id>/ in the commander's data directory.
    `complete` leaves out the robots that are not alive (`unreachable`: what they had
    not sent is on their own disk only)."""
    rec = commander.get(mission_id)
    robots = commander.observer.fleet.robots
    gone = {r for r in rec.team if r not in robots or not robots[r].alive}
    return commander.observer.recorder.status(rec.id, gone)


@router.post(
    "/{mission_id}/tasks",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[TokenDep],
    responses=error_responses(401, 404, 409, 413, 415, 503),
)
async def add_tasks(
    commander: CommanderDep,
    mission_id: MissionId,
    request: Annotated[
        dict[str, Any],
        Body(
            description='{"tasks": [TASK, ...]}: tasks of the mission file\'s schema; they may'
            " depend on existing tasks and on each other.",
            examples=[{"tasks": [MISSION_EXAMPLE["tasks"][0] | {"id": "find_more"}]}],
        ),
    ],
) -> Revised:
    rec = commander.add_tasks(mission_id, request)
    return Revised.of(rec)


@router.delete(
    "/{mission_id}/tasks/{task_id}",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[TokenDep],
    responses=error_responses(401, 404, 409, 503),
)
async def cancel_task(commander: CommanderDep, mission_id: MissionId, task_id: TaskId) -> Revised:
    """Cancel a task that has not started; it stays in the status as `cancelled`."""
    rec = commander.cancel_task(mission_id, task_id)
    return Revised.of(rec)


@router.patch(
    "/{mission_id}/tasks/{task_id}",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[TokenDep],
    responses=error_responses(401, 404, 409, 413, 415, 503),
)
async def patch_task(
    commander: CommanderDep,
    mission_id: MissionId,
    task_id: TaskId,
    request: Annotated[
        dict[str, Any],
        Body(
            description='{"priority": int} and/or {"deadline": step | null}',
            examples=[{"priority": 5, "deadline": 120}],
        ),
    ],
) -> Revised:
    rec = commander.patch_task(mission_id, task_id, request)
    return Revised.of(rec)


@router.post(
    "/{mission_id}/abort",
    status_code=status.HTTP_202_ACCEPTED,
    dependencies=[TokenDep],
    responses=error_responses(401, 404, 409, 413, 503),
)
async def abort_mission(commander: CommanderDep, mission_id: MissionId) -> Submitted:
    """Abort now; Control(abort) goes to the world and every robot in the background."""
    rec = commander.abort(mission_id)
    return Submitted(id=rec.id, state=rec.state, team=rec.team, seed=rec.seed)
