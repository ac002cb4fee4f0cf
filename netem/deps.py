"""FastAPI dependencies of the fault injector: the injector, settings, authentication.

Rules:
- Every mutating endpoint depends on `require_token`: when MRCF_API_TOKEN is set it
  needs `Authorization: Bearer <token>` (compared in constant time), else 401 with a
  `WWW-Authenticate: Bearer` header. Reads never need the token. The token is checked
  before the body is read or parsed (`before_body`; the routers use `GuardedRoute`,
  services/protocol/http_limits.py).
- The injector exists only while the lifespan holds the Zenoh session; a request that
  arrives outside it gets 503.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from netem.injector import FaultInjector
from netem.packet import Detection
from services.protocol.auth import check_bearer, check_request
from services.protocol.config import DeploymentSettings
from services.protocol.http_limits import before_body

_bearer = HTTPBearer(auto_error=False, description="MRCF_API_TOKEN, when it is set")


def get_settings(request: Request) -> DeploymentSettings:
    settings: DeploymentSettings = request.app.state.settings
    return settings


def get_injector(request: Request) -> FaultInjector:
    service = getattr(request.app.state, "service", None)
    if service is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the injector is not running")
    injector: FaultInjector = service.injector
    return injector


def get_backends(request: Request) -> Detection:
    detect = request.app.state.backends
    found: Detection = detect()
    return found


SettingsDep = Annotated[DeploymentSettings, Depends(get_settings)]
InjectorDep = Annotated[FaultInjector, Depends(get_injector)]
BackendsDep = Annotated[Detection, Depends(get_backends)]


def require_token(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    check_bearer(settings.api_token, credentials, "fault injector")


def _token_before_body(request: Request) -> None:
    check_request(get_settings(request).api_token, request, "fault injector")


before_body(require_token, _token_before_body)

Authorized = Depends(require_token)
