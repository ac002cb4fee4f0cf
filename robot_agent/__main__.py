"""`python -m robot_agent --id r4 --capabilities push --speed 1.0 --start 40,40`

Every flag can also come from the environment: MRCF_ROBOT_ID, MRCF_ROBOT_CAPABILITIES
(comma-separated), MRCF_ROBOT_SPEED (world units per step, > 0), MRCF_ROBOT_START ("x,y").
Fabric and timing settings: MRCF_ZENOH_ENDPOINT, MRCF_ZENOH_MODE, MRCF_DATA_DIR (see
services/protocol/config.py). The tick comes with the mission (the commander's MRCF_TICK_S).
MRCF_AGENT_PROFILE=DIR runs the agent under cProfile and writes DIR/<id>.prof when it
stops (`mrcf bench deploy profile` reads them).
"""

from __future__ import annotations

import argparse
import os
import re
import sys

import robot_agent.lean  # noqa: F401  (first: before anything imports hashlib)
from robot_agent.agent import Agent, install_signal_handlers
from robot_agent.core.model import RobotSpec
from services.protocol.config import DeploymentSettings

ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


def parse_spec(argv: list[str] | None = None) -> RobotSpec:
    env = os.environ.get
    p = argparse.ArgumentParser(prog="python -m robot_agent", description=__doc__.splitlines()[0])
    p.add_argument("--id", default=env("MRCF_ROBOT_ID"))
    p.add_argument("--capabilities", default=env("MRCF_ROBOT_CAPABILITIES", ""))
    p.add_argument("--speed", default=env("MRCF_ROBOT_SPEED", "1.0"))
    p.add_argument("--start", default=env("MRCF_ROBOT_START", "0,0"))
    args = p.parse_args(argv)
    if not args.id or not ID.match(args.id):
        p.error(f"--id (or MRCF_ROBOT_ID) must match {ID.pattern}, got {args.id!r}")
    caps = [c.strip() for c in args.capabilities.split(",") if c.strip()]
    bad = [c for c in caps if not ID.match(c)]
    if bad:
        p.error(f"--capabilities: invalid capability names {bad}")
    try:
        speed = float(args.speed)
    except ValueError:
        p.error(f"--speed must be a number, got {args.speed!r}")
    if not speed > 0 or speed == float("inf"):
        p.error(f"--speed must be > 0, got {speed}")
    try:
        x, y = (float(v) for v in args.start.split(","))
    except ValueError:
        p.error(f"--start must be x,y, got {args.start!r}")
    return RobotSpec(args.id, frozenset(caps), speed, (x, y))


# Zenoh's runtimes start before the first session: an agent has one link, to its router,
# and no Python callbacks, so one worker each for receiving and for the application
# (Zenoh's default for a client is two receivers); the user's own ZENOH_RUNTIME wins.
AGENT_RUNTIME = "(rx: (worker_threads: 1), app: (worker_threads: 1))"


def main(argv: list[str] | None = None) -> int:
    spec = parse_spec(argv)
    os.environ.setdefault("ZENOH_RUNTIME", AGENT_RUNTIME)
    agent = Agent(spec, DeploymentSettings())
    install_signal_handlers(agent)
    print(f"robot agent {spec.id} {sorted(spec.capabilities)} up", flush=True)
    profile_dir = os.environ.get("MRCF_AGENT_PROFILE")
    if not profile_dir:
        agent.serve()
        return 0
    import cProfile

    profiler = cProfile.Profile()
    try:
        profiler.runcall(agent.serve)
    finally:
        os.makedirs(profile_dir, exist_ok=True)
        profiler.dump_stats(os.path.join(profile_dir, f"{spec.id}.prof"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
