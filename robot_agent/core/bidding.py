"""Bidding: answering other robots' offers, awards, cancels and warnings about auctions.

Rules:
- Bidding is not a role: an idle, healthy robot bids for every offered task it could take
  up (capable, dependencies met, a finite cost), in several auctions at once. A robot
  with bids outstanding does not open an auction of its own until the award could have
  arrived (*); it may still join coalitions and accept awards.
- Precaution 1: an offer for a task known achieved, executed by a coalition heard of
  recently enough, or auctioned by a lower id, draws a Warning to its auctioneer.
  Knowledge too old to contradict the offer is dropped instead.
- Precaution 2 for auctions: an offer for the task this robot auctions is a duplicate
  auction (`auctioneer.duplicate_auction`).
- An award seen first-hand makes the coalition known (and the task awarded to this robot
  if it is named in it and idle); a Warning's coalition is a rumour (`knowledge.py`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from robot_agent.core import auctioneer
from robot_agent.core.duty import auctions, executes
from robot_agent.core.knowledge import INF, AwardInfo, deps_ok, learn_achieved, view
from robot_agent.core.messages import Award, Bid, Cancel, Offer, Warning

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore


def on_offer(core: RobotCore, m: Offer) -> None:
    src, t = m.src, m.task
    if t not in core.tasks:
        core.dropped += 1
        return
    if t in core.achieved:
        invalid_offer(core, src, t, "achieved", None)
        return
    if executes(core.duty, t):
        invalid_offer(core, src, t, "executing", core.leader)
        return
    v = view(core, t)
    if v.leader is not None:
        p = core.params
        if core.now - v.heard <= p.leader_timeout or (
            core.now - v.told <= p.award_timeout and not v.rumour
        ):
            invalid_offer(core, src, t, "executing", v.leader)
            return
        v.leader, v.members = None, None  # my knowledge is too old to contradict the offer
    if auctions(core.duty, t):
        if not auctioneer.duplicate_auction(core, src, t):
            return
    elif v.auctioneer is not None and v.auctioneer != src and v.auctioneer < src:
        invalid_offer(core, src, t, "auctioned", v.auctioneer)
        return
    v.auctioneer, v.auction_last = src, core.now
    if core.duty is None and core.healthy:
        task = core.tasks[t]
        cost = core.cost(task) if core.spec.can_do(task) else INF
        if cost != INF and deps_ok(core, task):
            core.fx.send(Bid(core.id, src, t, cost))
            core.pending_bids[t] = m.closes_at + core.params.award_grace
            v.bid = True


def invalid_offer(
    core: RobotCore, auctioneer: str, t: str, reason: str, detail: str | None
) -> None:
    """Precaution 1: the auctioneer's knowledge is stale: warn it."""
    core.fx.warn("invalid_offer", t, f"offer by {auctioneer} for a task {reason}")
    core.fx.send(Warning(core.id, auctioneer, t, reason, detail))


def on_warning(core: RobotCore, m: Warning) -> None:
    t = m.task
    if t not in core.tasks:
        core.dropped += 1
        return
    if m.reason == "achieved":
        learn_achieved(core, t, via="warning")
        return
    mine = auctions(core.duty, t)
    v = view(core, t)
    if m.reason == "executing" and m.detail is not None:
        v.leader, v.told, v.auctioneer = m.detail, core.now, None
        v.rumour = True
    elif m.reason == "auctioned" and m.detail is not None:
        if mine and m.detail > core.id:
            return  # I keep my auction; the other one yields
        v.auctioneer, v.auction_last = m.detail, core.now
    if mine:
        auctioneer.withdraw(core, m)


def on_cancel(core: RobotCore, m: Cancel) -> None:
    v = core.views.get(m.task)
    if v is not None and v.auctioneer == m.src:
        v.auctioneer, v.bid = None, False
    core.pending_bids.pop(m.task, None)


def on_award(core: RobotCore, m: Award) -> None:
    t = m.task
    if t not in core.tasks or t in core.achieved or not m.coalition:
        return
    core.pending_bids.pop(t, None)
    if executes(core.duty, t):
        return
    v = view(core, t)
    v.leader, v.told, v.auctioneer = m.coalition[0], core.now, None
    v.rumour = False
    v.members, v.maxcost, v.bid = m.coalition, max(m.costs[1:], default=0.0), False
    if core.id in m.coalition and core.duty is None and core.healthy:
        core.awards[t] = AwardInfo(
            m.src, m.coalition, m.costs, core.now + core.params.award_timeout
        )
