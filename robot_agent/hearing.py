"""A large team's agent on Zenoh: task broadcasts by region (`robot_agent/core/regions.py`).

Rules:
- A task broadcast (offer, award, cancel, termination, completion) of a large team's core
  is put once per region it concerns, to `keys.coord_region(mission, me, region)`.
- After each step the agent subscribes to the regions its core hears, with a margin
  (PAD_CELLS; every region while its disc is unbounded), and keeps a region it no longer
  hears for LINGER_STEPS more steps, so a robot on a region's edge does not subscribe
  and unsubscribe by turns. A region heard only since this step may miss what was put
  before Zenoh knew of the subscription, as if the message had been lost (the
  protocol's precautions cover it). The simulator routes by the same regions without
  the margin, from the robots' state after the last step (`robot_agent/sim/interest.py`).
- A completion put to several regions reaches a robot hearing more than one of them
  several times: only its first copy counts (`first_copy`), so a message is received,
  dropped by the fault injector, or ignored by the core once, as in the simulator. While
  a robot hears every region it holds one subscription only, overlapping no other.
"""

from __future__ import annotations

from typing import Protocol

from robot_agent.core.messages import Achieved, Message
from robot_agent.core.regions import Regions
from robot_agent.core.robot import SCOPED_BROADCASTS, RobotCore
from robot_agent.core.spatial import Cell
from robot_agent.core.tables import MissionTables
from services.protocol import keys

LINGER_STEPS = 10
# A robot hears regions this many region sides beyond its disc: a disc that moves or
# widens between two steps (a robot gone idle reaches further) then loses little put
# meanwhile (what the margin costs and saves: docs/results.md, "The deployment", the
# regions table of `mrcf bench deploy ticks`).
PAD_CELLS = 0.5
# How long a copy is remembered to recognise the next ones (they are put back to back).
COPY_MEMORY_STEPS = 3


class Subscriptions(Protocol):
    """What of `services.protocol.fabric.ChannelInbox` this needs."""

    def subscribe(self, key_expr: str) -> None: ...

    def unsubscribe(self, key_expr: str) -> None: ...


class RegionHearing:
    def __init__(self, mission_id: str, tables: MissionTables) -> None:
        self.mission_id = mission_id
        self.regions = Regions(tables)
        self._heard_at: dict[str, int] = {}  # subscription key -> the last step it was heard
        # (src, payload) -> the step it was first heard, and the regions heard in since
        self._copies: dict[tuple[str, bytes], tuple[int, set[str]]] = {}

    def publish_keys(self, src: str, msg: Message) -> list[str]:
        """Where to put `msg`: its regions for a task broadcast, else nowhere (the caller
        puts it to its ordinary key)."""
        if msg.dst is not None or not isinstance(msg, SCOPED_BROADCASTS):
            return []
        cells = self.regions.of_broadcast(msg.task, type(msg) is Achieved)
        return [keys.coord_region(self.mission_id, src, c) for c in cells]

    def heard(self, core: RobotCore) -> set[Cell] | None:
        """The regions to subscribe to for `core`: those it hears, its disc padded by
        PAD_CELLS regions (None: every region)."""
        return self.regions.heard_by(core, pad=PAD_CELLS * self.regions.grid.cell)

    def update(self, core: RobotCore, step: int, inbox: Subscriptions) -> None:
        """Subscribe `inbox` to what `core` hears now; drop what it stopped hearing."""
        heard = self.heard(core)
        everywhere = keys.coord_region(self.mission_id, "*", None)
        if heard is None:
            # every region: one subscription, the others dropped at once (a sample
            # heard by two overlapping subscriptions would count twice)
            wanted, linger = [everywhere], 0
        else:
            wanted = [keys.coord_region(self.mission_id, "*", c) for c in sorted(heard)]
            linger = LINGER_STEPS
        for key in wanted:
            if key not in self._heard_at:
                inbox.subscribe(key)
            self._heard_at[key] = step
        for key, at in list(self._heard_at.items()):
            if step - at > linger or (heard is not None and key == everywhere):
                self._drop(key, inbox)
        for copy, (at, _) in list(self._copies.items()):
            if step - at > COPY_MEMORY_STEPS:
                del self._copies[copy]

    def _drop(self, key: str, inbox: Subscriptions) -> None:
        inbox.unsubscribe(key)
        del self._heard_at[key]

    @property
    def subscribed(self) -> int:
        """How many region subscriptions are open."""
        return len(self._heard_at)

    def first_copy(self, src: str, payload: bytes, region: str, step: int) -> bool:
        """Whether a region broadcast is not a copy of one heard lately in another region
        (the same message again in the same region is the sender's own repeat)."""
        copy = (src, payload)
        seen = self._copies.get(copy)
        if seen is None or region in seen[1]:
            self._copies[copy] = (step, {region})
            return True
        seen[1].add(region)
        return False
