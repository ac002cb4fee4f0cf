"""Action selection (the paper's Figure 2) as a pure ranking over candidates.

Rules:
- Candidates are only tasks the robot is capable of whose hard dependencies are achieved
  (and, in mrcf, whose soft dependencies have started: see `knowledge.py`). They come in
  three kinds, in priority order: JOIN (a running coalition whose max cost is above this
  robot's cost, or that is short of members), AWARD (an auctioneer awarded it to this
  robot), FREE (nobody is known to auction or execute it).
- The minimum cost wins. Equal costs go to the higher priority kind; among equal-cost free
  tasks, fewest soft dependencies, then fewest required robots. Then the mission's task
  priority (higher first), and finally the task id, so the choice is deterministic.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum


class Kind(IntEnum):
    JOIN = 0
    AWARD = 1
    FREE = 2


@dataclass(frozen=True, slots=True)
class Candidate:
    task: str
    kind: Kind
    cost: float
    n_soft: int = 0
    reqno: int = 1
    priority: int = 0


def rank_key(c: Candidate) -> tuple[float, int, int, int, int, str]:
    free = c.kind is Kind.FREE
    return (
        c.cost,
        int(c.kind),
        c.n_soft if free else 0,
        c.reqno if free else 0,
        -c.priority,
        c.task,
    )


def select(candidates: Iterable[Candidate]) -> Candidate | None:
    best: Candidate | None = None
    best_key: tuple[float, int, int, int, int, str] | None = None
    for c in candidates:
        k = rank_key(c)
        if best_key is None or k < best_key:
            best, best_key = c, k
    return best
