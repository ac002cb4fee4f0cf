"""The agent's stage clock (robot_agent/stages.py): CPU between marks goes to the stage
that was running; off, it records nothing."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from robot_agent.stages import StageClock


def test_time_between_marks_goes_to_the_running_stage(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock_values = iter([1.0, 1.5, 1.7, 2.7, 3.0])
    monkeypatch.setattr(time, "thread_time", lambda: next(clock_values))
    clock = StageClock(str(tmp_path))
    clock.mark("core step")  # 1.0
    clock.mark("idle")  # 1.5: core step 0.5
    clock.mark("core step")  # 1.7: idle 0.2
    clock.mark("idle")  # 2.7: core step 1.0 more
    clock.write("r1", ticks=2)  # 3.0: idle 0.3 more
    body = json.loads((tmp_path / "r1.json").read_text())
    assert body["ticks"] == 2
    assert body["seconds"] == pytest.approx({"core step": 1.5, "idle": 0.5})


def test_off_it_records_nothing(tmp_path: Path) -> None:
    clock = StageClock(None)
    clock.mark("core step")
    clock.write("r1", ticks=1)
    assert not clock.totals and not list(tmp_path.iterdir())
