"""Well-formed but hostile messages reach the core: it never raises.

The wire (services/protocol/wire.py) lets through any message of the right shape: ids that match
the pattern, finite numbers. A peer can still lie: name tasks or robots that do not
exist, award coalitions of strangers, claim to lead a task it never won, send costs of
1e300 or -1e300, re-broadcast knowledge of tasks that are not in the mission. Hypothesis
injects such messages into a construction-9 team mid-run; every core must go on
stepping, and keep its one role at a time.
"""

from __future__ import annotations

import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_agent.core import messages as m
from robot_agent.core.robot import RobotCore
from robot_agent.core.tables import MissionTables
from services.devtools.testbed import ROOT
from services.protocol.mission import load_mission
from tests.core_helpers import Link

SPEC = load_mission(ROOT / "missions" / "construction-9.json").to_spec()
TEAM = [r.id for r in SPEC.team]
TASKS = [t.id for t in SPEC.tasks]

robot_ids = st.sampled_from([*TEAM, "mallory", "r99"])
task_ids = st.sampled_from([*TASKS, "no_such_task", "x"])
maybe_robot = st.none() | robot_ids
costs = st.floats(allow_nan=False, allow_infinity=False, width=64) | st.sampled_from(
    [0.0, -1.0, 1e300, -1e300]
)
steps = st.integers(min_value=-(10**9), max_value=10**12)
id_sets = st.frozensets(task_ids, max_size=6)
coalition = st.lists(robot_ids, min_size=1, max_size=5)

hostile = st.one_of(
    st.builds(m.Offer, robot_ids, task_ids, steps, maybe_robot),
    st.builds(m.Bid, robot_ids, maybe_robot, task_ids, costs),
    st.builds(
        m.Warning,
        robot_ids,
        maybe_robot,
        task_ids,
        st.sampled_from(["achieved", "executing", "auctioned"]),
        maybe_robot,
    ),
    st.builds(m.Cancel, robot_ids, task_ids, maybe_robot),
    coalition.flatmap(
        lambda c: st.builds(
            m.Award,
            robot_ids,
            task_ids,
            st.just(tuple(c)),
            st.lists(costs, min_size=len(c), max_size=len(c)).map(tuple),
            maybe_robot,
        )
    ),
    st.builds(m.Accept, robot_ids, maybe_robot, task_ids, costs),
    st.builds(m.Join, robot_ids, maybe_robot, task_ids, costs),
    st.builds(m.Release, robot_ids, maybe_robot, task_ids),
    st.builds(m.Leave, robot_ids, maybe_robot, task_ids),
    st.builds(m.Achieved, robot_ids, task_ids, maybe_robot),
    st.builds(m.Terminate, robot_ids, task_ids, maybe_robot),
    st.builds(
        m.Status,
        src=robot_ids,
        role=st.sampled_from([None, "auctioneer", "leader", "member"]),
        task=st.none() | task_ids,
        leader=maybe_robot,
        cost=costs,
        at_site=st.booleans(),
        healthy=st.booleans(),
        position=st.tuples(costs, costs),
        achieved=id_sets,
        started=id_sets,
        progress=st.integers(min_value=0, max_value=10**6),
        members=st.lists(robot_ids, max_size=5).map(tuple),
        maxcost=costs,
        released=st.lists(robot_ids, max_size=3).map(tuple),
        dst=maybe_robot,
    ),
)
injections = st.lists(
    st.tuples(st.integers(min_value=0, max_value=59), st.sampled_from(TEAM), hostile),
    min_size=1,
    max_size=40,
)


def team() -> Link:
    tables = MissionTables(list(SPEC.tasks))
    roster = {r.id: r.capabilities for r in SPEC.team}
    cores = [
        RobotCore(r, tables, random.Random(f"hostile:{r.id}"), roster=roster) for r in SPEC.team
    ]
    return Link.of(*cores)


@settings(
    max_examples=100,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(injections)
def test_hostile_messages_never_break_a_core(plan: list[tuple[int, str, m.Message]]) -> None:
    link = team()
    for step, robot, msg in plan:
        link.inject(step, robot, msg)
    for _ in range(60):
        link.step()  # raises if a core does
        for core in link.cores.values():
            assert (core.role is None) == (core.task is None), core.id
