"""Tunable timings of the coordination core, validated up front.

All durations are in steps (the core's unit of time: one `step()` call per tick; the
simulator's logical step, or MRCF_TICK_S seconds in a deployment). Defaults are chosen so
that at 50% message loss a live peer is heard at least once per timeout window with
probability > 99% (0.5 ** 8 < 0.004).
"""

from __future__ import annotations

from dataclasses import dataclass


class ConfigError(ValueError):
    """A core parameter is out of its documented range."""


@dataclass(frozen=True, slots=True)
class CoreParams:
    # Steps an auction stays open; the offer is re-broadcast every step it is open. >= 2.
    auction_window: int = 4
    # Steps a bidder waits for the award after the auction closes, before it may
    # auction tasks of its own again. >= 1.
    award_grace: int = 3
    # Steps an award received stays acceptable. >= 1.
    award_timeout: int = 4
    # Steps without hearing an auctioneer (offer or status) before an auctioned task is
    # considered free again: the auctioneer died mid-auction (precaution 6). >= 2.
    auction_timeout: int = 8
    # Steps without hearing any member of another coalition before its task is considered
    # free again (precaution 4/6 seen from outside). >= 2.
    coalition_timeout: int = 12
    # Steps a member waits without hearing its leader before taking over (precaution 4).
    leader_timeout: int = 8
    # Steps a leader waits without hearing a member before dropping it (precaution 5).
    member_timeout: int = 8
    # Steps a coalition may stay short of reqno members before the leader terminates it.
    terminate_timeout: int = 20
    # Steps a released robot stays away from the task it was released from.
    release_cooldown: int = 12
    # A robot joins a running coalition only if its cost is below the coalition's max cost
    # by more than this margin (cost units = steps), so equal-cost robots do not churn.
    join_margin: float = 2.0
    # Largest random back-off, in steps, before auctioning again after an auction of
    # one's own was cancelled; it doubles with each consecutive cancel, up to 16x.
    max_backoff: int = 3
    # Steps a robot keeps its own id in a leader's "released" list (re-broadcast).
    released_memory: int = 6
    # The largest team that runs the paper's protocol as it is: every Status and every
    # task message broadcast to the whole team. A larger team runs the large-team
    # protocol (`neighbourhood.py`, `status.py`): statuses to the coalition peers, the
    # auctioneers one bid to and `status_fanout` robots drawn at random each step
    # (gossip); task broadcasts taken in only near the task. Deliveries then grow
    # linearly with the team. >= 2.
    broadcast_team: int = 9
    # Gossip recipients of a Status per step, in a large team. >= 1.
    status_fanout: int = 4
    # A large plan team (`RobotCore.plan_scoped`) draws its gossip recipients only every
    # this many steps (each robot on its own phase): its plan, completions taken in by
    # everyone and the driver's failure detector tell it what the gossip told the
    # distance-scoped protocol, and gossip was most of its deliveries
    # (docs/agent-cost.md). 1: every step. >= 1.
    plan_gossip_every: int = 4
    # In a large team, a robot holds off opening an auction for a free task for this
    # fraction of its travel time to it: the nearest robots open first, and the others,
    # hearing their offers, bid instead of opening auctions of their own. Without it
    # every idle robot auctions the task that just became ready (a herd), and precaution
    # 2 cancels all but one auction (`docs/core-notes.md`). 0 disables. >= 0.
    auction_hold: float = 0.15

    def validate(self) -> CoreParams:
        checks = {
            "auction_window": self.auction_window >= 2,
            "award_grace": self.award_grace >= 1,
            "award_timeout": self.award_timeout >= 1,
            "auction_timeout": self.auction_timeout >= 2,
            "coalition_timeout": self.coalition_timeout >= 2,
            "leader_timeout": self.leader_timeout >= 2,
            "member_timeout": self.member_timeout >= 2,
            "terminate_timeout": self.terminate_timeout >= 1,
            "release_cooldown": self.release_cooldown >= 0,
            "join_margin": self.join_margin >= 0,
            "max_backoff": self.max_backoff >= 0,
            "released_memory": self.released_memory >= 1,
            "broadcast_team": self.broadcast_team >= 2,
            "status_fanout": self.status_fanout >= 1,
            "plan_gossip_every": self.plan_gossip_every >= 1,
            "auction_hold": self.auction_hold >= 0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ConfigError(f"core parameters out of range: {', '.join(bad)}")
        return self
