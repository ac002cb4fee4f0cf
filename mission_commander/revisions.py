"""Revisions of a mission while it runs: tasks added, cancelled, their priority or
deadline changed. Pure: each function takes the mission as the commander holds it and
the request, and returns the revised body, or raises the domain error the API answers.

Rules (docs/design.md § "Missions that change"):
- Added tasks (`{"tasks": [TASK, ...]}`, the mission file's task schema) may depend on
  existing tasks and on each other. The whole mission is validated again with the
  roster as its team (ids, dependencies, cycles, releases, staffing); every problem of a
  new task is reported at `body.tasks.K...` (K its index in the request), and nothing of
  the request is applied when any is found (422). An added task arrives no earlier than
  the step it was accepted at: its `release` is raised to that step.
- A task may not depend (hard) on a cancelled one: 422 at that dependency.
- Cancelling (`cancel`) needs a task that has not started (no work done, not achieved,
  no coalition on it) and that no task not cancelled depends on hard (409 naming them).
  A soft dependency on it is dropped from what the robots get.
- Changing (`patch`) sets `priority` and/or `deadline` (null clears it) of a task not
  cancelled; a bad value is a 422 naming the field.
- The body keeps every task, cancelled ones too (an id is never reused); the mission the
  robots get (`lifecycle.MissionRecord.distributed_mission`) leaves the cancelled out.
"""

from __future__ import annotations

import copy
from collections.abc import Collection, Sequence
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from mission_commander.errors import MissionConflict, UnknownTask, UploadRejected
from mission_commander.lifecycle import body_errors
from services.protocol.mission import Mission, format_validation_error
from services.protocol.wire import RosterEntry

MAX_ADDED = 1000  # tasks per request


class AddTasks(BaseModel):
    """POST /missions/{id}/tasks."""

    model_config = ConfigDict(extra="forbid")

    tasks: Annotated[list[dict[str, Any]], Field(min_length=1, max_length=MAX_ADDED)]


class TaskChange(BaseModel):
    """PATCH /missions/{id}/tasks/{task}: the fields given change (deadline null clears)."""

    model_config = ConfigDict(extra="forbid")

    priority: Annotated[int, Field(strict=True)] | None = None
    deadline: Annotated[int, Field(strict=True, ge=0)] | None = None


def _validated(body: dict[str, Any], roster: Sequence[RosterEntry]) -> Mission:
    full = dict(body)
    full["team"] = [r.model_dump(exclude={"v"}) for r in roster]
    return Mission.model_validate(full)


def add_tasks(
    body: dict[str, Any],
    roster: Sequence[RosterEntry],
    cancelled: Collection[str],
    request: Any,
    step: int,
) -> tuple[dict[str, Any], Mission]:
    """The body with the request's tasks added, and the mission it validates to."""
    try:
        added = AddTasks.model_validate(request).tasks
    except ValidationError as exc:
        raise UploadRejected(body_errors(exc, request)) from None
    old = list(body.get("tasks", []))
    new_tasks = copy.deepcopy(added)
    for t in new_tasks:
        if isinstance(t, dict) and isinstance(t.get("release", 0), int):
            t["release"] = max(int(t.get("release", 0)), max(step, 0))
    revised = dict(body) | {"tasks": old + new_tasks}
    errors: list[dict[str, Any]] = []
    try:
        mission = _validated(revised, roster)
    except ValidationError as exc:
        lines = format_validation_error(exc, revised)
        for err, line in zip(exc.errors(include_url=False), lines, strict=True):
            errors.append(_relocated(err, line, len(old)))
        raise UploadRejected(errors) from None
    gone = set(cancelled)
    for k, task in enumerate(mission.tasks[len(old) :]):
        for j, dep in enumerate(task.hard_deps):
            if dep in gone:
                errors.append(
                    {
                        "loc": ["body", "tasks", k, "hard_deps", j],
                        "msg": f"tasks[{k}].hard_deps[{j}]: task {task.id!r} depends on"
                        f" {dep!r}, which is cancelled",
                        "type": "cancelled_dependency",
                    }
                )
    if errors:
        raise UploadRejected(errors)
    return revised, mission


def _relocated(err: Any, line: str, offset: int) -> dict[str, Any]:
    """An error of the whole revised mission, located in the request when it is about
    one of the added tasks (index offset.. of the mission is K of the request)."""
    loc = list(err["loc"])
    if len(loc) >= 2 and loc[0] == "tasks" and isinstance(loc[1], int) and loc[1] >= offset:
        k = loc[1] - offset
        loc[1] = k
        line = line.replace(f"tasks[{offset + k}]", f"tasks[{k}]", 1)
    return {"loc": ["body", *loc], "msg": line, "type": err["type"]}


def cancel(
    mission: Mission,
    cancelled: Collection[str],
    task_id: str,
    started: Collection[str],
) -> set[str]:
    """The cancelled tasks with `task_id` added (module rules)."""
    ids = {t.id for t in mission.tasks}
    if task_id not in ids:
        raise UnknownTask(task_id)
    if task_id in cancelled:
        raise MissionConflict(f"task {task_id!r} is cancelled already")
    if task_id in started:
        raise MissionConflict(
            f"task {task_id!r} has started (work done, achieved, or a coalition on it):"
            " only a task not yet started can be cancelled"
        )
    needing = sorted(
        t.id for t in mission.tasks if task_id in t.hard_deps and t.id not in cancelled
    )
    if needing:
        raise MissionConflict(
            f"task {task_id!r} is a hard dependency of {', '.join(needing)}: cancel"
            f" {'those' if len(needing) > 1 else 'that one'} first"
        )
    return set(cancelled) | {task_id}


def patch(
    body: dict[str, Any],
    roster: Sequence[RosterEntry],
    cancelled: Collection[str],
    task_id: str,
    request: Any,
) -> tuple[dict[str, Any], Mission]:
    """The body with the task's priority and/or deadline changed (module rules)."""
    try:
        change = TaskChange.model_validate(request)
    except ValidationError as exc:
        raise UploadRejected(body_errors(exc, request)) from None
    tasks = [dict(t) for t in body.get("tasks", [])]
    index = next((i for i, t in enumerate(tasks) if t.get("id") == task_id), None)
    if index is None:
        raise UnknownTask(task_id)
    if task_id in cancelled:
        raise MissionConflict(f"task {task_id!r} is cancelled: nothing to change")
    given = change.model_fields_set
    if not given:
        raise UploadRejected(
            [
                {
                    "loc": ["body"],
                    "msg": "give priority and/or deadline (null clears the deadline)",
                    "type": "missing",
                }
            ]
        )
    for name in sorted(given):
        value = getattr(change, name)
        if value is None and name == "deadline":
            tasks[index].pop("deadline", None)
        elif value is None:
            raise UploadRejected(
                [{"loc": ["body", name], "msg": f"{name} must be an integer", "type": "int_type"}]
            )
        else:
            tasks[index][name] = value
    revised = dict(body) | {"tasks": tasks}
    return revised, _validated(revised, roster)
