"""Paused robots on a real `mrcf up` deployment (issue 24): a robot whose process is
SIGSTOPped past its lease is taken for dead by the world; once SIGCONTed it must not
begin a role, bid or work before the world revives it, and nothing it wrote may be
missing from the commander's event log.

1. The schedule that broke it (a held-out `mrcf chaos` run): r8 SIGKILLed at 2.5 s, then
   r1's process group SIGSTOPped at 5.6 s for 10.9 s. Before the fix, r1 stepped on the
   clock it read after SIGCONT, or on a world state its socket had buffered while it was
   stopped, and began an auction at the step it resumed (`dead_robot` and `role` in the
   validator), and the events it published while its session was down never reached the
   commander.
2. Pauses across the mission's life: 2 to 20 s, starting at the mission's start, a third
   and two thirds of its expected duration, of whoever leads, is a member or auctions at
   that moment (chaos's role targets). A pause under the lease takes nobody for dead; a
   longer one is a `kill` and a `revive` of that robot in the world's trace, also when it
   outlasts the mission: the run resumes it after the mission's end and waits for it.
3. A pause that outlasts the mission (issue 23: seed 4245's r2, reported lost, "never
   back"): SIGCONTed after the mission's end, the robot comes back (alive at the
   commander and stepping, revived by the world after its `end`), and the run says so in
   its fault's `came_back` and `back_after_resume_s` instead of counting it lost.

Each run is one chaos run (services/devtools/chaos/run.py: a fresh deployment, the
mission with the run's seed, the trace merged and validated, the event log compared with
every robot's trace); it must complete with no violation and nothing lost.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from services.devtools.chaos.run import BACK_WAIT_S, ROLE_WAIT_S, Config, _Run
from services.devtools.chaos.schedule import Fault, expected_duration_s
from services.devtools.testbed import ROOT
from services.protocol.config import DeploymentSettings
from services.protocol.mission import load_mission

MISSION = ROOT / "missions" / "construction-9.json"
TICK_S = 0.1
SEED = 3
LEASE_S = DeploymentSettings().zenoh_lease_ms / 1000


def _run(tmp_path: Path, schedule: tuple[Fault, ...]) -> dict[str, Any]:
    body = json.loads(MISSION.read_text())
    robots = [r["id"] for r in body["team"]]
    config = Config(mission=MISSION, out=tmp_path, tick=TICK_S, timeout_s=150.0)
    return _Run(config, SEED, schedule, tmp_path / "run", body, robots).execute()


def _world(result: dict[str, Any]) -> list[dict[str, Any]]:
    path = Path(result["trace_dir"]) / "world.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _clean(result: dict[str, Any]) -> None:
    assert result["completed"], result["reason"]
    assert result["trace_checked"], result["reason"]
    assert result["violations"] == [], result["violations"]
    assert result["lost"] == [], result["lost"]
    assert result["leftovers"] == []
    for f in result["faults"]:
        assert f["error"] is None and f["applied_at_s"] is not None, f
        if f["kind"] == "robot_stop":  # resumed, during the mission or after it, and back
            assert f["came_back"] is True, f
            assert 0 <= f["back_after_resume_s"] < BACK_WAIT_S, f


def test_a_kill_then_an_11_s_pause_of_another_robot(tmp_path: Path) -> None:
    schedule = (Fault("robot_kill", "r8", 2.5), Fault("robot_stop", "r1", 5.6, 10.9))
    result = _run(tmp_path, schedule)
    _clean(result)
    world = _world(result)
    kills = [e for e in world if e["ev"] == "kill" and e["robot"] == "r1"]
    revives = [e for e in world if e["ev"] == "revive" and e["robot"] == "r1"]
    # r1 was taken for dead while stopped, and came back as its next incarnation
    assert len(kills) == 1 and len(revives) == 1, (kills, revives)
    assert kills[0]["step"] < revives[0]["step"]


def _held(trace: Path, role: str) -> set[int]:
    """The steps at which the robot of `trace` held `role`."""
    steps: set[int] = set()
    began: int | None = None
    for line in trace.read_text().splitlines():
        e = json.loads(line)
        if e.get("ev") != "role" or e.get("role") != role:
            continue
        if e["op"] == "begin":
            began = int(e["step"])
        elif began is not None:
            steps |= set(range(began, int(e["step"]) + 1))
            began = None
    if began is not None:
        steps |= set(range(began, began + 10_000))
    return steps


def _duration_s() -> float:
    spec = load_mission(MISSION).to_spec()
    return expected_duration_s(spec, SEED, TICK_S)


EARLY_S = 1.0
assert EARLY_S < ROLE_WAIT_S

# (role, third of the mission it starts at, seconds): every role at every third, and
# every role paused for short (under the lease), middle and long stretches.
PAUSES = [
    ("leader", 0, 11.0),
    ("leader", 1, 20.0),
    ("leader", 2, 2.0),
    ("member", 0, 2.0),
    ("member", 1, 11.0),
    ("member", 2, 20.0),
    ("auctioneer", 0, 20.0),
    ("auctioneer", 1, 2.0),
    ("auctioneer", 2, 11.0),
]


@pytest.mark.parametrize(("role", "third", "pause_s"), PAUSES)
def test_a_pause_of_a_role_holder(role: str, third: int, pause_s: float, tmp_path: Path) -> None:
    # The fault is due EARLY_S before its third and waits up to ROLE_WAIT_S for a holder:
    # the simulated mission's last auction begins at two thirds (step 75 of 112), and the
    # deployment's may begin a little before or after it.
    at = max(0.3, round(third * _duration_s() / 3 - (EARLY_S if third else 0.0), 1))
    result = _run(tmp_path, (Fault("robot_stop", f"@{role}", at, pause_s),))
    _clean(result)
    (fault,) = result["faults"]
    robot = fault["robot"]
    # It held the role when the commander showed it (a state publication and a poll ago),
    # give or take a step: the run's clock and the robot's step meet at a tick boundary
    # (CI once saw a robot shown as member at 7.5 s whose trace begins the role at 76).
    paused = round(fault["applied_at_s"] / TICK_S)
    held = _held(Path(result["trace_dir"]) / f"{robot}.jsonl", role)
    assert any(paused - 10 <= s <= paused + 2 for s in held), (paused, held)
    deaths = [e for e in _world(result) if e["ev"] in ("kill", "revive") and e["robot"] == robot]
    if pause_s < LEASE_S:
        assert deaths == [], deaths  # under the lease: nobody took it for dead
    else:
        assert [e["ev"] for e in deaths] == ["kill", "revive"], deaths  # dead, then back
    if fault["resumed_after_mission"] and deaths:
        # still stopped at the end: resumed after it, and revived after the world's end
        (end,) = [e for e in _world(result) if e["ev"] == "end"]
        assert deaths[-1]["step"] >= end["step"], (deaths, end)


def test_a_pause_that_outlasts_the_mission_comes_back_after_it(tmp_path: Path) -> None:
    result = _run(tmp_path, (Fault("robot_stop", "r2", 4.4, 120.0),))
    _clean(result)  # nothing lost, and r2 back (came_back)
    (fault,) = result["faults"]
    assert fault["resumed_after_mission"] is True, fault
    assert fault["ended_at_s"] >= result["timings_s"]["mission"], fault
    assert "SIGCONT at the mission's end" in fault["method"], fault
    world = _world(result)
    deaths = [e for e in world if e["ev"] in ("kill", "revive") and e["robot"] == "r2"]
    assert [e["ev"] for e in deaths] == ["kill", "revive"], deaths
    (end,) = [e for e in world if e["ev"] == "end"]
    assert deaths[0]["step"] < end["step"] <= deaths[1]["step"], (deaths, end)
