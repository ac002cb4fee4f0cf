"""Deterministic in-process simulator: all robot cores, a world and a lossy network.

Rules:
- One logical step: failures scheduled for this step happen; every live robot, in id
  order, gets its Observation and the messages due, and runs `RobotCore.step`; its
  messages enter the network (delivered `delay` steps later); then the world applies
  every robot's Command.
- The world: a robot commanded to a task moves toward its location at its speed; a robot
  that starts the step at the site executes instead of moving. A robot commanded to a
  target with no task (a planner's standby) moves toward it and never executes. A task's
  progress goes up by one in a step when at least `reqno` of the robots executing it
  count: alive, healthy (not malfunctioning) and holding its reqcap, and (joint-skill
  tasks) they jointly hold its `jointcap`. At `work` it is achieved.
- A killed robot is removed (crash-stop); `lease` steps later every robot of a large
  plan team (`RobotCore.plan_scoped`) gets a `PeerLost` for it, as an agent does from
  the fabric's liveliness (other teams tell a death from silence). A malfunctioning robot
  keeps running its core and talking, but its work no longer counts (its executor's
  self-check reports it).
- All randomness: the network's `random.Random(f"net:{seed}")` and each robot's
  `random.Random(f"{seed}:{robot_id}")`. The same seed gives a byte-identical trace.
- active_time: robot-steps spent executing at a task's site. steps: the number of steps
  until the last task was achieved.
- Arrivals (`core/arrivals.py`): a task with a `release` step is unknown to every robot
  before it. At that step, before anyone steps, every live core gets a `Revision` with
  the tasks known then (a `release` event per task in the trace). The world knows every
  task from the start; nobody can work on one before it is known.
- Robots that join and retire (`SimConfig.joins`, `retires`): a joiner gets a core at
  its step (the tasks known then), and every core, its own included, a `Revision` with the
  team as it is now and what the world has achieved (`join` in the trace, with its spec).
  Every revision also carries the team's state as the world sees it then
  (`messages.TeamState`: achievements, progress, positions and the roles each core holds),
  the same for every core, so that planners revise from shared facts.
  A retire is a revision naming the robot retiring (`retire`): it finishes the coalition
  role it holds and takes nothing new; once it holds none it leaves the world
  (`retired`), which is not a death: nobody's precautions wait for it.
- Deadlines (`physics.deadline_misses`, at the run's end): a task with a `deadline`
  achieved after it, or not achieved by the end, is a miss; `lateness` sums the steps by
  which misses were late (to the end of the run for one never achieved). A mission with
  no deadline reports 0 and 0.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field

from robot_agent.core.arrivals import Arrivals
from robot_agent.core.cost import CostFn, construction_cost
from robot_agent.core.messages import (
    Achieved,
    Command,
    Message,
    Observation,
    PeerLost,
    Revision,
    TeamState,
)
from robot_agent.core.model import MissionSpec, RobotSpec
from robot_agent.core.params import CoreParams
from robot_agent.core.robot import SCOPED_BROADCASTS, Planner, RobotCore
from robot_agent.sim.interest import InterestIndex
from robot_agent.sim.network import Network
from services.protocol.physics import deadline_misses, reached, step_toward, tally_work
from services.protocol.trace import Event, core_event_record

PlannerFactory = Callable[[RobotSpec], Planner]


@dataclass(frozen=True)
class SimConfig:
    seed: int
    loss: float = 0.0
    delay: int = 1
    kills: tuple[tuple[str, int], ...] = ()
    malfunctions: tuple[tuple[str, int], ...] = ()
    joins: tuple[tuple[RobotSpec, int], ...] = ()  # (the robot, the step it joins at)
    retires: tuple[tuple[str, int], ...] = ()
    max_steps: int = 5000
    record_trace: bool = True
    record_poses: bool = False  # pose events, for replays (`mrcf sim --trace` turns it on)
    # Steps after a kill until a large plan team's robots are told (`PeerLost`): an
    # agent's presence confirms a loss 0.3 s after a crash its session reports at once
    # and only at the fabric's 3 s lease for a silent one (3 to 30 ticks of 0.1 s).
    lease: int = 15


@dataclass
class SimResult:
    completed: bool
    steps: int
    active_time: int
    messages: int
    warnings: int
    trace: list[Event] = field(default_factory=list)
    dropped: int = 0
    delivered: int = 0
    warnings_by_precaution: dict[str, int] = field(default_factory=dict)
    deadline_misses: int = 0
    lateness: int = 0  # steps, summed over the misses


class Simulation:
    """A run in progress; `run_sim` drives it to the end. Tests may step it by hand."""

    def __init__(
        self,
        mission: MissionSpec,
        config: SimConfig,
        params: CoreParams | None = None,
        cost_fn: CostFn = construction_cost,
        planner: PlannerFactory | None = None,
    ) -> None:
        ids = [r.id for r in mission.team]
        joining = [r.id for r, _ in config.joins]
        clash = sorted(set(joining) & set(ids)) or sorted(
            {r for r in joining if joining.count(r) > 1}
        )
        if clash:
            raise ValueError(f"robot {clash[0]!r} joins twice, or is in the team already")
        for rid, _ in (*config.kills, *config.malfunctions, *config.retires):
            if rid not in ids and rid not in joining:
                raise ValueError(f"unknown robot {rid!r} in kill/malfunction/retire schedule")
        self.mission = mission
        self.config = config
        self.tasks = {t.id: t for t in mission.tasks}
        self.specs = {r.id: r for r in mission.team}
        self.caps = roster = {r.id: r.capabilities for r in mission.team}
        self.arrivals = Arrivals(mission.tasks)
        self.achieved_at: dict[str, int] = {}
        # read-only, shared by every core: the tasks known at the start
        tables = self.arrivals.tables_at(0)
        self.cores = {
            r.id: RobotCore(
                r,
                tables,
                random.Random(f"{config.seed}:{r.id}"),
                params,
                cost_fn,
                planner(r) if planner is not None else None,
                roster,
            )
            for r in sorted(mission.team, key=lambda r: r.id)
        }
        self.order = sorted(self.cores)
        self.alive: set[str] = set(self.order)
        self.healthy: set[str] = set(self.order)
        self.position: dict[str, tuple[float, float]] = {r.id: r.start for r in mission.team}
        self.commands: dict[str, Command] = {r: Command() for r in self.order}
        self.progress: dict[str, int] = dict.fromkeys(self.tasks, 0)
        self.achieved: set[str] = set()
        # Only a large team scopes broadcasts; a small one sends them to everyone.
        self._interest: InterestIndex | None = None
        if any(c.scoped or c.plan_scoped for c in self.cores.values()):
            self._interest = InterestIndex(tables)
            for c in self.cores.values():
                c.prefiltered = True
            self._interest.rebuild(self.cores, self.alive)
        self._filter = self._route if self._interest is not None else None
        self.network = Network(
            self.order, config.loss, config.delay, random.Random(f"net:{config.seed}")
        )
        self.planner = planner
        self.params, self.cost_fn = params, cost_fn
        self.joins: dict[int, list[RobotSpec]] = {}
        for spec, s in config.joins:
            self.joins.setdefault(s, []).append(spec)
        self.retires: dict[int, list[str]] = {}
        for rid, s in config.retires:
            self.retires.setdefault(s, []).append(rid)
        self.revisions = 0  # revisions handed to the cores (releases, joins, retires)
        self.kills: dict[int, list[str]] = {}
        for rid, s in config.kills:
            self.kills.setdefault(s, []).append(rid)
        self.lost: dict[int, list[str]] = {}  # step -> robots killed, told then
        self.malfunctions: dict[int, list[str]] = {}
        for rid, s in config.malfunctions:
            self.malfunctions.setdefault(s, []).append(rid)
        self.trace: list[Event] = []
        self.active_time = 0
        self.warnings: dict[str, int] = {}
        self.now = 0
        self.last_achieved = 0
        if config.record_trace:
            self.trace.append(
                {
                    "ev": "start",
                    "step": 0,
                    "mission": mission.name,
                    "seed": config.seed,
                    "loss": config.loss,
                    "robots": self.order,
                    "tasks": [t.id for t in mission.tasks],
                }
            )
            if config.record_poses:
                for rid in self.order:
                    x, y = self.position[rid]
                    self.trace.append({"ev": "pose", "step": 0, "robot": rid, "x": x, "y": y})

    @property
    def routing(self) -> InterestIndex | None:
        """The index that routes a large team's scoped broadcasts (None for a small team)."""
        return self._interest

    def kill_now(self, robot: str) -> None:
        """Schedule a crash-stop of `robot` at the coming step (scenario tests)."""
        self.kills.setdefault(self.now, []).append(robot)

    def malfunction_now(self, robot: str) -> None:
        self.malfunctions.setdefault(self.now, []).append(robot)

    @property
    def done(self) -> bool:
        return len(self.achieved) == len(self.tasks)

    def _record(self, event: Event) -> None:
        if self.config.record_trace:
            self.trace.append(event)

    def _at_site(self, robot: str) -> str | None:
        cmd = self.commands[robot]
        if cmd.task is None or cmd.target is None:
            return None
        return cmd.task if reached(self.position[robot], cmd.target) else None

    def step(self) -> None:
        s = self.now
        for rid in sorted(self.kills.get(s, ())):
            if rid in self.alive:
                self.alive.discard(rid)
                self._record({"ev": "kill", "step": s, "robot": rid})
                self.lost.setdefault(s + self.config.lease, []).append(rid)
        lost = [PeerLost(r) for r in sorted(self.lost.pop(s, ()))]
        for rid in sorted(self.malfunctions.get(s, ())):
            if rid in self.alive and rid in self.healthy:
                self.healthy.discard(rid)
                self._record({"ev": "malfunction", "step": s, "robot": rid})
        revision = self._arrivals(s)
        revision = self._team_changes(s, revision)
        for rid in self.order:
            if rid not in self.alive:
                continue
            site = self._at_site(rid)
            obs = Observation(
                position=self.position[rid],
                at_site=site,
                progress=self.progress[site] if site else 0,
                achieved=site in self.achieved if site else False,
                effective=rid in self.healthy,
            )
            inbox: list[object] = [obs] if revision is None else [revision, obs]
            if lost and self.cores[rid].plan_scoped:
                inbox.extend(lost)
            inbox.extend(self.network.take(s, rid))
            out = self.cores[rid].step(s, inbox)
            for e in out.events:
                event = core_event_record(rid, s, e)
                if event["ev"] == "warning":
                    name = event["precaution"]
                    self.warnings[name] = self.warnings.get(name, 0) + 1
                self._record(event)
            self._send(s, rid, out.messages)
            self.commands[rid] = out.command
        for rid in self.order:
            if rid in self.alive and self.cores[rid].retired:
                self.alive.discard(rid)  # it leaves: not a death
                self._record({"ev": "retired", "step": s, "robot": rid})
        self.network.forget(s)
        if self._interest is not None:
            self._interest.rebuild(self.cores, self.alive)
        self._world(s)
        self.now = s + 1

    def _arrivals(self, s: int) -> Revision | None:
        """The revision every core takes at step `s`, when tasks arrive then."""
        arriving = self.arrivals.arriving_at(s)
        if not arriving:
            return None
        for t in arriving:
            self._record({"ev": "release", "step": s, "task": t.id})
        tables = self.arrivals.tables_at(s)
        if self._interest is not None:  # routing by the new tasks' regions
            self._interest = InterestIndex(tables)
            self._interest.rebuild(self.cores, self.alive)
        return Revision(self._version(s), tables, state=self._state(s))

    def _state(self, s: int) -> TeamState:
        """The team as the world sees it at step `s`, before anyone steps (module rules):
        what every core taking this step's revision gets alike."""
        roles = []
        for rid in self.order:
            core = self.cores[rid]
            if rid in self.alive and core.role is not None and core.task is not None:
                roles.append((rid, core.role.value, core.task))
        return TeamState(
            s,
            frozenset(self.achieved),
            tuple((t, p) for t, p in sorted(self.progress.items()) if p and t not in self.achieved),
            tuple((r, self.position[r]) for r in self.order if r in self.alive),
            tuple(roles),
        )

    def _team_changes(self, s: int, revision: Revision | None) -> Revision | None:
        """Joins and retires due at step `s` (module rules): the revision every core takes
        then (with the arrivals' tables, if any arrive too)."""
        joining, retiring = self.joins.get(s, []), self.retires.get(s, [])
        retiring = [r for r in retiring if r in self.alive]
        if not joining and not retiring:
            return revision
        tables = self.arrivals.tables_at(s)
        for spec in joining:
            self.specs[spec.id] = spec
            self.caps[spec.id] = spec.capabilities
            self.position[spec.id] = spec.start
            self.commands[spec.id] = Command()
            core = RobotCore(
                spec,
                tables,
                random.Random(f"{self.config.seed}:{spec.id}"),
                self.params,
                self.cost_fn,
                self.planner(spec) if self.planner is not None else None,
                self.caps,
            )
            if self._interest is not None:
                core.prefiltered = True
            core.join(s)
            self.cores[spec.id] = core
            self.alive.add(spec.id)
            self.healthy.add(spec.id)
            self.order = sorted(self.cores)
            self.network.join(spec.id)
            x, y = spec.start
            self._record(
                {"ev": "join", "step": s, "robot": spec.id}
                | {"capabilities": sorted(spec.capabilities), "speed": spec.speed, "x": x, "y": y}
            )
        for rid in sorted(retiring):
            self._record({"ev": "retire", "step": s, "robot": rid})
        team = tuple(self.specs[r] for r in self.order if r in self.alive)
        achieved = frozenset(self.achieved)
        state = self._state(s)
        return Revision(self._version(s), tables, team, frozenset(retiring), achieved, state)

    def _version(self, s: int) -> int:
        """The next revision's version: one more for each (a core takes only newer ones)."""
        self.revisions += 1
        return self.revisions

    def _send(self, s: int, rid: str, messages: list[Message]) -> None:
        self.network.send(s, rid, messages, self.alive, self._filter)

    def _route(self, message: Message) -> list[str]:
        """A broadcast's recipients in a large team (see `interest.py`), sorted by id."""
        if not isinstance(message, SCOPED_BROADCASTS) or self._interest is None:
            return self.network.robots
        cores = self.cores
        found = self._interest.candidates(message.task, type(message) is Achieved)
        return sorted(r for r in found if cores[r].wants(message))

    def _world(self, s: int) -> None:
        executing: dict[str, list[str]] = {}
        for rid in self.order:
            if rid not in self.alive:
                continue
            cmd = self.commands[rid]
            if cmd.target is None:
                continue
            if cmd.task is None:  # standby: drive to the target, never execute
                if reached(self.position[rid], cmd.target):
                    continue
            else:
                site = self._at_site(rid)
                if site is not None:
                    if cmd.execute and site not in self.achieved:
                        executing.setdefault(site, []).append(rid)
                    continue
            self.position[rid] = step_toward(self.position[rid], cmd.target, self.specs[rid].speed)
            if self.config.record_poses:
                nx, ny = self.position[rid]
                self._record({"ev": "pose", "step": s, "robot": rid, "x": nx, "y": ny})
        if not executing:
            return
        events, achieved, active = tally_work(
            s, self.tasks, executing, self.caps, self.healthy.__contains__, self.progress
        )
        self.active_time += active
        if achieved:
            self.achieved.update(achieved)
            self.last_achieved = s
            for t in achieved:
                self.achieved_at[t] = s
        if self.config.record_trace:
            self.trace.extend(events)

    def result(self) -> SimResult:
        completed = self.done
        steps = self.last_achieved + 1 if completed else self.now
        warnings = sum(self.warnings.values())
        self._record(
            {
                "ev": "end",
                "step": self.now,
                "completed": completed,
                "steps": steps,
                "active_time": self.active_time,
                "messages": self.network.sent,
                "warnings": warnings,
            }
        )
        misses, lateness = deadline_misses(
            self.mission.tasks, self.achieved_at, self.now, ended=True
        )
        return SimResult(
            deadline_misses=misses,
            lateness=lateness,
            completed=completed,
            steps=steps,
            active_time=self.active_time,
            messages=self.network.sent,
            warnings=warnings,
            trace=self.trace,
            dropped=self.network.dropped,
            delivered=self.network.delivered,
            warnings_by_precaution=dict(sorted(self.warnings.items())),
        )


def run_sim(
    mission: MissionSpec,
    config: SimConfig,
    params: CoreParams | None = None,
    cost_fn: CostFn = construction_cost,
    planner: PlannerFactory | None = None,
) -> SimResult:
    sim = Simulation(mission, config, params, cost_fn, planner)
    while not sim.done and sim.now < config.max_steps:
        sim.step()
    return sim.result()
