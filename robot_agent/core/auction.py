"""Winner selection of an auction: a pure function, property-tested against brute force.

Rule (paper, "Auction Negotiation Process"): fewer than `reqno` bids cancels the auction;
otherwise the bids are ranked by cost, the lowest is the coalition leader and the next
`reqno - 1` are the members. Equal costs are broken by robot id, so every robot that sees
the same bids computes the same coalition.
"""

from __future__ import annotations

from collections.abc import Mapping
from itertools import combinations

from robot_agent.core.model import covers


def select_winners(bids: Mapping[str, float], reqno: int) -> tuple[str, ...] | None:
    """The coalition (leader first) for these bids, or None when the auction must cancel."""
    if reqno < 1:
        raise ValueError("reqno must be >= 1")
    if len(bids) < reqno:
        return None
    ranked = sorted(bids.items(), key=lambda kv: (kv[1], kv[0]))
    return tuple(robot for robot, _ in ranked[:reqno])


def select_covering(
    bids: Mapping[str, float],
    reqno: int,
    jointcap: frozenset[str],
    caps: Mapping[str, frozenset[str]],
    pool: int = 12,
) -> tuple[str, ...] | None:
    """Joint-skill auction: the cheapest `reqno` bidders that jointly cover `jointcap`.

    Cheapest means the lowest total cost, then the lowest sorted (cost, id) list; the leader
    is the cheapest of them. Only the `pool` cheapest bidders are considered (the search is
    exhaustive over them), so it stays bounded. None when no such coalition exists."""
    if reqno < 1:
        raise ValueError("reqno must be >= 1")
    ranked = sorted(bids.items(), key=lambda kv: (kv[1], kv[0]))[:pool]
    if len(ranked) < reqno:
        return None
    best: tuple[float, list[tuple[float, str]]] | None = None
    for combo in combinations(ranked, reqno):
        if not covers([caps.get(r, frozenset()) for r, _ in combo], jointcap):
            continue
        key = (sum(c for _, c in combo), sorted((c, r) for r, c in combo))
        if best is None or key < best:
            best = key
    if best is None:
        return None
    return tuple(r for _, r in best[1])
