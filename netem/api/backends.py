"""`GET /backends`: which fault backends this host offers.

`message` (the agents' drop layer) is always true and is what `POST /faults` uses;
`tc_netem` and `nftables` are the packet-level backends of netem/packet.py, probed once
in a throwaway network namespace on the first request and cached. `kill` and `partition`
name the active backend of each ("docker" when the injector runs in a compose project
with the engine's socket, netem/docker.py; else "local" and "message"), and `docker`
says which project and socket, or why there is no Docker backend.
"""

from __future__ import annotations

from fastapi import APIRouter, Request

from netem.deps import BackendsDep
from netem.docker import Found
from netem.schemas import Backends
from services.protocol.http_limits import GuardedRoute

router = APIRouter(tags=["backends"], route_class=GuardedRoute)


@router.get("/backends")
def backends(found: BackendsDep, request: Request) -> Backends:
    dock: Found = request.app.state.docker
    on = dock.containers is not None
    return Backends(
        tc_netem=found.tc_netem,
        nftables=found.nftables,
        kill="docker" if on else "local",
        partition="docker" if on else "message",
        docker=dock.detail,
    )
