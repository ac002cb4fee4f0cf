"""Deployment configuration from the environment (MRCF_*), validated up front.

Every field documents its unit and range; a bad value stops the process at start with a
message naming the field, never later in the run. A field `name` is read from the variable
`MRCF_NAME` (`EnvSettings`: keyword arguments win over the environment, then defaults).
pydantic alone does it: pydantic-settings cost each agent 5 MiB of resident memory
(docs/agent-cost.md).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from services.protocol.ports import API_PORT, DEFAULT_ZENOH_ENDPOINT, FAULTS_PORT


class SettingsError(ValueError):
    """A setting out of its range, named by its variable."""


ENDPOINT = re.compile(r"(tls|tcp|udp|quic)/[^,\s]+:\d+")


def parse_endpoints(value: str) -> list[str]:
    """The Zenoh endpoints of `value`: one (`tls/router:PORT`) or several, comma-separated
    (spaces around the commas allowed), each `PROTOCOL/HOST:PORT`, none twice, all TLS or
    none (a client verifies every router alike). ValueError says which item is wrong."""
    items = [item.strip() for item in value.split(",")]
    if not value.strip() or any(not item for item in items):
        raise ValueError(f"{value!r}: an endpoint, or endpoints separated by commas")
    for item in items:
        if not ENDPOINT.fullmatch(item):
            raise ValueError(f"{item!r}: not an endpoint PROTOCOL/HOST:PORT (tls, tcp, udp, quic)")
    if len(set(items)) != len(items):
        raise ValueError(f"{value!r}: an endpoint listed twice")
    if len({item.startswith("tls/") for item in items}) > 1:
        raise ValueError(f"{value!r}: mixes tls/ and other endpoints (all TLS or none)")
    return items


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
    # default; `tcp/` is cleartext, which a deployment's router refuses. A client may list
    # several routers, comma-separated, its own site's first (`tls/router-a:PORT,
    # tls/router-b:PORT`): it connects to the first that answers and fails over to another
    # when its link drops (docs/design.md § Two sites). All TLS or none.
    zenoh_endpoint: str = DEFAULT_ZENOH_ENDPOINT
    # A router's: the other routers it connects to (comma-separated endpoints, as
    # zenoh_endpoint), the links of a two-site fabric; empty: none.
    zenoh_connect: str = ""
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

    @field_validator("zenoh_endpoint")
    @classmethod
    def _endpoint_list(cls, value: str) -> str:
        return ",".join(parse_endpoints(value))

    @field_validator("zenoh_connect")
    @classmethod
    def _connect_list(cls, value: str) -> str:
        return ",".join(parse_endpoints(value)) if value.strip() else ""

    @property
    def zenoh_endpoints(self) -> list[str]:
        """zenoh_endpoint as a list (one item unless several routers are listed)."""
        return parse_endpoints(self.zenoh_endpoint)

    @property
    def zenoh_connect_endpoints(self) -> list[str]:
        return parse_endpoints(self.zenoh_connect) if self.zenoh_connect else []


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
