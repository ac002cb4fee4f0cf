"""The large-team protocol: targeted statuses with gossip, scoped broadcasts, bounded
knowledge gossip, the simulator's routing index, and rumours that are not passed on; and
the plan strategy on it (a large plan team: statuses to plan peers, broadcasts scoped to
the plan, deaths told by `PeerLost`)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import random

import pytest

from robot_agent.core.gossip import Gossip
from robot_agent.core.knowledge import remote
from robot_agent.core.messages import (
    Achieved,
    Award,
    Bid,
    Cancel,
    Message,
    Observation,
    Offer,
    PeerLost,
    Status,
    Terminate,
    Warning,
)
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.neighbourhood import IDLE_REACH, NEAR_REDRAW
from robot_agent.core.plan.follow import TeamPlanner
from robot_agent.core.regions import Regions
from robot_agent.core.robot import SCOPED_BROADCASTS, RobotCore
from robot_agent.core.strategy import planner_factory
from robot_agent.core.tables import MissionTables
from robot_agent.sim.runner import SimConfig, Simulation, run_sim
from services.lab.bench.scale import dense_side
from services.lab.bench_deploy import generated_mission
from services.lab.validator import validate
from services.protocol.mission import parse_mission

PUSH = frozenset({"push"})


def _grid_tasks(n: int = 100) -> list[Task]:
    """n single-robot tasks on a 10 x 10 lattice, 10 apart; t{i+10} depends on t{i} for the
    tasks of the first row."""
    out = []
    for i in range(n):
        deps = (f"t{i - 10}",) if 10 <= i < 20 else ()
        out.append(Task(f"t{i}", "push", PUSH, 1, (10.0 * (i % 10), 10.0 * (i // 10)), 3, deps))
    return out


def _core(rid: str = "r0", team: int = 20, pos: tuple[float, float] = (0.0, 0.0)) -> RobotCore:
    roster = {f"r{i}": PUSH for i in range(team)}
    return RobotCore(RobotSpec(rid, PUSH, 1.0, pos), _grid_tasks(), random.Random(1), roster=roster)


def _statuses(out: list[Message]) -> list[Status]:
    return [m for m in out if isinstance(m, Status)]


# --- Status: broadcast in a small team, targeted + gossip in a large one ---------------


def test_a_small_team_broadcasts_one_status_per_step() -> None:
    core = _core(team=9)
    out = core.step(0, [Observation((0.0, 0.0), None, 0, False, True)]).messages
    st = _statuses(out)
    assert len(st) == 1 and st[0].dst is None
    assert not core.scoped


def test_a_large_team_sends_fanout_directed_statuses() -> None:
    core = _core(team=40)
    assert core.scoped
    for now in range(5):
        st = _statuses(core.step(now, [Observation((0.0, 0.0), None, 0, False, True)]).messages)
        dsts = [m.dst for m in st]
        assert None not in dsts and "r0" not in dsts
        assert len(set(dsts)) == len(dsts) <= core.params.status_fanout


def test_coalition_peers_get_every_status_of_a_large_team() -> None:
    spec = parse_mission(generated_mission(30, 150, seed=2)).to_spec()
    sim = Simulation(spec, SimConfig(seed=2, loss=0.0, record_trace=False))
    sent: list[tuple[int, str, list[Message]]] = []
    send = sim.network.send

    def spy(step: int, src: str, messages: list[Message], *a: object) -> None:
        sent.append((step, src, list(messages)))
        send(step, src, messages, *a)  # type: ignore[arg-type]

    sim.network.send = spy  # type: ignore[method-assign,assignment]
    checked = 0
    while sim.now < 80:
        sent.clear()
        sim.step()
        for _, src, msgs in sent:
            core = sim.cores[src]
            dsts = {m.dst for m in msgs if isinstance(m, Status)}
            if core.coalition is not None:
                assert set(core.coalition.members) - {src} <= dsts
                checked += 1
            if core.membership is not None:
                assert core.membership.leader in dsts
    assert checked > 50


# --- Gossip ---------------------------------------------------------------------------


def test_gossip_is_everything_while_small() -> None:
    g = Gossip(recent=4, cycle=2)
    for i in range(5):
        g.add(f"t{i}")
    assert g.snapshot() == frozenset(f"t{i}" for i in range(5))


def test_gossip_keeps_the_latest_and_cycles_through_the_rest() -> None:
    g = Gossip(recent=4, cycle=3)
    items = [f"t{i}" for i in range(20)]
    for t in items:
        g.add(t)
    older = items[:-4]
    seen: set[str] = set()
    for _ in range(math.ceil(len(older) / 3)):
        snap = g.snapshot()
        assert set(items[-4:]) <= snap and len(snap) == 7
        seen |= snap - set(items[-4:])
    assert seen == set(older)  # every older fact came round once in 6 snapshots


def test_gossip_rejects_empty_windows() -> None:
    with pytest.raises(ValueError):
        Gossip(recent=0)


# --- scoped broadcasts ----------------------------------------------------------------


def test_far_task_broadcasts_are_ignored_near_and_own_ones_taken() -> None:
    core = _core(team=40, pos=(0.0, 0.0))
    core.step(0, [Observation((0.0, 0.0), None, 0, False, True)])
    assert 0 < core.near_radius < 90
    far, near = "t99", "t0"  # (90, 90) and (0, 0)
    assert not core.wants(Offer("r5", far, 5))
    assert core.wants(Offer("r5", near, 5))
    assert core.wants(Warning("r5", "r0", far, "executing", "r5"))  # directed: always
    assert core.wants(
        Status("r5", None, None, None, 0.0, False, True, (90.0, 90.0), frozenset(), frozenset())
    )
    core.pending_bids[far] = 10
    assert core.wants(Award("r5", far, ("r5",), (1.0,)))  # involved: always


def test_a_completion_is_taken_where_it_unblocks_a_near_task() -> None:
    # r0 sits at t15 (50, 10), which depends on t5 (50, 0): t5's completion matters to it
    # even when t5 itself were out of reach; t95 (50, 90) does not.
    core = _core(team=40, pos=(50.0, 10.0))
    core.step(0, [Observation((50.0, 10.0), None, 0, False, True)])
    assert core.hood is not None
    core.hood.radius = 5.0  # only t15 itself is near
    assert core.wants(Achieved("r5", "t5"))
    assert not core.wants(Achieved("r5", "t95"))
    assert not core.wants(Offer("r5", "t5", 3))


def test_the_routing_index_reaches_every_robot_that_wants_a_broadcast() -> None:
    spec = parse_mission(generated_mission(40, 200, seed=4)).to_spec()
    sim = Simulation(spec, SimConfig(seed=4, loss=0.1, record_trace=False))
    assert sim.routing is not None
    for _ in range(40):
        sim.step()  # the index is rebuilt after each step, from the state it leaves
    index = sim.routing
    assert index is not None
    for t in sorted(sim.tasks):
        msgs: list[Message] = [
            Offer("r1", t, 99),
            Award("r1", t, ("r1",), (0.0,)),
            Cancel("r1", t),
            Achieved("r1", t),
            Terminate("r1", t),
        ]
        assert {type(m) for m in msgs} == set(SCOPED_BROADCASTS)
        for msg in msgs:
            wanting = {r for r, c in sim.cores.items() if r in sim.alive and c.wants(msg)}
            assert wanting <= index.candidates(t, type(msg) is Achieved), (t, msg.kind)


def test_a_large_team_learns_every_completion_gossip_brings_but_only_starts_that_matter() -> None:
    """A robot that knew only the completions near it later chose far tasks long done
    (each such offer drew a warning from every robot near the task)."""
    core = _core(team=40, pos=(0.0, 0.0))
    obs = Observation((0.0, 0.0), None, 0, False, True)
    core.step(0, [obs])
    assert not core.wants(Offer("r5", "t99", 5)) and not core.wants(Offer("r5", "t98", 5))
    gossip = Status(
        "r5", None, None, None, 0.0, False, True, (90.0, 90.0), frozenset({"t99"}),
        frozenset({"t98"}),
    )  # fmt: skip
    core.step(1, [obs, gossip])
    assert "t99" in core.achieved
    assert not core.started  # no task has a soft dependency: no start is kept at all


def test_a_far_completion_is_only_remembered_and_counts_once_its_cell_is_seen() -> None:
    """Most completions a large team's robot hears of are far away: it remembers them and
    passes them on without touching its grid; where it later looks, they count."""
    core = _core(team=40, pos=(0.0, 0.0))
    obs = Observation((0.0, 0.0), None, 0, False, True)
    core.step(0, [obs])
    grid = core.grid
    assert grid is not None
    seen = {c: list(b) for c, b in grid.visited_cells.items()}
    far = frozenset({"t9", "t99"})  # (90, 0), (90, 90); t19 (90, 10) waits on t9
    assert remote(core, "t9") and remote(core, "t99")
    core.step(1, [obs, Status("r5", None, None, None, 0.0, False, True, (90.0, 90.0), far,
                              frozenset())])  # fmt: skip
    assert far <= core.achieved
    assert {c: list(b) for c, b in grid.visited_cells.items()} == seen  # none visited or changed
    assert far <= set(core.gossip_achieved.items)
    held = {t.id for t in grid.held()}  # every cell seen now, filled from what it knows
    assert "t19" in held and not held & far
    assert "t10" not in held  # still waits on t0
    assert not remote(core, "t0")  # (0, 0): near, and what waits on it is near too
    core.step(2, [obs, Status("r5", None, None, None, 0.0, False, True, (0.0, 0.0),
                              frozenset({"t0"}), frozenset())])  # fmt: skip
    assert "t10" in {t.id for t in grid.held()} and "t0" not in {t.id for t in grid.held()}


def test_where_tasks_wait_on_starts_a_large_team_learns_the_starts_near_it() -> None:
    # t1 (10, 0) waits on t0's start (0, 0), t99 (90, 90) on t98's (80, 90)
    soft = {"t1": ("t0",), "t99": ("t98",)}
    tasks = [Task(t.id, t.kind, t.reqcap, t.reqno, t.location, t.work, t.hard_deps,
                  soft.get(t.id, ())) for t in _grid_tasks()]  # fmt: skip
    roster = {f"r{i}": PUSH for i in range(40)}
    core = RobotCore(RobotSpec("r0", PUSH, 1.0, (0.0, 0.0)), tasks, random.Random(1), roster=roster)
    obs = Observation((0.0, 0.0), None, 0, False, True)
    core.step(0, [obs])
    starts = frozenset({"t0", "t98"})
    core.step(1, [obs, Status("r5", "leader", "t0", "r5", 0.0, True, True, (0.0, 0.0),
                              frozenset(), starts)])  # fmt: skip
    assert "t0" in core.started and "t98" not in core.started


def _offers(out: list[Message]) -> list[Offer]:
    return [m for m in out if isinstance(m, Offer) and m.dst is None]


def test_a_far_robot_holds_off_auctioning_so_that_a_nearer_one_opens_first() -> None:
    """30 steps away from the nearest free task (t0), r0 waits auction_hold of them."""
    core = _core(team=40, pos=(-30.0, 0.0))
    obs = Observation((-30.0, 0.0), None, 0, False, True)
    hold = int(core.params.auction_hold * 30.0)
    assert hold >= 2
    for now in range(hold):
        assert not _offers(core.step(now, [obs]).messages), now
        assert core.role is None
    assert [m.task for m in _offers(core.step(hold, [obs]).messages)] == ["t0"]


def test_a_held_off_robot_bids_for_the_nearer_robots_offer() -> None:
    core = _core(team=40, pos=(-30.0, 0.0))
    obs = Observation((-30.0, 0.0), None, 0, False, True)
    core.step(0, [obs])
    assert core.near_radius > 30.0  # t0's offer is heard
    out = core.step(1, [obs, Offer("r5", "t0", 4)]).messages
    assert not _offers(out)
    bids = [m for m in out if isinstance(m, Bid)]
    assert [(b.dst, b.task) for b in bids] == [("r5", "t0")]
    for now in range(2, 12):  # the auction's outcome is awaited, not pre-empted
        assert not _offers(core.step(now, [obs]).messages)


def test_an_idle_robot_hears_only_near_auctions_but_still_takes_up_a_far_task() -> None:
    """The end game: one task left, far away. The neighbourhood stays at its cap (it
    no longer spans the field, every idle robot bidding for every task offered), and
    the robot still offers the task it knows ready, after holding off."""
    core = _core(team=40, pos=(0.0, 0.0))
    obs = Observation((0.0, 0.0), None, 0, False, True)
    done = frozenset(f"t{i}" for i in range(99))
    gossip = Status("r5", None, None, None, 0.0, False, True, (50.0, 50.0), done, done)
    core.step(0, [obs, gossip])
    assert core.achieved == done
    offered = [n for n in range(1, NEAR_REDRAW + 1) if _offers(core.step(n, [obs]).messages)]
    # drawn afresh NEAR_REDRAW steps after the last time
    assert core.hood is not None
    assert core.near_radius == core.hood.radius_cap * IDLE_REACH < math.hypot(90.0, 90.0)
    assert not core.wants(Offer("r5", "t99", 4))
    offered += [n for n in range(NEAR_REDRAW + 1, 40) if _offers(core.step(n, [obs]).messages)]
    assert offered[:1] == [int(core.params.auction_hold * math.hypot(90.0, 90.0))]  # from 0


def test_a_robot_at_its_task_does_not_hold_off() -> None:
    core = _core(team=40, pos=(0.0, 0.0))
    out = core.step(0, [Observation((0.0, 0.0), None, 0, False, True)]).messages
    assert [m.task for m in _offers(out)] == ["t0"]


# --- rumours --------------------------------------------------------------------------


def test_a_rumoured_coalition_is_not_passed_on_but_an_awarded_one_is() -> None:
    obs = Observation((0.0, 0.0), None, 0, False, True)
    rumoured = _core(team=5)
    rumoured.step(0, [obs, Warning("r1", "r0", "t3", "executing", "r2")])
    assert rumoured.task_state("t3").value == "others"  # acted on: not mine to auction
    out = rumoured.step(1, [obs, Offer("r3", "t3", 5)]).messages
    assert not [m for m in out if isinstance(m, Warning)]  # but not passed on

    told = _core(team=5)
    told.step(0, [obs, Award("r1", "t3", ("r2",), (1.0,))])
    out = told.step(1, [obs, Offer("r3", "t3", 5)]).messages
    warns = [m for m in out if isinstance(m, Warning)]
    assert warns and warns[0].reason == "executing" and warns[0].detail == "r2"


# --- whole runs -----------------------------------------------------------------------


@pytest.mark.parametrize(("loss", "kills"), [(0.0, 0), (0.5, 2)])
def test_a_large_team_completes_valid(loss: float, kills: int) -> None:
    spec = parse_mission(generated_mission(30, 150, seed=1)).to_spec()
    cfg = SimConfig(
        seed=1,
        loss=loss,
        max_steps=4000,
        kills=tuple((f"r{i + 1}", 60 + 30 * i) for i in range(kills)),
    )
    res = run_sim(spec, cfg)
    assert res.completed
    assert validate(spec, res.trace) == []


def test_a_large_team_run_is_deterministic() -> None:
    spec = parse_mission(generated_mission(30, 150, seed=5)).to_spec()

    def digest() -> str:
        res = run_sim(spec, SimConfig(seed=5, loss=0.3, max_steps=4000))
        return hashlib.sha256(json.dumps(res.trace, sort_keys=True).encode()).hexdigest()

    assert digest() == digest()


def test_a_deployed_robot_hears_a_region_of_every_broadcast_its_core_wants() -> None:
    """What makes region keys safe on Zenoh: a broadcast is put to its regions, and a
    robot subscribes to `Regions.heard_by`; every broadcast its core would take in must
    concern one of those regions."""
    spec = parse_mission(generated_mission(40, 200, seed=4)).to_spec()
    sim = Simulation(spec, SimConfig(seed=4, loss=0.1, record_trace=False))
    regions = Regions(MissionTables(spec.tasks))
    checked = 0
    for step in range(60):
        sim.step()
        if step % 20:
            continue
        for rid, core in sim.cores.items():
            heard = regions.heard_by(core)
            if heard is None:
                continue
            for t in sorted(sim.tasks):
                for msg in (Offer("r1", t, 99), Achieved("r1", t)):
                    if core.wants(msg):
                        concerns = set(regions.of_broadcast(t, type(msg) is Achieved))
                        assert concerns & heard, (rid, t, msg.kind)
                        checked += 1
    assert checked > 1000  # not vacuous: many broadcasts were wanted
    assert len(regions.grid.cells) > 9


# --- the plan strategy on the large-team protocol (`RobotCore.plan_scoped`) ----------


def _spec(robots: int, seed: int = 1):  # type: ignore[no-untyped-def]
    return parse_mission(
        generated_mission(robots, 5 * robots, seed, side=dense_side(robots))
    ).to_spec()


def _sim(robots: int, seed: int = 1, **cfg: object) -> Simulation:
    spec = _spec(robots, seed)
    config = SimConfig(seed=seed, record_trace=True, **cfg)  # type: ignore[arg-type]
    return Simulation(spec, config, planner=planner_factory("plan", spec.team, spec.tasks))


def test_only_a_large_plan_team_is_plan_scoped() -> None:
    assert not any(c.plan_scoped for c in _sim(9).cores.values())
    cores = _sim(12).cores.values()
    assert all(c.plan_scoped and not c.large_team and c.hood is None for c in cores)


def test_a_large_plan_robot_sends_directed_statuses_to_its_plan_peers() -> None:
    sim = _sim(20)
    core = sim.cores["r1"]
    planner = core.planner
    assert isinstance(planner, TeamPlanner)
    out = core.step(0, [Observation(core.position, None, 0, False, True)]).messages
    dsts = {m.dst for m in out if isinstance(m, Status)}
    assert None not in dsts and "r1" not in dsts
    peers = set(planner.status_peers(core)) - {"r1"}
    assert peers <= dsts
    assert len(dsts) <= len(peers) + core.params.status_fanout + len(core.team) // 10


def test_a_large_plan_robot_takes_in_offers_only_for_its_planned_tasks() -> None:
    sim = _sim(20)
    core = sim.cores["r1"]
    planner = core.planner
    assert isinstance(planner, TeamPlanner)
    planned = planner.interest(core)
    assert planned is not None and len(planned) == 1
    (mine,) = planned
    other = next(t for t in sorted(core.tasks) if t not in planner.mine)
    assert core.wants(Offer("r2", mine, 5))
    assert not core.wants(Offer("r2", other, 5))
    assert mine in core.involved()


def test_a_kill_is_told_by_peer_lost_and_the_survivors_repair() -> None:
    sim = _sim(12, kills=(("r3", 10),), lease=4)
    for _ in range(16):
        sim.step()
    for rid, core in sim.cores.items():
        if rid == "r3":
            continue
        assert "r3" in core.lost
        planner = core.planner or core.fallen_planner
        assert isinstance(planner, TeamPlanner)
        assert "r3" in planner.gone


def test_a_peer_lost_makes_the_planner_count_the_robot_gone() -> None:
    core = _sim(12).cores["r1"]
    planner = core.planner
    assert isinstance(planner, TeamPlanner)
    core.step(0, [Observation(core.position, None, 0, False, True), PeerLost("r4")])
    assert planner.gone == frozenset({"r4"})


def test_a_fallen_back_plan_robot_runs_the_large_team_protocol() -> None:
    core = _sim(20).cores["r1"]
    planner = core.planner
    assert isinstance(planner, TeamPlanner)
    planner._fall_back(core, "test")
    core.step(0, [Observation(core.position, None, 0, False, True)])
    assert core.planner is None and core.fallen_planner is planner
    assert core.large_team and core.scoped and not core.plan_scoped


def test_a_30_robot_plan_team_completes_under_loss_and_a_kill_valid() -> None:
    spec = _spec(30)
    cfg = SimConfig(seed=1, loss=0.3, kills=(("r1", 40),), max_steps=4000)
    res = run_sim(spec, cfg, planner=planner_factory("plan", spec.team, spec.tasks))
    assert res.completed
    assert validate(spec, res.trace) == []


def _deliveries_per_robot_step(robots: int) -> float:
    sim = _sim(robots)
    for _ in range(60):
        sim.step()
    return sim.result().delivered / (60 * robots)


def test_deliveries_per_robot_step_are_bounded_at_constant_density() -> None:
    small, large = _deliveries_per_robot_step(10), _deliveries_per_robot_step(40)
    assert large <= 1.5 * small
    assert small < 9  # a Status broadcast to 10 robots alone would be 9


def test_a_large_plan_team_run_is_deterministic() -> None:
    spec = _spec(20, seed=5)

    def digest() -> str:
        res = run_sim(
            spec,
            SimConfig(seed=5, loss=0.3, kills=(("r2", 30),), max_steps=4000),
            planner=planner_factory("plan", spec.team, spec.tasks),
        )
        return hashlib.sha256(json.dumps(res.trace, sort_keys=True).encode()).hexdigest()

    assert digest() == digest()


def _gossip_steps(core: RobotCore, steps: int) -> list[int]:
    """The steps at which a plan robot sent a Status to someone its plan does not need."""
    planner = core.planner
    assert isinstance(planner, TeamPlanner)
    out = []
    for step in range(steps):
        sent = core.step(step, [Observation(core.position, None, 0, False, True)]).messages
        dsts = {m.dst for m in sent if isinstance(m, Status)}
        if dsts - set(planner.status_peers(core)):
            out.append(step)
    return out


def test_a_large_plan_robot_gossips_only_every_few_steps_each_on_its_own_phase() -> None:
    sim = _sim(20)
    every = sim.cores["r1"].params.plan_gossip_every
    assert every > 1
    gossiped = _gossip_steps(sim.cores["r1"], 3 * every)
    assert len(gossiped) == 3
    assert [b - a for a, b in itertools.pairwise(gossiped)] == [every, every]
    # the team does not gossip in step: the robots' first gossip steps differ
    firsts = {_gossip_steps(c, every)[0] for c in sim.cores.values()}
    assert len(firsts) > 1
