"""The commander's pure logic without Zenoh: fleet view, task states, upload checks,
mission transitions, and the distribution retry loop against a lossy fake fabric."""

from __future__ import annotations

import asyncio
import random
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from mission_commander.distribution import (
    Backoff,
    Distributor,
    Reply,
    Target,
    check_reply,
)
from mission_commander.fleet import Fleet, Tally, coalitions, task_views
from mission_commander.lifecycle import (
    LiveRobot,
    MissionStateError,
    UploadRejected,
    check_transition,
    distributed_mission,
    new_mission_id,
    unstaffable,
    validate_upload,
)
from robot_agent.core.messages import Status
from services import keys, wire
from services.fabric import Received
from services.mission import Mission
from services.wire import (
    MAX_LISTINGS,
    MAX_PACKAGE,
    MAX_PAYLOAD,
    MAX_TASKS,
    Ack,
    MissionPackage,
    RobotAnnounce,
    RobotState,
    RosterEntry,
    WireError,
    WorldState,
    decode,
    decode_message,
    encode,
    encode_message,
    listing_bytes,
)


def _task(tid: str, caps: list[str], reqno: int = 1, **kw: Any) -> dict[str, Any]:
    return {
        "id": tid,
        "kind": "k",
        "reqcap": caps,
        "reqno": reqno,
        "location": [1, 2],
        "work": 4,
    } | kw


MISSION = {
    "name": "m",
    "tasks": [_task("scan", ["sense"]), _task("lift", ["lift"], 2, hard_deps=["scan"])],
}


def _announce(rid: str, caps: list[str]) -> RobotAnnounce:
    return RobotAnnounce(id=rid, capabilities=caps, speed=1.0, start=(0, 0), pid=1, host="h")


def _state(rid: str, **kw: Any) -> RobotState:
    fields: dict[str, Any] = {
        "robot": rid,
        "mission": "m-1",
        "step": 3,
        "role": None,
        "task": None,
        "leader": None,
        "cost": 1.0,
        "position": (0.0, 0.0),
        "healthy": True,
        "capabilities": ["lift"],
    }
    return RobotState.model_validate(fields | kw)


# ---------------------------------------------------------------------- fleet


def test_fleet_tracks_liveliness_specs_and_states() -> None:
    fleet = Fleet()
    alive = fleet.apply(Received(keys.alive("r1"), b""), 1.0)
    assert alive is not None and alive.kind == "alive"
    assert fleet.apply(Received(keys.alive("r1"), b""), 1.1) is None  # no change
    ann = fleet.apply(Received(keys.spec("r1"), encode(_announce("r1", ["lift"]))), 1.2)
    assert ann is not None and ann.kind == "announce"
    st = fleet.apply(Received(keys.state("r1"), encode(_state("r1", role="leader"))), 1.3)
    assert st is not None and (st.kind, st.mission) == ("state", "m-1")
    row = fleet.robots["r1"].row(now=2.0)
    assert row["alive"] and row["role"] == "leader" and row["capabilities"] == ["lift"]
    assert row["last_seen"] == pytest.approx(0.7)
    lost = fleet.apply(Received(keys.alive("r1"), b"", deleted=True), 3.0)
    assert lost is not None and lost.kind == "lost"
    assert fleet.robots["r1"].row(3.0)["role"] is None  # the dead lead nothing


def test_fleet_counts_malformed_and_foreign_payloads() -> None:
    fleet = Fleet()
    bad = fleet.apply(Received(keys.state("r1"), b"not json"), 1.0)
    assert bad is not None and bad.kind == "malformed"
    # r2's state published on r1's key is somebody's bug: dropped, counted.
    spoof = fleet.apply(Received(keys.state("r1"), encode(_state("r2"))), 1.0)
    assert spoof is not None and spoof.kind == "malformed" and "r2" in spoof.detail
    assert fleet.malformed == 2 and fleet.robots.get("r1") is None


def test_task_views_and_coalitions() -> None:
    mission = Mission.model_validate(MISSION)
    leader = _state("r1", role="leader", task="lift", members=["r1", "r2"], maxcost=7.5)
    member = _state("r2", role="member", task="lift", leader="r1")
    bidder = _state("r3", task_states={"scan": "achieved"})
    world = WorldState(mission="m-1", step=9, progress={"lift": 2}, achieved=[])
    views = {
        v.id: v
        for v in task_views(mission, world, [leader, member, bidder], [leader, member, bidder])
    }
    assert views["scan"].state == "achieved" and views["scan"].progress == 4
    lift = views["lift"]
    assert (lift.state, lift.leader, lift.members, lift.progress) == (
        "executing",
        "r1",
        ["r1", "r2"],
        2,
    )
    # Without the leader's state the members still show the coalition.
    lift2 = task_views(mission, None, [member], [member])[1]
    assert (lift2.state, lift2.leader, lift2.members) == ("executing", "r1", ["r2"])
    # An auction in the robots' knowledge is "auctioned"; nothing known is "free".
    auction = _state("r3", role="auctioneer", task="scan")
    assert [v.state for v in task_views(mission, None, [auction], [auction])] == [
        "auctioned",
        "free",
    ]
    (c,) = coalitions([leader, member, bidder])
    assert (c.task, c.leader, c.members, c.max_cost) == ("lift", "r1", ["r1", "r2"], 7.5)


def test_tally_survives_agent_restarts() -> None:
    tally = Tally()
    tally.observe(_state("r1", sent=10, warnings=2))
    tally.observe(_state("r1", sent=15, warnings=2))
    tally.observe(_state("r1", sent=3, warnings=0))  # the agent restarted
    tally.observe(_state("r2", sent=4))
    assert tally.total("sent") == 15 + 3 + 4
    assert tally.total("warnings") == 2
    again = Tally(tally.dump())  # after a commander restart
    again.observe(_state("r1", sent=5))
    assert again.total("sent") == 15 + 5 + 4


# ---------------------------------------------------------------------- lifecycle


def _live(*robots: tuple[str, list[str]]) -> dict[str, LiveRobot]:
    return {rid: LiveRobot(rid, True, _announce(rid, caps)) for rid, caps in robots}


def test_upload_takes_the_live_team() -> None:
    mission, roster = validate_upload(MISSION, _live(("r2", ["lift"]), ("r1", ["lift", "sense"])))
    assert [r.id for r in roster] == ["r1", "r2"]
    assert mission.team is None


def test_upload_rejections_name_field_and_reason() -> None:
    robots = _live(("r1", ["lift", "sense"]))
    with pytest.raises(UploadRejected) as exc:
        validate_upload(MISSION, robots)  # lift needs two lifters
    (err,) = exc.value.errors
    assert err["loc"] == ["body", "tasks", 1, "reqno"] and err["type"] == "unstaffable"
    assert "cannot be staffed" in err["msg"] and "live team: r1" in err["msg"]

    team = [
        {"id": "r1", "capabilities": ["lift", "sense", "weld"], "speed": 1, "start": [0, 0]},
        {"id": "r9", "capabilities": ["lift"], "speed": 1, "start": [0, 0]},
    ]
    with pytest.raises(UploadRejected) as exc:
        validate_upload(MISSION | {"team": team}, robots)
    caps, gone = exc.value.errors
    assert caps["loc"] == ["body", "team", 0, "capabilities"] and "[weld]" in caps["msg"]
    assert gone["loc"] == ["body", "team", 1, "id"] and "'r9' is not live" in gone["msg"]

    cycle = {
        "name": "c",
        "tasks": [_task("a", [], hard_deps=["b"]), _task("b", [], soft_deps=["a"])],
    }
    with pytest.raises(UploadRejected) as exc:
        validate_upload(cycle, robots)
    (err,) = exc.value.errors
    assert err["loc"] == ["body", "tasks", 0] and "cycle" in err["msg"]

    with pytest.raises(UploadRejected) as exc:
        validate_upload(MISSION, {})
    assert exc.value.errors[0]["type"] == "no_live_robots"

    quiet = robots | {"r9": LiveRobot("r9", True, None)}  # live, spec not yet announced
    with pytest.raises(UploadRejected) as exc:
        validate_upload(MISSION | {"team": team}, quiet)
    assert exc.value.errors[1]["type"] == "robot_not_announced"


def test_unstaffable_looks_at_unachieved_tasks_only() -> None:
    mission = Mission.model_validate(MISSION)
    r1 = RosterEntry(id="r1", capabilities=["lift", "sense"], speed=1.0, start=(0, 0))
    r2 = RosterEntry(id="r2", capabilities=["lift"], speed=1.0, start=(0, 0))
    assert unstaffable(mission, set(), [r1, r2]) == []
    (problem,) = unstaffable(mission, {"scan"}, [r1])
    assert "'lift' cannot be staffed" in problem
    assert unstaffable(mission, {"scan", "lift"}, []) == []


def test_mission_transitions_and_ids() -> None:
    check_transition("distributing", "running")
    check_transition("running", "completed")
    with pytest.raises(MissionStateError):
        check_transition("completed", "running")
    with pytest.raises(MissionStateError):
        check_transition("distributing", "completed")
    mid = new_mission_id("Construction 9 / night shift!")
    assert mid.startswith("Construction-9-night-shift-") and "/" not in mid


# ---------------------------------------------------------------------- distribution


class LossyFabric:
    """Answers queries like agents would, dropping each one with probability `drop`."""

    def __init__(self, drop: float, seed: int, refuse: set[str] | None = None) -> None:
        self.rng = random.Random(seed)
        self.drop = drop
        self.refuse = refuse or set()
        self.lock = threading.Lock()
        self.calls: dict[str, int] = {}

    def __call__(self, key: str, payload: bytes, timeout: float) -> list[Reply]:
        target = key.split("/")[2]
        with self.lock:
            self.calls[target] = self.calls.get(target, 0) + 1
            lost = self.rng.random() < self.drop
        if lost:
            return []
        ack = Ack(
            robot=target,
            mission_id="m-1",
            op="mission",
            ok=target not in self.refuse,
            detail="busy" if target in self.refuse else "",
        )
        return [Reply(True, encode(ack))]


def _run(coro: Any) -> Any:
    return asyncio.run(coro)


def test_distribution_retries_through_heavy_loss() -> None:
    fabric = LossyFabric(drop=0.5, seed=3)
    targets = [Target(f"r{i}", keys.mission_query(f"r{i}")) for i in range(10)]
    with ThreadPoolExecutor(8) as pool:
        dist = Distributor(fabric, pool, Backoff(0.001, 0.01), query_timeout_s=0.1)
        result = _run(dist.deliver_all(targets, b"{}", "m-1", "mission", 1, time.monotonic() + 30))
    assert result.ok
    assert sum(fabric.calls.values()) > len(targets)  # some were retried
    assert all(d.attempts == fabric.calls[d.target] for d in result.deliveries)


def test_distribution_gives_up_at_the_deadline_naming_the_target() -> None:
    fabric = LossyFabric(drop=0.0, seed=0, refuse={"r2"})
    seen: list[str] = []
    targets = [Target("r1", keys.mission_query("r1")), Target("r2", keys.mission_query("r2"))]
    with ThreadPoolExecutor(2) as pool:
        dist = Distributor(
            fabric, pool, Backoff(0.01, 0.02), 0.1, on_result=lambda _m, d: seen.append(d.target)
        )
        result = _run(dist.deliver_all(targets, b"{}", "m-1", "mission", 1, time.monotonic() + 0.3))
    assert not result.ok and [d.target for d in result.missing()] == ["r2"]
    text = result.failure("mission package", 0.3)
    assert "from r2" in text and "refused: busy" in text
    assert sorted(seen) == ["r1", "r2"]


def test_check_reply_accepts_only_the_right_ack() -> None:
    good = encode(Ack(robot="r1", mission_id="m-1", op="start"))
    assert check_reply([Reply(True, good)], "r1", "m-1", "start") == (True, "")
    assert check_reply([], "r1", "m-1", "start") == (False, "no reply")
    ok, why = check_reply([Reply(True, good)], "r2", "m-1", "start")
    assert not ok and "unexpected Ack" in why
    ok, why = check_reply([Reply(False, b"boom")], "r1", "m-1", "start")
    assert not ok and "boom" in why
    ok, why = check_reply([Reply(True, b"{}")], "r1", "m-1", "start")
    assert not ok and "malformed" in why
    nack = encode(Ack(robot="r1", mission_id="m-1", op="abort", ok=False, detail="no mission"))
    assert check_reply([Reply(True, nack)], "r1", "m-1", "abort")[0]  # not running it: fine


def test_backoff_doubles_to_the_cap_with_seeded_jitter() -> None:
    b = Backoff(0.2, 2.0)
    delays = [b.delay(n, random.Random(5)) for n in range(1, 8)]
    bases = [0.2, 0.4, 0.8, 1.6, 2.0, 2.0, 2.0]
    assert all(0.5 * base <= d < base for d, base in zip(delays, bases, strict=True))
    assert delays == [b.delay(n, random.Random(5)) for n in range(1, 8)]


def _many(n: int, width: int = 0, work: int = 4) -> dict[str, Any]:
    """A mission of `n` independent tasks whose ids are `width` characters (or short)."""
    ids = [f"t{i}".rjust(width, "x") if width else f"t{i}" for i in range(n)]
    return {"name": "big", "tasks": [_task(t, ["lift"], work=work) for t in ids]}


def _every_task_named(ids: list[str], work: int = 4) -> list[bytes]:
    """The payloads that name every task: a small team's Status, a robot's and the
    world's states, as the agents and the world would publish them at the mission's end."""
    everything = frozenset(ids)
    status = Status("r1", None, None, None, 0.0, False, True, (0.0, 0.0), everything, everything)
    robot = _state("r1", achieved=sorted(ids))
    done = dict.fromkeys(ids, work)
    world = WorldState(mission="m-1", step=9, progress=done, achieved=sorted(ids))
    return [encode_message(status), encode(robot), encode(world)]


def test_upload_refuses_missions_the_fabric_cannot_carry(monkeypatch: pytest.MonkeyPatch) -> None:
    robots = _live(("r1", ["lift"]))
    # The largest accepted mission: every message naming all its tasks still decodes.
    mission, _ = validate_upload(_many(MAX_TASKS), robots)
    status, robot, world = _every_task_named([t.id for t in mission.tasks])
    decoded = decode_message(status)
    assert isinstance(decoded, Status)
    assert decoded.achieved == frozenset(t.id for t in mission.tasks)
    assert len(decode(RobotState, robot).achieved) == MAX_TASKS
    assert len(decode(WorldState, world).progress) == MAX_TASKS

    with pytest.raises(UploadRejected) as exc:
        validate_upload(_many(MAX_TASKS + 1), robots)
    (err,) = exc.value.errors
    assert err["loc"] == ["body", "tasks"] and err["type"] == "too_many_tasks"
    assert f"{MAX_TASKS + 1} tasks" in err["msg"] and f"at most {MAX_TASKS}" in err["msg"]

    # Long ids and long works: the most tasks that fit are accepted and still decode;
    # one more is refused, and twice as many would make a Status the fabric drops.
    big = 10**15

    def listed(n: int) -> int:
        return listing_bytes([(t, big) for t in _ids(n, 64)])

    fits = MAX_LISTINGS // listed(1)  # every task costs the same
    validate_upload(_many(fits, 64, big), robots)
    status, robot, world = _every_task_named(_ids(fits, 64), big)
    decode_message(status), decode(RobotState, robot), decode(WorldState, world)
    with pytest.raises(UploadRejected) as exc:
        validate_upload(_many(fits + 1, 64, big), robots)
    (err,) = exc.value.errors
    assert err["loc"] == ["body", "tasks"] and err["type"] == "task_ids_too_long"
    assert "shorter task ids" in err["msg"]
    too_long = _ids(fits * 2, 64)
    with pytest.raises(WireError, match="exceeds"):
        decode_message(_every_task_named(too_long)[0])

    monkeypatch.setattr(wire, "MAX_PACKAGE", 2000)
    with pytest.raises(UploadRejected) as exc:
        validate_upload(_many(20), robots)
    (err,) = exc.value.errors
    assert err["loc"] == ["body"] and err["type"] == "mission_too_large"
    assert "more than the 2000" in err["msg"]


def _ids(n: int, width: int) -> list[str]:
    return [t["id"] for t in _many(n, width)["tasks"]]


def test_a_mission_package_larger_than_a_message_decodes_as_a_package() -> None:
    mission, roster = validate_upload(_many(2500), _live(("r1", ["lift"])))
    package = MissionPackage(
        mission_id="big-1",
        mission=distributed_mission(mission, roster),
        roster=roster,
        tick_s=0.1,
    )
    data = encode(package)
    assert MAX_PAYLOAD < len(data) <= MAX_PACKAGE
    with pytest.raises(WireError, match="exceeds"):
        decode(RobotState, data)  # any other message this large is refused unread
    got = decode(MissionPackage, data)
    assert got.mission_id == "big-1" and len(got.mission["tasks"]) == 2500
    with pytest.raises(WireError, match="exceeds"):
        decode(MissionPackage, data + b" " * (MAX_PACKAGE - len(data) + 1))
