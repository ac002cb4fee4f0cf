"""The commander's pure logic without Zenoh: fleet view, task states, upload checks,
mission transitions, stalls, and the distribution retry loop against a lossy fake fabric;
then the Commander itself on a fake session (samples fed to its inbox, the connection
state set by hand): a router blink, a robot back, a mission nobody holds, a restart that
recovers what it missed from the trace."""

from __future__ import annotations

import asyncio
import json
import random
import threading
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, cast

import pytest
import zenoh

from mission_commander.commander import Commander
from mission_commander.config import CommanderSettings
from mission_commander.distribution import (
    Backoff,
    Distributor,
    Reply,
    Target,
    check_reply,
)
from mission_commander.errors import UploadRejected
from mission_commander.fleet import Fleet, Tally, Update, coalitions, task_views
from mission_commander.lifecycle import (
    LiveRobot,
    MissionStateError,
    StallWatch,
    check_transition,
    distributed_mission,
    new_mission_id,
    unstaffable,
    validate_upload,
)
from mission_commander.store import MissionRow, Store
from robot_agent.core.messages import Status
from services.protocol import keys, wire
from services.protocol.fabric import Received
from services.protocol.mission import Mission
from services.protocol.wire import (
    MAX_LISTINGS,
    MAX_PACKAGE,
    MAX_PAYLOAD,
    MAX_TASKS,
    Ack,
    Control,
    MissionPackage,
    RobotAnnounce,
    RobotState,
    RosterEntry,
    WireError,
    WorldEvents,
    WorldState,
    control_reply,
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
    assert row.alive and row.role == "leader" and row.capabilities == ["lift"]
    assert row.last_seen == pytest.approx(0.7)
    # A deletion is a death once presence confirms it (the session stayed connected).
    assert fleet.apply(Received(keys.alive("r1"), b"", deleted=True), 3.0) is None
    assert fleet.robots["r1"].alive and fleet.poll(3.1, connected=True) == []
    (lost,) = fleet.poll(3.31, connected=True)
    assert (lost.kind, lost.robot) == ("lost", "r1")
    assert fleet.robots["r1"].row(3.4).role is None  # the dead lead nothing
    assert fleet.alive_ids() == []


def _alive(fleet: Fleet, rid: str, now: float, present: bool = True) -> Update | None:
    return fleet.apply(Received(keys.alive(rid), b"", deleted=not present), now)


def test_a_router_blink_loses_no_robot_and_a_real_kill_is_seen_within_a_second() -> None:
    fleet = Fleet()
    team = [f"r{i}" for i in range(1, 10)]
    for rid in team:
        assert _alive(fleet, rid, 0.0) == Update("alive", rid)
    assert fleet.poll(1.0, connected=True) == []
    # The router is SIGKILLed at 10.0: every token vanishes, the session drops.
    for rid in team:
        assert _alive(fleet, rid, 10.01, present=False) is None
    t = 10.0
    while t < 10.5:  # restarted in 0.35 s; the clients retry every 0.2-1 s
        assert fleet.poll(t, connected=t < 10.05) == []
        t += 0.05
    # Reconnected at 10.5; the others come back over the next 1.5 s, r9 last.
    for i, rid in enumerate(team):
        assert fleet.poll(10.5 + i * 0.2, connected=True) == []
        assert _alive(fleet, rid, 10.5 + i * 0.2) is None  # never seen lost
    assert fleet.poll(20.0, connected=True) == []
    assert fleet.alive_ids() == team
    # A real SIGKILL of r7 while connected: lost within confirm_s (0.3 s).
    assert _alive(fleet, "r7", 30.0, present=False) is None
    assert fleet.poll(30.2, connected=True) == []
    assert fleet.poll(30.35, connected=True) == [Update("lost", "r7")]
    assert "r7" not in fleet.alive_ids()


def test_a_robot_that_never_comes_back_after_a_blink_is_lost_after_the_rejoin_grace() -> None:
    fleet = Fleet()
    for rid in ("r1", "r2"):
        _alive(fleet, rid, 0.0)
    for rid in ("r1", "r2"):
        _alive(fleet, rid, 5.0, present=False)
    assert fleet.poll(5.1, connected=False) == []
    assert fleet.poll(5.6, connected=True) == []  # reconnected
    _alive(fleet, "r1", 6.0)
    assert fleet.poll(8.0, connected=True) == []  # r2 may still be reconnecting
    assert fleet.poll(8.7, connected=True) == [Update("lost", "r2")]  # 3 s after 5.6


def test_a_robot_presumed_dead_that_comes_back_is_back() -> None:
    fleet = Fleet()
    _alive(fleet, "r4", 0.0)
    _alive(fleet, "r4", 1.0, present=False)  # SIGSTOPped: its lease ran out
    assert fleet.poll(1.5, connected=True) == [Update("lost", "r4")]
    assert fleet.poll(10.0, connected=True) == []
    assert _alive(fleet, "r4", 21.0) == Update("back", "r4")  # SIGCONT: it rejoined
    assert fleet.robots["r4"].alive and fleet.alive_ids() == ["r4"]
    assert fleet.poll(21.5, connected=True) == []
    # A robot seen for the first time is merely alive.
    assert _alive(fleet, "r5", 22.0) == Update("alive", "r5")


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


def test_tallies_start_from_zero_at_each_mission_and_survive_a_rejoin() -> None:
    """Agents count from zero at each mission package: three missions in a row on one
    deployment each add up their own messages only. A robot that rejoins as its next
    incarnation keeps its message counters and starts a fresh core (warnings from 0)."""
    totals = []
    for mission in ("m-1", "m-2", "m-3"):
        tally = Tally()  # the commander's, made at upload
        for step, sent in enumerate((0, 4, 9, 12)):
            for rid in ("r1", "r2"):
                tally.observe(_state(rid, mission=mission, step=step, sent=sent, dropped=sent // 4))
        totals.append((tally.total("sent"), tally.total("dropped")))
    assert totals == [(24, 6)] * 3
    tally = Tally()
    tally.observe(_state("r1", sent=40, warnings=3, incarnation=0))
    tally.observe(_state("r1", sent=41, warnings=0, incarnation=1))  # fresh core
    tally.observe(_state("r1", sent=45, warnings=1, incarnation=1))
    assert (tally.total("sent"), tally.total("warnings")) == (45, 3 + 1)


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


def test_upload_checks_params_strategy_and_the_package_carries_it() -> None:
    robots = _live(("r1", ["lift", "sense"]), ("r2", ["lift"]))
    with pytest.raises(UploadRejected) as exc:
        validate_upload(MISSION | {"params": {"strategy": "greedy"}}, robots)
    (err,) = exc.value.errors
    assert err["loc"] == ["body", "params", "strategy"]
    assert err["msg"].startswith("params.strategy: ") and "'plan' or 'paper'" in err["msg"]
    mission, roster = validate_upload(MISSION | {"params": {"strategy": "paper"}}, robots)
    assert distributed_mission(mission, roster)["params"] == {"strategy": "paper"}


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


# ---------------------------------------------------------------------- stalls


def _run_for(
    watch: StallWatch,
    start: float,
    end: float,
    world: bool = True,
    robots: bool = True,
    link: bool = True,
    step_of: Any = None,
) -> list[tuple[float, Any]]:
    """Feed `watch` 0.1 s ticks from `start` to `end`; the checks that said something."""
    out = []
    for k in range(round((end - start) * 10)):
        t = start + k / 10
        if world:
            watch.world(step_of(t) if step_of else round(t * 10), t)
        if robots:
            watch.robot(t)
        watch.link(link, t)
        check = watch.check(t)
        if check.reason or check.cleared_after is not None:
            out.append((round(t, 1), check))
    return out


def test_a_mission_going_on_is_never_stalled_lossy_or_not() -> None:
    # A lossy mission achieves nothing for a minute: its world steps, its robots report.
    watch = StallWatch(warn_s=2.0, fail_s=8.0, origin=0.0)
    assert _run_for(watch, 0.0, 60.0) == []


def test_a_world_restart_is_a_stall_that_clears() -> None:
    watch = StallWatch(warn_s=2.0, fail_s=8.0, origin=0.0)
    assert _run_for(watch, 0.0, 10.0) == []
    said = _run_for(watch, 10.0, 12.6, world=False)  # SIGKILLed, restarting
    assert said and not any(c.fail for _, c in said)
    first_t, first = said[0]
    assert first.began and 11.9 <= first_t <= 12.1  # the last state was at 9.9
    assert "the world's state of the mission stopped" in first.reason and "step 99" in first.reason
    # Back, restored from its trace, at the step of the time base.
    (cleared,) = _run_for(watch, 12.6, 20.0)
    assert cleared[1].cleared_after is not None and cleared[1].reason == ""


def test_a_world_that_lost_the_mission_fails_it_within_the_fail_time() -> None:
    watch = StallWatch(warn_s=2.0, fail_s=8.0, origin=0.0)
    _run_for(watch, 0.0, 5.0)
    said = _run_for(watch, 5.0, 14.0, world=False)
    fails = [t for t, c in said if c.fail]
    assert fails and 12.9 <= fails[0] <= 13.1  # 8 s after the last state, at 4.9
    assert [t for t, c in said if c.began] == [said[0][0]]  # warned once


def test_a_world_stuck_at_one_step_is_stalled() -> None:
    watch = StallWatch(warn_s=2.0, fail_s=8.0, origin=0.0)
    said = _run_for(watch, 0.0, 4.0, step_of=lambda t: min(round(t * 10), 10))
    assert said and "stuck at 10" in said[0][1].reason


def test_robots_that_no_longer_hold_the_mission_fail_it() -> None:
    # `mrcf up` restarted under a running mission: the world resumed it from its trace,
    # the agents started afresh and report nothing of it.
    watch = StallWatch(warn_s=2.0, fail_s=8.0, origin=100.0)
    said = _run_for(watch, 100.0, 109.0, robots=False)
    began = [t for t, c in said if c.began]
    assert began and 102.0 <= began[0] <= 102.1
    assert "no robot of the team has reported the mission" in said[0][1].reason
    fails = [t for t, c in said if c.fail]
    assert fails and 108.0 <= fails[0] <= 108.1


def test_nothing_counts_while_the_commander_is_cut_off() -> None:
    watch = StallWatch(warn_s=2.0, fail_s=8.0, origin=0.0)
    _run_for(watch, 0.0, 5.0)
    # The commander's own link is down for 20 s: it hears nobody, and blames nobody.
    said = _run_for(watch, 5.0, 25.0, world=False, robots=False, link=False)
    assert said and not any(c.fail for _, c in said)
    assert all("cut off from the fabric" in c.reason for _, c in said)
    assert not any("world" in c.reason or "robot" in c.reason for _, c in said)
    # Reconnected: everyone else reconnects within a second or two; no failure.
    (cleared,) = _run_for(watch, 25.0, 26.5, world=False, robots=False)
    assert cleared[1].cleared_after is not None and not cleared[1].fail
    assert _run_for(watch, 26.5, 40.0) == []


def test_the_silence_counts_from_step_zero() -> None:
    # Running with step 0 still 1 s away: nobody publishes before it.
    watch = StallWatch(warn_s=2.0, fail_s=8.0, origin=51.0)
    assert _run_for(watch, 50.0, 52.9, world=False, robots=False) == []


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


# ---------------------------------------------------------------------- the commander


class _Declared:
    def undeclare(self) -> None:
        pass


class _Publisher(_Declared):
    def __init__(self, out: list[tuple[str, bytes]], key: str) -> None:
        self.out, self.key = out, key

    def put(self, payload: bytes) -> None:
        self.out.append((self.key, payload))


class _Bytes:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    """A zenoh Sample's outside: `key_expr`, `payload.to_bytes()`, `kind`."""

    def __init__(self, key: str, payload: _Bytes, kind: zenoh.SampleKind) -> None:
        self.key_expr, self.payload, self.kind = key, payload, kind


class _Reply:
    """A zenoh Reply's outside: `ok.payload.to_bytes()`."""

    def __init__(self, payload: bytes) -> None:
        self.ok, self.err, self.payload = self, None, _Bytes(payload)


class FakeSession:
    """What the commander calls on a Zenoh session; `up` is its connection state.
    Queries are recorded in `queries` and answered by `answer` (no reply by default);
    samples go in through the Deployment's `feed`."""

    def __init__(self) -> None:
        self.up = True
        self.published: list[tuple[str, bytes]] = []
        self.queries: list[tuple[str, bytes]] = []
        self.answer: Callable[[str, bytes], list[_Reply]] = lambda _key, _payload: []
        self.handlers: list[Callable[[Any], None]] = []
        self.info = self

    def is_closed(self) -> bool:
        return False

    def routers_zid(self) -> list[str]:
        return ["router"] if self.up else []

    def peers_zid(self) -> list[str]:
        return []

    def liveliness(self) -> FakeSession:
        return self

    def declare_subscriber(
        self, _key: str, handler: Callable[[Any], None], **_kw: Any
    ) -> _Declared:
        self.handlers.append(handler)
        return _Declared()

    def deliver(self, key: str, payload: bytes, deleted: bool) -> None:
        """A sample (or a liveliness deletion) arrives, as Zenoh calls a subscriber."""
        kind = zenoh.SampleKind.DELETE if deleted else zenoh.SampleKind.PUT
        self.handlers[0](_Sample(key, _Bytes(payload), kind))

    def declare_publisher(self, key: str, **_kw: Any) -> _Publisher:
        return _Publisher(self.published, key)

    def get(self, key: str, payload: bytes = b"", timeout: float = 1.0) -> list[_Reply]:
        self.queries.append((key, payload))
        return self.answer(key, payload)


def _agents_answer(holding: set[str]) -> Callable[[str, bytes], list[_Reply]]:
    """Agents that answer Control queries as robot_agent does (wire.control_reply):
    those in `holding` hold mission m-1, the others hold nothing."""

    def answer(key: str, payload: bytes) -> list[_Reply]:
        parts = key.split("/")
        if parts[1] != "robot" or parts[3] != "control":
            return []
        control = decode(Control, payload)
        ack = control_reply(parts[2], control, parts[2] in holding)
        return [_Reply(encode(ack))]

    return answer


PAIR = {"name": "pair", "tasks": [_task("scan", ["sense"]), _task("lift", ["lift"], 2)]}
ROSTER = [
    RosterEntry(id="r1", capabilities=["lift", "sense"], speed=1.0, start=(0, 0)),
    RosterEntry(id="r2", capabilities=["lift"], speed=1.0, start=(0, 0)),
]


class Deployment:
    """The world and two robots as the commander hears them, every 0.1 s."""

    def __init__(self, session: FakeSession, mission_id: str, start_at: float) -> None:
        self.session, self.mission_id, self.start_at = session, mission_id, start_at
        self.world = True  # the world publishes its state of the mission
        self.reporting = {"r1", "r2"}  # robots that publish a RobotState of it
        self.done = False

    def feed(self, key: str, payload: bytes = b"", deleted: bool = False) -> None:
        self.session.deliver(key, payload, deleted)

    def token(self, rid: str, present: bool) -> None:
        self.feed(keys.alive(rid), deleted=not present)

    def announce(self) -> None:
        for r in ROSTER:
            ann = RobotAnnounce(
                id=r.id, capabilities=r.capabilities, speed=1.0, start=(0, 0), pid=1, host="h"
            )
            self.feed(keys.spec(r.id), encode(ann))

    async def run(self) -> None:
        while True:
            step = int((time.time() - self.start_at) / 0.1)
            if self.world:
                tasks = ["scan", "lift"] if self.done else []
                world = WorldState(
                    mission=self.mission_id,
                    step=step,
                    progress={},
                    achieved=tasks,
                    completed=self.done,
                )
                self.feed(keys.WORLD_STATE, encode(world))
            for rid in sorted(self.reporting):
                st = _state(rid, mission=self.mission_id, step=step)
                self.feed(keys.state(rid), encode(st))
            await asyncio.sleep(0.1)


def _store_running(store: Store, mission_id: str, start_at: float) -> None:
    store.insert_mission(
        MissionRow(
            id=mission_id,
            name="pair",
            body=PAIR,
            state="running",
            created_at=start_at - 2,
            start_at=start_at,
            package={
                "roster": [r.model_dump(exclude={"v"}) for r in ROSTER],
                "seed": 1,
                "tick_s": 0.1,
            },
        )
    )


def _scenario(
    tmp_path: Path,
    body: Callable[[Commander, Deployment, FakeSession], Awaitable[None]],
    start_at: float | None = None,
    **settings: Any,
) -> Store:
    """Run `body` against a Commander on a fake session, over a store holding mission
    m-1 running since `start_at`, with the world and both robots reporting it."""
    store = Store(tmp_path / "commander.sqlite")
    if store.get_mission("m-1") is None:  # (a test may have stored it already)
        _store_running(store, "m-1", start_at if start_at is not None else time.time())
    row = store.get_mission("m-1")
    assert row is not None and row.start_at is not None
    step_zero = row.start_at
    fields: dict[str, Any] = {"observe_period_s": 0.01, "stall_warn_s": 0.3, "stall_fail_s": 1.0}
    answer = settings.pop("answer", None)
    conf = CommanderSettings(data_dir=tmp_path, tick_s=0.1, **(fields | settings))
    session = FakeSession()
    if answer is not None:
        session.answer = answer

    async def main() -> None:
        c = Commander(conf, cast(zenoh.Session, session), store)
        await c.start()
        dep = Deployment(session, "m-1", step_zero)
        dep.announce()
        for r in ROSTER:
            dep.token(r.id, True)
        feeder = asyncio.get_running_loop().create_task(dep.run())
        try:
            await body(c, dep, session)
        finally:
            feeder.cancel()
            await c.stop()

    try:
        asyncio.run(main())
    except BaseException:
        store.close()
        raise
    return store


async def _until(what: str, check: Callable[[], Any], timeout: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout
    while not (value := check()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        await asyncio.sleep(0.01)
    return value


def _kinds(store: Store, mission_id: str = "m-1") -> list[str]:
    return [e.kind for e in store.events(mission_id, limit=10_000)]


def _warned(store: Store, kind: str, mission_id: str = "m-1") -> bool:
    """Whether the mission's log holds a warning of `kind`."""
    events = store.events(mission_id, limit=10_000)
    return any(e.kind == "warning" and e.data.get("kind") == kind for e in events)


def test_a_router_blink_is_no_death_for_the_commander(tmp_path: Path) -> None:
    async def body(c: Commander, dep: Deployment, session: FakeSession) -> None:
        await _until("the robots alive", lambda: c.fleet.alive_ids() == ["r1", "r2"])
        await asyncio.sleep(0.5)
        # The router is SIGKILLed: every token vanishes, nobody is heard, the session
        # drops; it is back 0.5 s later, and the robots' tokens 0.3 and 0.9 s after that.
        dep.world, reporting, dep.reporting = False, dep.reporting, set()
        for rid in ("r1", "r2"):
            dep.token(rid, False)
        session.up = False
        await asyncio.sleep(0.5)
        session.up = True
        await asyncio.sleep(0.3)
        dep.token("r1", True)
        await asyncio.sleep(0.6)
        dep.token("r2", True)
        dep.world, dep.reporting = True, reporting
        await asyncio.sleep(3.5)  # past presence's rejoin grace
        assert c.fleet.alive_ids() == ["r1", "r2"]
        assert c.get("m-1").state == "running"

    store = _scenario(tmp_path, body, stall_warn_s=2.0, stall_fail_s=8.0)
    try:
        kinds = _kinds(store)
        assert "robot_lost" not in kinds and "stalled" not in str(store.events("m-1"))
    finally:
        store.close()


def test_a_robot_killed_is_seen_lost_within_a_second_and_counted_again_when_back(
    tmp_path: Path,
) -> None:
    seen: dict[str, float] = {}

    async def body(c: Commander, dep: Deployment, session: FakeSession) -> None:
        await _until("the robots alive", lambda: c.fleet.alive_ids() == ["r1", "r2"])
        await asyncio.sleep(0.5)
        dep.reporting.discard("r2")
        dep.token("r2", False)  # SIGSTOPped: its lease ran out
        t0 = time.monotonic()
        await _until("r2 lost", lambda: not c.fleet.robots["r2"].alive)
        seen["lost"] = time.monotonic() - t0
        # lift needs both lifters: unstaffable (failing only after the 30 s grace)
        await _until("unstaffable", lambda: _warned(c.store, "unstaffable"))
        dep.token("r2", True)  # SIGCONT: its agent rejoins, the world revives it
        dep.reporting.add("r2")
        await _until("r2 back and able", lambda: "staffable" in _kinds(c.store))
        row = next(r for r in c.robots() if r.id == "r2")
        assert row.alive and c.get("m-1").state == "running"

    store = _scenario(tmp_path, body, unstaffable_grace_s=30.0, startup_settle_s=0.2)
    try:
        assert seen["lost"] < 1.0
        kinds = _kinds(store)
        assert kinds.index("robot_lost") < kinds.index("robot_back") < kinds.index("staffable")
        (back,) = [e for e in store.events("m-1") if e.kind == "robot_back"]
        assert back.data == {"robot": "r2"}
    finally:
        store.close()


def test_a_mission_nobody_holds_any_more_fails_as_stalled(tmp_path: Path) -> None:
    """`mrcf up` stopped and started again under a running mission: the world resumed it
    from its trace, the agents started afresh and report nothing of it."""
    said: dict[str, Any] = {}

    async def body(c: Commander, dep: Deployment, session: FakeSession) -> None:
        dep.reporting = set()
        t0 = time.monotonic()
        stalled = await _until("stalled", lambda: c.status(c.get("m-1")).stalled)
        said["stalled"] = (time.monotonic() - t0, stalled, c.status(c.get("m-1")))
        waiting = c.submit(PAIR)
        assert waiting.state == "queued"  # it waits for the stalled one to end
        await _until("failed", lambda: c.get("m-1").state == "failed")
        said["failed"] = time.monotonic() - t0

        def aborted() -> set[str]:
            return {
                k.split("/", 1)[1].rsplit("/", 1)[0]  # robot/r1, world
                for k, p in list(session.queries)
                if k.endswith("/control") and json.loads(p)["op"] == "abort"
            }

        await _until(
            "the abort sent to all", lambda: aborted() == {"robot/r1", "robot/r2", "world"}
        )
        # the queued upload took its turn when the stalled mission failed
        assert waiting.state in ("distributing", "running"), waiting.state

    store = _scenario(tmp_path, body, start_at=time.time() - 60)
    try:
        took, stalled, status = said["stalled"]
        assert 0.25 < took < 0.8 and "no robot of the team has reported the mission" in stalled
        assert status.state == "running" and status.reason == stalled
        assert 0.9 < said["failed"] < 1.6
        row = store.get_mission("m-1")
        assert row is not None and row.state == "failed"
        assert row.reason.startswith("stalled for more than 1 s: no robot of the team")
        warnings = [e.data for e in store.events("m-1") if e.kind == "warning"]
        assert [w["kind"] for w in warnings] == ["stalled", "mission_failed"]
    finally:
        store.close()


def test_a_stall_that_clears_is_logged_and_the_mission_goes_on(tmp_path: Path) -> None:
    async def body(c: Commander, dep: Deployment, session: FakeSession) -> None:
        await asyncio.sleep(0.5)
        dep.world = False  # the world restarts
        await _until("stalled", lambda: c.status(c.get("m-1")).stalled)
        assert "the world's state of the mission stopped" in c.status(c.get("m-1")).reason
        dep.world = True  # back, restored from its trace
        await _until("cleared", lambda: not c.status(c.get("m-1")).stalled)
        assert c.status(c.get("m-1")).reason == "" and c.get("m-1").state == "running"

    store = _scenario(tmp_path, body, stall_fail_s=5.0)
    try:
        kinds = _kinds(store)
        assert kinds.count("stall_cleared") == 1
        assert kinds.index("warning") < kinds.index("stall_cleared")
    finally:
        store.close()


def _trace(tmp_path: Path, n: int) -> list[dict[str, Any]]:
    """world.jsonl and r1.jsonl of m-1 up to its `n` first steps; the world's events."""
    world: list[dict[str, Any]] = []
    r1: list[dict[str, Any]] = []
    for step in range(n):
        world.append({"ev": "pose", "step": step, "robot": "r1", "x": step * 0.5, "y": 1.0})
        if step == 10:
            r1.append(
                {
                    "ev": "role",
                    "step": step,
                    "robot": "r1",
                    "op": "begin",
                    "role": "leader",
                    "task": "scan",
                }
            )
        if step == 30:
            world.append({"ev": "achieved", "step": step, "task": "scan"})
        if step == 60:
            world.append({"ev": "achieved", "step": step, "task": "lift"})
    trace = tmp_path / "recorded" / "m-1"  # the recorder's copy (mission_commander/recorder.py)
    trace.mkdir(parents=True, exist_ok=True)
    for name, events in (("world", world), ("r1", r1)):
        lines = "".join(json.dumps(e, sort_keys=True) + "\n" for e in events)
        (trace / f"{name}.jsonl").write_text(lines)
    return world


def test_a_restarted_commander_logs_what_it_missed_once(tmp_path: Path) -> None:
    start_at = time.time() - 8
    store = Store(tmp_path / "commander.sqlite")
    try:
        _store_running(store, "m-1", start_at)
        before = _trace(tmp_path, 20)
        # The commander logged the first 20 steps live, then was SIGKILLed.
        live = [(start_at, ev["ev"], {"source": "world", "mission": "m-1"} | ev) for ev in before]
        store.append_events("m-1", live)
    finally:
        store.close()
    world = _trace(tmp_path, 70)  # what happened while it was down: the mission ended
    in_flight = world[-3:]

    async def body(c: Commander, dep: Deployment, session: FakeSession) -> None:
        # The last events, published just as it subscribed, also arrive live.
        dep.feed(keys.WORLD_EVENTS, encode(WorldEvents(mission="m-1", events=in_flight)))
        dep.done = True
        await _until("completed", lambda: c.get("m-1").state == "completed")
        await asyncio.sleep(0.3)

    store = _scenario(tmp_path, body)
    try:
        events = store.events("m-1", limit=10_000)
        logged = [e.data for e in events if e.data.get("source") == "world"]
        assert [
            {k: v for k, v in d.items() if k not in ("source", "mission")} for d in logged
        ] == world
        (recovered,) = [e for e in events if e.kind == "recovered"]
        assert recovered.data["events"] == len(world) - len(before) + 1  # + r1's role
        assert [e.kind for e in events if e.data.get("source") == "r1"] == ["role"]
        assert events[-1].seq > recovered.seq
        count = store.count_events("m-1")
    finally:
        store.close()

    async def idle(c: Commander, dep: Deployment, session: FakeSession) -> None:
        await asyncio.sleep(0.3)

    store = _scenario(tmp_path, idle)  # and once more: nothing new to recover
    try:
        assert store.count_events("m-1") == count
    finally:
        store.close()


def test_a_reloaded_mission_that_no_robot_holds_fails_at_once(tmp_path: Path) -> None:
    """`mrcf up` restarted under a running mission: asked, every agent of the team says it
    has not received the mission; the commander does not wait for the stall."""
    took: dict[str, float] = {}

    async def body(c: Commander, dep: Deployment, session: FakeSession) -> None:
        dep.reporting = set()
        t0 = time.monotonic()
        await _until("failed", lambda: c.get("m-1").state == "failed")
        took["failed"] = time.monotonic() - t0
        assert c.submit(PAIR).state == "distributing"

    answer = _agents_answer(holding=set())
    store = _scenario(tmp_path, body, time.time() - 60, stall_fail_s=5.0, answer=answer)
    try:
        assert took["failed"] < 1.0
        row = store.get_mission("m-1")
        assert row is not None and row.reason.startswith("nobody holds the mission any more")
        assert "(r1, r2)" in row.reason
        kinds = _kinds(store)
        assert kinds.index("reloaded") < kinds.index("not_holding") < kinds.index("state")
        (event,) = [e for e in store.events("m-1") if e.kind == "not_holding"]
        assert event.data["robots"] == ["r1", "r2"]
    finally:
        store.close()


def test_robots_that_do_not_hold_a_reloaded_mission_cannot_staff_it(tmp_path: Path) -> None:
    async def body(c: Commander, dep: Deployment, session: FakeSession) -> None:
        dep.reporting = {"r1"}  # r2's agent restarted: it holds nothing
        await _until("unstaffable", lambda: _warned(c.store, "unstaffable"))
        assert c.get("m-1").state == "running"  # r1 holds it: the grace runs
        assert c.fleet.robots["r2"].alive

    answer = _agents_answer(holding={"r1"})
    store = _scenario(
        tmp_path,
        body,
        time.time() - 60,
        unstaffable_grace_s=30.0,
        startup_settle_s=0.2,
        answer=answer,
    )
    try:
        (event,) = [e for e in store.events("m-1") if e.kind == "not_holding"]
        assert event.data["robots"] == ["r2"]
        warnings = [e.data for e in store.events("m-1") if e.kind == "warning"]
        assert [w["kind"] for w in warnings] == ["unstaffable"]
    finally:
        store.close()
