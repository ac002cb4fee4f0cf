"""An agent that may have been taken for dead holds (robot_agent/agent.py, the module
docstring's "Presumed dead, and back"), driven tick by tick without a fabric, on a fake
clock (the agent's `time` module is replaced; everything else is the agent's own code).

The cause of issue 24, reproduced deterministically: the process is stopped past its
lease between two ticks and resumes *inside* a loop iteration, so the first tick it runs
reads the post-pause clock with no loop-level check in between, and the first world
state it then reads is one its socket buffered while it was stopped. It must take no
step (no core step, no Effort, no trace event) until a world state of a step at least
HOLD_SETTLE_S after it resumed says whether it died.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

import robot_agent.agent as agent_module
from robot_agent.agent import HOLD_SETTLE_S, Agent
from robot_agent.core.model import RobotSpec
from services.protocol.config import DeploymentSettings
from services.protocol.mission import load_mission
from services.protocol.wire import (
    Control,
    Effort,
    MissionPackage,
    RosterEntry,
    WorldState,
    decode,
    encode,
)

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "construction-9.json"
TICK = 0.1
START = 1_000_000.0
SETTLE = math.ceil(HOLD_SETTLE_S / TICK)


class Clock:
    """The agent's `time` module: wall and monotonic time that only move when told."""

    def __init__(self) -> None:
        self.now = START

    def time(self) -> float:
        return self.now

    def monotonic(self) -> float:
        return self.now


class Pubs:
    """Publishers that keep what was put."""

    def __init__(self) -> None:
        self.puts: list[tuple[str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.puts.append((key, payload))

    def efforts(self) -> list[Effort]:
        return [decode(Effort, p) for k, p in self.puts if k.endswith("/effort/" + "r1")]


class Coord:
    """A coordination inbox that hears nothing (a lone robot among silent peers)."""

    def drain(self) -> list[Any]:
        return []


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    c = Clock()
    monkeypatch.setattr(agent_module, "time", c)
    return c


def _started_agent(tmp_path: Path) -> Agent:
    team = list(load_mission(MISSION).to_spec().team)
    spec: RobotSpec = next(r for r in team if r.id == "r1")
    agent = Agent(spec, DeploymentSettings(data_dir=tmp_path))
    agent.stop.set()  # its waits return at once: the test moves the clock
    doc = json.loads(MISSION.read_text())
    package = MissionPackage(
        mission_id="m-1",
        mission=doc,
        roster=[RosterEntry.of(r) for r in team],
        tick_s=TICK,
        seed=5,
    )
    assert agent._mission(encode(package)).ok
    assert agent._control(encode(Control(op="start", mission_id="m-1", start_at=START))).ok
    return agent


def _world(step: int, dead: dict[str, int] | None = None) -> WorldState:
    dead = dead or {}
    return WorldState(
        mission="m-1",
        step=step,
        progress={},
        achieved=[],
        dead=sorted(dead),
        dead_incarnations=dead,
    )


def _tick_to(agent: Agent, clock: Clock, pubs: Pubs, step: int, online: bool = True) -> None:
    """Tick every step up to `step`, with a world state of each step (nobody dead)."""
    assert agent.run is not None
    while agent.run.last_step < step:
        clock.now = START + (agent.run.last_step + 1) * TICK + 0.01
        agent.run.world = _world(max(agent.run.last_step, 0))
        agent._tick(agent.run, Coord(), pubs, online)  # type: ignore[arg-type]


def _trace(tmp_path: Path) -> list[dict[str, Any]]:
    path = tmp_path / "traces" / "m-1" / "r1.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _tick_at(agent: Agent, clock: Clock, pubs: Pubs, step: int, world: WorldState) -> None:
    assert agent.run is not None
    clock.now = START + step * TICK + 0.01
    agent.run.world = world
    agent._tick(agent.run, Coord(), pubs, True)  # type: ignore[arg-type]


def test_a_robot_resumed_past_its_lease_takes_no_step_before_a_fresh_world_state(
    tmp_path: Path, clock: Clock
) -> None:
    agent = _started_agent(tmp_path)
    pubs = Pubs()
    _tick_to(agent, clock, pubs, 55)
    run = agent.run
    assert run is not None and run.last_step == 55
    # A lone robot among silent peers opens an auction of its planned task: a role.
    before = _trace(tmp_path)
    assert any(e["ev"] == "role" and e["op"] == "begin" for e in before), before
    efforts_before = len(pubs.efforts())

    resumed = 165  # stopped for 11 s (the lease is 3 s), resumed mid-iteration
    stale = _world(86)  # the last state its socket buffered while it was stopped
    for step in range(resumed, resumed + SETTLE):
        # stale, or fresh but too early for the world to have confirmed the death
        world = stale if step < resumed + 3 else _world(step - 1)
        _tick_at(agent, clock, pubs, step, world)
    assert len(pubs.efforts()) == efforts_before  # no Effort: no work claimed
    assert _trace(tmp_path) == before  # no role begun or ended, no warning

    # The world's state of a step late enough: it took r1 for dead in incarnation 0.
    _tick_at(agent, clock, pubs, resumed + SETTLE, _world(resumed + SETTLE, {"r1": 0}))
    after = _trace(tmp_path)[len(before) :]
    assert run.incarnation == 1 and run.rejoining
    # the roles it held end (recorded at the step it learnt it), nothing begins
    assert all(e["ev"] == "role" and e["op"] == "end" for e in after), after
    assert [e.incarnation for e in pubs.efforts()[efforts_before:]] == [1]  # "I am back"


def test_a_robot_resumed_past_its_lease_and_not_taken_for_dead_goes_on(
    tmp_path: Path, clock: Clock
) -> None:
    agent = _started_agent(tmp_path)
    pubs = Pubs()
    _tick_to(agent, clock, pubs, 55)
    resumed = 165
    for step in range(resumed, resumed + SETTLE):
        _tick_at(agent, clock, pubs, step, _world(step - 1))
    assert max(e.step for e in pubs.efforts()) == 55
    _tick_at(agent, clock, pubs, resumed + SETTLE, _world(resumed + SETTLE))
    assert agent.run is not None and agent.run.incarnation == 0
    assert max(e.step for e in pubs.efforts()) == resumed + SETTLE  # it stepped again


def test_an_offline_robot_holds_until_the_world_has_seen_it_back(
    tmp_path: Path, clock: Clock
) -> None:
    agent = _started_agent(tmp_path)
    pubs = Pubs()
    _tick_to(agent, clock, pubs, 40)
    _tick_to(agent, clock, pubs, 60, online=False)  # its session lost the router
    assert max(e.step for e in pubs.efforts()) == 40
    # back online at step 61: a world state of step 61 is too early to say
    _tick_at(agent, clock, pubs, 61, _world(61))
    assert max(e.step for e in pubs.efforts()) == 40
    back = 61 + SETTLE
    _tick_at(agent, clock, pubs, back, _world(back))
    assert max(e.step for e in pubs.efforts()) == back


def test_ticks_a_little_late_are_no_hold(tmp_path: Path, clock: Clock) -> None:
    agent = _started_agent(tmp_path)
    pubs = Pubs()
    _tick_to(agent, clock, pubs, 10)
    # one second late (a starved process), well under the lease: it steps at once
    _tick_at(agent, clock, pubs, 20, _world(19))
    assert agent.run is not None and agent.run.hold_for_step is None
    assert max(e.step for e in pubs.efforts()) == 20
