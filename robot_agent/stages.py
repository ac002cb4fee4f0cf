"""CPU time of the agent's loop by stage, for `mrcf bench deploy cost`.

`StageClock.mark(stage)` ends the stage running and starts `stage`; the time between two
marks, read from the main thread's own CPU clock (time.thread_time: what the thread
ran, not what it waited), goes to the stage that was running. Off (the default), a mark
is one attribute test. On (`MRCF_AGENT_STAGES=DIR`), the agent writes DIR/<id>.json when
it stops: the seconds per stage and its tick count.
"""

from __future__ import annotations

import json
import os
import time
from collections import defaultdict
from pathlib import Path


class StageClock:
    def __init__(self, out_dir: str | None) -> None:
        self.out_dir = Path(out_dir) if out_dir else None
        self.totals: defaultdict[str, float] = defaultdict(float)
        self._stage: str | None = None
        self._at = 0.0

    @classmethod
    def from_env(cls) -> StageClock:
        return cls(os.environ.get("MRCF_AGENT_STAGES"))

    def mark(self, stage: str) -> None:
        if self.out_dir is None:
            return
        now = time.thread_time()
        if self._stage is not None:
            self.totals[self._stage] += now - self._at
        self._stage, self._at = stage, now

    def write(self, robot: str, ticks: int) -> None:
        if self.out_dir is None:
            return
        self.mark("stopped")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        body = {"robot": robot, "ticks": ticks, "seconds": dict(self.totals)}
        (self.out_dir / f"{robot}.json").write_text(json.dumps(body, indent=1))
