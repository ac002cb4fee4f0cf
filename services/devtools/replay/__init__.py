"""`mrcf replay TRACE`: the operator dashboard over a recorded trace, with play/pause/seek.

A simulated run (`mrcf sim --trace FILE`) or a deployment's trace directory
(DATA_DIR/traces/<mission id>/, merged by services.protocol.deploy_trace.merge) is served with the
mission commander's own dashboard (mission_commander/static/) and an event stream in the
live commander's shapes, so a recorded experiment is watched like a live mission.

The package, one job per module:
- `sources`: loading a trace file or a deployment's trace directory, with its mission,
  roster, tick, seed and (re-simulated) message counters.
- `state`: the replay state at a step (the fold of the trace) as the commander's rows
  (mission_commander/schemas.py).
- `player`: the clock, seek/play/pause and the event stream to the dashboards.
- `app`: the HTTP app and `run` (`mrcf replay`).
"""

from __future__ import annotations

from services.devtools.replay.app import DEFAULT_PORT, ReplayControl, create_app, run
from services.devtools.replay.player import CLOCK_S, LOG_KEEP, SAMPLE_S, Player, Timeline
from services.devtools.replay.sources import (
    DEFAULT_TICK_S,
    Counters,
    ReplayError,
    ReplaySource,
    load_source,
    resimulate,
)
from services.devtools.replay.state import QUIET, WORLD_EVENTS, ReplayState, RobotTrack, streamed

__all__ = [
    "CLOCK_S",
    "DEFAULT_PORT",
    "DEFAULT_TICK_S",
    "LOG_KEEP",
    "QUIET",
    "SAMPLE_S",
    "WORLD_EVENTS",
    "Counters",
    "Player",
    "ReplayControl",
    "ReplayError",
    "ReplaySource",
    "ReplayState",
    "RobotTrack",
    "Timeline",
    "create_app",
    "load_source",
    "resimulate",
    "run",
    "streamed",
]
