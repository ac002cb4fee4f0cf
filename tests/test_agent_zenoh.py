"""Robot agents as real processes on a real Zenoh router, with the world service.

No mission commander here: the testbed distributes the mission itself (query/reply with
acks), so these tests pin down the agents' and the world's side of the protocol.
"""

from __future__ import annotations

import json
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

from services import keys
from services.bench_deploy import generated_mission
from services.deploy_trace import merge
from services.mission import load_mission, parse_mission
from services.testbed import ROOT, Testbed, Watch, wait_for
from services.validator import validate

TRIO = ROOT / "tests" / "scenarios" / "missions" / "trio.json"
TICK = 0.05


@pytest.fixture
def bed(tmp_path: Path) -> Iterator[Testbed]:
    b = Testbed(tmp_path)
    try:
        yield b
    finally:
        b.close()


def test_agents_complete_a_mission_and_the_trace_is_valid(bed: Testbed) -> None:
    spec = load_mission(TRIO).to_spec()
    bed.start_team(spec)
    watch = Watch(bed.zsession)
    try:
        bed.distribute_and_start(json.loads(TRIO.read_text()), spec, "m-trio", TICK)
        wait_for("the world to report the mission complete", watch.completed, 60)
        assert {"r1", "r2", "r3"} <= set(watch.robots)
    finally:
        watch.close()
    trace = merge(spec, bed.data / "traces" / "m-trio")
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    assert any(e["ev"] == "role" and e["role"] == "leader" for e in trace)
    assert validate(spec, trace) == []


def test_a_large_team_completes_over_zenoh_with_the_large_team_protocol(bed: Testbed) -> None:
    """12 agents, 80 tasks: targeted statuses with gossip and neighbourhood-scoped task
    broadcasts, filtered by each agent's core (Zenoh delivers every broadcast)."""
    mission = generated_mission(12, 80, seed=3)
    spec = parse_mission(mission).to_spec()
    bed.start_team(spec)
    watch = Watch(bed.zsession)
    try:
        bed.distribute_and_start(mission, spec, "m-large", 0.05)
        wait_for("the world to report the large mission complete", watch.completed, 240, 0.5)
        watch.pump()
    finally:
        watch.close()
    trace = merge(spec, bed.data / "traces" / "m-large")
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    assert validate(spec, trace) == []
    # the agents' cores left out the task broadcasts of tasks far from them
    assert sum(st.ignored for st in watch.robots.values()) > 0


def test_agent_counts_and_drops_garbage_and_exits_cleanly_on_sigterm(bed: Testbed) -> None:
    spec = load_mission(TRIO).to_spec()
    bed.start_team(spec)
    watch = Watch(bed.zsession)
    try:
        bed.distribute_and_start(json.loads(TRIO.read_text()), spec, "m-garbage", TICK)
        broadcast, direct = keys.coord("m-garbage", "r9", None), keys.coord("m-garbage", "r2", "r1")
        for key, payload in [
            (broadcast, b"not json"),
            (broadcast, b'{"v": 1, "kind": "bid", "src": "r9"}'),
            (direct, b'{"v": 99}'),
            # well-formed, but its src contradicts its key: forged, dropped
            (direct, b'{"v":1,"kind":"cancel","src":"r3","task":"find","dst":null}'),
        ]:
            bed.zsession.put(key, payload)

        def counted() -> bool:
            watch.pump()
            st = watch.robots.get("r1")
            return st is not None and st.malformed >= 4

        wait_for("r1 to count the four malformed or forged payloads", counted, 30)
        proc = bed.procs.procs["r1"]
        assert proc.poll() is None, "garbage must never crash an agent"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15) == 0
        wait_for("r1's liveliness token to vanish", lambda: "r1" not in bed.alive(), 15)
    finally:
        watch.close()
