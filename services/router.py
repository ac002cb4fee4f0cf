"""`python -m services.router`: a Zenoh router as a Python session in router mode.

It listens on MRCF_ZENOH_ENDPOINT (default `ports.DEFAULT_ZENOH_ENDPOINT`, TLS) and runs
until SIGTERM or SIGINT, then closes its session. With MRCF_ZENOH_AUTH_DIR (the `router`
directory of services/credentials.py) it admits only the users of its users.txt, with
mutual TLS (MRCF_ZENOH_MTLS, on by default) only clients whose certificate the project CA
signed, and enforces the access control of its acl.json (docs/design.md § *Who may talk on
the fabric*); unset, anyone who trusts its certificate (MRCF_ZENOH_TLS_DIR) may connect.
With MRCF_ZENOH_CONNECT (other routers' endpoints, comma-separated) it also links to those
routers, as the `router` principal, and keeps dialling them while they are away: the two
routers of compose.sites.yaml (docs/design.md § Two sites).
compose.yaml may use the eclipse/zenoh image instead, with the same endpoint and the same
files.
"""

from __future__ import annotations

import signal
import sys
import threading
import types

import zenoh

from services.protocol.config import FabricSettings
from services.protocol.fabric import is_tls, session_config


def main() -> int:
    settings = FabricSettings()
    stop = threading.Event()

    def _stop(_sig: int, _frame: types.FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    auth = settings.zenoh_auth_dir
    tls = is_tls(settings.zenoh_endpoint)
    try:
        conf = session_config(
            "router",
            settings.zenoh_endpoints,
            settings.zenoh_lease_ms,
            auth_dir=auth,
            tls_dir=settings.zenoh_tls_dir,
            mtls=settings.zenoh_mtls,
            connect=settings.zenoh_connect_endpoints,
        )
    except ValueError as exc:
        print(
            f"mrcf router: MRCF_ZENOH_AUTH_DIR / MRCF_ZENOH_TLS_DIR / MRCF_ZENOH_CONNECT: {exc}",
            file=sys.stderr,
        )
        return 1
    session = zenoh.open(conf)
    try:
        how = f"users and access control of {auth}" if auth else "no authentication"
        if tls:
            how += ", TLS" + (", client certificates" if auth and settings.zenoh_mtls else "")
        else:
            how += ", cleartext TCP"
        if settings.zenoh_connect:
            how += f"; linked to the routers at {settings.zenoh_connect}"
        print(f"mrcf router listening on {settings.zenoh_endpoint} ({how})", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
