"""The commander's domain errors; mission_commander/main.py turns each into its HTTP answer.

Rules: routes and the commander raise these and never build an HTTP error for them; the
app's handlers answer `{"detail": ...}` with 404 (UnknownMission, UnknownTask, UnknownRobot), 409
(MissionConflict) or 422 (UploadRejected, whose detail is FastAPI's list of `loc`, `msg`,
`type`). Every route still documents the codes it may answer (http_limits.error_responses).
"""

from __future__ import annotations

from typing import Any


class MissionConflict(Exception):
    """The request conflicts with a mission's state (HTTP 409)."""


class UnknownMission(KeyError):
    """No mission with that id (HTTP 404)."""

    def __str__(self) -> str:
        return f"no mission {self.args[0]!r}; GET /api/v1/missions lists the known ones"


class UnknownTask(KeyError):
    """No task with that id in the mission (HTTP 404)."""

    def __str__(self) -> str:
        return f"no task {self.args[0]!r} in the mission; GET /api/v1/missions/{{id}} lists them"


class UnknownRobot(KeyError):
    """No robot with that id was ever seen (HTTP 404)."""

    def __str__(self) -> str:
        return (
            f"no robot {self.args[0]!r} seen on the fabric; GET /api/v1/robots lists the known ones"
        )


class UploadRejected(Exception):
    """An upload that cannot become a mission; `errors` is FastAPI's 422 `detail` list."""

    def __init__(self, errors: list[dict[str, Any]]) -> None:
        self.errors = errors
        super().__init__("; ".join(str(e["msg"]) for e in errors))
