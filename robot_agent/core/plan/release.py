"""The dependency rule both team-schedule solvers share (`plan.schedule`, `domains.makespan`):
a task may start once every hard dependency has ended and one step after every soft
dependency has started (the start is learnt by message)."""

from __future__ import annotations

from collections.abc import Sequence


def released(
    hard: Sequence[int], soft: Sequence[int], fin: Sequence[float], start: Sequence[float]
) -> float:
    """The earliest start the dependencies allow (0 with none)."""
    rel = 0.0
    for p in hard:
        if fin[p] > rel:
            rel = fin[p]
    for p in soft:
        if start[p] + 1 > rel:
            rel = start[p] + 1
    return rel
