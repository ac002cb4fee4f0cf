"""Unit tests of the four roles of `RobotCore`, one group per role, plus Figure 2's order.

Cores are driven by hand with made-up inboxes (or a few of them wired by `Link`); the
mission is `core_helpers.MISSION`: find (sense, 1 robot), push2 (push, 2 robots, hard
dependency find), push3 (push, 3 robots). From the origin every task costs 12.0; from
(5, 0) push2 costs 7.0 and push3 about 13.18.
"""

from __future__ import annotations

from pathlib import Path

from robot_agent.core.messages import (
    Accept,
    Achieved,
    Award,
    Bid,
    Cancel,
    Command,
    Join,
    Leave,
    Offer,
    Outbox,
    Release,
    Terminate,
)
from robot_agent.core.model import Task
from robot_agent.core.robot import RobotCore
from robot_agent.core.states import TaskState
from robot_agent.sim.runner import SimConfig, Simulation
from services.protocol.mission import load_mission
from tests.core_helpers import (
    BOTH,
    FIND,
    PUSH,
    PUSH2,
    PUSH3,
    SENSE,
    Link,
    Pos,
    award,
    cost_from,
    make_core,
    non_status,
    obs,
    role_events,
    run_steps,
    sent,
    status,
    status_of,
    warnings,
)

FIND_DONE = Achieved("z", "find")
EAST: Pos = (5.0, 0.0)  # push2 costs 7.0 from here
C2_EAST = cost_from(EAST, PUSH2)
C3_EAST = cost_from(EAST, PUSH3)


def offers(out: Outbox) -> list[Offer]:
    return sent(out, Offer)


# --- auctioneer ----------------------------------------------------------------------------


def test_auctioneer_opens_auction_for_cheapest_free_task() -> None:
    """Rule: an idle robot auctions the minimum-cost free task it can do (push2 7.0 < push3)."""
    a = make_core("a", BOTH, EAST)
    out = a.step(0, [obs(EAST), FIND_DONE])
    assert non_status(out) == [Offer("a", "push2", 4)]
    assert role_events(out) == [("begin", "auctioneer", "push2")]
    assert status(out).role == "auctioneer" and status(out).task == "push2"


def test_auctioneer_skips_task_whose_hard_deps_are_not_achieved() -> None:
    """Rule: push2 is cheapest but its hard dependency find is not known achieved."""
    a = make_core("a", BOTH, EAST)
    out = a.step(0, [obs(EAST)])
    assert non_status(out) == [Offer("a", "push3", 4)]


def test_auctioneer_skips_task_it_is_not_capable_of() -> None:
    """Rule: a pusher standing next to find (sense) auctions push3 instead."""
    pos: Pos = (-9.0, 0.0)
    assert cost_from(pos, FIND) < cost_from(pos, PUSH3)
    a = make_core("a", PUSH, pos)
    out = a.step(0, [obs(pos)])
    assert non_status(out) == [Offer("a", "push3", 4)]


def test_auctioneer_rebroadcasts_offer_every_step_until_closes_at() -> None:
    """Rule: the offer is re-broadcast each step the auction is open (closes_at = 0 + 4)."""
    a = make_core("a", PUSH)
    outs = run_steps(a, 0, 5)
    assert [offers(outs[s]) for s in range(4)] == [[Offer("a", "push3", 4)]] * 4
    assert offers(outs[4]) == []


def test_auctioneer_bids_itself_and_may_win_alone() -> None:
    """Rule: the auctioneer's own bid counts; with reqno 1 it awards the task to itself."""
    a = make_core("a", SENSE)
    outs = run_steps(a, 0, 5)
    assert non_status(outs[4]) == [Award("a", "find", ("a",), (12.0,))]
    assert role_events(outs[4]) == [("end", "auctioneer", "find"), ("begin", "leader", "find")]
    assert outs[4].command == Command("find", FIND.location, execute=True)


def test_auctioneer_cancels_and_backs_off_when_fewer_than_reqno_bids() -> None:
    """Rule: 2 bids for push3 (reqno 3) cancel the auction; it is not re-offered at once."""
    a = make_core("a", PUSH)
    outs = run_steps(a, 0, 12, inboxes={2: [Bid("b", "a", "push3", 5.0)]})
    assert non_status(outs[4]) == [Cancel("a", "push3")]
    assert role_events(outs[4]) == [("end", "auctioneer", "push3")]
    reoffer = min(s for s in range(5, 12) if offers(outs[s]))
    max_backoff = a.params.max_backoff
    assert 4 + 2 <= reoffer <= 4 + 2 + max_backoff
    assert offers(outs[reoffer]) == [Offer("a", "push3", reoffer + 4)]


def test_auctioneer_awards_lowest_costs_leader_first_ties_by_id() -> None:
    """Rule: the reqno cheapest bids win, the cheapest leads, equal costs go by robot id."""
    r2 = make_core("r2", PUSH)  # its own bid: 12.0
    bids = {
        1: [Bid("r4", "r2", "push3", 3.0), Bid("r1", "r2", "push3", 5.0)],
        3: [Bid("r3", "r2", "push3", 3.0), Bid("r5", "r2", "push3", 9.0)],
    }
    outs = run_steps(r2, 0, 6, inboxes=bids)
    assert non_status(outs[4]) == [Award("r2", "push3", ("r3", "r4", "r1"), (3.0, 3.0, 5.0))]
    assert role_events(outs[4]) == [("end", "auctioneer", "push3")]
    assert non_status(outs[5]) == []  # one Award, broadcast once


def test_auctioneer_may_select_itself_as_member() -> None:
    """Rule: an auctioneer ranked among the winners (not first) accepts as member."""
    r2 = make_core("r2", PUSH)
    bids = {2: [Bid("r3", "r2", "push3", 1.0), Bid("r1", "r2", "push3", 20.0)]}
    outs = run_steps(r2, 0, 5, inboxes=bids)
    assert non_status(outs[4]) == [
        Award("r2", "push3", ("r3", "r2", "r1"), (1.0, 12.0, 20.0)),
        Accept("r2", "r3", "push3", 12.0),
    ]
    assert role_events(outs[4]) == [("end", "auctioneer", "push3"), ("begin", "member", "push3")]


# --- bidder --------------------------------------------------------------------------------


def test_bidder_bids_its_cost_on_a_valid_offer() -> None:
    """Rule: an idle capable robot bids its cost, and opens no auction while it waits."""
    b = make_core("b", PUSH)
    out = b.step(0, [obs((0.0, 0.0)), Offer("a", "push3", 4)])
    assert non_status(out) == [Bid("b", "a", "push3", 12.0)]
    assert role_events(out) == []
    assert non_status(b.step(1, [obs((0.0, 0.0))])) == []


def test_bidder_does_not_bid_when_incapable() -> None:
    """Rule: a sense-only robot does not bid for push3 (it auctions find instead)."""
    b = make_core("b", SENSE)
    out = b.step(0, [obs((0.0, 0.0)), Offer("a", "push3", 4)])
    assert non_status(out) == [Offer("b", "find", 4)]


def test_bidder_does_not_bid_when_hard_deps_not_achieved() -> None:
    """Rule: no bid for push2 while find is not known achieved."""
    b = make_core("b", PUSH, EAST)
    out = b.step(0, [obs(EAST), Offer("a", "push2", 4)])
    assert sent(out, Bid) == []
    assert non_status(out) == [Offer("b", "push3", 4)]


def test_bidder_does_not_bid_when_it_holds_a_role() -> None:
    """Rule: only an idle robot bids: an auctioneer of push3 ignores an offer for push2."""
    b = make_core("b", PUSH, EAST)
    b.step(0, [obs(EAST)])
    out = b.step(1, [obs(EAST), FIND_DONE, Offer("a", "push2", 5)])
    assert non_status(out) == [Offer("b", "push3", 4)]


def test_bidder_accepts_only_the_cheapest_award_and_tells_its_leader() -> None:
    """Rule: of two awards, the cheaper (push2) is accepted, by Accept to its named leader."""
    b = make_core("b", PUSH, EAST)
    out0 = b.step(0, [obs(EAST), FIND_DONE, Offer("a3", "push3", 4), Offer("a2", "push2", 4)])
    assert non_status(out0) == [Bid("b", "a3", "push3", C3_EAST), Bid("b", "a2", "push2", C2_EAST)]
    aw3 = award("a3", "push3", ("x3", "b", "y3"), (1.0, C3_EAST, 14.0))
    aw2 = award("a2", "push2", ("x2", "b"), (2.0, C2_EAST))
    out4 = b.step(4, [obs(EAST), aw3, aw2])
    assert non_status(out4) == [Accept("b", "x2", "push2", C2_EAST)]
    assert role_events(out4) == [("begin", "member", "push2")]
    assert (status(out4).role, status(out4).task, status(out4).leader) == ("member", "push2", "x2")
    out5 = b.step(5, [obs(EAST), aw3])
    assert non_status(out5) == []
    assert role_events(out5) == []


# --- leader --------------------------------------------------------------------------------


NORTH: Pos = (0.0, 5.0)  # push3 costs 7.0 from here
C3_NORTH = cost_from(NORTH, PUSH3)


def lead(task: Task, coalition: tuple[str, ...], costs: tuple[float, ...]) -> RobotCore:
    """Core "L", leader of `task` by an award from "a" at step 0; it stands at EAST for
    push2 and at NORTH for push3, so the award is its cheapest option."""
    pos = EAST if task is PUSH2 else NORTH
    core = make_core("L", PUSH, pos)
    out = core.step(0, [obs(pos), FIND_DONE, award("a", task.id, coalition, costs)])
    assert role_events(out) == [("begin", "leader", task.id)]
    return core


def member_status(src: str, task: str, cost: float, leader: str = "L") -> object:
    return status_of(src, "member", task, leader, cost)


def test_leader_broadcasts_members_and_max_cost_every_step() -> None:
    """Rule: the leader's Status carries the coalition (leader first) and the max cost of
    the members a cheaper robot could replace (never the leader itself, which stays)."""
    leader = lead(PUSH2, ("L", "m"), (C2_EAST, 9.0))
    inboxes = {
        1: [member_status("m", "push2", 9.0)],
        2: [member_status("m", "push2", 8.5)],
        3: [member_status("m", "push2", 6.0)],
    }
    outs = run_steps(leader, 1, 4, inboxes=inboxes)
    got = [(status(o).role, status(o).members, status(o).maxcost) for o in outs.values()]
    assert got == [
        ("leader", ("L", "m"), 9.0),
        ("leader", ("L", "m"), 8.5),
        ("leader", ("L", "m"), 6.0),
    ]


def test_leader_adds_robot_that_sends_join() -> None:
    """Rule: a Join request is granted at once: the joiner is in the next Status."""
    leader = lead(PUSH3, ("L", "m", "n"), (C3_NORTH, 14.0, 15.0))
    inboxes = {
        1: [Leave("m", "L", "push3"), member_status("n", "push3", 15.0)],
        2: [Join("j", "L", "push3", 4.0), member_status("n", "push3", 15.0)],
    }
    outs = run_steps(leader, 1, 3, inboxes=inboxes)
    assert status(outs[1]).members == ("L", "n")
    assert status(outs[2]).members == ("L", "j", "n")
    assert non_status(outs[2]) == []


def test_leader_adds_robot_whose_status_names_it_leader() -> None:
    """Rule: a member's "under execution" Status naming me is a join request."""
    leader = lead(PUSH3, ("L", "m", "n"), (C3_NORTH, 14.0, 15.0))
    inboxes = {
        1: [Leave("m", "L", "push3"), member_status("n", "push3", 15.0)],
        2: [member_status("j", "push3", 4.0), member_status("n", "push3", 15.0)],
    }
    outs = run_steps(leader, 1, 3, inboxes=inboxes)
    assert status(outs[2]).members == ("L", "j", "n")
    assert status(outs[2]).maxcost == 15.0


def test_leader_releases_highest_cost_surplus_only_once_over_reqno() -> None:
    """Rule: members are locked while the coalition is at reqno; a cheaper joiner replaces
    the highest-cost member, whose later heartbeats do not bring it back."""
    leader = lead(PUSH2, ("L", "m"), (C2_EAST, 9.0))
    inboxes: dict[int, list[object]] = {s: [member_status("m", "push2", 9.0)] for s in range(1, 9)}
    inboxes[6].append(Join("j", "L", "push2", 3.0))
    outs = run_steps(leader, 1, 9, inboxes=inboxes)
    assert [non_status(outs[s]) for s in range(1, 6)] == [[]] * 5
    assert non_status(outs[6]) == [Release("L", "m", "push2")]
    assert (status(outs[6]).members, status(outs[6]).released) == (("L", "j"), ("m",))
    assert status(outs[8]).members == ("L", "j")
    assert status(outs[8]).maxcost == 3.0  # j: the only member that could be replaced


def test_leader_drops_member_that_stopped_reporting() -> None:
    """Rule: a member not heard for more than member_timeout (8) steps is dropped."""
    leader = lead(PUSH2, ("L", "m"), (C2_EAST, 9.0))
    inboxes = {s: [member_status("m", "push2", 9.0)] for s in range(1, 4)}  # last heard: 3
    outs = run_steps(leader, 1, 13, inboxes=inboxes)
    assert [warnings(outs[s]) for s in range(1, 12)] == [[]] * 11
    assert [(w.precaution, w.task) for w in warnings(outs[12])] == [("member_silent", "push2")]
    assert status(outs[11]).members == ("L", "m")
    assert status(outs[12]).members == ("L",)


def test_leader_terminates_after_terminate_timeout_short_of_members() -> None:
    """Rule: short of reqno since step 1, the leader terminates at step 1 + 20, not before."""
    leader = lead(PUSH3, ("L", "m", "n"), (C3_NORTH, 14.0, 15.0))
    inboxes: dict[int, list[object]] = {
        s: [member_status("n", "push3", 15.0)] for s in range(1, 23)
    }
    inboxes[1].append(Leave("m", "L", "push3"))
    outs = run_steps(leader, 1, 22, inboxes=inboxes)
    assert [sent(outs[s], Terminate) for s in range(1, 21)] == [[]] * 20
    assert sent(outs[21], Terminate) == [Terminate("L", "push3")]
    assert role_events(outs[21])[0] == ("end", "leader", "push3")


# --- member --------------------------------------------------------------------------------


def join_as_member() -> tuple[RobotCore, Outbox]:
    """Core "m" at EAST, awarded push2 as member of leader "L" (auctioneer "a") at step 0.

    Its mission has no push3, so once out of the coalition it has nothing else to do."""
    core = make_core("m", PUSH, EAST, tasks=(FIND, PUSH2))
    out = core.step(0, [obs(EAST), FIND_DONE, award("a", "push2", ("L", "m"), (3.0, C2_EAST))])
    return core, out


def leader_status(task: str = "push2", members: tuple[str, ...] = ("L", "m")) -> object:
    return status_of("L", "leader", task, cost=3.0, members=members, maxcost=C2_EAST)


def test_member_executes_at_task_location() -> None:
    """Rule: a member orders its executor to the task's site, executing."""
    _, out = join_as_member()
    assert non_status(out) == [Accept("m", "L", "push2", C2_EAST)]
    assert role_events(out) == [("begin", "member", "push2")]
    assert out.command == Command("push2", PUSH2.location, execute=True)


def test_member_sends_under_execution_status_with_cost_each_step() -> None:
    """Rule: every step the member's Status says member of push2 under L, with its cost."""
    m, _ = join_as_member()
    path: list[tuple[Pos, str | None]] = [((7.0, 0.0), None), ((10.0, 0.0), "push2")]
    got = []
    for s, (pos, site) in enumerate(path, start=1):
        out = m.step(s, [obs(pos, site), leader_status()])
        st = status(out)
        got.append((st.role, st.task, st.leader, st.cost, st.at_site, out.command.execute))
    assert got == [
        ("member", "push2", "L", cost_from((7.0, 0.0), PUSH2), False, True),
        ("member", "push2", "L", cost_from((10.0, 0.0), PUSH2), True, True),
    ]


def test_member_leaves_on_release_from_its_leader_only() -> None:
    """Rule: a Release from another robot is ignored; the leader's Release ends the role."""
    m, _ = join_as_member()
    out1 = m.step(1, [obs(EAST), leader_status(), Release("x", "m", "push2")])
    assert status(out1).role == "member"
    after = leader_status(members=("L", "j"))
    out2 = m.step(2, [obs(EAST), Release("L", "m", "push2"), after])
    assert role_events(out2) == [("end", "member", "push2")]
    assert non_status(out2) == []
    assert out2.command == Command()
    assert status(out2).role is None


def test_released_member_stays_away_for_release_cooldown() -> None:
    """Rule: a released robot does not rejoin its task for release_cooldown (12) steps,
    even when its former coalition is short (a join candidate), and may rejoin after."""
    m, _ = join_as_member()
    short = status_of("L", "leader", "push2", cost=3.0, members=("L",), maxcost=3.0)
    inboxes: dict[int, list[object]] = {s: [short] for s in range(2, 16)}
    inboxes[1] = [leader_status()]
    inboxes[2] = [Release("L", "m", "push2"), short]
    outs = run_steps(m, 1, 16, inboxes=inboxes)
    assert [non_status(outs[s]) for s in range(2, 15)] == [[]] * 13
    assert non_status(outs[15]) == [Join("m", "L", "push2", C2_EAST)]


def test_released_member_does_not_auction_the_task_it_left() -> None:
    """Rule: the task a robot was just released from is still executed by its former
    coalition (state "others"), also when the leader's Status of that step was lost; the
    robot must not open an auction for it."""
    m, _ = join_as_member()
    m.step(1, [obs(EAST), leader_status()])
    out2 = m.step(2, [obs(EAST), Release("L", "m", "push2")])
    assert role_events(out2) == [("end", "member", "push2")]
    assert non_status(out2) == []
    assert m.task_state("push2").value == "others"


def test_member_follows_its_leader_while_it_reports() -> None:
    """Rule: a member stays with the award's leader (not the auctioneer) for as long as
    the leader reports, well past leader_timeout."""
    m, _ = join_as_member()
    outs = run_steps(m, 1, 25, inboxes={s: [leader_status()] for s in range(1, 25)})
    assert {(status(o).role, status(o).leader) for o in outs.values()} == {("member", "L")}
    assert all(o.events == [] and non_status(o) == [] for o in outs.values())


# --- Figure 2: the priority order of action selection --------------------------------------


def test_join_of_costlier_coalition_beats_award_of_equal_cost() -> None:
    """Rule: join (push3, max cost 20 > mine 12) ranks before an award (push2) at cost 12,
    although the task-id tie-break alone would pick push2."""
    r = make_core("r", PUSH)
    running = status_of("c", "leader", "push3", members=("c", "p", "q"), maxcost=20.0)
    out = r.step(
        0, [obs((0.0, 0.0)), FIND_DONE, award("a", "push2", ("r", "x"), (12.0, 5.0)), running]
    )
    assert non_status(out) == [Join("r", "c", "push3", 12.0)]
    assert role_events(out) == [("begin", "member", "push3")]


def test_award_beats_free_task_of_equal_cost() -> None:
    """Rule: an award (push3) ranks before a free task (push2) at cost 12."""
    r = make_core("r", PUSH)
    aw = award("a", "push3", ("x", "r", "y"), (5.0, 12.0, 6.0))
    out = r.step(0, [obs((0.0, 0.0)), FIND_DONE, aw])
    assert non_status(out) == [Accept("r", "x", "push3", 12.0)]


def test_no_join_when_my_cost_is_not_below_max_cost_by_the_margin() -> None:
    """Rule: a full coalition with max cost 13 (< 12 + join_margin 2) is not joined."""
    r = make_core("r", PUSH)
    running = status_of("c", "leader", "push3", members=("c", "p", "q"), maxcost=13.0)
    out = r.step(0, [obs((0.0, 0.0)), FIND_DONE, running])
    assert non_status(out) == [Offer("r", "push2", 4)]


def test_coalition_heard_only_through_a_member_is_not_joined_blindly() -> None:
    """Rule: join a running coalition only if its max cost is above mine (or it is known
    to be short). A member's Status names the leader but carries neither the members nor
    the max cost: the robot waits for the leader's Status instead of joining."""
    r = make_core("r", PUSH)
    out = r.step(0, [obs((0.0, 0.0)), status_of("p", "member", "push3", "c", 3.0)])
    assert non_status(out) == []
    assert role_events(out) == []
    assert r.task_state("push3").value == "others"


def test_free_tasks_of_equal_cost_fewest_soft_deps_first() -> None:
    """Rule: among equal-cost free tasks, fewer soft dependencies first (before reqno)."""
    tasks = (
        Task("alpha", "push", PUSH, 1, (10.0, 0.0), 2, soft_deps=("gamma",)),
        Task("zeta", "push", PUSH, 2, (0.0, 10.0), 4),
        Task("gamma", "push", PUSH, 1, (90.0, 90.0), 2),
    )
    r = make_core("r", PUSH, tasks=tasks)
    out = r.step(0, [obs((0.0, 0.0)), status_of("g", started=("gamma",))])
    assert non_status(out) == [Offer("r", "zeta", 4)]


def test_free_tasks_of_equal_cost_fewest_required_robots_first() -> None:
    """Rule: among equal-cost free tasks without soft dependencies, fewer robots first."""
    tasks = (
        Task("alpha", "push", PUSH, 2, (10.0, 0.0), 4),
        Task("zeta", "push", PUSH, 1, (0.0, 10.0), 2),
    )
    r = make_core("r", PUSH, tasks=tasks)
    out = r.step(0, [obs((0.0, 0.0))])
    assert non_status(out) == [Offer("r", "zeta", 4)]


# --- the roles together --------------------------------------------------------------------


def test_two_robot_auction_to_completion() -> None:
    """Rules together: both auction push2, r2 yields and bids, r1 (cheaper) leads, r2
    accepts as member; both work from step 6, push2 (work 4) is achieved at step 9, and
    at step 10 both announce it and end their roles."""
    r1 = make_core("r1", PUSH, (8.0, 0.0))
    r2 = make_core("r2", PUSH, (6.0, 0.0))
    link = Link.of(r1, r2)
    link.inject(0, "r1", FIND_DONE)
    link.inject(0, "r2", FIND_DONE)
    outs = link.run(11)
    assert non_status(outs[4]["r1"]) == [Award("r1", "push2", ("r1", "r2"), (4.0, 6.0))]
    assert non_status(outs[5]["r2"]) == [Accept("r2", "r1", "push2", 6.0)]
    assert link.first_step("r1", lambda o: status(o).at_site) == 5
    assert link.first_step("r2", lambda o: status(o).at_site) == 6
    assert link.achieved == {"push2"}
    assert sent(outs[10]["r1"], Achieved) == [Achieved("r1", "push2")]
    assert role_events(outs[10]["r1"])[0] == ("end", "leader", "push2")
    assert role_events(outs[10]["r2"])[0] == ("end", "member", "push2")
    assert [sent(outs[s]["r1"], Achieved) for s in range(10)] == [[]] * 10


MISSIONS = Path(__file__).resolve().parent.parent / "missions"


def test_task_states_lists_what_task_state_says_of_every_task() -> None:
    """`task_states` (what an agent publishes) walks only a robot's own task, awards and
    views: along a lossy run of a shipped mission it matches `task_state` over the whole
    mission, leaving out free and achieved tasks."""
    spec = load_mission(MISSIONS / "construction-9.json").to_spec()
    sim = Simulation(spec, SimConfig(seed=4, loss=0.3))
    seen: set[TaskState] = set()
    while not sim.done and sim.now < 2000:
        sim.step()
        for core in sim.cores.values():
            every = {t: core.task_state(t) for t in core.tasks}
            quiet = (TaskState.FREE, TaskState.ACHIEVED)
            wanted = {t: s for t, s in every.items() if s not in quiet}
            assert core.task_states() == wanted, (sim.now, core.id)
            seen.update(wanted.values())
    assert sim.done
    # the run went through the states the shortcut must find
    assert {TaskState.SELECTED, TaskState.OTHERS, TaskState.READY, TaskState.OWN} <= seen
