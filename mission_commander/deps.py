"""Request dependencies: the running commander, the settings, and bearer-token auth.

Rules:
- Routes get what they need through these `Annotated` aliases, never from globals.
- Authentication applies to mutating endpoints only (uploads, aborts): when MRCF_API_TOKEN
  is set they need `Authorization: Bearer <token>`; otherwise they answer 401 with a
  message saying what is missing. Reads stay open so dashboards and health checks work
  without secrets. Tokens are compared in constant time.
- The token is checked before the body is read or parsed (`before_body`: routes are
  `GuardedRoute`s, services/protocol/http_limits.py), so an unauthenticated upload costs nothing.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from mission_commander.commander import Commander
from mission_commander.config import CommanderSettings
from services.protocol.auth import check_bearer, check_request
from services.protocol.http_limits import before_body


def get_settings(request: Request) -> CommanderSettings:
    settings: CommanderSettings = request.app.state.settings
    return settings


def get_commander(request: Request) -> Commander:
    commander: Commander | None = getattr(request.app.state, "commander", None)
    if commander is None:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE,
            "the mission commander is starting or stopping; retry in a few seconds",
        )
    return commander


SettingsDep = Annotated[CommanderSettings, Depends(get_settings)]
CommanderDep = Annotated[Commander, Depends(get_commander)]

# Path parameters, bounded so that no error repeats a huge one (a mission id is at most
# 49 characters, a robot id at most 64: services/protocol/mission.py).
MissionId = Annotated[str, Path(min_length=1, max_length=128, description="A mission's id.")]
RobotId = Annotated[str, Path(min_length=1, max_length=64, description="A robot's id.")]
RuleId = Annotated[str, Path(min_length=1, max_length=64, description="A fault rule's id.")]

_bearer = HTTPBearer(
    auto_error=False,
    description="Needed on mutating endpoints when the commander runs with MRCF_API_TOKEN.",
)


def require_token(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    check_bearer(settings.api_token, credentials, "commander")


def _token_before_body(request: Request) -> None:
    check_request(get_settings(request).api_token, request, "commander")


before_body(require_token, _token_before_body)

TokenDep = Depends(require_token)
