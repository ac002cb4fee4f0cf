"""The commander's settings: the deployment's MRCF_* variables plus its own knobs.

Rules:
- Every field has a unit and a range, checked when the process starts
  (services.protocol.config.EnvSettings): a bad MRCF_* value stops the commander with a
  message naming the variable.
- The defaults are the deployment's: a 60 s distribution deadline, retries from 0.2 s
  doubling to 2 s, a 5 s grace before a mission that the live robots can no longer staff
  is declared failed, a mission stalled after 2 s without progress and failed after 8 s
  (docs/commander-notes.md says where these numbers come from). Tests shrink them by
  passing fields to the constructor.
- The settings are read once, when the process starts (`python -m mission_commander`,
  or whoever calls `create_app`), and passed down; nothing reads os.environ later.
- `faults_url` is where the fault injector answers, seen from the commander (the
  dashboard's fault controls go there): MRCF_FAULTS_URL (compose gives
  the `faults` service's URL, `mrcf up` remaps it to its --faults-port), else
  http://MRCF_BIND:MRCF_FAULTS_PORT (127.0.0.1 for a wildcard bind): by default
  services.protocol.ports.DEFAULT_FAULTS_URL.
"""

from __future__ import annotations

from typing import Self

from pydantic import Field, model_validator

from services.protocol.config import DeploymentSettings
from services.protocol.ports import DEFAULT_FAULTS_URL, LOOPBACK
from services.protocol.wire import MAX_PACKAGE


class CommanderSettings(DeploymentSettings):
    # Seconds from the start of a distribution phase until the commander gives up on the
    # targets that have not acknowledged (the mission then fails). 1 .. 3600.
    distribution_deadline_s: float = Field(default=60.0, ge=1.0, le=3600.0)
    # Seconds one query waits for its reply before it counts as lost. 0.05 .. 30.
    query_timeout_s: float = Field(default=1.0, ge=0.05, le=30.0)
    # First retry back-off in seconds; it doubles after every failed attempt. 0.01 .. 10.
    retry_initial_s: float = Field(default=0.2, ge=0.01, le=10.0)
    # Longest back-off between two attempts, in seconds. >= retry_initial_s, <= 60.
    retry_max_s: float = Field(default=2.0, ge=0.01, le=60.0)
    # Seconds between step 0 and the moment the start order is sent. 0.1 .. 60.
    start_delay_s: float = Field(default=1.0, ge=0.1, le=60.0)
    # Seconds a running mission may stay unstaffable by the live team before it fails. 0 .. 600.
    unstaffable_grace_s: float = Field(default=5.0, ge=0.0, le=600.0)
    # Seconds between two MissionAnnounce publications (also sent on every change). 0.1 .. 60.
    announce_period_s: float = Field(default=1.0, ge=0.1, le=60.0)
    # Seconds between two drains of the Zenoh inbox. 0.005 .. 1.
    observe_period_s: float = Field(default=0.05, ge=0.005, le=1.0)
    # Seconds a running mission may go without its world's step advancing, or without a
    # RobotState of it from its team, before it is reported stalled (a warning; it may
    # go on). 0.1 .. 600.
    stall_warn_s: float = Field(default=2.0, ge=0.1, le=600.0)
    # Seconds a stall may last before the mission fails with its reason (the clock never
    # runs while the commander itself is disconnected). >= stall_warn_s, <= 3600.
    stall_fail_s: float = Field(default=8.0, ge=0.1, le=3600.0)
    # Seconds after the commander's start before it judges staffing (the liveliness
    # history is still arriving) and syncs what was in flight from the traces. 0 .. 60.
    startup_settle_s: float = Field(default=2.0, ge=0.0, le=60.0)
    # The fault injector's base URL, seen from the commander (see the module rules).
    faults_url: str = Field(default=DEFAULT_FAULTS_URL, min_length=1, max_length=2048)
    # Largest request body in bytes (a mission upload): larger ones are refused with 413
    # before they are read. The default is what the fabric carries of a mission, the
    # package's MAX_PACKAGE (8 MiB). 1 KiB .. 64 MiB.
    max_body_bytes: int = Field(default=MAX_PACKAGE, ge=1024, le=64 * 1024 * 1024)

    @model_validator(mode="after")
    def _faults_url(self) -> Self:
        if "faults_url" in self.model_fields_set:
            self.faults_url = self.faults_url.strip().rstrip("/")
        else:
            host = LOOPBACK if self.bind in ("0.0.0.0", "::", "[::]") else self.bind
            self.faults_url = f"http://{host}:{self.faults_port}"
        if not self.faults_url.startswith(("http://", "https://")):
            raise ValueError(f"MRCF_FAULTS_URL ({self.faults_url!r}) must be an http(s) URL")
        return self

    @model_validator(mode="after")
    def _backoff_order(self) -> Self:
        if self.retry_max_s < self.retry_initial_s:
            raise ValueError(
                f"MRCF_RETRY_MAX_S ({self.retry_max_s}) must be >= MRCF_RETRY_INITIAL_S"
                f" ({self.retry_initial_s})"
            )
        if self.stall_fail_s < self.stall_warn_s:
            raise ValueError(
                f"MRCF_STALL_FAIL_S ({self.stall_fail_s}) must be >= MRCF_STALL_WARN_S"
                f" ({self.stall_warn_s})"
            )
        return self
