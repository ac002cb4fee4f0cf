"""`python -m mission_commander`: serve the commander with uvicorn.

It listens on MRCF_BIND:MRCF_API_PORT (defaults: `services.protocol.ports`) and joins the
Zenoh fabric at MRCF_ZENOH_ENDPOINT. A bad MRCF_* value stops it at once with a message naming it.
SIGTERM / SIGINT shut it down cleanly (SSE streams end, the session is closed).
"""

from __future__ import annotations

import logging
import sys

import uvicorn
from pydantic import ValidationError

from mission_commander.config import CommanderSettings
from mission_commander.main import create_app


def main() -> int:
    try:
        settings = CommanderSettings()
    except ValidationError as exc:
        print("mission commander: invalid configuration:", file=sys.stderr)
        for err in exc.errors(include_url=False):
            name = "MRCF_" + "_".join(str(p) for p in err["loc"]).upper() if err["loc"] else ""
            given = f" (got {err['input']!r})" if err["loc"] else ""
            print(f"  {name or 'settings'}: {err['msg']}{given}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    uvicorn.run(
        create_app(settings),
        host=settings.bind,
        port=settings.api_port,
        timeout_graceful_shutdown=5,
        log_level="info",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
