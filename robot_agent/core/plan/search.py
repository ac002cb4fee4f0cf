"""The local search both team-schedule solvers share (`plan.schedule`, `domains.makespan`).

Rules:
- A move takes one task out of the order and puts it back at another place its
  dependencies allow (after every predecessor, before every successor); the move is kept
  when the order's value does not grow, and the best order seen is returned.
- Moves come from a 64-bit xorshift seeded by the caller (from the inputs only, `fnv1a`),
  and their number is fixed, so the result is the same in every process.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from collections.abc import Set as AbstractSet

MASK = 0xFFFFFFFFFFFFFFFF


def fnv1a(text: str) -> int:
    """FNV-1a of the text's bytes: the same seed in every process (no hash seed)."""
    h = 0xCBF29CE484222325
    for ch in text.encode():
        h = ((h ^ ch) * 0x100000001B3) & MASK
    return h


def improve_order(
    order: list[int],
    value: float,
    moves: int,
    seed: int,
    preds: Sequence[AbstractSet[int]],
    succ: Sequence[AbstractSet[int]],
    evaluate: Callable[[list[int]], float],
) -> tuple[float, list[int]]:
    """`moves` moves of the module rules from `order` (of value `value`); the best order
    and its value."""
    n = len(order)
    if n < 2:
        return value, order
    state = seed or 0x9E3779B97F4A7C15
    best_val, best = value, list(order)
    cur_val, cur = value, list(order)
    for _ in range(moves):
        state ^= (state << 13) & MASK
        state ^= state >> 7
        state ^= (state << 17) & MASK
        a = state % n
        b = (state >> 20) % n
        if a == b:
            continue
        task = cur[a]
        rest = cur[:a] + cur[a + 1 :]
        before, after = preds[task], succ[task]
        lo = max((k + 1 for k, t in enumerate(rest) if t in before), default=0)
        hi = min((k for k, t in enumerate(rest) if t in after), default=len(rest))
        if hi < lo:
            continue
        b = lo + b % (hi - lo + 1)
        cand = [*rest[:b], task, *rest[b:]]
        val = evaluate(cand)
        if val <= cur_val + 1e-9:
            cur_val, cur = val, cand
            if val < best_val - 1e-9:
                best_val, best = val, list(cand)
    return best_val, best
