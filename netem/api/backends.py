"""`GET /backends`: which fault backends this host offers.

`message` (the agents' drop layer) is always true and is what `POST /faults` uses;
`tc_netem` and `nftables` are the packet-level backends of netem/packet.py, probed once
in a throwaway network namespace on the first request and cached.
"""

from __future__ import annotations

from fastapi import APIRouter

from netem.deps import BackendsDep
from netem.schemas import Backends
from services.protocol.http_limits import GuardedRoute

router = APIRouter(tags=["backends"], route_class=GuardedRoute)


@router.get("/backends")
def backends(found: BackendsDep) -> Backends:
    return Backends(tc_netem=found.tc_netem, nftables=found.nftables)
