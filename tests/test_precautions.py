"""Unit tests of the seven precautions (`docs/design.md`, "Core"), one or two each.

Each test sets up the conflict by hand (or on a few cores wired by `Link`), then asserts
the warning's name, the exact messages, and the resolution (roles and task states).
Mission and geometry: see `core_helpers` (from the origin every task costs 12.0).
"""

from __future__ import annotations

from robot_agent.core.messages import (
    Accept,
    Achieved,
    Bid,
    Cancel,
    Command,
    Join,
    Leave,
    Offer,
    PeerLost,
    Release,
    Terminate,
    Warning,
)
from robot_agent.core.robot import RobotCore
from robot_agent.core.states import TaskState
from tests.core_helpers import (
    FIND,
    ORIGIN,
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
    warning_names,
)

FIND_DONE = Achieved("z", "find")
EAST: Pos = (5.0, 0.0)
C2_EAST = cost_from(EAST, PUSH2)


def member_of_push2(robot: str = "m", leader: str = "L") -> RobotCore:
    """`robot` at EAST, member of `leader`'s push2 coalition since step 0 (mission without
    push3, so the robot has nothing else to do); it heard its leader at step 1."""
    core = make_core(robot, PUSH, EAST, tasks=(FIND, PUSH2))
    out = core.step(0, [obs(EAST), FIND_DONE, award("a", "push2", (leader, robot), (3.0, 7.0))])
    assert role_events(out) == [("begin", "member", "push2")]
    core.step(1, [obs(EAST), leader_of_push2(leader, (leader, robot))])
    return core


def leader_of_push2(
    src: str = "L", members: tuple[str, ...] = ("L", "m"), released: tuple[str, ...] = ()
) -> object:
    return status_of(
        src, "leader", "push2", cost=3.0, members=members, maxcost=7.0, released=released
    )


def push3_coalition() -> Link:
    """r1 (cost 3), r2 (4), r3 (5) all auction push3 at step 0; r2 and r3 yield and bid;
    r1 awards at step 4 and leads; r2 and r3 accept at step 5. Returns the link at step 6."""
    cores = [make_core(f"r{i}", PUSH, (0.0, 10.0 - i)) for i in (1, 2, 3)]
    link = Link.of(*cores)
    link.run(6)
    assert link.roles() == {
        "r1": ("leader", "push3"),
        "r2": ("member", "push3"),
        "r3": ("member", "push3"),
    }
    return link


def step_of(link: Link, robot: str, precaution: str) -> int | None:
    return link.first_step(robot, lambda o: precaution in warning_names(o))


# --- 1. invalid_offer ----------------------------------------------------------------------


def test_offer_for_achieved_task_is_warned_and_auctioneer_withdraws() -> None:
    """Precaution 1 (invalid_offer): an offer for a task known achieved gets a Warning
    "achieved" back; the auctioneer, told so, marks it achieved and ends its auction."""
    b = make_core("b", SENSE)
    b.step(0, [obs(ORIGIN), FIND_DONE])
    out_b = b.step(1, [obs(ORIGIN), Offer("a", "find", 4)])
    assert non_status(out_b) == [Warning("b", "a", "find", "achieved", None)]
    assert warning_names(out_b) == ["invalid_offer"]

    a = make_core("a", SENSE)
    assert non_status(a.step(0, [obs(ORIGIN)])) == [Offer("a", "find", 4)]
    out_a = a.step(1, [obs(ORIGIN), Warning("b", "a", "find", "achieved", None)])
    assert role_events(out_a) == [("end", "auctioneer", "find")]
    assert non_status(out_a) == []
    assert a.task_state("find") is TaskState.ACHIEVED
    assert "find" in status(out_a).achieved


def test_offer_for_executing_task_is_warned_and_auctioneer_withdraws() -> None:
    """Precaution 1 (invalid_offer): a member of push2's coalition answers an offer for it
    with Warning "executing" naming its leader; the auctioneer cancels its auction."""
    m = member_of_push2()
    out_m = m.step(2, [obs(EAST), leader_of_push2(), Offer("a", "push2", 5)])
    assert non_status(out_m) == [Warning("m", "a", "push2", "executing", "L")]
    assert warning_names(out_m) == ["invalid_offer"]

    a = make_core("a", PUSH, EAST, tasks=(FIND, PUSH2))
    assert non_status(a.step(0, [obs(EAST), FIND_DONE])) == [Offer("a", "push2", 4)]
    out_a = a.step(1, [obs(EAST), Warning("m", "a", "push2", "executing", "L")])
    assert warning_names(out_a) == ["invalid_offer"]
    assert sent(out_a, Cancel) == [Cancel("a", "push2")]
    assert sent(out_a, Offer) == []
    assert role_events(out_a)[0] == ("end", "auctioneer", "push2")


def test_auctioneer_told_executing_does_not_join_the_unknown_coalition() -> None:
    """Precaution 1, after the withdrawal: the Warning names L's coalition but not its
    members or max cost, so nothing says that joining would lower the coalition's cost
    (Figure 2's join condition); the robot withdraws and waits, it does not join."""
    a = make_core("a", PUSH, EAST, tasks=(FIND, PUSH2))
    a.step(0, [obs(EAST), FIND_DONE])
    out_a = a.step(1, [obs(EAST), Warning("m", "a", "push2", "executing", "L")])
    assert non_status(out_a) == [Cancel("a", "push2")]
    assert role_events(out_a) == [("end", "auctioneer", "push2")]
    assert a.task_state("push2") is TaskState.OTHERS


def test_offer_for_auctioned_task_lower_id_keeps_its_auction() -> None:
    """Precaution 1 (invalid_offer): a bidder in r1's auction warns r3, whose later offer
    for the same task is invalid; r3 cancels; r0's offer (lower id than r1) is bid for."""
    b = make_core("b", PUSH)
    assert non_status(b.step(0, [obs(ORIGIN), Offer("r1", "push3", 4)])) == [
        Bid("b", "r1", "push3", 12.0)
    ]
    out_b = b.step(1, [obs(ORIGIN), Offer("r3", "push3", 5)])
    assert non_status(out_b) == [Warning("b", "r3", "push3", "auctioned", "r1")]
    assert warning_names(out_b) == ["invalid_offer"]
    out_b2 = b.step(2, [obs(ORIGIN), Offer("r0", "push3", 6)])
    assert non_status(out_b2) == [Bid("b", "r0", "push3", 12.0)]

    r3 = make_core("r3", PUSH)
    r3.step(0, [obs(ORIGIN)])
    out_r3 = r3.step(1, [obs(ORIGIN), Warning("b", "r3", "push3", "auctioned", "r1")])
    assert non_status(out_r3) == [Cancel("r3", "push3")]
    assert role_events(out_r3) == [("end", "auctioneer", "push3")]
    assert r3.task_state("push3") is TaskState.AUCTIONED

    r0 = make_core("r0", PUSH)
    r0.step(0, [obs(ORIGIN)])
    out_r0 = r0.step(1, [obs(ORIGIN), Warning("b", "r0", "push3", "auctioned", "r1")])
    assert non_status(out_r0) == [Offer("r0", "push3", 4)]
    assert role_events(out_r0) == []


# --- 2. duplicate_coalition / duplicate_auction --------------------------------------------


def test_duplicate_coalition_higher_id_leader_steps_down_and_joins() -> None:
    """Precaution 2 (duplicate_coalition): r3 leads push2 and hears r1 lead it too; r3 steps
    down to member of r1 and sends it a Join; r1 keeps leading and treats the Join like any
    other (its coalition is full and r3 costs more than r2, so r3 is released)."""
    r3 = make_core("r3", PUSH, EAST)
    r3.step(0, [obs(EAST), FIND_DONE, award("a", "push2", ("r3", "r4"), (C2_EAST, 9.0))])
    out = r3.step(1, [obs(EAST), leader_of_push2("r1", ("r1", "r2"))])
    assert warning_names(out) == ["duplicate_coalition"]
    assert role_events(out) == [("end", "leader", "push2"), ("begin", "member", "push2")]
    assert non_status(out) == [Join("r3", "r1", "push2", C2_EAST)]
    assert (status(out).role, status(out).leader) == ("member", "r1")

    r1 = make_core("r1", PUSH, (8.0, 0.0))
    r1.step(0, [obs((8.0, 0.0)), FIND_DONE, award("b", "push2", ("r1", "r2"), (4.0, 5.0))])
    r3_leads = status_of("r3", "leader", "push2", members=("r3", "r4"), maxcost=9.0)
    out1 = r1.step(1, [obs((8.0, 0.0)), r3_leads, status_of("r2", "member", "push2", "r1", 5.0)])
    assert (out1.events, non_status(out1)) == ([], [])
    out2 = r1.step(2, [obs((8.0, 0.0)), Join("r3", "r1", "push2", C2_EAST)])
    assert non_status(out2) == [Release("r1", "r3", "push2")]  # surplus, costlier than r2
    assert status(out2).members == ("r1", "r2")


def test_duplicate_coalition_members_follow_the_lower_id_leader() -> None:
    """Precaution 2 (duplicate_coalition): r4, member of r3, hears r1 also lead push2; it
    follows r1 (no role change), and stays with r1 when r3 reports as r1's member."""
    r4 = member_of_push2("r4", "r3")
    out2 = r4.step(2, [obs(EAST), leader_of_push2("r1", ("r1", "r2"))])
    assert warning_names(out2) == ["duplicate_coalition"]
    assert role_events(out2) == []
    assert status(out2).leader == "r1"
    r3_follows = status_of("r3", "member", "push2", "r1", 9.0)
    outs = run_steps(
        r4,
        3,
        15,
        inboxes={s: [r3_follows, leader_of_push2("r1", ("r1", "r2", "r4"))] for s in range(3, 15)},
    )
    assert {(status(o).role, status(o).leader) for o in outs.values()} == {("member", "r1")}
    assert all(o.events == [] for o in outs.values())


def test_members_of_stepped_down_leader_follow_the_leader_it_names() -> None:
    """Precaution 2 (duplicate_coalition): r4 hears only its own leader r3, which now
    reports as member of r1's push2 coalition; r4 must follow r1, not take over the task
    (taking over would start a third coalition and fire leader_silent on a live leader)."""
    r4 = member_of_push2("r4", "r3")
    out2 = r4.step(2, [obs(EAST), status_of("r3", "member", "push2", "r1", 9.0)])
    assert "leader_silent" not in warning_names(out2)
    assert role_events(out2) == []
    assert (status(out2).role, status(out2).leader) == ("member", "r1")


def test_duplicate_auction_higher_id_yields_and_bids() -> None:
    """Precaution 2 (duplicate_auction): r1 and r2 auction push3 at step 0; at step 1 r2
    yields (Cancel, then a Bid to r1) and r1 keeps offering."""
    link = Link.of(make_core("r1", PUSH), make_core("r2", PUSH))
    link.run(1)
    outs = link.step()
    r1, r2 = outs["r1"], outs["r2"]
    assert warning_names(r2) == ["duplicate_auction"]
    assert non_status(r2) == [Cancel("r2", "push3"), Bid("r2", "r1", "push3", 12.0)]
    assert role_events(r2) == [("end", "auctioneer", "push3")]
    assert role_events(r1) == []
    assert sent(r1, Offer) == [Offer("r1", "push3", 4)]
    assert set(sent(r1, Warning)) == {Warning("r1", "r2", "push3", "auctioned", "r1")}
    link.run(2)  # steps 2, 3: r1's auction is still open, r2 bids in it
    assert link.roles() == {"r1": ("auctioneer", "push3"), "r2": (None, None)}


# --- 3. missed_update ----------------------------------------------------------------------


def test_missed_completion_learned_from_status_ends_the_role() -> None:
    """Precaution 3 (missed_update): a member never got push2's Achieved; a Status that
    re-broadcasts it as achieved ends its role (it announces the completion)."""
    m = member_of_push2()
    out = m.step(2, [obs(EAST), status_of("x", achieved=("find", "push2"))])
    assert warning_names(out) == ["missed_update"]
    assert role_events(out) == [("end", "member", "push2")]
    assert non_status(out) == [Achieved("m", "push2")]
    assert out.command == Command()
    assert m.task_state("push2") is TaskState.ACHIEVED


def test_missed_release_learned_from_leader_status() -> None:
    """Precaution 3 (missed_update): the Release was lost; the leader's Status lists the
    member in `released`, which ends its role. The task stays executed by the leader's
    coalition, so the robot does not auction it."""
    m = member_of_push2()
    out = m.step(2, [obs(EAST), leader_of_push2(members=("L", "j"), released=("m",))])
    assert warning_names(out) == ["missed_update"]
    assert role_events(out)[0] == ("end", "member", "push2")
    assert (status(out).role, status(out).leader) != ("member", "L")
    # the Status that released it also says L still executes push2 with L and j
    assert non_status(out) == []
    assert role_events(out) == [("end", "member", "push2")]
    assert m.task_state("push2") is TaskState.OTHERS


def test_lost_award_member_status_naming_me_makes_me_leader() -> None:
    """Precaution 3 (missed_update): the Award naming me leader was lost; a member's
    Status naming me as its leader makes me accept leadership, with that member in."""
    b = make_core("L", PUSH, EAST)
    assert non_status(b.step(0, [obs(EAST), FIND_DONE, Offer("a", "push2", 4)])) == [
        Bid("L", "a", "push2", C2_EAST)
    ]
    out = b.step(5, [obs(EAST), status_of("m", "member", "push2", "L", 9.0)])
    assert warning_names(out) == ["missed_update"]
    assert role_events(out) == [("begin", "leader", "push2")]
    assert non_status(out) == []
    assert (status(out).role, status(out).members, status(out).maxcost) == (
        "leader",
        ("L", "m"),
        9.0,
    )


# --- 4. leader_silent ----------------------------------------------------------------------


def test_silent_leader_lowest_id_member_takes_over_and_others_follow() -> None:
    """Precaution 4 (leader_silent): r1 dies after step 5 (last heard at step 6); at step
    6 + leader_timeout + 1 = 15, r2 (lowest live id) becomes leader; r3 follows r2."""
    link = push3_coalition()
    link.kill("r1")
    link.run(11)  # steps 6..16
    assert step_of(link, "r2", "leader_silent") == 15
    assert step_of(link, "r3", "leader_silent") is None
    assert [(e.op, e.role) for e in link.events("r2", 15) if e.ev == "role"] == [
        ("end", "member"),
        ("begin", "leader"),
    ]
    assert link.roles() == {"r2": ("leader", "push3"), "r3": ("member", "push3")}
    assert status(link.outs["r3"]).leader == "r2"
    assert status(link.outs["r2"]).members == ("r2", "r3")


# --- 5. member_silent / terminated ---------------------------------------------------------


def test_silent_member_is_dropped() -> None:
    """Precaution 5 (member_silent): r3 dies after step 5 (last heard at step 6); the
    leader drops it at step 6 + member_timeout + 1 = 15."""
    link = push3_coalition()
    link.kill("r3")
    link.run(10)  # steps 6..15
    assert step_of(link, "r1", "member_silent") == 15
    assert status(link.outs["r1"]).members == ("r1", "r2")
    assert link.roles()["r1"] == ("leader", "push3")


def test_coalition_short_for_terminate_timeout_is_terminated() -> None:
    """Precaution 5 (terminated): short since step 15, r1 terminates push3 at 15 + 20: a
    Terminate, and a fresh auction since the task is free again; r2 goes idle and bids."""
    link = push3_coalition()
    link.kill("r3")
    link.run(30)  # steps 6..35
    assert step_of(link, "r1", "terminated") == 35
    out35 = link.outs["r1"]
    assert non_status(out35) == [Terminate("r1", "push3"), Offer("r1", "push3", 39)]
    assert link.roles()["r2"] == ("member", "push3")
    out36 = link.step()["r2"]
    assert role_events(out36) == [("end", "member", "push3")]
    assert non_status(out36) == [Bid("r2", "r1", "push3", cost_from((0.0, 10.0), PUSH3))]
    assert link.cores["r2"].task_state("push3") is TaskState.AUCTIONED


# --- 6. auctioneer_silent / award_unclaimed ------------------------------------------------


def test_dead_auctioneer_frees_the_task_after_auction_timeout() -> None:
    """Precaution 6 (auctioneer_silent): the bidder last heard auctioneer a at step 1; at
    step 1 + auction_timeout + 1 = 10 it warns and auctions push3 itself, not before."""
    b = make_core("b", PUSH)
    heard = [Offer("a", "push3", 4), status_of("a", "auctioneer", "push3")]
    outs = run_steps(b, 0, 11, inboxes={0: heard, 1: heard})
    assert [sent(outs[s], Offer) for s in range(10)] == [[]] * 10
    assert (warning_names(outs[10]), non_status(outs[10])) == (
        ["auctioneer_silent"],
        [Offer("b", "push3", 14)],
    )


def test_award_never_accepted_is_unclaimed_after_leader_timeout() -> None:
    """Precaution 6 (award_unclaimed): push3 was awarded to x, y, z, who never show up.
    An award is second-hand knowledge, kept only leader_timeout steps without a Status of
    the coalition: at step 0 + leader_timeout + 1 = 9 the task is free again and b
    auctions it."""
    b = make_core("b", PUSH)
    aw = award("a", "push3", ("x", "y", "z"), (1.0, 1.0, 1.0))
    outs = run_steps(b, 0, 10, inboxes={0: [aw]})
    assert [non_status(outs[s]) for s in range(9)] == [[]] * 9
    assert (warning_names(outs[9]), non_status(outs[9])) == (
        ["award_unclaimed"],
        [Offer("b", "push3", 13)],
    )


def test_coalition_heard_first_hand_is_kept_for_coalition_timeout() -> None:
    """A coalition whose leader's Status was heard stays "executed by others" for
    coalition_timeout steps after the last Status: b does not auction push3 meanwhile."""
    b = make_core("b", PUSH)
    lead = status_of("x", "leader", "push3", members=("x", "y", "z"), maxcost=1.0)
    outs = run_steps(b, 0, 14, inboxes={0: [lead]})
    assert [non_status(outs[s]) for s in range(13)] == [[]] * 13
    assert (warning_names(outs[13]), non_status(outs[13])) == (
        ["award_unclaimed"],
        [Offer("b", "push3", 17)],
    )


# --- 7. malfunction ------------------------------------------------------------------------


def test_malfunction_leaves_the_coalition_and_never_bids_again() -> None:
    """Precaution 7 (malfunction): at the site, its work has no effect: the member warns,
    sends Leave to its leader and goes idle; it then never auctions, bids for, accepts or
    joins a task, but keeps broadcasting Status with healthy=False."""
    m = make_core("m", PUSH, EAST)  # full mission: push3 would be free for it
    m.step(0, [obs(EAST), FIND_DONE, award("a", "push2", ("L", "m"), (3.0, C2_EAST))])
    site = PUSH2.location
    out = m.step(1, [obs(site, "push2", effective=False), leader_of_push2()])
    assert warning_names(out) == ["malfunction"]
    assert non_status(out) == [Leave("m", "L", "push2")]
    assert role_events(out) == [("end", "member", "push2")]
    assert out.command == Command()
    later: dict[int, list[object]] = {s: [Offer("a", "push3", s + 4)] for s in range(2, 10)}
    later[12] = [award("b", "push3", ("m", "x", "y"), (1.0, 2.0, 3.0))]
    later[14] = [status_of("c", "leader", "push3", members=("c",), maxcost=50.0)]
    outs = run_steps(m, 2, 30, position=site, inboxes=later)
    forbidden = (Bid, Offer, Accept, Join, Leave)
    assert [msg for o in outs.values() for msg in non_status(o) if isinstance(msg, forbidden)] == []
    assert [e for o in outs.values() for e in o.events if e.ev == "role"] == []
    assert {status(o).healthy for o in outs.values()} == {False}
    assert {o.command for o in outs.values()} == {Command()}


def test_malfunctioning_leader_is_replaced_at_once() -> None:
    """Precaution 7 (malfunction) on a leader: r1 malfunctions at step 7; its Status no
    longer leads push3, so at step 8 (not after leader_timeout) r2 takes over; r3 follows."""
    link = push3_coalition()
    link.run(1)  # step 6: everyone at the site
    link.ineffective.add("r1")
    out7 = link.step()["r1"]
    assert warning_names(out7) == ["malfunction"]
    assert role_events(out7) == [("end", "leader", "push3")]
    assert sent(out7, Terminate) == []
    assert status(out7).healthy is False
    link.run(2)  # steps 8, 9
    assert step_of(link, "r2", "leader_silent") == 8
    assert link.roles() == {
        "r1": (None, None),
        "r2": ("leader", "push3"),
        "r3": ("member", "push3"),
    }
    assert status(link.outs["r3"]).leader == "r2"
    assert sent(link.outs["r1"], Accept) == []


def test_malfunctioning_leader_without_members_frees_the_task() -> None:
    """Precaution 7 (malfunction) on a lone leader: nobody can take over, so it sends a
    Terminate (the task is free again for the others) and goes idle."""
    a = make_core("a", SENSE, FIND.location)
    outs = run_steps(a, 0, 5)
    assert role_events(outs[4])[-1] == ("begin", "leader", "find")
    out = a.step(5, [obs(FIND.location, "find", effective=False)])
    assert warning_names(out) == ["malfunction"]
    assert non_status(out) == [Terminate("a", "find")]
    assert role_events(out) == [("end", "leader", "find")]
    assert (status(out).role, status(out).healthy) == (None, False)


# --- presence lost (deployment drivers: Zenoh liveliness) ---------------------------------


def test_presence_lost_drops_a_member_at_once() -> None:
    """Precaution 5 with a faster detector: the driver reports r3's liveliness token gone
    at step 6; the leader drops it in that step instead of after member_timeout."""
    link = push3_coalition()
    link.kill("r3")
    link.inject(6, "r1", PeerLost("r3"))
    link.run(1)  # step 6
    assert step_of(link, "r1", "member_silent") == 6
    assert status(link.outs["r1"]).members == ("r1", "r2")


def test_presence_lost_leader_is_replaced_at_once() -> None:
    """Precaution 4 with a faster detector: the leader r1's presence vanishes at step 6;
    the lowest-id live member, r2, takes over in that step."""
    link = push3_coalition()
    link.kill("r1")
    link.inject(6, "r2", PeerLost("r1"))
    link.inject(6, "r3", PeerLost("r1"))
    link.run(1)  # step 6
    assert step_of(link, "r2", "leader_silent") == 6
    assert link.roles()["r2"] == ("leader", "push3")
    link.run(2)
    assert link.roles()["r3"] == ("member", "push3")
    assert link.cores["r3"].membership is not None
    assert link.cores["r3"].membership.leader == "r2"
