"""Health probes: what "healthy" means for a service the launcher runs.

A service's compose file names its probe in `x-mrcf-probe` beside its healthcheck (read by
services/devtools/launcher/compose.py): a TCP connect, an HTTP GET that must answer 2xx, or
"the process has been running for PROCESS_SETTLE_S" (so a process that crashes at start is
not healthy). Here are the probes as data and the one check of each.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

import httpx

PROCESS_SETTLE_S = 1.0  # how long a process must have run to count as up
PROBE_TIMEOUT_S = 1.0  # per connect or GET


@dataclass(frozen=True, slots=True)
class TcpProbe:
    """Healthy once host:port accepts a TCP connection."""

    host: str
    port: int


@dataclass(frozen=True, slots=True)
class HttpProbe:
    """Healthy once a GET of the URL answers 2xx."""

    url: str


@dataclass(frozen=True, slots=True)
class ProcessProbe:
    """Healthy once the process has run PROCESS_SETTLE_S."""


Probe = TcpProbe | HttpProbe | ProcessProbe


def probe_passes(probe: Probe, running_for_s: float) -> bool:
    """Whether `probe` passes now for a process that has been running `running_for_s`."""
    if isinstance(probe, TcpProbe):
        try:
            socket.create_connection((probe.host, probe.port), timeout=PROBE_TIMEOUT_S).close()
        except OSError:
            return False
        return True
    if isinstance(probe, HttpProbe):
        try:
            return httpx.get(probe.url, timeout=PROBE_TIMEOUT_S).is_success
        except httpx.HTTPError:
            return False
    return running_for_s >= PROCESS_SETTLE_S
