"""The Zenoh driver of one robot: the same sans-I/O core as the simulator, in real time.

Duties, every tick (README "A driver's duties"):
1. Drain what Zenoh callbacks enqueued: coordination messages (through the netem drop
   layer; malformed or foreign payloads are counted and dropped), world state, fault
   rules, kill orders, and the commander's mission/control queries (answered with Acks).
2. At each tick boundary of the mission's time base (step = floor((time - start_at) /
   tick_s), shared by every agent and the world), build the Observation from the
   executor, call `core.step(step, inbox)`, publish its messages (after any injected
   delay; a large team's task broadcasts by region, and its subscriptions follow the
   regions its core hears: `hearing.py`), apply its Command to the executor, and publish
   Effort (to the world: every step while executing, else when it changes and every
   EFFORT_EVERY steps), RobotState (to everyone: every 3rd step and on a role change)
   and AgentEvents (role changes, warnings; also appended to its own trace,
   DATA_DIR/traces/{mission}/{robot}.jsonl, whose numbering they carry).
3. Sleep until the next tick boundary. A tick that starts late counts as an overrun.

Missions that change (docs/design.md § "Missions that change"): a package of the running
mission with a newer `version` replaces the one held (an older or equal one is acked and
ignored); its RobotState echoes the version it holds, and the commander sends it again
until it does. The core's tables follow what the team knows: whenever the package's
version or the tasks released by the current step (`core/arrivals.py`) change, the step's
inbox starts with a `Revision`.

Its trace travels over the fabric (services/protocol/tracelog.py): the recorder (the
commander) takes in the AgentEvents it publishes, and asks for what it missed (a query
on its trace key, answered from the file); a partition that puts the commander on the
other side cuts that stream both ways, as it cuts distribution.

Presence is a liveliness token: a SIGKILL removes it within milliseconds and the others'
precautions do the rest. A deletion is a death only while this agent's own session stays
connected (services/protocol/presence.py): a router restart makes every token vanish and come back,
and loses nobody. SIGTERM and SIGINT close the session cleanly.

Presumed dead, and back: an agent that the world lists as dead in its current incarnation
(its lease ran out while the process was paused, say) was taken for dead by everyone.
Whenever it may have been (its ticks stood still for longer than the lease, its own
session lost the router, or, connected, it heard no world state for half a lease: a
partition between sites), it *holds*: it takes no step until a world state published at
least HOLD_SETTLE_S after it could act again says whether that happened. The world
confirms a death CONFIRM_S after the token went, so a state that late lists it dead if
it died. Two details make this hold (docs/design.md § 5.1): the stand-still is measured at
the tick, after reading the clock the step is computed from, so a pause anywhere in the
loop is seen before the step it delays; and a world state is fresh by its step, not by
its arrival (a resumed process first reads what its socket buffered while it was
stopped). Dead, it drops the roles it held (their `end` in its trace), starts the next
incarnation with a fresh core, and stands by, telling the world its new incarnation,
until the world lists it alive again (its `revive`); then it coordinates as a new team
member whose work counts.
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import signal
import socket
import threading
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from robot_agent.core.arrivals import Arrivals
from robot_agent.core.messages import Command, Message, PeerLost, Revision, Status
from robot_agent.core.model import RobotSpec, Task
from robot_agent.core.planning import Planner
from robot_agent.core.robot import RobotCore
from robot_agent.core.strategy import planner_factory, strategy_of
from robot_agent.core.tables import MissionTables
from robot_agent.drop import DropLayer
from robot_agent.executor import KinematicExecutor
from robot_agent.hearing import RegionHearing
from robot_agent.stages import StageClock
from services.protocol import keys
from services.protocol.config import DeploymentSettings
from services.protocol.fabric import ChannelInbox, Publishers, connected, open_session
from services.protocol.faults import FaultRules
from services.protocol.mission import MissionError, parse_mission
from services.protocol.presence import CONFIRM_S, Presence
from services.protocol.trace import core_event_record
from services.protocol.tracelog import TraceLog, TraceLogs
from services.protocol.wire import (
    Ack,
    AgentEvents,
    Control,
    Effort,
    KillOrder,
    MissionPackage,
    RobotAnnounce,
    RobotState,
    TraceLines,
    WireError,
    WorldState,
    control_reply,
    decode,
    decode_message,
    encode,
    encode_message,
)

ANNOUNCE_EVERY_S = 2.0
# A hold ends on a world state at least this long after the robot could act again: the
# world's confirmation of a death (presence.CONFIRM_S) and a tick or so of its loop.
HOLD_SETTLE_S = CONFIRM_S + 0.3
# Between ticks the loop sleeps to the next tick boundary, at most this long: queries and
# the control plane are served on waking (so within a tick at the default 0.1 s), and
# every wake-up costs CPU (docs/agent-cost.md).
MAX_IDLE_S = 0.25
# An Effort that says nothing new (the robot does not execute, and stands where it stood)
# goes out at least this often (`Agent._publish_effort`).
EFFORT_EVERY = 10


@dataclass
class _Run:
    """The mission this agent is part of."""

    package: MissionPackage
    core: RobotCore
    executor: KinematicExecutor
    tables: MissionTables
    roster: dict[str, frozenset[str]]
    # this robot's planner, a new one for each core (None: the paper strategy)
    planner: Callable[[RobotSpec], Planner] | None = None
    start_at: float | None = None
    last_step: int = -1
    trace: TraceLog | None = None
    world: WorldState | None = None
    # a large team's task broadcasts by region (hearing.py); None for a small team
    hearing: RegionHearing | None = None
    # this agent's life on the mission: the next one begins when it was presumed dead
    incarnation: int = 0
    # presumed dead, standing by until the world lists this incarnation alive
    rejoining: bool = False
    # holding (module docstring): no step before a world state of this step or later
    hold_for_step: int | None = None
    last_tick_mono: float | None = None  # monotonic time of the last tick
    # the counters of the cores of earlier incarnations (dropped, ignored, warnings):
    # a mission's figures go on across a rejoin
    earlier: tuple[int, int, int] = (0, 0, 0)
    # what the core's tables hold: (package version, release epoch); None: none yet
    known: tuple[int, int] | None = (0, 0)
    revisions: int = 0  # Revisions handed to the core (its version)
    # the team the core holds: (roster ids, retiring); None: give it the package's
    team_key: tuple[tuple[str, ...], tuple[str, ...]] | None = None
    joining: bool = False  # given a running mission: it joins at its first step
    # the package's tasks, each known from its release step on
    arrivals: Arrivals = dataclasses.field(default_factory=lambda: Arrivals(()))

    def take(self, package: MissionPackage, tasks: list[Task]) -> None:
        """A newer package of this mission: the next tick revises the core."""
        self.package = package
        self.arrivals = Arrivals(tasks)
        self.roster = {r.id: frozenset(r.capabilities) for r in package.roster}

    def revision(self, step: int, world: WorldState | None) -> Revision:
        """The core's next revision: the tasks known at `step`, and the team when it
        changed (joiners, retiring robots) with what the world has achieved."""
        self.revisions += 1
        tables = self.arrivals.tables_at(step)
        key = self.key_of(self.package)
        if key == self.team_key:
            return Revision(self.revisions, tables)
        self.team_key = key
        return Revision(
            self.revisions,
            tables,
            tuple(r.to_core() for r in self.package.roster),
            frozenset(self.package.retiring),
            frozenset(world.achieved) if world is not None else frozenset(),
        )

    @staticmethod
    def key_of(package: MissionPackage) -> tuple[tuple[str, ...], tuple[str, ...]]:
        return (tuple(r.id for r in package.roster), tuple(package.retiring))


@dataclass
class _Counters:
    sent: int = 0
    received: int = 0
    region_received: int = 0  # of `received`: a large team's task broadcasts
    dropped: int = 0
    malformed: int = 0
    ticks: int = 0
    overruns: int = 0


class Agent:
    def __init__(self, spec: RobotSpec, settings: DeploymentSettings) -> None:
        self.spec = spec
        self.settings = settings
        self.stop = threading.Event()
        self.counters = _Counters()
        self.drop = DropLayer(spec.id, random.Random(f"netem:{spec.id}"))
        self.run: _Run | None = None
        self.pending: list[tuple[float, str, bytes]] = []  # delayed sends: (due, key, payload)
        self._queryables: dict[str, Any] = {}
        self.lost: list[str] = []  # peers whose liveliness token vanished since the last step
        self.presence = Presence()
        self.lease_s = settings.zenoh_lease_ms / 1000
        self._last_announce = 0.0
        self._state_every = 3  # RobotState every 3rd tick, and whenever role or task change
        self._last_state: tuple[str | None, str | None] | None = None
        self.clock = StageClock.from_env()  # CPU by stage, for `mrcf bench deploy cost`
        # Per coordination key, the last payload and its message: a robot standing still
        # sends the same Status step after step, and a decode costs more than a compare.
        self._last_heard: dict[str, tuple[bytes, Message]] = {}
        self._last_effort: tuple[int, tuple[object, ...]] | None = None  # (step, what it said)
        self.traces = TraceLogs(spec.id)  # its traces of its latest missions

    # ------------------------------------------------------------------ plumbing

    def serve(self) -> None:
        session = open_session(self.settings)
        inbox = ChannelInbox(session)
        pubs = Publishers(session)
        token = session.liveliness().declare_token(keys.alive(self.spec.id))
        # Queries wait in Zenoh's own channels until the loop answers them.
        self._queryables = {
            "mission": session.declare_queryable(keys.mission_query(self.spec.id)),
            "control": session.declare_queryable(keys.control_query(self.spec.id)),
            "trace": session.declare_queryable(keys.trace_query(self.spec.id)),
        }
        coord_inbox = ChannelInbox(session)
        subscribed_mission: str | None = None
        try:
            inbox.subscribe(keys.FAULT_RULES)
            inbox.subscribe(keys.kill(self.spec.id))
            inbox.subscribe(keys.WORLD_STATE)
            inbox.subscribe_liveliness(keys.ALIVE_ALL, history=True)
            self._announce(pubs)
            while not self.stop.is_set():
                self.clock.mark("distribution queries (mission intake)")
                self._handle_queries()
                self.clock.mark("control plane in (world state, fault rules, liveliness)")
                for item in inbox.drain():
                    self._handle_control_plane(item.key, item.payload, item.deleted)
                self.clock.mark("presence and connectivity")
                online = connected(session)
                changes = self.presence.poll(time.monotonic(), online)
                run = self.run
                if run is not None:
                    self.lost.extend(r for r in changes.lost if r != self.spec.id)
                if run is not None and subscribed_mission != run.package.mission_id:
                    coord_inbox.close()
                    for key in keys.coord_inbox(run.package.mission_id, self.spec.id):
                        coord_inbox.subscribe(key)
                    if run.hearing is not None:
                        run.hearing.update(run.core, run.last_step, coord_inbox)
                    subscribed_mission = run.package.mission_id
                self.clock.mark("announce and delayed sends")
                if time.time() - self._last_announce >= ANNOUNCE_EVERY_S:
                    self._announce(pubs)
                self._flush_delayed(pubs)
                if run is None or run.start_at is None:
                    for _ in coord_inbox.drain():
                        pass  # not started: nothing to coordinate yet
                    self._idle(0.05)
                    continue
                self.clock.mark("tick bookkeeping")
                if self._tick(run, coord_inbox, pubs, online):
                    # Stepped: sleep to the next boundary now, so that the loop's other
                    # duties run once a tick, on waking, and not a second time between
                    # (every pass costs CPU, docs/agent-cost.md).
                    self._idle_to_next(run)
        finally:
            self.clock.write(self.spec.id, self.counters.ticks)
            coord_inbox.close()
            inbox.close()
            for q in self._queryables.values():
                q.undeclare()
            token.undeclare()
            pubs.close()
            session.close()
            self.traces.close()

    def _idle_to_next(self, run: _Run) -> None:
        """Sleep to the next tick boundary (at most MAX_IDLE_S)."""
        assert run.start_at is not None
        due = run.start_at + (run.last_step + 1) * run.package.tick_s
        self._idle(max(0.0, min(due - time.time(), MAX_IDLE_S)))

    def _idle(self, seconds: float) -> None:
        """Wait (a stop ends it early); the one place the loop sleeps."""
        self.clock.mark("idle (waking up)")
        self.stop.wait(seconds)

    def _announce(self, pubs: Publishers) -> None:
        self._last_announce = time.time()
        pubs.put(
            keys.spec(self.spec.id),
            encode(
                RobotAnnounce(
                    id=self.spec.id,
                    capabilities=sorted(self.spec.capabilities),
                    speed=self.spec.speed,
                    start=self.spec.start,
                    pid=os.getpid(),
                    host=socket.gethostname(),
                )
            ),
        )

    # ------------------------------------------------------------------ control plane

    def _handle_control_plane(self, key: str, payload: bytes, deleted: bool = False) -> None:
        if key.startswith(f"{keys.ROOT}/alive/"):
            # confirmed (or forgiven) by presence.poll; lost peers go to the core's next step
            self.presence.token(keys.robot_of(key), not deleted, time.monotonic())
            return
        try:
            if key == keys.FAULT_RULES:
                self.drop.update(decode(FaultRules, payload))
            elif key == keys.kill(self.spec.id):
                if decode(KillOrder, payload).robot != self.spec.id:
                    raise WireError("a kill order for another robot on my key")
                os.kill(os.getpid(), signal.SIGKILL)  # a real crash, as the order says
            elif key == keys.WORLD_STATE and self.run is not None:
                world = decode(WorldState, payload)
                if world.mission == self.run.package.mission_id and (
                    self.run.world is None or world.step >= self.run.world.step
                ):
                    self.run.world = world
        except WireError:
            self.counters.malformed += 1

    def _handle_queries(self) -> None:
        queries: list[tuple[str, zenoh.Query]] = []
        for what, queryable in self._queryables.items():
            while (query := queryable.try_recv()) is not None:
                queries.append((what, query))
        now = time.time()
        for what, query in queries:
            # Distribution crosses the same faulty network as coordination.
            if not self.drop.keep_incoming("commander", what, now):
                continue
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if what == "trace":
                lines = self._trace_lines(payload)
                if lines is not None:
                    query.reply(str(query.key_expr), encode(lines))
                continue
            ack = self._mission(payload) if what == "mission" else self._control(payload)
            query.reply(str(query.key_expr), encode(ack))

    def _trace_lines(self, payload: bytes) -> TraceLines | None:
        """The recorder's pull: what this robot's trace of that mission holds from there
        on (None, unanswered, for a malformed pull or a mission it has no trace of)."""
        try:
            return self.traces.reply(payload)
        except WireError:
            self.counters.malformed += 1
            return None

    def _mission(self, payload: bytes) -> Ack:
        try:
            package = decode(MissionPackage, payload)
        except WireError as exc:
            self.counters.malformed += 1
            return self._nack("unknown", "mission", str(exc))
        run = self.run
        if run is not None and run.package.mission_id == package.mission_id:
            if package.version > run.package.version:
                if self.spec.id not in {r.id for r in package.roster}:
                    return self._nack(package.mission_id, "mission", "not in its roster any more")
                try:
                    revised = parse_mission(package.mission)
                except MissionError as exc:
                    return self._nack(package.mission_id, "mission", "; ".join(exc.errors))
                run.take(package, [t.to_core() for t in revised.tasks])
            return Ack(robot=self.spec.id, mission_id=package.mission_id, op="mission")
        try:
            mission = parse_mission(package.mission)
        except MissionError as exc:
            return self._nack(package.mission_id, "mission", "; ".join(exc.errors))
        tasks = [t.to_core() for t in mission.tasks]
        me = next((r for r in package.roster if r.id == self.spec.id), None)
        spec = self.spec
        if me is not None:
            spec = dataclasses.replace(spec, start=me.to_core().start)  # the roster's start
        # The team's skills: joint-skill auctions and coalitions must know who holds what.
        roster = {r.id: frozenset(r.capabilities) for r in package.roster}
        arrivals = Arrivals(tasks)
        tables = arrivals.tables_at(0)  # the tasks known at the start; others arrive later
        # The mission's strategy (else the default), planned over the roster as the team.
        strategy = strategy_of(mission.params.strategy)
        team = [r.to_core() for r in package.roster]
        planner = planner_factory(strategy, team, tasks)
        try:
            mine = planner(spec) if planner is not None else None
        except (ArithmeticError, ValueError) as exc:  # a mission it cannot plan: refused
            detail = f"the {strategy} strategy cannot plan it: {type(exc).__name__}: {exc}"
            return self._nack(package.mission_id, "mission", detail)
        core = RobotCore(
            spec, tables, random.Random(f"{package.seed}:{spec.id}"), planner=mine, roster=roster
        )
        hearing = RegionHearing(package.mission_id, tables) if core.scoped else None
        self.drop.rng = random.Random(f"netem:{package.seed}:{spec.id}")
        self.counters = _Counters()  # the figures of this mission, from zero
        self._last_heard.clear()
        trace = self._trace_of(package.mission_id)
        self.run = _Run(
            package,
            core,
            KinematicExecutor(spec),
            tables,
            roster,
            planner,
            trace=trace,
            hearing=hearing,
            arrivals=arrivals,
            team_key=_Run.key_of(package),
        )
        if package.start_at is not None:  # a running mission: this robot joins it now
            self.run.start_at = package.start_at
            self.run.joining = True
            self.run.team_key = None  # its first revision gives it the team and the world
        return Ack(robot=self.spec.id, mission_id=package.mission_id, op="mission")

    def _trace_of(self, mission_id: str) -> TraceLog:
        """This robot's trace of the mission: a restarted agent goes on with its file."""
        path = self.settings.data_dir / "traces" / mission_id / f"{self.spec.id}.jsonl"
        return self.traces.get(mission_id) or self.traces.open(mission_id, path)

    def _nack(self, mission_id: str, op: str, detail: str) -> Ack:
        fields = {"robot": self.spec.id, "mission_id": mission_id, "op": op}
        return Ack.model_validate(fields | {"ok": False, "detail": detail})

    def _control(self, payload: bytes) -> Ack:
        try:
            control = decode(Control, payload)
        except WireError as exc:
            self.counters.malformed += 1
            return self._nack("unknown", "start", str(exc))
        run = self.run
        mine = run is not None and run.package.mission_id == control.mission_id
        if mine and run is not None:
            if control.op == "start":
                if run.start_at is None:
                    run.start_at = control.start_at
            else:
                self.run = None
        return control_reply(self.spec.id, control, mine)

    # ------------------------------------------------------------------ coordination

    def _tick(self, run: _Run, coord: ChannelInbox, pubs: Publishers, online: bool) -> bool:
        """The tick's duties (module rules) if a new step is due; whether it was."""
        assert run.start_at is not None
        tick = run.package.tick_s
        now = time.time()
        # Read after `now`: a pause between the two reads shows as standing still.
        mono = time.monotonic()
        step = math.floor((now - run.start_at) / tick)
        stood_still = run.last_tick_mono is not None and mono - run.last_tick_mono > self.lease_s
        run.last_tick_mono = mono
        # The world silent for half a lease, the session connected: a partition may have
        # put the world on the other side (two sites, the routers' link cut), where this
        # robot is about to be taken for dead; it holds as when offline.
        silent = (
            run.hold_for_step is None
            and run.world is not None
            and step - run.world.step > math.ceil(self.lease_s / 2 / tick)
        )
        if (stood_still or not online or silent) and step >= 0:
            self._hold(run, step, stood_still, silent)
        if step <= run.last_step:
            self._idle_to_next(run)
            return False
        lateness = now - (run.start_at + step * tick)
        if step >= 0:
            self.counters.ticks += 1
            # Late by more than half a tick, or a step skipped: the tick was not kept.
            if run.last_step >= 0 and (step > run.last_step + 1 or lateness > tick * 0.5):
                self.counters.overruns += 1
        world = run.world
        if run.hold_for_step is not None:
            if not online or world is None or world.step < run.hold_for_step:
                run.last_step = step
                for _ in coord.drain():
                    pass  # heard before it knows it is alive: as good as lost
                return True
            print(
                f"{self.spec.id}: hold over at step {step} (the world's step {world.step}"
                f" {'lists it dead' if self._presumed_dead(run, world) else 'counts it alive'})",
                flush=True,
            )
            run.hold_for_step = None
        if world is not None and not run.rejoining and self._presumed_dead(run, world):
            self._reincarnate(run, pubs)
        progress = world.progress if world else {}
        achieved = set(world.achieved) if world else set()
        inbox: list[object] = [run.executor.observe(progress, achieved)]
        known = (run.package.version, run.arrivals.epoch(step))
        if known != run.known and step >= 0:
            run.known = known
            inbox.insert(0, run.revision(step, world))
        if run.joining and step >= 0:
            run.joining = False
            run.core.join(step)  # it listens first (its peers' roles, their progress)
        inbox.extend(PeerLost(r) for r in self.lost)
        self.lost.clear()
        self.clock.mark("coordination in (receive, decode, drop layer)")
        inbox.extend(self._coordination_in(coord, run, now))
        self.clock.mark("tick bookkeeping")
        if step < 0:
            run.last_step = step
            return True
        if run.rejoining:
            run.last_step = step
            if world is None or self.spec.id in world.dead:
                self._publish_effort(pubs, run, step, None)  # "I am back, incarnation n"
                return True
            run.rejoining = False  # the world counts this incarnation: coordinate again
        if run.core.retired:  # out of the mission: it only says so
            run.last_step = step
            if step % self._state_every == 0:
                self._publish_state(pubs, run, [], step)
            return True
        retiring = run.core.retiring
        self.clock.mark("core step")
        out = run.core.step(step, inbox)
        self.clock.mark("tick bookkeeping")
        run.last_step = step
        if run.core.retiring and not retiring:  # the trace says when it was told, and left
            self._record(pubs, run, [{"ev": "retire", "step": step, "robot": self.spec.id}])
        if run.core.retired:
            self._record(pubs, run, [{"ev": "retired", "step": step, "robot": self.spec.id}])
        self.clock.mark("coordination out (encode, publish)")
        for msg in out.messages:
            self._send(pubs, run, msg, now)
        self.clock.mark("region subscription updates")
        if run.hearing is not None:
            run.hearing.update(run.core, step, coord)
        self.clock.mark("effort to the world")
        run.executor.apply(out.command)
        self._publish_effort(pubs, run, step, out.command.task)
        self.clock.mark("trace writing (events)")
        if out.events:
            events = [core_event_record(self.spec.id, step, e) for e in out.events]
            self._record(pubs, run, events)
        self.clock.mark("state publication")
        changed = (run.core.role.value if run.core.role else None, run.core.task)
        if changed != self._last_state or step % self._state_every == 0:
            self._last_state = changed
            self._publish_state(pubs, run, out.messages, step)
        return True

    def _publish_state(self, pubs: Publishers, run: _Run, sent: list[Message], step: int) -> None:
        pubs.put(keys.state(self.spec.id), encode(self._state(run, sent, step)))

    def _publish_effort(self, pubs: Publishers, run: _Run, step: int, task: str | None) -> None:
        """Effort to the world: every step while executing (the world counts an Effort at
        most FRESH_STEPS old) or rejoining, else when it changes and every EFFORT_EVERY
        steps (the world keeps the last; a restarted one learns it again within a
        second)."""
        ex = run.executor
        said = (run.package.mission_id, ex.position, task, ex.executing, run.incarnation)
        last = self._last_effort
        if (
            not ex.executing
            and not run.rejoining  # "I am back": every step until the world counts it
            and last is not None
            and last[1] == said
            and 0 <= step - last[0] < EFFORT_EVERY
        ):
            return
        self._last_effort = (step, said)
        pubs.put(
            keys.effort(self.spec.id),
            encode(
                Effort(
                    robot=self.spec.id,
                    mission=run.package.mission_id,
                    step=step,
                    position=run.executor.position,
                    task=task,
                    executing=run.executor.executing,
                    capabilities=sorted(self.spec.capabilities),
                    incarnation=run.incarnation,
                )
            ),
        )

    def _record(self, pubs: Publishers, run: _Run, events: list[dict[str, Any]]) -> None:
        """Trace events: appended to this agent's half of the trace and published, with
        the first one's number, unless a partition cuts it off from the recorder."""
        seq = run.trace.append(events) if run.trace is not None else None
        if self.drop.partitioned_from("commander", time.time()):
            return  # the recorder asks for them once the partition is over
        mission = run.package.mission_id
        pubs.put(
            keys.events(self.spec.id),
            encode(AgentEvents(robot=self.spec.id, mission=mission, events=events, seq=seq)),
        )

    def _hold(self, run: _Run, step: int, stood_still: bool, silent: bool = False) -> None:
        """It may have been taken for dead: no step before a world state of a step
        HOLD_SETTLE_S after this one (module docstring)."""
        settle = math.ceil(HOLD_SETTLE_S / run.package.tick_s)
        if run.hold_for_step is None:
            why = (
                f"stood still past its {self.lease_s:g} s lease"
                if stood_still
                else "the world silent"
                if silent
                else "offline"
            )
            print(f"{self.spec.id}: {why} at step {step}; holding for the world", flush=True)
        run.hold_for_step = max(run.hold_for_step or 0, step + settle)

    def _presumed_dead(self, run: _Run, world: WorldState) -> bool:
        """The world holds this robot dead in its current incarnation."""
        me = self.spec.id
        return me in world.dead and world.dead_incarnations.get(me, 0) >= run.incarnation

    def _reincarnate(self, run: _Run, pubs: Publishers) -> None:
        """Presumed dead: drop every role, start the next incarnation with a fresh core,
        and stand by until the world counts it (module docstring)."""
        step = max(run.last_step, 0)
        core = run.core
        if core.role is not None and core.task is not None:
            end = {"ev": "role", "step": step, "robot": self.spec.id, "op": "end"}
            self._record(pubs, run, [end | {"role": core.role.value, "task": core.task}])
        run.incarnation += 1
        run.rejoining = True
        d, i, w = run.earlier
        run.earlier = (d + core.dropped, i + core.ignored, w + core.warnings)
        run.core = RobotCore(
            core.spec,
            run.tables,
            random.Random(f"{run.package.seed}:{self.spec.id}:{run.incarnation}"),
            planner=run.planner(core.spec) if run.planner is not None else None,
            roster=run.roster,
        )
        run.executor.apply(Command())  # stand still until the world counts me again
        run.known, run.revisions = None, 0  # its first step takes the tasks known now
        self.lost.clear()
        self._last_state = None
        print(
            f"{self.spec.id}: the world took it for dead; rejoining as incarnation"
            f" {run.incarnation}",
            flush=True,
        )

    def _coordination_in(self, coord: ChannelInbox, run: _Run, now: float) -> list[Message]:
        msgs: list[Message] = []
        for item in coord.drain():
            parts = item.key.split("/")
            # .../{src}/{dst}, or a large team's .../{src}/all/{region}
            region = parts[5] if len(parts) == 6 and parts[4] == keys.BROADCAST else None
            src = parts[3] if len(parts) == 5 or region is not None else None
            if src == self.spec.id:
                continue  # my own broadcast
            heard = self._last_heard.get(item.key)
            if heard is not None and heard[0] == item.payload:
                msg = heard[1]  # the same bytes as this key's last: the same (frozen) message
            else:
                try:
                    msg = decode_message(item.payload)
                except WireError:
                    self.counters.malformed += 1
                    continue
                self._last_heard[item.key] = (item.payload, msg)
            if src is None or msg.src != src or parts[2] != run.package.mission_id:
                self.counters.malformed += 1  # forged or foreign: the key says otherwise
                continue
            if region is not None and (
                run.hearing is None
                or not run.hearing.first_copy(src, item.payload, region, run.last_step)
            ):
                continue  # a copy of a completion heard in another region (or not mine)
            if not self.drop.keep_incoming(src, msg.kind, now):
                self.counters.dropped += 1
                continue
            self.counters.received += 1
            if region is not None:
                self.counters.region_received += 1
            msgs.append(msg)
        return msgs

    def _send(self, pubs: Publishers, run: _Run, msg: Message, now: float) -> None:
        by_region = run.hearing.publish_keys(self.spec.id, msg) if run.hearing else []
        targets = by_region or [keys.coord(run.package.mission_id, self.spec.id, msg.dst)]
        payload = encode_message(msg)
        self.counters.sent += 1
        delay = self.drop.outgoing_delay_s(msg.kind, now)
        for key in targets:
            if delay > 0:
                self.pending.append((now + delay, key, payload))
            else:
                pubs.put(key, payload)

    def _flush_delayed(self, pubs: Publishers) -> None:
        if not self.pending:
            return
        now = time.time()
        due = [p for p in self.pending if p[0] <= now]
        self.pending = [p for p in self.pending if p[0] > now]
        for _, key, payload in due:
            pubs.put(key, payload)

    def _state(self, run: _Run, sent: list[Message], step: int) -> RobotState:
        core = run.core
        status = next((m for m in sent if isinstance(m, Status)), None)
        return RobotState(
            robot=self.spec.id,
            mission=run.package.mission_id,
            mission_version=run.package.version,
            step=step,
            role=core.role.value if core.role else None,
            task=core.task,
            leader=status.leader if status else None,
            members=list(status.members) if status else [],
            maxcost=status.maxcost if status else 0.0,
            cost=status.cost if status else 0.0,
            position=run.executor.position,
            healthy=core.healthy,
            capabilities=sorted(self.spec.capabilities),
            sent=self.counters.sent,
            received=self.counters.received,
            region_received=self.counters.region_received,
            dropped=self.counters.dropped,
            malformed=self.counters.malformed + core.dropped + run.earlier[0],
            ignored=core.ignored + run.earlier[1],
            warnings=core.warnings + run.earlier[2],
            tick_overruns=self.counters.overruns,
            ticks=self.counters.ticks,
            incarnation=run.incarnation,
            achieved=sorted(core.achieved),
            # achieved tasks are in `achieved`, free ones nowhere
            task_states={t: s.value for t, s in core.task_states().items()},
            retiring=core.retiring,
            retired=core.retired,
            trace_count=run.trace.count if run.trace is not None else 0,
        )


def install_signal_handlers(agent: Agent) -> None:
    def _stop(_sig: int, _frame: types.FrameType | None) -> None:
        agent.stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
