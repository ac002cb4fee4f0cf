"""Every receive handler of every service, fed hostile payloads without a Zenoh session.

tests/test_wire_fuzz.py proves the decoders raise nothing but WireError; this proves the
handlers behind them catch it and count it, and that what does decode (valid-looking
packages, controls, rule sets) breaks nothing after the decoder either:

- the agent (robot_agent/agent.py): `_handle_control_plane` on the fault rules, its kill
  key and the world state; `_mission` and `_control` (the queries' payloads);
  `_coordination_in` on its coordination keys; a mission that decodes but is hostile
  inside, and valid missions with extreme numbers, up to a few ticks;
- the world (services/world.py): `_answer` to mission and control queries, and the
  efforts its `_tick` drains;
- the commander's fleet view (mission_commander/fleet.py): `Fleet.apply` on every key
  it subscribes to;
- the fault injector (netem/injector.py): `handle` on the rules, the mission
  announcement and the robots' specs.

Each counts the payloads it refuses (`malformed`; the world has no such counter: there
its state must stay as it was). Cases run per handler are written at the end.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, cast
from unittest import mock

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission_commander.fleet import Fleet, Tally
from netem.injector import FaultInjector
from robot_agent.agent import Agent
from robot_agent.core.model import RobotSpec
from services.protocol import keys
from services.protocol.config import DeploymentSettings
from services.protocol.fabric import ChannelInbox, Publishers, Received
from services.protocol.faults import FaultRules
from services.protocol.mission import MissionError, parse_mission
from services.protocol.wire import (
    Ack,
    AgentEvents,
    Control,
    Effort,
    KillOrder,
    MissionAnnounce,
    MissionPackage,
    RobotAnnounce,
    RobotState,
    RosterEntry,
    WireModel,
    WorldEvents,
    WorldState,
    decode,
    decode_message,
    encode,
    encode_message,
)
from services.world import WorldService
from tests.test_wire_fuzz import (
    CORE_EXAMPLES,
    FUZZ,
    HOSTILE,
    HOSTILE_NAMES,
    MISSION,
    MODEL_EXAMPLES,
    ROSTER,
    envelopes,
    hostile_missions,
    json_mutated,
    mutated,
    refused,
    report_cases,
)

CASES: Counter[str] = Counter()
MISSION_ID = "m-1"
SPEC = RobotSpec("r1", frozenset({"sense", "lift"}), 1.5, (0.0, 0.0))
PACKAGE = MissionPackage(mission_id=MISSION_ID, mission=MISSION, roster=ROSTER, tick_s=0.1)


@pytest.fixture(scope="module", autouse=True)
def _report_cases(request: pytest.FixtureRequest) -> Iterator[None]:
    yield
    report_cases(request, "test_handler_fuzz: cases run per handler, zero crashes", CASES)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("handler-fuzz")


def payloads(model: type[WireModel], extra: list[bytes] | None = None) -> st.SearchStrategy[bytes]:
    """What a handler of `model`'s key may receive: anything, message-like objects, and
    mutations of valid payloads (the model's own example and `extra`)."""
    valid = [encode(MODEL_EXAMPLES[model]), *(extra or [])]
    return st.one_of(
        st.binary(max_size=400), envelopes(), mutated(valid), json_mutated(valid), st.just(valid[0])
    )


def refuses(model: type[WireModel], data: bytes) -> bool:
    """Whether `decode(model, data)` refuses `data` (with a WireError, nothing else)."""
    return refused(lambda d: decode(model, d), data)


class Killed(Exception):
    """What the patched os.kill raises instead of killing the test process."""


def _no_kill(pid: int, sig: int) -> None:
    raise Killed(f"SIGKILL {pid}")


class FakeInbox:
    """What a handler drains: samples queued by the test (a ChannelInbox's drain)."""

    def __init__(self, items: list[Received] | None = None) -> None:
        self.items = list(items or [])

    def drain(self) -> Iterator[Received]:
        items, self.items = self.items, []
        yield from items

    def subscribe(self, key_expr: str) -> None:
        pass

    def unsubscribe(self, key_expr: str) -> None:
        pass


class FakePubs:
    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.sent.append((key, payload))


class FakePayload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class FakeQuery:
    """A Zenoh query as a queryable's handler sees it: payload, key, reply."""

    def __init__(self, key: str, data: bytes | None) -> None:
        self.key_expr = key
        self.payload = FakePayload(data) if data is not None else None
        self.replies: list[bytes] = []

    def reply(self, key: str, payload: bytes) -> None:
        self.replies.append(payload)


# --------------------------------------------------------------------- the agent


def started_agent(data_dir: Path) -> Agent:
    """An agent holding PACKAGE, started a few ticks ago."""
    agent = Agent(SPEC, DeploymentSettings(data_dir=data_dir))
    assert agent._mission(encode(PACKAGE)).ok
    start = Control(op="start", mission_id=MISSION_ID, start_at=time.time() - 0.35)
    assert agent._control(encode(start)).ok
    return agent


def _control_plane(agent: Agent, key: str, payload: bytes) -> int:
    """The malformed count `_handle_control_plane(key, payload)` added."""
    before = agent.counters.malformed
    with mock.patch("robot_agent.agent.os.kill", _no_kill):
        try:
            agent._handle_control_plane(key, payload)
        except Killed:
            assert key == keys.kill(SPEC.id) and not refused(
                lambda d: decode(KillOrder, d), payload
            )
    return agent.counters.malformed - before


_AGENTS: dict[Path, Agent] = {}  # one agent for all the examples of a test
CONTROL_PLANE: list[tuple[str, type[WireModel]]] = [
    (keys.FAULT_RULES, FaultRules),
    (keys.kill(SPEC.id), KillOrder),
    (keys.WORLD_STATE, WorldState),
]


@pytest.mark.parametrize(("name", "data"), HOSTILE, ids=HOSTILE_NAMES)
def test_the_agent_counts_and_drops_the_corpus_on_every_key(
    data_dir: Path, name: str, data: bytes
) -> None:
    agent = started_agent(data_dir)
    run = agent.run
    assert run is not None
    rules, world = agent.drop.rules, run.world
    for key, model in CONTROL_PLANE:
        CASES[f"agent._handle_control_plane({model.__name__})"] += 1
        assert _control_plane(agent, key, data) == 1, (key, name)
    assert agent.drop.rules is rules and run.world is world

    CASES["agent._mission"] += 1
    ack = agent._mission(data)
    assert not ack.ok and ack.mission_id == "unknown" and agent.run is run

    CASES["agent._control"] += 1
    ack = agent._control(data)
    assert not ack.ok and agent.run is run and run.start_at is not None

    CASES["agent._coordination_in"] += 1
    before = agent.counters.malformed
    inbox = FakeInbox([Received(keys.coord(MISSION_ID, "r2", None), data)])
    assert agent._coordination_in(cast(ChannelInbox, inbox), run, time.time()) == []
    assert agent.counters.malformed == before + 1
    # ... and the tick that drains them goes on
    agent._tick(run, cast(ChannelInbox, FakeInbox()), cast(Publishers, FakePubs()), True)
    assert agent.counters.malformed >= before + 1


@settings(FUZZ, max_examples=150)
@given(st.data())
def test_the_agent_control_plane_survives_generated_payloads(
    data_dir: Path, data: st.DataObject
) -> None:
    agent = _AGENTS.get(data_dir) or _AGENTS.setdefault(data_dir, started_agent(data_dir))
    for key, model in CONTROL_PLANE:
        payload = data.draw(payloads(model), label=model.__name__)
        CASES[f"agent._handle_control_plane({model.__name__})"] += 1
        added = _control_plane(agent, key, payload)
        # a kill order naming another robot is refused too
        foreign = model is KillOrder and not refuses(model, payload)
        foreign = foreign and decode(KillOrder, payload).robot != SPEC.id
        assert added == int(refuses(model, payload) or foreign)


@settings(FUZZ, max_examples=300)
@given(payloads(MissionPackage))
def test_the_agent_answers_every_mission_query_with_an_ack(data_dir: Path, payload: bytes) -> None:
    agent = started_agent(data_dir)
    run, before = agent.run, agent.counters.malformed
    CASES["agent._mission"] += 1
    ack = agent._mission(payload)
    assert isinstance(ack, Ack) and decode(Ack, encode(ack)) == ack
    if refuses(MissionPackage, payload):
        assert agent.counters.malformed == before + 1 and agent.run is run
    elif agent.run is not run:  # a new mission, taken: its figures start from zero
        assert ack.ok and agent.counters.malformed == 0
    else:
        assert agent.counters.malformed == before


@settings(FUZZ, max_examples=250)
@given(hostile_missions())
def test_a_package_whose_mission_is_hostile_is_refused_with_a_nack(
    data_dir: Path, mission: object
) -> None:
    """It decodes (the mission is any JSON object) and parse_mission refuses it: the
    agent and the world both answer ok=false and keep what they had."""
    package = json.loads(encode(PACKAGE)) | {"mission_id": "m-2", "mission": mission}
    payload = json.dumps(package).encode()
    if refuses(MissionPackage, payload):
        return  # not an object: that is the decoder's business
    valid = True
    try:
        parse_mission(decode(MissionPackage, payload).mission)
    except MissionError:
        valid = False
    agent = started_agent(data_dir)
    run = agent.run
    CASES["agent._mission (hostile mission)"] += 1
    ack = agent._mission(payload)
    assert ack.ok == valid and (agent.run is run) != valid
    world = WorldService(DeploymentSettings(data_dir=data_dir))
    CASES["world._answer (hostile mission)"] += 1
    query = FakeQuery(keys.WORLD_MISSION, payload)
    world._answer("mission", cast(Any, query))
    (reply,) = query.replies
    assert decode(Ack, reply).ok == valid


@settings(FUZZ, max_examples=200)
@given(payloads(Control))
def test_the_agent_answers_every_control_query_with_an_ack(data_dir: Path, payload: bytes) -> None:
    agent = started_agent(data_dir)
    before = agent.counters.malformed
    CASES["agent._control"] += 1
    ack = agent._control(payload)
    assert isinstance(ack, Ack) and decode(Ack, encode(ack)) == ack
    assert agent.counters.malformed == before + refuses(Control, payload)


VALID_MESSAGES = [encode_message(m) for m in CORE_EXAMPLES]


@settings(FUZZ, max_examples=200)
@given(st.lists(st.binary(max_size=300) | envelopes() | mutated(VALID_MESSAGES), max_size=6))
def test_the_agent_counts_every_coordination_payload_it_cannot_take(
    data_dir: Path, batch: list[bytes]
) -> None:
    agent = started_agent(data_dir)
    run = agent.run
    assert run is not None
    before = agent.counters.malformed
    key = keys.coord(MISSION_ID, "r2", None)
    inbox = FakeInbox([Received(key, p) for p in batch])
    CASES["agent._coordination_in"] += len(batch)
    got = agent._coordination_in(cast(ChannelInbox, inbox), run, time.time())
    decoded = [decode_message(p) for p in batch if not refused(decode_message, p)]
    good = [m for m in decoded if m.src == "r2"]
    assert got == good
    assert agent.counters.malformed == before + len(batch) - len(good)


finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def extreme_missions(draw: st.DrawFn) -> MissionPackage:
    """Valid packages with numbers at their limits: coordinates up to 1.8e308, work,
    deadlines and priorities of 30 digits, speeds from 1e-300 to 1e300."""
    n = draw(st.integers(1, 5))
    tasks = []
    for i in range(n):
        deps = (
            draw(st.lists(st.sampled_from([f"t{j}" for j in range(i)]), unique=True)) if i else []
        )
        tasks.append(
            {
                "id": f"t{i}",
                "kind": "k",
                "reqcap": draw(st.sampled_from([["sense"], ["lift"], []])),
                "reqno": draw(st.integers(1, 2)),
                "location": [draw(finite), draw(finite)],
                "work": draw(st.integers(1, 10**30)),
                "deadline": draw(st.none() | st.integers(0, 10**30)),
                "priority": draw(st.integers(-(10**30), 10**30)),
                "hard_deps": deps,
            }
        )
    speeds = st.floats(min_value=1e-300, max_value=1e300)
    roster = [
        RosterEntry(
            id="r1",
            capabilities=["sense", "lift"],
            speed=draw(speeds),
            start=(draw(finite), draw(finite)),
        ),
        RosterEntry(
            id="r2", capabilities=["lift"], speed=draw(speeds), start=(draw(finite), draw(finite))
        ),
    ]
    return MissionPackage(
        mission_id="m-x", mission={"name": "x", "tasks": tasks}, roster=roster, tick_s=0.1
    )


@settings(FUZZ, max_examples=150)
@given(extreme_missions())
def test_valid_missions_with_extreme_numbers_are_taken_and_ticked(
    data_dir: Path, package: MissionPackage
) -> None:
    """What the commander would refuse to upload may still come over the fabric: the
    agent takes it and ticks; the world takes it and advances."""
    payload = encode(package)
    agent = Agent(SPEC, DeploymentSettings(data_dir=data_dir))
    CASES["agent._mission (extreme mission)"] += 1
    assert agent._mission(payload).ok
    start = Control(op="start", mission_id="m-x", start_at=time.time() - 0.35)
    assert agent._control(encode(start)).ok
    run = agent.run
    assert run is not None
    pubs = FakePubs()
    for _ in range(3):
        CASES["agent._tick (extreme mission)"] += 1
        run.last_step -= 1  # the next tick steps again, without waiting for the clock
        agent._tick(run, cast(ChannelInbox, FakeInbox()), cast(Publishers, pubs), True)
    for key, sent in pubs.sent:
        assert not refused(_decoder_of(key), sent), (key, sent[:300])

    world = WorldService(DeploymentSettings(data_dir=data_dir))
    world.stop.set()  # no waiting between ticks
    CASES["world._answer (extreme mission)"] += 1
    for what, body in (("mission", payload), ("control", encode(start))):
        query = FakeQuery(keys.WORLD_MISSION, body)
        world._answer(what, cast(Any, query))
        assert decode(Ack, query.replies[0]).ok
    efforts = [Received(keys.effort("r1"), p) for k, p in pubs.sent if "/effort/" in k]
    CASES["world._tick (extreme mission)"] += 1
    world._tick(cast(ChannelInbox, FakeInbox(efforts)), cast(Publishers, FakePubs()))


def _decoder_of(key: str) -> Callable[[bytes], object]:
    """How the receivers of what an agent publishes on `key` decode it."""
    if "/coord/" in key:
        return decode_message
    model: type[WireModel] = (
        Effort if "/effort/" in key else RobotState if key.endswith("/state") else AgentEvents
    )
    return lambda data: decode(model, data)


# --------------------------------------------------------------------- the world


def started_world(data_dir: Path) -> WorldService:
    world = WorldService(DeploymentSettings(data_dir=data_dir))
    world.stop.set()  # `_tick` never waits
    for what, body in (
        ("mission", encode(PACKAGE)),
        ("control", encode(Control(op="start", mission_id=MISSION_ID, start_at=time.time() - 1))),
    ):
        query = FakeQuery(keys.WORLD_MISSION, body)
        world._answer(what, cast(Any, query))
        assert decode(Ack, query.replies[0]).ok
    return world


def _world_answers(world: WorldService, what: str, payload: bytes | None) -> Ack:
    query = FakeQuery(keys.WORLD_MISSION if what == "mission" else keys.WORLD_CONTROL, payload)
    world._answer(what, cast(Any, query))
    (reply,) = query.replies
    return decode(Ack, reply)


@pytest.mark.parametrize(("name", "data"), HOSTILE, ids=HOSTILE_NAMES)
def test_the_world_answers_the_corpus_with_a_nack_and_ignores_it_as_effort(
    data_dir: Path, name: str, data: bytes
) -> None:
    world = started_world(data_dir)
    model, package, start_at = world.model, world.package, world.start_at
    assert model is not None
    for what in ("mission", "control"):
        CASES[f"world._answer({what})"] += 1
        assert not _world_answers(world, what, data).ok
    assert (world.model, world.package, world.start_at) == (model, package, start_at)
    CASES["world._tick (effort)"] += 1
    efforts = dict(model.efforts)
    world._tick(
        cast(ChannelInbox, FakeInbox([Received(keys.effort("r1"), data)])),
        cast(Publishers, FakePubs()),
    )
    assert model.efforts == efforts


@settings(FUZZ, max_examples=150)
@given(payloads(MissionPackage), payloads(Control), payloads(Effort))
def test_the_world_survives_generated_queries_and_efforts(
    data_dir: Path, package: bytes, control: bytes, effort: bytes
) -> None:
    world = started_world(data_dir)
    for what, payload in (("mission", package), ("control", control)):
        CASES[f"world._answer({what})"] += 1
        _world_answers(world, what, payload)
    CASES["world._answer(no payload)"] += 1
    assert not _world_answers(world, "control", None).ok
    if world.model is not None and world.start_at is not None:
        CASES["world._tick (effort)"] += 1
        inbox = FakeInbox([Received(keys.effort("r1"), effort)])
        world._tick(cast(ChannelInbox, inbox), cast(Publishers, FakePubs()))


# --------------------------------------------------------------------- the commander


FLEET_KEYS: list[tuple[str, type[WireModel]]] = [
    (keys.spec("r1"), RobotAnnounce),
    (keys.state("r1"), RobotState),
    (keys.events("r1"), AgentEvents),
    (keys.WORLD_STATE, WorldState),
    (keys.WORLD_EVENTS, WorldEvents),
]


@pytest.mark.parametrize(("name", "data"), HOSTILE, ids=HOSTILE_NAMES)
def test_the_fleet_view_counts_the_corpus_as_malformed_on_every_key(name: str, data: bytes) -> None:
    fleet = Fleet()
    for key, model in FLEET_KEYS:
        CASES[f"Fleet.apply({model.__name__})"] += 1
        update = fleet.apply(Received(key, data), 1.0)
        assert update is not None and update.kind == "malformed", (key, name)
    assert fleet.malformed == len(FLEET_KEYS) and not fleet.robots and not fleet.worlds


@settings(FUZZ, max_examples=150)
@given(st.data())
def test_the_fleet_view_survives_generated_payloads(data: st.DataObject) -> None:
    fleet = Fleet()
    for key, model in FLEET_KEYS:
        payload = data.draw(payloads(model), label=model.__name__)
        CASES[f"Fleet.apply({model.__name__})"] += 1
        before = fleet.malformed
        update = fleet.apply(Received(key, payload), 1.0)
        if refuses(model, payload):
            assert fleet.malformed == before + 1 and update is not None
            assert update.kind == "malformed"


def test_counters_at_their_bound_still_sum_to_text() -> None:
    """RobotState counters are bounded (2**53): a mission's totals over any team and any
    number of restarts stay a number JSON can write (int-to-text stops at 4300 digits)."""
    fleet, tally = Fleet(), Tally()
    top = 2**53
    for rid in ("r1", "r2", "r3"):
        for value in (top, 0, top):  # a restart in between
            state = MODEL_EXAMPLES[RobotState].model_copy(update={"robot": rid, "sent": value})
            fleet.apply(Received(keys.state(rid), encode(state)), 1.0)
            view = fleet.robots[rid].state
            assert view is not None
            tally.observe(view)
    assert json.loads(json.dumps({"sent": tally.total("sent")})) == {"sent": 6 * top}
    too_big = json.loads(encode(MODEL_EXAMPLES[RobotState])) | {"sent": top + 1}
    update = fleet.apply(Received(keys.state("r1"), json.dumps(too_big).encode()), 2.0)
    assert update is not None and update.kind == "malformed"


# --------------------------------------------------------------------- the fault injector


def injector() -> FaultInjector:
    return FaultInjector(lambda key, payload: None, clock=lambda: 1000.0, hostname="h")


INJECTOR_KEYS: list[tuple[str, type[WireModel]]] = [
    (keys.FAULT_RULES, FaultRules),
    (keys.MISSION_CURRENT, MissionAnnounce),
    (keys.spec("r1"), RobotAnnounce),
]


@pytest.mark.parametrize(("name", "data"), HOSTILE, ids=HOSTILE_NAMES)
def test_the_injector_counts_the_corpus_as_malformed(name: str, data: bytes) -> None:
    inj = injector()
    for key, model in INJECTOR_KEYS:
        CASES[f"FaultInjector.handle({model.__name__})"] += 1
        before = inj._malformed
        inj.handle(Received(key, data))
        assert inj._malformed == before + 1, (key, name)


@settings(FUZZ, max_examples=150)
@given(st.data())
def test_the_injector_survives_generated_payloads(data: st.DataObject) -> None:
    inj = injector()
    for key, model in INJECTOR_KEYS:
        payload = data.draw(payloads(model), label=model.__name__)
        CASES[f"FaultInjector.handle({model.__name__})"] += 1
        before = inj._malformed
        inj.handle(Received(key, payload))
        if refuses(model, payload):
            assert inj._malformed == before + 1
    inj.tick()


def test_a_kill_order_naming_another_robot_is_refused(data_dir: Path) -> None:
    """Only an order naming this robot, on its own key, kills it."""
    agent = started_agent(data_dir)
    other = encode(KillOrder(robot="r2" if SPEC.id != "r2" else "r3"))
    assert _control_plane(agent, keys.kill(SPEC.id), other) == 1
    with pytest.raises(Killed), mock.patch("robot_agent.agent.os.kill", _no_kill):
        agent._handle_control_plane(keys.kill(SPEC.id), encode(KillOrder(robot=SPEC.id)))
