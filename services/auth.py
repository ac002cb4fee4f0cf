"""Bearer-token checks shared by the HTTP services (commander, fault injector).

Rule: with no token configured (MRCF_API_TOKEN empty) every request passes; otherwise a
mutating request needs `Authorization: Bearer <token>`, compared in constant time, and a
missing or wrong token is a 401 with a `WWW-Authenticate: Bearer` challenge and a message
saying what to send.
"""

from __future__ import annotations

import secrets

from fastapi import HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials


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
