"""A mission's life in the commander: its states, their transitions, and upload checks.

Rules:
- States: queued -> distributing -> running -> completed, and from queued, distributing
  or running to failed or aborted. Terminal states never change. TRANSITIONS is the
  whole table; any other change raises MissionStateError (a commander bug, never user
  input).
- An upload is the mission JSON of services/protocol/mission.py. It is validated by that module
  (graph, ids, fields, and staffing by the file's team when one is given); every problem
  becomes one FastAPI-style error `{"loc": ["body", ...], "msg": ..., "type": ...}` whose
  message comes from `format_validation_error` (location, the task's id and the reason).
- The team: when the file names one, every named robot must be live (liveliness token and
  an announced spec) with at least the capabilities the file gives it; the roster then is
  the file's team as written. When the file names none, the roster is the live, announced
  robots (sorted by id) with their announced capabilities, speed and start, and the mission
  must be staffable by them (the same staffing rule, re-run with that team).
- The mission must fit on the fabric (services/protocol/wire.py `fabric_limits`): at most
  MAX_TASKS tasks, ids short enough for a status naming them all, and a package of at
  most MAX_PACKAGE bytes.
- A mission id is the name made key-safe plus 8 random hex digits: unique, readable, and a
  single Zenoh key chunk.
- A running mission is *stalled* (StallWatch) while the world's step for it has not
  advanced, or no robot of its team has reported it in a RobotState, for longer than
  `warn_s`; it cannot go on once that lasts `fail_s`. Silence counts from the mission's
  step 0 or the commander's start, whichever is later, and never while the commander
  itself is cut off from the fabric (then it cannot know). A lossy mission that achieves
  nothing for a long while is not stalled: its world still steps and its robots report.
"""

from __future__ import annotations

import math
import re
import secrets
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from mission_commander.errors import UploadRejected
from mission_commander.store import MissionRow
from services.protocol import keys
from services.protocol.mission import Mission, MissionError, format_validation_error
from services.protocol.states import MISSION_STATES, MissionState
from services.protocol.wire import MissionPackage, RobotAnnounce, RosterEntry, encode, fabric_limits

TRANSITIONS: frozenset[tuple[MissionState, MissionState]] = frozenset(
    {
        ("queued", "distributing"),
        ("queued", "failed"),
        ("queued", "aborted"),
        ("distributing", "running"),
        ("distributing", "failed"),
        ("distributing", "aborted"),
        ("running", "completed"),
        ("running", "failed"),
        ("running", "aborted"),
    }
)


class MissionStateError(RuntimeError):
    """A state change that TRANSITIONS does not allow."""


def check_transition(current: MissionState, new: MissionState) -> None:
    if (current, new) not in TRANSITIONS:
        raise MissionStateError(f"no mission transition from {current} to {new}")


def parse_state(text: str) -> MissionState:
    """A state name read back from the store."""
    for state in MISSION_STATES:
        if text == state:
            return state
    raise MissionStateError(f"unknown mission state {text!r}")


@dataclass
class MissionRecord:
    """A mission as the commander holds it in memory (mirrored in the store)."""

    id: str
    name: str
    body: dict[str, Any]
    mission: Mission
    roster: list[RosterEntry]
    seed: int
    tick_s: float
    state: MissionState
    created_at: float
    start_at: float | None = None
    finished_at: float | None = None
    reason: str = ""
    summary: dict[str, Any] = field(default_factory=dict)
    # revisions (revisions.py): one more per change; the tasks cancelled so far
    version: int = 0
    cancelled: set[str] = field(default_factory=set)
    retiring: set[str] = field(default_factory=set)  # roster robots told to retire

    @classmethod
    def of_row(cls, row: MissionRow) -> MissionRecord:
        """The mission as the store holds it (ValidationError, KeyError or TypeError when
        the row is unreadable)."""
        pkg = row.package
        return cls(
            id=row.id,
            name=row.name,
            body=row.body,
            mission=Mission.model_validate(row.body),
            roster=[RosterEntry.model_validate(r) for r in pkg["roster"]],
            seed=int(pkg["seed"]),
            tick_s=float(pkg["tick_s"]),
            state=parse_state(row.state),
            created_at=row.created_at,
            start_at=row.start_at,
            finished_at=row.finished_at,
            reason=row.reason,
            summary=row.summary,
            version=int(pkg.get("version", 0)),
            cancelled=set(pkg.get("cancelled", [])),
            retiring=set(pkg.get("retiring", [])),
        )

    @property
    def team(self) -> list[str]:
        return [r.id for r in self.roster]

    @property
    def names_team(self) -> bool:
        """Its file names a team. Asked of the body, not of `mission`: a revision validates
        the mission against its roster, which then stands in as its team."""
        return self.body.get("team") is not None

    @property
    def task_ids(self) -> list[str]:
        """The tasks the mission needs done: all but the cancelled."""
        return [t.id for t in self.mission.tasks if t.id not in self.cancelled]

    def package_fields(self) -> dict[str, Any]:
        return {
            "roster": [r.model_dump(exclude={"v"}) for r in self.roster],
            "seed": self.seed,
            "tick_s": self.tick_s,
            "version": self.version,
            "cancelled": sorted(self.cancelled),
            "retiring": sorted(self.retiring),
        }

    def distributed_mission(self) -> dict[str, Any]:
        """The mission JSON sent in the MissionPackage: the upload with the roster as team,
        so it validates on its own (`parse_mission(...).to_spec()` gives the roster), and
        without the cancelled tasks."""
        return distributed_mission(self.mission, self.roster, self.cancelled)

    def package(self) -> MissionPackage:
        """The package of the mission's current version."""
        return MissionPackage(
            mission_id=self.id,
            mission=self.distributed_mission(),
            roster=self.roster,
            tick_s=self.tick_s,
            seed=self.seed,
            version=self.version,
            cancelled=sorted(self.cancelled),
            retiring=sorted(self.retiring),
            start_at=self.start_at if self.state == "running" else None,
        )

    def step_now(self, now: float) -> int:
        """The mission's step at epoch `now` (0 before its start)."""
        if self.start_at is None:
            return 0
        return max(0, math.floor((now - self.start_at) / self.tick_s))


def distributed_mission(
    mission: Mission, roster: Sequence[RosterEntry], cancelled: Collection[str] = ()
) -> dict[str, Any]:
    """`mission` as JSON with `roster` as its team (see MissionRecord.distributed_mission)."""
    out = mission.model_dump(mode="json", exclude_none=True)
    out["team"] = [r.model_dump(exclude={"v"}) for r in roster]
    if cancelled:
        gone = set(cancelled)
        out["tasks"] = [
            t | {"soft_deps": [d for d in t.get("soft_deps", []) if d not in gone]}
            for t in out["tasks"]
            if t["id"] not in gone
        ]
    return out


@dataclass(frozen=True, slots=True)
class LiveRobot:
    """What upload validation needs to know of a robot: is it live, what did it announce."""

    id: str
    alive: bool
    announce: RobotAnnounce | None


def body_errors(exc: ValidationError, data: object, suffix: str = "") -> list[dict[str, Any]]:
    lines = format_validation_error(exc, data)
    return [
        {"loc": ["body", *err["loc"]], "msg": line + suffix, "type": err["type"]}
        for err, line in zip(exc.errors(include_url=False), lines, strict=True)
    ]


def validate_upload(
    data: Any, robots: Mapping[str, LiveRobot]
) -> tuple[Mission, list[RosterEntry]]:
    """The mission and its roster, or UploadRejected with every problem (see module rules)."""
    mission, roster = _mission_and_roster(data, robots)
    # The longest mission id `new_mission_id` makes is shorter than this one.
    package = MissionPackage(
        mission_id="m" * 64,
        mission=distributed_mission(mission, roster),
        roster=roster,
        tick_s=1.0,
        seed=2**31 - 1,
    )
    limits = fabric_limits([(t.id, t.work) for t in mission.tasks], len(encode(package)))
    if limits:
        raise UploadRejected(
            [
                {"loc": ["body", where] if where else ["body"], "msg": msg, "type": kind}
                for where, kind, msg in limits
            ]
        )
    return mission, roster


def _mission_and_roster(
    data: Any, robots: Mapping[str, LiveRobot]
) -> tuple[Mission, list[RosterEntry]]:
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise UploadRejected(body_errors(exc, data)) from None
    live = sorted(r.id for r in robots.values() if r.alive and r.announce is not None)
    live_text = ", ".join(live) or "none"
    if mission.team is not None:
        errors: list[dict[str, Any]] = []
        for i, spec in enumerate(mission.team):
            robot = robots.get(spec.id)
            head = f"team[{i}] (id {spec.id!r})"
            if robot is None or not robot.alive:
                errors.append(
                    {
                        "loc": ["body", "team", i, "id"],
                        "msg": f"{head}: robot {spec.id!r} is not live (no liveliness token on"
                        f" {keys.alive(spec.id)}); live robots: {live_text}",
                        "type": "robot_not_live",
                    }
                )
            elif robot.announce is None:
                errors.append(
                    {
                        "loc": ["body", "team", i, "id"],
                        "msg": f"{head}: robot {spec.id!r} is live but has not announced its"
                        f" spec on {keys.spec(spec.id)} yet; retry in a few seconds",
                        "type": "robot_not_announced",
                    }
                )
            else:
                missing = sorted(set(spec.capabilities) - set(robot.announce.capabilities))
                if missing:
                    errors.append(
                        {
                            "loc": ["body", "team", i, "capabilities"],
                            "msg": f"{head}.capabilities: robot {spec.id!r} lacks"
                            f" [{', '.join(missing)}] (it announced"
                            f" [{', '.join(sorted(robot.announce.capabilities))}])",
                            "type": "missing_capabilities",
                        }
                    )
        if errors:
            raise UploadRejected(errors)
        roster = [RosterEntry.of(r) for r in mission.team]
        return mission, roster
    if not live:
        raise UploadRejected(
            [
                {
                    "loc": ["body", "team"],
                    "msg": "team: the mission names no team and no robot is live (liveliness"
                    f" token on {keys.ALIVE_ALL} and a spec on {keys.SPEC_ALL}); start the"
                    " agents or give a team",
                    "type": "no_live_robots",
                }
            ]
        )
    roster = []
    for rid in live:
        ann = robots[rid].announce
        assert ann is not None
        roster.append(RosterEntry.of(ann))
    with_team = dict(data)
    with_team["team"] = [r.model_dump(exclude={"v"}) for r in roster]
    try:
        Mission.model_validate(with_team)
    except ValidationError as exc:
        raise UploadRejected(body_errors(exc, with_team, f" (live team: {live_text})")) from None
    return mission, roster


def unstaffable(mission: Mission, achieved: set[str], able: Sequence[RosterEntry]) -> list[str]:
    """Why the robots `able` cannot finish the unachieved tasks (empty when they can).

    The staffing rule of services/protocol/mission.py (`Mission.to_spec`), applied to the tasks that
    are not achieved yet."""
    todo = [t for t in mission.tasks if t.id not in achieved]
    if not todo:
        return []
    rest = mission.model_copy(update={"tasks": todo, "team": None})
    try:
        rest.to_spec(team=[r.to_core() for r in able])
    except MissionError as exc:
        return exc.errors
    return []


_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]+")


def new_mission_id(name: str) -> str:
    slug = _UNSAFE.sub("-", name).strip("-._")[:40] or "mission"
    return f"{slug}-{secrets.token_hex(4)}"


# --------------------------------------------------------------------- stall detection


@dataclass(frozen=True, slots=True)
class StallCheck:
    """What `StallWatch.check` found."""

    reason: str = ""  # why the mission makes no progress now; "" while it does
    began: bool = False  # a stall condition that the previous check did not have
    cleared_after: float | None = None  # the stall just ended, after this many seconds
    fail: bool = False  # stalled for longer than fail_s: the mission cannot go on


class StallWatch:
    """Whether a running mission makes progress, from what the commander hears of it
    (see the module rules). Pure and clock-free: the caller passes `now` (one clock)."""

    def __init__(self, warn_s: float, fail_s: float, origin: float) -> None:
        self.warn_s = warn_s
        self.fail_s = fail_s
        self._world_step: int | None = None
        self._world_step_at = origin  # the world's step last advanced (or the origin)
        self._world_heard_at = origin  # the last WorldState of the mission
        self._robots_at = origin  # the last RobotState of the mission from its team
        self._blind_since: float | None = None
        self._stalled: frozenset[str] = frozenset()
        self._stalled_since: float | None = None

    def world(self, step: int, now: float) -> None:
        """A WorldState of the mission at `step`."""
        self._world_heard_at = max(self._world_heard_at, now)
        if step != self._world_step:
            self._world_step = step
            self._world_step_at = max(self._world_step_at, now)

    def robot(self, now: float) -> None:
        """A RobotState of the mission from a robot of its team."""
        self._robots_at = max(self._robots_at, now)

    def link(self, up: bool, now: float) -> None:
        """Whether the commander's session is connected to the fabric right now. While it
        is not, silence means nothing: every clock waits."""
        if up:
            self._blind_since = None
            return
        if self._blind_since is None:
            self._blind_since = now
        self._world_step_at = max(self._world_step_at, now)
        self._world_heard_at = max(self._world_heard_at, now)
        self._robots_at = max(self._robots_at, now)

    def check(self, now: float) -> StallCheck:
        reasons: dict[str, str] = {}
        fail = False
        world_gap = now - self._world_step_at
        if world_gap > self.warn_s:
            fail = fail or world_gap > self.fail_s
            if self._world_step is None:
                reasons["world"] = (
                    f"the world has published no state of the mission for {world_gap:.1f} s"
                    " (it lost the mission, or is down)"
                )
            elif now - self._world_heard_at > self.warn_s:
                reasons["world"] = (
                    f"the world's state of the mission stopped {world_gap:.1f} s ago at step"
                    f" {self._world_step} (it lost the mission, or is down)"
                )
            else:
                reasons["world"] = (
                    f"the world's step has been stuck at {self._world_step} for {world_gap:.1f} s"
                )
        robots_gap = now - self._robots_at
        if robots_gap > self.warn_s:
            fail = fail or robots_gap > self.fail_s
            reasons["robots"] = (
                f"no robot of the team has reported the mission for {robots_gap:.1f} s (they"
                " no longer hold it, restarted without it, or cannot be heard)"
            )
        if self._blind_since is not None and now - self._blind_since > self.warn_s:
            reasons["blind"] = (
                "the commander has been cut off from the fabric for"
                f" {now - self._blind_since:.1f} s and cannot see the mission"
            )
        stalled = frozenset(reasons)
        began = bool(stalled - self._stalled)
        cleared_after: float | None = None
        if stalled and self._stalled_since is None:
            self._stalled_since = now
        elif not stalled and self._stalled_since is not None:
            cleared_after = now - self._stalled_since
            self._stalled_since = None
        self._stalled = stalled
        return StallCheck("; ".join(reasons.values()), began, cleared_after, fail)
