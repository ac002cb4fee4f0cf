"""The launch plan as data: one `ServicePlan` per compose service, and what it is made of.

services/devtools/launcher/compose.py builds these from compose.yaml; the launcher
(services/devtools/launcher/up.py) runs them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from services.devtools.launcher.probes import Probe

Condition = Literal["service_started", "service_healthy", "service_completed_successfully"]
CONDITIONS: tuple[Condition, ...] = (
    "service_started",
    "service_healthy",
    "service_completed_successfully",
)
RestartMode = Literal["no", "always", "unless-stopped", "on-failure"]


class ComposeError(ValueError):
    """compose.yaml (or a .env) cannot be turned into a launch plan; the message says why."""


@dataclass(frozen=True, slots=True)
class Dependency:
    service: str
    condition: Condition = "service_started"


@dataclass(frozen=True, slots=True)
class RestartPolicy:
    mode: RestartMode = "no"
    max_retries: int | None = None  # on-failure:N

    def should_restart(self, returncode: int, restarts: int) -> bool:
        if self.mode in ("always", "unless-stopped"):
            return True
        if self.mode == "on-failure":
            return returncode != 0 and (self.max_retries is None or restarts < self.max_retries)
        return False

    def __str__(self) -> str:
        if self.mode == "on-failure" and self.max_retries is not None:
            return f"on-failure:{self.max_retries}"
        return self.mode


@dataclass(frozen=True, slots=True)
class ServicePlan:
    """One compose service as a local process."""

    name: str
    argv: tuple[str, ...]
    # The service's compose environment after interpolation and remapping.
    environment: Mapping[str, str]
    # What the process gets: Options.environ overlaid with `environment`.
    env: Mapping[str, str]
    depends_on: tuple[Dependency, ...]
    restart: RestartPolicy
    probe: Probe
    # (local port, container port) of each published port.
    ports: tuple[tuple[int, int], ...]
    cwd: Path
    log: Path
