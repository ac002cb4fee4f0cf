"""Deployment configuration from the environment (MRCF_*), validated up front.

Every field documents its unit and range; a bad value stops the process at start with a
message naming the field, never later in the run. A field `name` is read from the variable
`MRCF_NAME` (`EnvSettings`: keyword arguments win over the environment, then defaults).
pydantic alone does it: pydantic-settings cost each agent 5 MiB of resident memory
(docs/agent-cost.md).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from services.protocol.ports import API_PORT, DEFAULT_ZENOH_ENDPOINT, FAULTS_PORT


class SettingsError(ValueError):
    """A setting out of its range, named by its variable."""


class EnvSettings(BaseModel):
    """Settings validated from the environment: each field from `env_prefix` + its name in
    capitals (MRCF_TICK_S for `tick_s`), unless given as a keyword argument."""

    model_config = ConfigDict(extra="ignore")
    env_prefix: ClassVar[str] = "MRCF_"

    def __init__(self, **given: Any) -> None:
        prefix = type(self).env_prefix
        env = {
            name: os.environ[prefix + name.upper()]
            for name in type(self).model_fields
            if prefix + name.upper() in os.environ
        }
        try:
            super().__init__(**(env | given))
        except ValidationError as exc:
            problems = []
            for e in exc.errors():
                field = str(e["loc"][0]) if e["loc"] else ""
                name = prefix + field.upper() if field in env and field not in given else field
                problems.append(f"{name or type(self).__name__}: {e['msg']}")
            raise SettingsError("; ".join(problems)) from None


class FabricSettings(EnvSettings):
    """How a process joins the Zenoh fabric."""

    # The router's endpoint (clients connect to it; the router listens on it). `tls/` by
    # default; `tcp/` is cleartext, which a deployment's router refuses.
    zenoh_endpoint: str = Field(
        default=DEFAULT_ZENOH_ENDPOINT, pattern=r"^(tls|tcp|udp|quic)/.+:\d+$"
    )
    # "client" for every service but the router; "peer" also works (connects to the router).
    zenoh_mode: Literal["client", "peer"] = "client"
    # Zenoh transport lease in milliseconds: how long a hung process stays "alive". >= 500.
    zenoh_lease_ms: int = Field(default=3000, ge=500, le=60_000)
    # This process's Zenoh credentials, a `zenoh.json` of services/credentials.py
    # ({"user", "password"}), with its TLS files beside it (ca.pem, cert.pem, key.pem);
    # unset: no authentication (an open router, as in tests).
    zenoh_credentials: Path | None = None
    # The project CA's certificate a client verifies the router with, when its credentials
    # have no ca.pem beside them (or it has none: a tap on an open TLS fabric).
    zenoh_root_ca: Path | None = None
    # The router's: the directory with users.txt and acl.json and its TLS files
    # (services/credentials.py); unset: the router lets anyone in (docs/design.md § Who
    # may talk on the fabric).
    zenoh_auth_dir: Path | None = None
    # The router's TLS files (cert.pem, key.pem, ca.pem) when it has no auth directory (an
    # open TLS router, as the testbed's); by default those of MRCF_ZENOH_AUTH_DIR.
    zenoh_tls_dir: Path | None = None
    # The router with an auth directory demands each client's certificate (mutual TLS) and
    # matches its common name as well as its user name. 0: TLS one way, user names only.
    zenoh_mtls: bool = True


class DeploymentSettings(FabricSettings):
    # Coordination tick in seconds (one core step). 0.01 .. 5.
    tick_s: float = Field(default=0.1, gt=0.005, le=5.0)
    # Mission commander HTTP port.
    api_port: int = Field(default=API_PORT, ge=1, le=65535)
    # Fault injector HTTP port.
    faults_port: int = Field(default=FAULTS_PORT, ge=1, le=65535)
    # Bearer token for mutating endpoints; empty means no authentication.
    api_token: str = ""
    # Where services keep their state (SQLite database, traces).
    data_dir: Path = Path("data")
    # Address the HTTP services bind to.
    bind: str = "127.0.0.1"
