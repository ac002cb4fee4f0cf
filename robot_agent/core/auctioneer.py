"""The auctioneer's duties: offering a task, closing its auction, and yielding to another.

Rules:
- While its auction is open the auctioneer re-broadcasts its Offer every step and
  collects bids (a bidder that took up another role since is void). At `closes_at` (or
  sooner or later, when a planner says so: `Planner.auction_closes`) it
  awards the task to the cheapest bidders that cover it (`auction.py`), itself included
  when it bid; the auctioneer's role ends when it awards (*): Accepts go to the leader
  named in the award.
- An auction with no covering set of bids is cancelled. Exponential back-off over
  consecutive cancelled auctions breaks the symmetry of robots that keep auctioning at
  the same time and so never bid for each other.
- Precaution 2 for auctions: of two auctions of one task, the lower robot id keeps its
  own; precaution 1: an auctioneer told its task is done or taken withdraws.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from robot_agent.core.auction import select_covering, select_winners
from robot_agent.core.duty import Auctioneering, RoleDriver
from robot_agent.core.knowledge import AwardInfo, view
from robot_agent.core.messages import Award, Bid, Cancel, Offer, Warning
from robot_agent.core.states import RoleEvent

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore


def step(core: RobotCore, a: Auctioneering) -> None:
    due = core.now >= a.closes_at
    planner = core.planner
    if not (due if planner is None else planner.auction_closes(core, a.task, a.bids, due)):
        if due:
            a.closes_at = core.now + 1  # the planner keeps it open: bidders wait on
        core.fx.send(Offer(core.id, a.task, a.closes_at))
        return
    task = core.tasks[a.task]
    if task.jointcap:
        winners = select_covering(a.bids, task.reqno, task.jointcap, core.roster)
    else:
        winners = select_winners(a.bids, task.reqno)
    core.change_role(RoleEvent.CLOSE_AUCTION, None)
    if winners is None:
        core.fx.send(Cancel(core.id, task.id))
        core.cancelled_in_a_row += 1
        spread = core.params.max_backoff * 2 ** min(core.cancelled_in_a_row - 1, 4)
        wait = 1 + core.rng.randint(0, spread)
        core.backoff_until = max(core.backoff_until, core.now + wait)
        return
    core.cancelled_in_a_row = 0
    costs = tuple(a.bids[r] for r in winners)
    core.fx.send(Award(core.id, task.id, winners, costs))
    v = view(core, task.id)
    v.leader, v.told, v.auctioneer = winners[0], core.now, None
    v.rumour = False
    v.members, v.maxcost = winners, max(costs[1:], default=0.0)
    if core.id in winners:
        core.awards[task.id] = AwardInfo(core.id, winners, costs, core.now + 1)


def on_bid(core: RobotCore, a: Auctioneering, m: Bid) -> None:
    if a.task == m.task and core.now <= a.closes_at:
        a.bids[m.src] = m.cost


def void_bid(a: Auctioneering, robot: str) -> None:
    """`robot` took up a role since it bid: its bid is void."""
    if robot in a.bids:
        del a.bids[robot]


def duplicate_auction(core: RobotCore, other: str, t: str) -> bool:
    """Precaution 2 for auctions: the lower robot id keeps its auction.

    Returns True when this robot yielded (so it may bid in the other auction)."""
    if other < core.id:
        core.fx.warn("duplicate_auction", t, f"yielding to the auction of {other}")
        core.fx.send(Cancel(core.id, t))
        core.change_role(RoleEvent.CLOSE_AUCTION, None)
        return True
    core.fx.send(Warning(core.id, other, t, "auctioned", core.id))
    return False


def withdraw(core: RobotCore, m: Warning) -> None:
    """Precaution 1: another robot says my auction's task is taken: cancel it."""
    core.fx.warn("invalid_offer", m.task, f"auction withdrawn: {m.src} says {m.reason}")
    core.fx.send(Cancel(core.id, m.task))
    core.change_role(RoleEvent.CLOSE_AUCTION, None)


def _peer_lost(core: RobotCore, a: Auctioneering, robot: str) -> None:
    a.bids.pop(robot, None)


def _abandon(core: RobotCore, a: Auctioneering, task_id: str) -> None:
    return


DRIVER = RoleDriver(step, {Bid: on_bid}, _peer_lost, _abandon)
