"""Winner selection of an auction: a pure function, property-tested against brute force.

Rule (paper, "Auction Negotiation Process"): fewer than `reqno` bids cancels the auction;
otherwise the bids are ranked by cost, the lowest is the coalition leader and the next
`reqno - 1` are the members. Equal costs are broken by robot id, so every robot that sees
the same bids computes the same coalition.
"""

from __future__ import annotations

from collections.abc import Mapping


def select_winners(bids: Mapping[str, float], reqno: int) -> tuple[str, ...] | None:
    """The coalition (leader first) for these bids, or None when the auction must cancel."""
    if reqno < 1:
        raise ValueError("reqno must be >= 1")
    if len(bids) < reqno:
        return None
    ranked = sorted(bids.items(), key=lambda kv: (kv[1], kv[0]))
    return tuple(robot for robot, _ in ranked[:reqno])
