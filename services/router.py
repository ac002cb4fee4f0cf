"""`python -m services.router`: a Zenoh router as a Python session in router mode.

It listens on MRCF_ZENOH_ENDPOINT (default `ports.DEFAULT_ZENOH_ENDPOINT`) and runs until SIGTERM or
SIGINT, then closes its session. compose.yaml may use the eclipse/zenoh image instead,
with the same endpoint.
"""

from __future__ import annotations

import signal
import sys
import threading
import types

import zenoh

from services.protocol.config import FabricSettings
from services.protocol.fabric import session_config


def main() -> int:
    settings = FabricSettings()
    stop = threading.Event()

    def _stop(_sig: int, _frame: types.FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    session = zenoh.open(session_config("router", settings.zenoh_endpoint, settings.zenoh_lease_ms))
    try:
        print(f"mrcf router listening on {settings.zenoh_endpoint}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
