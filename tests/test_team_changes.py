"""Robots that join and retire while a mission runs, in the core and the simulator
(robot_agent/sim/runner.py's rules; issue 21):

1. A robot that joins mid-mission gets to work (its work counts), a robot told to retire
   finishes the role it holds, takes nothing new and leaves (`retired`, not a death),
   and the mission completes with a valid trace, with both strategies, lossless and
   lossy. A join makes the plan strategy no slower here; a plan team that hears of a
   joiner does not take it for dead (no warnings lossless).
2. The validator refuses a role begun by a robot after it left, and work by it.
3. A join of a robot already in the team is refused.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_agent.core.model import RobotSpec
from robot_agent.core.strategy import planner_factory
from robot_agent.sim.runner import SimConfig, run_sim
from services.lab.validator import validate
from services.protocol.mission import load_mission

ROOT = Path(__file__).resolve().parent.parent
MISSION = load_mission(ROOT / "missions" / "construction-9.json").to_spec()
JOINER = RobotSpec.of("r10", ["push", "heavy"], 1.2, (50.0, 50.0))


def _run(strategy: str, seed: int, loss: float, retire: str = "r7"):  # type: ignore[no-untyped-def]
    config = SimConfig(seed=seed, loss=loss, joins=((JOINER, 30),), retires=((retire, 50),))
    return run_sim(MISSION, config, planner=planner_factory(strategy, MISSION.team, MISSION.tasks))


@pytest.mark.parametrize("strategy", ["plan", "paper"])
@pytest.mark.parametrize(("seed", "loss"), [(1, 0.0), (2, 0.3)])
def test_a_robot_joins_and_another_retires(strategy: str, seed: int, loss: float) -> None:
    result = _run(strategy, seed, loss)
    assert result.completed
    assert validate(MISSION, result.trace) == []
    trace = result.trace
    (join,) = [e for e in trace if e["ev"] == "join"]
    assert (join["robot"], join["step"], join["capabilities"]) == ("r10", 30, ["heavy", "push"])
    assert any(e["ev"] == "work" and "r10" in e["counted"] for e in trace)  # it works
    (retire,) = [e for e in trace if e["ev"] == "retire"]
    (left,) = [e for e in trace if e["ev"] == "retired"]
    assert retire["robot"] == left["robot"] == "r7" and left["step"] >= retire["step"] == 50
    held = [e for e in trace if e["ev"] == "role" and e["robot"] == "r7" and e["step"] >= 50]
    begun = {e["task"] for e in held if e["op"] == "begin"}
    ended = {e["task"] for e in held if e["op"] == "end"}
    assert begun <= ended  # whatever it still took up (its own coalition's roles) it ended
    assert not [
        e for e in trace if e["ev"] == "work" and "r7" in e["robots"] and e["step"] > left["step"]
    ]
    assert not [e for e in trace if e["ev"] == "kill"]  # leaving is not a death


def test_a_joiner_is_not_taken_for_dead_and_helps_the_plan() -> None:
    config = SimConfig(seed=1, joins=((JOINER, 30),))
    planner = planner_factory("plan", MISSION.team, MISSION.tasks)
    joined = run_sim(MISSION, config, planner=planner)
    alone = run_sim(MISSION, SimConfig(seed=1), planner=planner)
    assert joined.completed and joined.warnings == 0
    assert joined.steps <= alone.steps


def test_the_validator_refuses_a_robot_acting_after_it_left() -> None:
    result = _run("plan", 1, 0.0)
    trace = list(result.trace)
    i, left = next((i, e) for i, e in enumerate(trace) if e["ev"] == "retired")
    role = {"ev": "role", "step": left["step"], "robot": "r7", "op": "begin"}
    forged = [*trace[: i + 1], role | {"role": "auctioneer", "task": "push_a3"}, *trace[i + 1 :]]
    assert {v.rule for v in validate(MISSION, forged)} == {"retired"}
    work = {"ev": "work", "step": left["step"], "task": "push_a3", "robots": ["r7"]}
    worked = [*trace[: i + 1], work | {"counted": [], "progress": 0}, *trace[i + 1 :]]
    assert "retired" in {v.rule for v in validate(MISSION, worked)}


def test_a_robot_already_in_the_team_cannot_join() -> None:
    twin = RobotSpec.of("r1", ["push"], 1.0, (0.0, 0.0))
    with pytest.raises(ValueError, match="joins twice, or is in the team already"):
        run_sim(MISSION, SimConfig(seed=1, joins=((twin, 10),)))
    with pytest.raises(ValueError, match="unknown robot 'r99'"):
        run_sim(MISSION, SimConfig(seed=1, retires=(("r99", 10),)))
