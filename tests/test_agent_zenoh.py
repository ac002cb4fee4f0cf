"""Robot agents as real processes on a real Zenoh router, with the world service.

No mission commander here: the testbed distributes the mission itself (query/reply with
acks), so these tests pin down the agents' and the world's side of the protocol.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from robot_agent.core.regions import Regions
from robot_agent.core.tables import MissionTables
from services.devtools.testbed import ROOT, Testbed, Watch, wait_for
from services.lab.bench_deploy import generated_mission
from services.lab.validator import validate
from services.protocol import keys
from services.protocol.deploy_trace import merge
from services.protocol.mission import load_mission, parse_mission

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
        for r in spec.team:  # TLS and all, without OpenSSL (robot_agent/lean.py)
            maps = Path(f"/proc/{bed.procs.procs[r.id].pid}/maps").read_text()
            assert "libcrypto" not in maps, f"{r.id} loaded OpenSSL"
    finally:
        watch.close()
    trace = merge(spec, bed.data / "traces" / "m-trio")
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    assert any(e["ev"] == "role" and e["role"] == "leader" for e in trace)
    assert validate(spec, trace) == []


def test_a_large_team_completes_over_zenoh_with_the_large_team_protocol(bed: Testbed) -> None:
    """12 agents, 80 tasks: targeted statuses with gossip, and task broadcasts put by
    region: Zenoh carries them only to the agents hearing the region, whose cores keep
    those of tasks in their neighbourhood."""
    mission = generated_mission(12, 80, seed=3)
    mission["params"] = {"strategy": "paper"}  # the large-team protocol runs no planner
    spec = parse_mission(mission).to_spec()
    bed.start_team(spec)
    watch = Watch(bed.zsession)
    put = _Tap(bed, "m-large")
    try:
        bed.distribute_and_start(mission, spec, "m-large", 0.05)
        wait_for("the world to report the large mission complete", watch.completed, 240, 0.5)
        watch.pump()
    finally:
        put.close()
        watch.close()
    trace = merge(spec, bed.data / "traces" / "m-large")
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    assert validate(spec, trace) == []
    # task broadcasts went by region, and the agents' cores left out those of far tasks
    assert put.by_region() and not put.plain_broadcasts()
    assert sum(st.ignored for st in watch.robots.values()) > 0


def test_zenoh_carries_a_large_teams_task_broadcasts_only_to_the_agents_hearing_them(
    bed: Testbed,
) -> None:
    """12 agents on 400 tasks (36 regions): each hears the regions near it, so Zenoh
    delivers a task broadcast to far fewer than the 11 other agents (about 40% of them
    on average, measured; a plain broadcast reaches all).
    The run stops after 15 tasks achieved; its trace so far is valid."""
    mission = generated_mission(12, 400, seed=3)
    mission["params"] = {"strategy": "paper"}  # the large-team protocol runs no planner
    spec = parse_mission(mission).to_spec()
    regions = Regions(MissionTables(spec.tasks))
    bed.start_team(spec)
    watch = Watch(bed.zsession)
    put = _Tap(bed, "m-regions")
    try:
        bed.distribute_and_start(mission, spec, "m-regions", 0.05)

        def achieved() -> int:
            watch.pump()
            return len(watch.world.achieved) if watch.world is not None else 0

        wait_for("15 tasks achieved", lambda: achieved() >= 15, 120, 0.2)
        # The tap's count first, then every agent's counters from a later state: the
        # agents may have heard more since, never less.
        region_puts = put.by_region()
        stepped = max(st.step for st in watch.robots.values())

        def states_after() -> bool:
            watch.pump()
            return all(st.step > stepped for st in watch.robots.values())

        wait_for("every agent's state after the count", states_after, 30, 0.1)
        states = dict(watch.robots)
    finally:
        put.close()
        watch.close()
    assert len(states) == 12
    # A message put to k regions (a completion concerning k regions) is one message.
    messages = 0.0
    for _, payload in region_puts:
        msg = json.loads(payload)
        messages += 1 / len(regions.of_broadcast(msg["task"], msg["kind"] == "achieved"))
    heard = sum(st.region_received for st in states.values())
    assert messages > 100
    assert 0 < heard < 0.6 * 11 * messages, (heard, messages)
    bed.procs.close()  # stop the agents and the world: no trace is read half written
    trace = merge(spec, bed.data / "traces" / "m-regions")
    assert [v for v in validate(spec, trace) if v.rule != "complete"] == []


class _Tap:
    """Everything put on a mission's coordination keys, as (key, payload), in order."""

    def __init__(self, bed: Testbed, mission_id: str) -> None:
        self.put: list[tuple[str, bytes]] = []
        self._sub = bed.zsession.declare_subscriber(
            keys.coord_all(mission_id),
            lambda s: self.put.append((str(s.key_expr), s.payload.to_bytes())),
        )

    def by_region(self) -> list[tuple[str, bytes]]:
        return [(k, p) for k, p in self.put if len(k.split("/")) == 6]

    def plain_broadcasts(self) -> list[tuple[str, bytes]]:
        return [(k, p) for k, p in self.put if k.endswith(f"/{keys.BROADCAST}")]

    def directed(self) -> list[tuple[str, bytes]]:
        return [(k, p) for k, p in self.put if len(k.split("/")) == 5]

    def close(self) -> None:
        self._sub.undeclare()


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


def test_the_agents_hashes_work_without_openssl() -> None:
    """robot_agent/lean.py keeps OpenSSL out; hashlib and hmac fall back to CPython's
    built-in hashes, with the same digests."""
    digests = (
        "import hashlib, hmac, random\n"
        "print(hashlib.sha256(b'mrcf').hexdigest(), hmac.new(b'k', b'm', 'sha256').hexdigest(),"
        " random.Random('netem:1:r1').random())"
    )
    lean = "import sys, robot_agent.lean, robot_agent.agent\n"
    lean += "assert sys.modules['_hashlib'] is None\n"
    plain = "import sys, robot_agent.agent\nassert sys.modules['_hashlib']\n"
    out = [
        subprocess.run(
            [sys.executable, "-c", head + digests], capture_output=True, text=True, cwd=ROOT
        )
        for head in (lean, plain)
    ]
    assert [o.returncode for o in out] == [0, 0], [o.stderr for o in out]
    assert out[0].stdout == out[1].stdout
