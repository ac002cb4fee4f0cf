"""Property tests of the fast logic against brute-force references (STYLE practice 10)."""

from __future__ import annotations

import itertools
import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from robot_agent.core.auction import select_winners
from robot_agent.core.messages import Observation, Offer
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.robot import RobotCore
from robot_agent.core.selection import Candidate, Kind, select

robot_ids = st.sampled_from([f"r{i}" for i in range(1, 10)])
costs = st.floats(min_value=0, max_value=100, allow_nan=False).map(lambda c: round(c, 1))
bids_st = st.dictionaries(robot_ids, costs, max_size=9)


def key(robot: str, cost: float) -> tuple[float, str]:
    return (cost, robot)


@given(bids_st, st.integers(min_value=1, max_value=5))
def test_winners_match_brute_force(bids: dict[str, float], reqno: int) -> None:
    got = select_winners(bids, reqno)
    if len(bids) < reqno:
        assert got is None
        return
    assert got is not None
    # Reference: the unique subset of size reqno whose every member ranks before every
    # non-member, found by trying all subsets; its minimum is the leader.
    subsets = [
        set(s)
        for s in itertools.combinations(sorted(bids), reqno)
        if all(key(a, bids[a]) < key(b, bids[b]) for a in s for b in bids.keys() - set(s))
    ]
    assert len(subsets) == 1
    assert set(got) == subsets[0]
    assert got[0] == min(subsets[0], key=lambda r: key(r, bids[r]))
    # The coalition's total cost is the least of any coalition of that size.
    best = min(sum(bids[r] for r in s) for s in itertools.combinations(bids, reqno))
    assert math.isclose(sum(bids[r] for r in got), best, abs_tol=1e-9)


def _better_or_equal(a: Candidate, b: Candidate) -> bool:
    """The paper's ordering written as a pairwise comparison, independently of rank_key."""
    if a.cost != b.cost:
        return a.cost < b.cost
    if a.kind != b.kind:
        return a.kind < b.kind  # join, then award, then free
    if a.kind is Kind.FREE:
        if a.n_soft != b.n_soft:
            return a.n_soft < b.n_soft
        if a.reqno != b.reqno:
            return a.reqno < b.reqno
    if a.priority != b.priority:
        return a.priority > b.priority
    return a.task <= b.task


candidate_st = st.builds(
    Candidate,
    task=st.sampled_from([f"t{i}" for i in range(12)]),
    kind=st.sampled_from(list(Kind)),
    cost=st.sampled_from([1.0, 2.0, 2.5, 3.0]),
    n_soft=st.integers(0, 2),
    reqno=st.integers(1, 3),
    priority=st.integers(0, 1),
)


@given(st.lists(candidate_st, max_size=10, unique_by=lambda c: c.task))
def test_selection_matches_pairwise_reference(cands: list[Candidate]) -> None:
    got = select(cands)
    if not cands:
        assert got is None
        return
    winners = [a for a in cands if all(_better_or_equal(a, b) for b in cands)]
    assert len(winners) == 1
    assert got == winners[0]


task_st = st.tuples(
    st.integers(0, 20),
    st.integers(0, 20),
    st.integers(1, 3),
    st.integers(1, 8),
    st.booleans(),
)


@settings(max_examples=60)
@given(st.lists(task_st, min_size=1, max_size=8), st.integers(0, 20), st.integers(0, 20))
def test_core_auctions_the_task_figure_2_ranks_first(
    raw: list[tuple[int, int, int, int, bool]], px: int, py: int
) -> None:
    """An idle robot with every task free opens its auction on the brute-force best one."""
    tasks = []
    for i, (x, y, reqno, work, soft) in enumerate(raw):
        deps = ("t0",) if soft and i > 0 else ()
        tasks.append(
            Task(
                f"t{i}",
                "push",
                frozenset({"push"}),
                reqno,
                (float(x), float(y)),
                work,
                soft_deps=deps,
            )
        )
    spec = RobotSpec("r1", frozenset({"push"}), 1.0, (float(px), float(py)))
    core = RobotCore(spec, tasks, random.Random(0))
    out = core.step(0, [Observation(position=spec.start)])
    offers = [m for m in out.messages if isinstance(m, Offer)]

    # Reference: tasks whose soft deps have started (none has), ranked by cost, then
    # fewest soft deps, fewest required robots, and id.
    def cost(t: Task) -> float:
        return math.hypot(t.location[0] - px, t.location[1] - py) + t.work / t.reqno

    eligible = [t for t in tasks if not t.soft_deps]
    best = min(eligible, key=lambda t: (cost(t), len(t.soft_deps), t.reqno, t.id))
    assert [o.task for o in offers] == [best.id]
    assert core.role is not None and core.task == best.id
