"""An agent's mission handling (robot_agent/agent.py `_mission`), without a fabric: the
package it is given decides its core's planner, by the mission's `params.strategy`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from robot_agent.agent import Agent
from robot_agent.core.domains.mrta import MrtaPlanner
from robot_agent.core.model import RobotSpec
from services.protocol.config import DeploymentSettings
from services.protocol.mission import load_mission
from services.protocol.wire import MissionPackage, RosterEntry, encode

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "construction-9.json"


def _package(params: dict[str, Any], roster: list[RobotSpec]) -> bytes:
    doc = json.loads(MISSION.read_text())
    doc.pop("team")  # as uploaded without one: the roster is the team
    doc["params"] = params
    entries = [RosterEntry.of(r) for r in roster]
    return encode(MissionPackage(mission_id="m-1", mission=doc, roster=entries, tick_s=0.1))


def _agent(spec: RobotSpec, tmp_path: Path) -> Agent:
    return Agent(spec, DeploymentSettings(data_dir=tmp_path))


@pytest.mark.parametrize("params", [{}, {"strategy": "plan"}])
def test_the_agent_plans_over_the_roster_by_default_and_for_plan(
    params: dict[str, Any], tmp_path: Path
) -> None:
    team = list(load_mission(MISSION).to_spec().team)
    roster = team[:-1]  # the live robots: r9 is not among them
    agents = [_agent(r, tmp_path) for r in roster[:2]]
    planners = []
    for agent in agents:
        assert agent._mission(_package(params, roster)).ok
        assert agent.run is not None
        planner = agent.run.core.planner
        assert isinstance(planner, MrtaPlanner)
        assert planner.me == agent.spec.id
        assert planner.team == tuple(sorted(r.id for r in roster))
        planners.append(planner)
    assert planners[0] is not planners[1]


def test_the_paper_strategy_runs_no_planner(tmp_path: Path) -> None:
    team = list(load_mission(MISSION).to_spec().team)
    agent = _agent(team[0], tmp_path)
    assert agent._mission(_package({"strategy": "paper"}, team)).ok
    assert agent.run is not None and agent.run.core.planner is None


def test_a_new_incarnation_gets_a_planner_of_its_own(tmp_path: Path) -> None:
    team = list(load_mission(MISSION).to_spec().team)
    agent = _agent(team[0], tmp_path)
    assert agent._mission(_package({}, team)).ok
    assert agent.run is not None
    first = agent.run.core.planner
    agent._reincarnate(agent.run, None)  # type: ignore[arg-type]  # no role: nothing to publish
    second = agent.run.core.planner
    assert isinstance(second, MrtaPlanner) and second is not first


def test_a_bad_strategy_in_the_package_is_refused(tmp_path: Path) -> None:
    team = list(load_mission(MISSION).to_spec().team)
    ack = _agent(team[0], tmp_path)._mission(_package({"strategy": "greedy"}, team))
    assert not ack.ok and "params.strategy" in ack.detail


def test_a_mission_the_planner_cannot_plan_is_refused_not_a_crash(tmp_path: Path) -> None:
    team = list(load_mission(MISSION).to_spec().team)
    agent = _agent(team[0], tmp_path)
    far = [RobotSpec(r.id, r.capabilities, r.speed, (-1e308, -1e308)) for r in team]
    doc = json.loads(MISSION.read_text())
    doc.pop("team")
    for t in doc["tasks"]:
        t["location"] = [1e308, 1e308]
    entries = [RosterEntry.of(r) for r in far]
    payload = encode(MissionPackage(mission_id="m-far", mission=doc, roster=entries, tick_s=0.1))
    try:
        ack = agent._mission(payload)
    except (ArithmeticError, ValueError) as exc:  # pragma: no cover - the failure this guards
        pytest.fail(f"the agent raised {exc!r}")
    if not ack.ok:  # the planner could not plan it (an overflow): a nack naming the strategy
        assert "plan strategy cannot plan it" in ack.detail and agent.run is None


def test_a_newer_package_of_the_running_mission_revises_the_core(tmp_path: Path) -> None:
    """docs/design.md § "Missions that change": a newer version is taken at the next
    tick (an older or equal one is acked and ignored) and echoed in the RobotState."""
    from robot_agent.core.messages import Revision

    team = list(load_mission(MISSION).to_spec().team)
    agent = _agent(team[0], tmp_path)
    assert agent._mission(_package({"strategy": "paper"}, team)).ok
    run = agent.run
    assert run is not None
    doc = json.loads(MISSION.read_text())
    doc.pop("team")
    doc["params"] = {"strategy": "paper"}
    extra = {"id": "extra", "kind": "push", "reqcap": ["push"], "reqno": 1}
    doc["tasks"].append(extra | {"location": [1, 1], "work": 2, "release": 7})
    entries = [RosterEntry.of(r) for r in team]
    newer = MissionPackage(mission_id="m-1", mission=doc, roster=entries, tick_s=0.1, version=2)
    assert agent._mission(encode(newer)).ok and run.package.version == 2
    older = newer.model_copy(update={"version": 1})
    assert agent._mission(encode(older)).ok and run.package.version == 2  # ignored
    assert agent._state(run, [], 0).mission_version == 2
    # the arrival is known from step 7: the core's revisions follow the release epoch
    epochs = [run.arrivals.epoch(s) for s in (0, 6, 7, 100)]
    assert epochs == [0, 0, 1, 1]
    tables = run.arrivals.tables_at(7)
    run.core.step(7, [Revision(1, tables)])
    assert "extra" in run.core.tasks and run.core.version == 1
