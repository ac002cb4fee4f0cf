"""`python -m netem [--schedule FILE]`: the fault injector's REST service.

It serves /api/v1 on MRCF_BIND:MRCF_FAULTS_PORT (defaults: `services.protocol.ports`), joins
the Zenoh fabric at MRCF_ZENOH_ENDPOINT, and needs `Authorization: Bearer $MRCF_API_TOKEN` on
mutating requests when that variable is set (services/protocol/config.py). A bad setting or
schedule file stops it at start with exit status 2 and a message saying what is wrong.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import uvicorn
from pydantic import ValidationError

from netem.main import create_app
from netem.schedule import Schedule, ScheduleError, load_schedule
from services.protocol.config import DeploymentSettings


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m netem", description=__doc__.splitlines()[0])
    p.add_argument(
        "--schedule",
        metavar="FILE",
        type=Path,
        help="YAML or JSON list of {at_s, fault}: faults applied at seconds after mission start",
    )
    args = p.parse_args(argv)
    try:
        settings = DeploymentSettings()
    except ValidationError as exc:
        lines = [f"MRCF_{'_'.join(map(str, e['loc'])).upper()}: {e['msg']}" for e in exc.errors()]
        print("netem: invalid configuration\n  - " + "\n  - ".join(lines), file=sys.stderr)
        return 2
    schedule: Schedule | None = None
    if args.schedule is not None:
        try:
            schedule = load_schedule(args.schedule)
        except ScheduleError as exc:
            print(f"netem: {exc}", file=sys.stderr)
            return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if schedule is not None:
        logging.getLogger("netem").info(
            "schedule %s: %d entries", schedule.source, len(schedule.entries)
        )
    uvicorn.run(create_app(settings, schedule), host=settings.bind, port=settings.faults_port)
    return 0


if __name__ == "__main__":
    sys.exit(main())
