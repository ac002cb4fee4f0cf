"""The commander's live view of the fleet and the world, fed from the Zenoh inbox.

Rules:
- `Fleet.apply(received, now)` is the only way in: one sample (already taken off the
  Inbox queue, so no Zenoh call and no blocking happens here) updates the view and returns
  what changed as an `Update`, or None. The commander's single observer task calls it;
  nothing here imports Zenoh, asyncio or threads, so tests feed it samples directly.
- A robot is alive while its liveliness token `mrcf/alive/{id}` exists, as
  services/protocol/presence.py tells it: a token's deletion is a death only once `poll(now,
  connected)` confirms it (the commander's session stayed connected and the token did not
  come back in time), so a router restart, which makes every token vanish and come back,
  loses nobody. A robot whose token comes back after it was confirmed lost is *back*
  (`Update("back")`: a paused process that resumed, or a restarted one). Its spec
  comes from RobotAnnounce (`mrcf/robot/{id}/spec`), its live state from RobotState
  (`mrcf/robot/{id}/state`); a payload whose robot id differs from the key's, or that does
  not decode, is counted as malformed and dropped. A dead robot keeps its last state, so
  its counters still add up, but it never counts as leader, member or auctioneer.
- The world is WorldState (`mrcf/world/state`), kept per mission; trace events come from
  AgentEvents (`mrcf/robot/{id}/events`) and WorldEvents (`mrcf/world/events`).
- The derived views follow one rule each: a task's state is the highest of what the world
  and the robots of its mission know (achieved > executing > auctioned > free); the
  robots' task states map as selected/auctioned -> auctioned, awarded/ready/own/others ->
  executing, achieved -> achieved; roles count only for live robots. A coalition is a live
  robot whose RobotState says role == "leader", with its members and their max cost.
- Counters (messages sent, dropped, warnings, ...) are summed per mission by `Tally`, which
  survives an agent restart (its counters restart at 0: the earlier total is kept).
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from mission_commander.schemas import CoalitionOut, RobotOut, TaskOut
from services.protocol import keys
from services.protocol.fabric import Received
from services.protocol.mission import Mission
from services.protocol.presence import Presence
from services.protocol.states import FleetTaskState, RoleName
from services.protocol.wire import (
    AgentEvents,
    RobotAnnounce,
    RobotState,
    WireError,
    WorldEvents,
    WorldState,
    decode,
)

_RANK: dict[FleetTaskState, int] = {
    "free": 0,
    "auctioned": 1,
    "executing": 2,
    "achieved": 3,
    "cancelled": 4,
}
_FROM_ROBOT: dict[str, FleetTaskState] = {
    "auctioned": "auctioned",
    "selected": "auctioned",
    "awarded": "executing",
    "ready": "executing",
    "own": "executing",
    "others": "executing",
    "achieved": "achieved",
}
_FROM_ROLE: dict[RoleName, FleetTaskState] = {
    "auctioneer": "auctioned",
    "leader": "executing",
    "member": "executing",
}
MAX_WORLDS = 16  # missions whose latest WorldState is kept

UpdateKind = Literal[
    "alive",
    "lost",
    "back",
    "announce",
    "state",
    "world",
    "agent_events",
    "world_events",
    "malformed",
]


@dataclass(frozen=True, slots=True)
class Update:
    kind: UpdateKind
    robot: str | None = None
    mission: str | None = None
    events: tuple[dict[str, Any], ...] = ()
    detail: str = ""
    seq: int | None = None  # the first event's number in its source's trace


@dataclass
class RobotView:
    id: str
    alive: bool = False
    announce: RobotAnnounce | None = None
    state: RobotState | None = None
    last_seen: float = 0.0  # epoch seconds of the last sample of any kind

    @property
    def capabilities(self) -> list[str]:
        if self.announce is not None:
            return sorted(self.announce.capabilities)
        return sorted(self.state.capabilities) if self.state is not None else []

    def row(self, now: float) -> RobotOut:
        """The robot as GET /robots shows it."""
        s, a = self.state, self.announce
        position: tuple[float, float] | None = None
        if s is not None:
            position = s.position
        elif a is not None:
            position = a.start
        return RobotOut(
            id=self.id,
            capabilities=self.capabilities,
            alive=self.alive,
            mission=s.mission if s else None,
            mission_version=s.mission_version if s else 0,
            state=(
                "dead"
                if not self.alive
                else "retired"
                if s is not None and s.retired
                else "retiring"
                if s is not None and s.retiring
                else "active"
            ),
            step=s.step if s else None,
            role=s.role if s and self.alive else None,
            task=s.task if s and self.alive else None,
            leader=s.leader if s and self.alive else None,
            position=list(position) if position is not None else None,
            last_seen=round(max(0.0, now - self.last_seen), 3),
            healthy=s.healthy if s else True,
            sent=s.sent if s else 0,
            received=s.received if s else 0,
            dropped=s.dropped if s else 0,
            malformed=s.malformed if s else 0,
            warnings=s.warnings if s else 0,
            cost=s.cost if s else 0.0,
            speed=a.speed if a else None,
            host=a.host if a else None,
            pid=a.pid if a else None,
        )


@dataclass
class Fleet:
    robots: dict[str, RobotView] = field(default_factory=dict)
    worlds: dict[str, WorldState] = field(default_factory=dict)
    # mission -> task -> the world step of the first state that listed it achieved
    achieved_at: dict[str, dict[str, int]] = field(default_factory=dict)
    world_seen: float | None = None
    malformed: int = 0
    presence: Presence = field(default_factory=Presence)

    def robot(self, rid: str) -> RobotView:
        view = self.robots.get(rid)
        if view is None:
            view = self.robots[rid] = RobotView(rid)
        return view

    def alive_ids(self) -> list[str]:
        return sorted(r.id for r in self.robots.values() if r.alive)

    def apply(self, rx: Received, now: float) -> Update | None:
        try:
            return self._apply(rx, now)
        except WireError as exc:
            self.malformed += 1
            return Update("malformed", detail=f"{rx.key}: {exc}")

    def _apply(self, rx: Received, now: float) -> Update | None:
        key = rx.key
        parts = key.split("/")
        if len(parts) == 3 and parts[:2] == [keys.ROOT, "alive"]:
            view = self.robot(parts[2])
            view.last_seen = now
            was_lost = view.id in self.presence.lost
            self.presence.token(view.id, not rx.deleted, now)
            if rx.deleted or view.alive:
                return None  # a deletion waits for poll() to confirm it
            view.alive = True
            return Update("back" if was_lost else "alive", view.id)
        if len(parts) == 4 and parts[:2] == [keys.ROOT, "robot"]:
            rid, leaf = parts[2], parts[3]
            if leaf == "spec":
                ann = decode(RobotAnnounce, rx.payload)
                _same_robot(key, rid, ann.id)
                view = self.robot(rid)
                view.last_seen = now
                changed = view.announce is None or view.announce.model_dump() != ann.model_dump()
                view.announce = ann
                return Update("announce", rid) if changed else None
            if leaf == "state":
                st = decode(RobotState, rx.payload)
                _same_robot(key, rid, st.robot)
                view = self.robot(rid)
                view.last_seen = now
                view.state = st
                return Update("state", rid, st.mission)
            if leaf == "events":
                ev = decode(AgentEvents, rx.payload)
                _same_robot(key, rid, ev.robot)
                self.robot(rid).last_seen = now
                return Update("agent_events", rid, ev.mission, tuple(ev.events), seq=ev.seq)
            return None
        if key == keys.WORLD_STATE:
            ws = decode(WorldState, rx.payload)
            self.world_seen = now
            self.worlds.pop(ws.mission, None)
            self.worlds[ws.mission] = ws
            when = self.achieved_at.setdefault(ws.mission, {})
            for t in ws.achieved:
                when.setdefault(t, ws.step)  # the first state that lists it achieved
            while len(self.worlds) > MAX_WORLDS:
                gone = next(iter(self.worlds))
                del self.worlds[gone]
                self.achieved_at.pop(gone, None)
            return Update("world", None, ws.mission)
        if key == keys.WORLD_EVENTS:
            we = decode(WorldEvents, rx.payload)
            self.world_seen = now
            return Update("world_events", None, we.mission, tuple(we.events), seq=we.seq)
        return None

    def poll(self, now: float, connected: bool) -> list[Update]:
        """Confirm the liveliness deletions that are due (`connected`: the commander's
        session is connected right now); one `lost` Update per robot now presumed dead."""
        out = []
        for rid in self.presence.poll(now, connected).lost:
            view = self.robot(rid)
            if view.alive:
                view.alive = False
                out.append(Update("lost", rid))
        return out

    def live_states(self, mission_id: str | None) -> list[RobotState]:
        """RobotStates of live robots (of `mission_id` unless None), by robot id."""
        out = []
        for rid in sorted(self.robots):
            view = self.robots[rid]
            st = view.state
            if view.alive and st is not None and (mission_id is None or st.mission == mission_id):
                out.append(st)
        return out

    def mission_states(self, mission_id: str) -> list[RobotState]:
        """Last RobotState of every robot (alive or not) that reported for `mission_id`."""
        return [
            v.state
            for _, v in sorted(self.robots.items())
            if v.state is not None and v.state.mission == mission_id
        ]


def _same_robot(key: str, rid: str, claimed: str) -> None:
    if claimed != rid:
        raise WireError(f"payload names robot {claimed!r} but was published on {key}")


# --------------------------------------------------------------------- derived views


def achieved_tasks(world: WorldState | None, states: Iterable[RobotState]) -> set[str]:
    """Tasks the world or any robot of the mission knows to be achieved."""
    done = set(world.achieved) if world is not None else set()
    for st in states:
        done.update(st.achieved)
        done.update(t for t, s in st.task_states.items() if s == "achieved")
    return done


def task_views(
    mission: Mission,
    world: WorldState | None,
    reported: Iterable[RobotState],
    live: Iterable[RobotState],
    cancelled: Collection[str] = (),
) -> list[TaskOut]:
    """Each task's coarse state, coalition and progress (see the module rules).

    `reported`: the last state of every robot of the mission, alive or not (for what is
    achieved); `live`: the states of the live ones (for roles and current views)."""
    reported = list(reported)
    live = list(live)
    done = achieved_tasks(world, reported)
    best: dict[str, FleetTaskState] = {}

    def raise_to(tid: str, state: FleetTaskState) -> None:
        if _RANK[state] > _RANK[best.get(tid, "free")]:
            best[tid] = state

    for st in live:
        for tid, s in st.task_states.items():
            mapped = _FROM_ROBOT.get(s)
            if mapped is not None:
                raise_to(tid, mapped)
        if st.role is not None and st.task is not None:
            raise_to(st.task, _FROM_ROLE[st.role])
    views = []
    for t in mission.tasks:
        state: FleetTaskState = "achieved" if t.id in done else best.get(t.id, "free")
        if t.id in cancelled:
            state = "cancelled"
        leaders = [st for st in live if st.role == "leader" and st.task == t.id]
        workers = [st.robot for st in live if st.role in ("leader", "member") and st.task == t.id]
        leader: str | None = None
        members: list[str] = []
        if leaders:
            lead = leaders[0]
            leader = lead.robot
            members = sorted(set(lead.members) | {lead.robot})
        elif workers:
            named = sorted(
                st.leader
                for st in live
                if st.role == "member" and st.task == t.id and st.leader is not None
            )
            leader = named[0] if named else None
            members = sorted(workers)
        progress = world.progress.get(t.id, 0) if world is not None else 0
        views.append(TaskOut.of(t, state, leader, members, progress))
    return views


def coalitions(live: Iterable[RobotState]) -> list[CoalitionOut]:
    """One entry per live robot that reports itself leader of a task, by task then leader
    (two entries for one task are a duplicate coalition, precaution 2)."""
    out = [
        CoalitionOut(
            task=st.task,
            leader=st.robot,
            members=sorted(set(st.members) | {st.robot}),
            max_cost=st.maxcost,
            mission=st.mission,
            step=st.step,
        )
        for st in live
        if st.role == "leader" and st.task is not None
    ]
    return sorted(out, key=lambda c: (c.task, c.leader))


COUNTED = ("sent", "received", "dropped", "malformed", "warnings")


class Tally:
    """Per-robot cumulative counters of one mission, across agent restarts.

    For each robot and counter it keeps (base, last): a report lower than `last` means the
    agent restarted, so `last` moves into `base`. The total is base + last."""

    def __init__(self, saved: Mapping[str, Mapping[str, list[int]]] | None = None) -> None:
        self._c: dict[str, dict[str, list[int]]] = {}
        for rid, counters in (saved or {}).items():
            self._c[rid] = {
                name: [int(v[0]), int(v[1])] for name, v in counters.items() if name in COUNTED
            }

    def observe(self, st: RobotState) -> None:
        mine = self._c.setdefault(st.robot, {})
        for name in COUNTED:
            value = int(getattr(st, name))
            pair = mine.setdefault(name, [0, 0])
            if value < pair[1]:
                pair[0] += pair[1]
            pair[1] = value

    def total(self, name: str) -> int:
        return sum(c[name][0] + c[name][1] for c in self._c.values() if name in c)

    def dump(self) -> dict[str, dict[str, list[int]]]:
        return {rid: {n: list(v) for n, v in c.items()} for rid, c in sorted(self._c.items())}
