"""Bearer-token checks shared by the HTTP services (commander, fault injector).

Rules:
- With no token configured (MRCF_API_TOKEN empty) every request passes; otherwise a
  mutating request needs `Authorization: Bearer <token>`, compared in constant time, and a
  missing or wrong token is a 401 with a `WWW-Authenticate: Bearer` challenge and a message
  saying what to send.
- The check runs before the request body is read or parsed: each service registers
  `check_request` for its token dependency with `services.protocol.http_limits.before_body`, so
  an unauthenticated upload is refused without its body being touched (the dependency
  itself runs again after parsing and documents the scheme in OpenAPI).
"""

from __future__ import annotations

import secrets

from fastapi import HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials
from fastapi.security.utils import get_authorization_scheme_param
from starlette.requests import HTTPConnection


def bearer_credentials(request: HTTPConnection) -> HTTPAuthorizationCredentials | None:
    """The request's bearer credentials, as FastAPI's HTTPBearer(auto_error=False) reads them."""
    authorization = request.headers.get("Authorization")
    scheme, credentials = get_authorization_scheme_param(authorization)
    if not (authorization and scheme and credentials) or scheme.lower() != "bearer":
        return None
    return HTTPAuthorizationCredentials(scheme=scheme, credentials=credentials)


def check_bearer(
    expected: str, credentials: HTTPAuthorizationCredentials | None, service: str
) -> None:
    if not expected:
        return
    challenge = {"WWW-Authenticate": "Bearer"}
    if credentials is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            f"missing bearer token: this {service} requires 'Authorization: Bearer <token>'"
            " on mutating requests (the token is its MRCF_API_TOKEN)",
            headers=challenge,
        )
    if not secrets.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            f"invalid bearer token: it does not match the {service}'s MRCF_API_TOKEN",
            headers=challenge,
        )


def check_request(expected: str, request: HTTPConnection, service: str) -> None:
    """`check_bearer` on the request's own Authorization header (before its body is read)."""
    check_bearer(expected, bearer_credentials(request), service)
