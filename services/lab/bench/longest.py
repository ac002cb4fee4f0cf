"""Earliest starts as longest paths: the timing both schedule checkers' re-timings share
(`mrta_solvers.earliest_starts`, `mission_ref._retime`)."""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping, Sequence
from typing import TypeVar

K = TypeVar("K", bound=Hashable)


def longest_paths(
    nodes: Iterable[K], preds: Mapping[K, Sequence[tuple[K | None, float]]]
) -> dict[K, float]:
    """Each node's earliest start: the longest path to it over arcs (pred, weight), where a
    pred of None is the origin (time 0). ValueError naming a node on a cycle."""
    starts: dict[K, float] = {}
    state: dict[K, int] = {}  # 1 visiting, 2 done

    def visit(k: K) -> float:
        if state.get(k) == 2:
            return starts[k]
        if state.get(k) == 1:
            raise ValueError(f"cyclic order through task {k}")
        state[k] = 1
        best = 0.0
        for p, w in preds[k]:
            best = max(best, (visit(p) if p is not None else 0.0) + w)
        starts[k] = best
        state[k] = 2
        return best

    for node in nodes:
        visit(node)
    return starts
