"""A large team's agent on Zenoh: where it puts task broadcasts, what it subscribes to.

Unit tests of robot_agent/hearing.py with a recording stand-in for the Zenoh inbox (the
real subscriptions are exercised in tests/test_agent_zenoh.py).
"""

from __future__ import annotations

import math
import random

from robot_agent.core.messages import Achieved, Bid, Offer, Status
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.robot import RobotCore
from robot_agent.core.tables import MissionTables
from robot_agent.hearing import LINGER_STEPS, RegionHearing
from services.protocol import keys

PUSH = frozenset({"push"})


class _Inbox:
    """Records subscribe / unsubscribe as ChannelInbox would do them."""

    def __init__(self) -> None:
        self.keys: set[str] = set()
        self.log: list[tuple[str, str]] = []

    def subscribe(self, key: str) -> None:
        assert key not in self.keys, f"subscribed twice to {key}"
        self.keys.add(key)
        self.log.append(("sub", key))

    def unsubscribe(self, key: str) -> None:
        self.keys.discard(key)
        self.log.append(("unsub", key))


def _tasks() -> list[Task]:
    """400 tasks on a 20 x 20 lattice 10 apart; t1 depends on t399 (far corner)."""
    out = []
    for i in range(400):
        deps = ("t399",) if i == 1 else ()
        out.append(Task(f"t{i}", "push", PUSH, 1, (10.0 * (i % 20), 10.0 * (i // 20)), 3, deps))
    return out


def _setup() -> tuple[RegionHearing, RobotCore]:
    tables = MissionTables(_tasks())
    roster = {f"r{i}": PUSH for i in range(20)}
    spec = RobotSpec("r0", PUSH, 1.0, (0.0, 0.0))
    core = RobotCore(spec, tables, random.Random(1), roster=roster)
    assert core.scoped
    return RegionHearing("m", tables), core


def test_a_task_broadcast_goes_to_its_regions_and_a_completion_to_its_dependents_too() -> None:
    hearing, _ = _setup()
    cell = hearing.regions.task_cell
    assert hearing.publish_keys("r0", Offer("r0", "t399", 5)) == [
        keys.coord_region("m", "r0", cell["t399"])
    ]
    # t1 waits on t399: its completion concerns both corners
    assert cell["t1"] != cell["t399"]
    assert hearing.publish_keys("r0", Achieved("r0", "t399")) == [
        keys.coord_region("m", "r0", cell["t399"]),
        keys.coord_region("m", "r0", cell["t1"]),
    ]
    # directed messages and statuses keep their ordinary keys
    assert hearing.publish_keys("r0", Bid("r0", "r1", "t399", 1.0)) == []
    assert hearing.publish_keys("r0", Offer("r0", "t399", 5, dst="r1")) == []
    status = Status("r0", None, None, None, 0.0, False, True, (0.0, 0.0), frozenset(), frozenset())
    assert hearing.publish_keys("r0", status) == []


def test_an_agent_subscribes_to_the_regions_near_it_and_lets_them_go_after_lingering() -> None:
    hearing, core = _setup()
    inbox = _Inbox()
    hearing.update(core, 0, inbox)
    heard = hearing.heard(core)
    assert heard is not None and heard >= (hearing.regions.heard_by(core) or set())
    near = {keys.coord_region("m", "*", c) for c in heard}
    assert inbox.keys == near
    # a corner robot's disc: a few of the regions, not the far corner's
    assert 0 < len(near) < len(hearing.regions.grid.cells) / 2
    far = keys.coord_region("m", "*", hearing.regions.task_cell["t399"])
    assert far not in inbox.keys
    # involved in a far task (an award pending, say): its region is heard too
    core.pending_bids["t399"] = 5
    hearing.update(core, 1, inbox)
    assert far in inbox.keys
    del core.pending_bids["t399"]
    for step in range(2, 2 + LINGER_STEPS):
        hearing.update(core, step, inbox)
        assert far in inbox.keys  # lingering
    hearing.update(core, 2 + LINGER_STEPS, inbox)
    assert far not in inbox.keys and inbox.keys == near
    assert hearing.subscribed == len(near)


def test_an_unbounded_disc_holds_one_subscription_to_every_region_and_none_other() -> None:
    hearing, core = _setup()
    inbox = _Inbox()
    hearing.update(core, 0, inbox)
    assert core.hood is not None
    core.hood.radius = math.inf
    hearing.update(core, 1, inbox)
    assert inbox.keys == {keys.coord_region("m", "*", None)}  # no overlap: no double copy
    core.hood.redraw()  # drawn afresh, whatever changed
    core.hood.update(core)
    hearing.update(core, 2, inbox)
    assert keys.coord_region("m", "*", None) not in inbox.keys
    assert inbox.keys and all(not k.endswith("/*") for k in inbox.keys)


def test_only_the_first_copy_of_a_completion_put_to_several_regions_counts() -> None:
    hearing, _ = _setup()
    done = b'{"kind":"achieved","task":"t399"}'
    assert hearing.first_copy("r5", done, "19_19", 10)
    assert not hearing.first_copy("r5", done, "0_0", 10)  # the same put, another region
    assert hearing.first_copy("r6", done, "0_0", 10)  # another sender's own message
    # the sender's repeat in a later step arrives in a region seen already: it counts
    assert hearing.first_copy("r5", done, "19_19", 12)
    assert not hearing.first_copy("r5", done, "0_0", 12)
