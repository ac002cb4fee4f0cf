"""FaultInjector logic with a manual clock and a recording publisher (no fabric, no HTTP)."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest

from netem.docker import Containers, connect
from netem.injector import FaultInjector, UnknownRobots, UnknownRule
from netem.schedule import parse_schedule
from netem.schemas import DelayRequest, DropRequest, KillRequest, PartitionRequest
from services.protocol import keys
from services.protocol.fabric import Received
from services.protocol.faults import FaultRules
from services.protocol.wire import KillOrder, MissionAnnounce, RobotAnnounce, decode, encode

T0 = 1_800_000_000.0


class Clock:
    def __init__(self) -> None:
        self.now = T0

    def __call__(self) -> float:
        return self.now


class Wire:
    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def __call__(self, key: str, payload: bytes) -> None:
        self.sent.append((key, payload))

    def rules(self) -> list[FaultRules]:
        return [decode(FaultRules, p) for k, p in self.sent if k == keys.FAULT_RULES]


def make(schedule: object = None) -> tuple[FaultInjector, Clock, Wire]:
    clock, wire = Clock(), Wire()
    sched = parse_schedule(schedule) if schedule is not None else None
    return FaultInjector(wire, schedule=sched, clock=clock, hostname="here"), clock, wire


def drop(rate: float = 0.5, duration_s: float | None = None) -> DropRequest:
    return DropRequest(type="drop", rate=rate, targets=["*"], duration_s=duration_s)


def mission(state: str, start_at: float, mission_id: str = "m1") -> Received:
    ann = MissionAnnounce(mission_id=mission_id, state=state, start_at=start_at)  # type: ignore[arg-type]
    return Received(keys.MISSION_CURRENT, encode(ann))


def test_every_change_bumps_the_version_and_publishes_the_whole_set() -> None:
    inj, _, wire = make()
    first = inj.add(drop())
    second = inj.add(DelayRequest(type="delay", ms=50, targets=["r1"]))
    assert second.version > first.version > int(T0 * 1000) - 1
    inj.remove(first.id)
    inj.reset()
    published = wire.rules()
    assert [len(r.rules) for r in published] == [1, 2, 1, 0]
    versions = [r.version for r in published]
    assert versions == sorted(set(versions))


def test_a_restarted_injector_supersedes_the_old_version() -> None:
    old, clock, _ = make()
    for _ in range(5):
        old.add(drop())
    clock.now += 1.0
    new = FaultInjector(Wire(), clock=clock)
    assert new.version > old.version


def test_a_restarted_injector_takes_its_rules_back(tmp_path: Path) -> None:
    state = tmp_path / "faults" / "rules.json"
    clock, wire = Clock(), Wire()
    old = FaultInjector(wire, clock=clock, state_path=state)
    kept = old.add(drop(0.3))
    old.add(drop(0.9, duration_s=2.0))
    clock.now += 5.0  # the second rule expires while the injector is down
    new = FaultInjector(Wire(), clock=clock, state_path=state)
    view = new.view()
    assert [r.id for r in view.rules] == [kept.id]
    assert view.version > old.version
    new.remove(kept.id)
    again = FaultInjector(Wire(), clock=clock, state_path=state)
    assert again.view().rules == [] and again.version > new.version


def test_an_unreadable_state_file_starts_empty(tmp_path: Path) -> None:
    state = tmp_path / "rules.json"
    state.write_text("{not json")
    inj = FaultInjector(Wire(), clock=Clock(), state_path=state)
    assert inj.view().rules == []


def test_a_rule_set_not_the_injectors_is_superseded_at_once() -> None:
    inj, clock, wire = make()
    inj.add(drop(0.2))
    own = wire.rules()[-1]
    inj.handle(Received(keys.FAULT_RULES, encode(own)))  # its own re-publication: nothing
    assert len(wire.rules()) == 1 and inj.health().malformed == 0
    forged = FaultRules(version=own.version + 5_000, rules=[])
    inj.handle(Received(keys.FAULT_RULES, encode(forged)))
    answer = wire.rules()[-1]
    assert answer.version > forged.version and answer.rules == own.rules
    assert inj.health().malformed == 1
    # a version far ahead of every clock is not followed (agents refuse it anyway)
    n = len(wire.rules())
    inj.handle(Received(keys.FAULT_RULES, encode(FaultRules(version=10**15, rules=[]))))
    assert len(wire.rules()) == n and inj.health().malformed == 2
    # nor is an older one (agents keep the injector's), and within a second a newer one
    # is answered once, not every time (no war with a second injector)
    clock.now += 1.0
    inj.handle(Received(keys.FAULT_RULES, encode(FaultRules(version=1, rules=[]))))
    assert len(wire.rules()) == n
    newer = FaultRules(version=answer.version + 10, rules=[])
    inj.handle(Received(keys.FAULT_RULES, encode(newer)))
    inj.handle(Received(keys.FAULT_RULES, encode(newer)))
    assert len(wire.rules()) == n + 1 and wire.rules()[-1].version > newer.version


def test_tick_republishes_every_second_without_a_new_version() -> None:
    inj, clock, wire = make()
    inj.add(drop())
    clock.now += 0.5
    inj.tick()
    assert len(wire.rules()) == 1
    clock.now += 0.6
    deadline = inj.tick()
    assert len(wire.rules()) == 2
    assert wire.rules()[0] == wire.rules()[1]
    assert deadline == pytest.approx(clock.now + 1.0)


def test_expired_rules_are_pruned_at_their_deadline() -> None:
    inj, clock, wire = make()
    made = inj.add(drop(duration_s=2.0))
    assert made.expires_at == pytest.approx(T0 + 2.0)
    clock.now += 0.5
    assert inj.tick() == pytest.approx(T0 + 1.0)  # next publication comes first
    clock.now = T0 + 1.2
    assert inj.tick() == pytest.approx(T0 + 2.0)  # then the expiry
    clock.now = T0 + 2.0
    inj.tick()
    assert inj.view().rules == []
    assert wire.rules()[-1].rules == [] and wire.rules()[-1].version > made.version


def test_unknown_rule_and_unknown_kill_target() -> None:
    inj, _, wire = make()
    with pytest.raises(UnknownRule):
        inj.remove("drop-nope")
    with pytest.raises(UnknownRobots, match="ghost"):
        inj.add(KillRequest(type="kill", targets=["ghost"]))
    assert wire.sent == []


def test_kill_of_a_remote_agent_publishes_a_kill_order() -> None:
    inj, _, wire = make()
    ann = RobotAnnounce(id="r3", capabilities=[], speed=1.0, start=(0, 0), pid=77, host="far")
    inj.handle(Received(keys.spec("r3"), encode(ann)))
    made = inj.add(KillRequest(type="kill", targets=["r3"]))
    assert made.kills is not None
    (outcome,) = made.kills
    assert outcome.method == "kill_order" and "'far' is not this host" in outcome.detail
    assert (keys.kill("r3"), encode(KillOrder(robot="r3"))) in wire.sent
    assert inj.view().kills == [outcome]
    assert inj.view().rules == []  # a kill is a record, not a rule


def test_liveliness_alone_makes_a_robot_killable_by_order() -> None:
    inj, _, _ = make()
    inj.handle(Received(keys.alive("r4"), b""))
    assert [(a.id, a.alive) for a in inj.agents()] == [("r4", True)]
    made = inj.add(KillRequest(type="kill", targets=["r4"]))
    assert made.kills and made.kills[0].method == "kill_order"
    assert "no RobotAnnounce" in made.kills[0].detail
    inj.handle(Received(keys.alive("r4"), b"", deleted=True))
    assert [(a.id, a.alive) for a in inj.agents()] == [("r4", False)]


def test_malformed_payloads_are_counted_and_dropped() -> None:
    inj, _, _ = make()
    inj.handle(Received(keys.spec("r1"), b"not json"))
    wrong = RobotAnnounce(id="r2", capabilities=[], speed=1.0, start=(0, 0), pid=1, host="h")
    inj.handle(Received(keys.spec("r1"), encode(wrong)))  # announces another robot
    inj.handle(Received(keys.MISSION_CURRENT, b'{"v": 1}'))
    assert inj.health().malformed == 3
    assert all(a.pid is None for a in inj.agents())


SCHEDULE = [
    {"at_s": 1.0, "fault": {"type": "drop", "rate": 0.2, "targets": ["*"], "duration_s": 2.0}},
    {"at_s": 5.0, "fault": {"type": "partition", "targets": ["r1"]}},
]


def test_schedule_waits_for_a_running_mission_and_applies_on_time() -> None:
    inj, clock, _ = make(SCHEDULE)
    inj.handle(mission("distributing", 0.0))
    clock.now += 10
    inj.tick()
    assert inj.view().rules == []
    start = clock.now + 3.0  # the commander starts step 0 in 3 s
    inj.handle(mission("running", start))
    assert inj.tick() == pytest.approx(start + 1.0)
    clock.now = start + 1.0
    inj.tick()
    (rule,) = inj.view().rules
    assert rule.type == "drop" and rule.created_at == start + 1.0
    assert rule.expires_at == pytest.approx(start + 3.0)
    clock.now = start + 5.5
    inj.tick()
    assert [r.type for r in inj.view().rules] == ["partition"]
    view = inj.view().schedule
    assert view is not None and view.armed and view.mission_id == "m1"
    assert [i.state for i in view.items] == ["applied", "applied"]


def test_late_injector_skips_expired_entries_and_catches_up_the_rest() -> None:
    inj, clock, _ = make(SCHEDULE)
    inj.handle(mission("running", clock.now - 4.0))  # mission started 4 s ago
    inj.tick()
    assert inj.view().rules == []  # the drop was due at 1 s and over at 3 s
    clock.now += 2.0
    inj.tick()
    assert [r.type for r in inj.view().rules] == ["partition"]  # due at 5 s, applied at 6 s
    view = inj.view().schedule
    assert view is not None and [i.state for i in view.items] == ["skipped", "applied"]


def test_mission_end_disarms_and_a_new_run_rearms() -> None:
    inj, clock, _ = make(SCHEDULE)
    inj.handle(mission("running", clock.now))
    clock.now += 1.5
    inj.tick()
    inj.handle(mission("completed", clock.now - 1.5))
    clock.now += 10
    inj.tick()
    view = inj.view().schedule
    assert view is not None and not view.armed
    assert [i.state for i in view.items] == ["applied", "skipped"]
    assert inj.view().rules == []  # the drop expired on its own
    inj.handle(mission("running", clock.now, mission_id="m2"))
    clock.now += 1.0
    inj.tick()
    assert [r.type for r in inj.view().rules] == ["drop"]
    view = inj.view().schedule
    assert view is not None and view.mission_id == "m2"


def test_scheduled_kill_of_an_unknown_robot_fails_and_the_schedule_goes_on() -> None:
    inj, clock, _ = make(
        [
            {"at_s": 0, "fault": {"type": "kill", "targets": ["ghost"]}},
            {"at_s": 0, "fault": {"type": "partition", "targets": ["r1", "r2"]}},
        ]
    )
    inj.handle(mission("running", clock.now))
    inj.tick()
    view = inj.view().schedule
    assert view is not None and [i.state for i in view.items] == ["failed", "applied"]
    assert "ghost" in view.items[0].detail
    assert [r.targets for r in inj.view().rules] == [["r1", "r2"]]


# --------------------------------------------------------------------- the Docker backend


class Engine:
    """A Docker Engine API of one compose project's robot containers (httpx.MockTransport)."""

    def __init__(
        self, robots: tuple[str, ...] = ("r1", "r2", "r3"), homes: dict[str, str] | None = None
    ) -> None:
        self.calls: list[str] = []
        # Each robot's own network (compose's NetworkMode), p_default unless `homes` says.
        self.home = {r: (homes or {}).get(r, "p_default") for r in robots}
        self.networks: dict[str, set[str]] = {r: {self.home[r]} for r in robots}
        self.running = dict.fromkeys(robots, True)
        self.refuse = False

    def info(self, robot: str) -> dict[str, object]:
        return {
            "Id": f"id-{robot}",
            "Name": f"/p-{robot}-1",
            "State": {"Running": self.running[robot], "Pid": 4242},
            "Config": {"Labels": {"mrcf.robot": robot, "com.docker.compose.service": robot}},
            "NetworkSettings": {"Networks": {n: {} for n in self.networks[robot]}},
            "HostConfig": {"NetworkMode": self.home[robot]},
            "Labels": {"mrcf.robot": robot},
        }

    def __call__(self, request: httpx.Request) -> httpx.Response:
        path, method = request.url.path, request.method
        self.calls.append(
            f"{method} {path}" + (f"?{request.url.query.decode()}" * (method == "POST"))
        )
        if self.refuse:
            return httpx.Response(500, json={"message": "engine says no"})
        if path == "/containers/json":
            labels = json.loads(request.url.params["filters"])["label"]
            want = next((lb.split("=")[1] for lb in labels if lb.startswith("mrcf.robot=")), None)
            found = [self.info(r) for r in self.networks if want in (None, r)]
            return httpx.Response(200, json=found)
        robot = path.split("/")[2].removeprefix("id-")
        if path.endswith("/json"):
            return httpx.Response(200, json=self.info(robot))
        if path.endswith("/kill"):
            self.running[robot] = False
            return httpx.Response(204)
        body = json.loads(request.content)
        robot = body["Container"].removeprefix("id-")
        net = path.split("/")[2]
        if path.endswith("/disconnect"):
            self.networks[robot].discard(net)
        else:
            assert body["EndpointConfig"]["Aliases"] == [robot]
            self.networks[robot].add(net)
        return httpx.Response(200)


def with_engine(
    engine: Engine, networks: tuple[str, ...] = ("p_default",)
) -> tuple[FaultInjector, Clock, Wire]:
    clock, wire = Clock(), Wire()
    client = httpx.Client(transport=httpx.MockTransport(engine), base_url="http://docker")
    containers = Containers(client, "p", networks)
    inj = FaultInjector(wire, clock=clock, hostname="here", containers=containers)
    for robot in engine.networks:
        inj.handle(Received(keys.alive(robot), b""))
    return inj, clock, wire


def test_with_docker_a_kill_sigkills_the_robots_container() -> None:
    engine = Engine()
    inj, _, wire = with_engine(engine)
    made = inj.add(KillRequest(type="kill", targets=["r2"]))
    assert made.kills is not None and made.kills[0].method == "docker"
    assert "SIGKILL sent to container p-r2-1" in made.kills[0].detail
    assert "POST /containers/id-r2/kill?signal=SIGKILL" in engine.calls
    assert not engine.running["r2"] and engine.running["r1"]
    assert all(k != keys.kill("r2") for k, _ in wire.sent)


def test_with_docker_a_failed_kill_falls_back_to_a_kill_order() -> None:
    engine = Engine()
    inj, _, wire = with_engine(engine)
    engine.refuse = True
    made = inj.add(KillRequest(type="kill", targets=["r1"]))
    assert made.kills is not None and made.kills[0].method == "kill_order"
    assert (keys.kill("r1"), encode(KillOrder(robot="r1"))) in wire.sent


def test_with_docker_a_partition_cuts_the_containers_until_it_ends() -> None:
    engine = Engine()
    inj, clock, _ = with_engine(engine)
    made = inj.add(PartitionRequest(type="partition", targets=["r1", "r3"], duration_s=15))
    assert made.cuts is not None and [(c.robot, c.action, c.ok) for c in made.cuts] == [
        ("r1", "cut", True),
        ("r3", "cut", True),
    ]
    assert engine.networks == {"r1": set(), "r2": {"p_default"}, "r3": set()}
    assert [r.type for r in inj.view().rules] == ["partition"]  # the agents get it too
    other = inj.add(PartitionRequest(type="partition", targets=["r3"]))
    clock.now += 15.0
    inj.tick()  # the first expires: r1 heals, r3 is still held by the second
    assert engine.networks == {"r1": {"p_default"}, "r2": {"p_default"}, "r3": set()}
    inj.remove(other.id)
    assert all(nets == {"p_default"} for nets in engine.networks.values())


def test_with_docker_reset_heals_and_an_engine_failure_is_reported() -> None:
    engine = Engine()
    inj, _, _ = with_engine(engine)
    inj.add(PartitionRequest(type="partition", targets=["r2"]))
    inj.reset()
    assert engine.networks["r2"] == {"p_default"}
    engine.refuse = True
    made = inj.add(PartitionRequest(type="partition", targets=["r1"]))
    assert made.cuts is not None and not made.cuts[0].ok
    assert "engine says no" in made.cuts[0].detail


def test_with_docker_two_sites_a_robot_keeps_to_its_own_sites_network() -> None:
    """compose.sites.yaml: the injector at site a, r1 there, r6 at site b. A heal (a
    restarted injector's reconcile, the end of a partition) connects a robot only to its
    own network, never r6 to site a; a partition of r6 cuts nothing the injector shares."""
    engine = Engine(("r1", "r6"), homes={"r1": "p_site-a", "r6": "p_site-b"})
    inj, clock, _ = with_engine(engine, ("p_site-a",))
    assert engine.networks == {"r1": {"p_site-a"}, "r6": {"p_site-b"}}
    assert not any("/connect" in c for c in engine.calls)
    made = inj.add(PartitionRequest(type="partition", targets=["r1", "r6"], duration_s=15))
    assert made.cuts is not None and all(c.ok for c in made.cuts)
    assert engine.networks == {"r1": set(), "r6": {"p_site-b"}}
    clock.now += 15.0
    inj.tick()
    assert engine.networks == {"r1": {"p_site-a"}, "r6": {"p_site-b"}}
    inj.reset()
    assert engine.networks == {"r1": {"p_site-a"}, "r6": {"p_site-b"}}


def test_no_engine_no_docker_backend(tmp_path: Path) -> None:
    found = connect(str(tmp_path / "docker.sock"))
    assert found.containers is None and "no Docker engine at" in found.detail
