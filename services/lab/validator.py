"""Trace validator: checks a run's trace (`services.protocol.trace`) against its mission's
invariants.

Every experiment and end-to-end test runs `validate(mission, trace)`; a correct run yields
no violation. The mission passed must carry the team that ran (capabilities are checked
against it). The check is one linear pass over the trace, with O(1) work per event for a
fixed team size; it never raises on a malformed trace, it reports it.

Rules (the `rule` of each `Violation`):
- hard_dep: a task starts at the step of its first `work` event. Each of its hard
  dependencies must have an `achieved` event at a step strictly before that start.
- soft_dep: each soft dependency must have started (its first `work` event) at or before
  the task's start step. Same step is fine, in either event order within the step.
- capability: every robot in a work event's `robots` and `counted` must be in the team and
  hold the task's reqcap (capabilities a superset of reqcap).
- coalition_size: progress went up in a work event with len(counted) < reqno; or `counted`
  holds a robot that is not in `robots`, or that is dead (after its `kill` event) or
  malfunctioning (after its `malfunction` event).
- joint_skill: progress went up on a task with a `jointcap` while the `counted` robots did
  not jointly hold every skill of it (each skill by at least one of them); and the
  progress rule below then expects progress only when they do.
- progress: per task, progress starts at 0 and in each work event goes up by exactly one
  when len(counted) >= reqno, else stays; it never goes down, never jumps, never exceeds
  `work`, and never changes after the task is achieved. `achieved` is emitted once per
  task, in the step where progress reached `work`, after that work event, and never
  before progress reached `work`.
- dead_robot: a killed robot appears in no later work event's `robots` and begins no role,
  until a `revive` event brings it back (a deployment's robot presumed dead by its lease
  that came back as a fresh member); the roles its kill ended stay ended.
- role: a robot holds at most one of auctioneer / leader / member (on any task) at a
  time: a "begin" while another role is active is a violation, an "end" must match an
  active (role, task), role names must be one of `services.protocol.states.ROLE_NAMES`. A
  kill ends the robot's active role implicitly (a later "end" matching it is accepted).
- release: a task that arrives (its `release` step, `core/arrivals.py`) is unknown
  before it: no role on it begins and no work on it happens at an earlier step, and its
  `release` event is not earlier either.
- cancelled: a task cancelled (the world's `cancel` event) is never worked on after that
  event, and need not be achieved. (A robot may still begin a role on it until its own
  copy of the revision arrives: it ends the role then, and the world counts no work.)
- retired: a robot that joined (`join`, with its capabilities) is in the team from then
  on. One told to retire (`retire`) begins no role on a task other than the one it held
  then; once it left (`retired`) it begins no role and does no work.
- complete: the trace must end with an `end` event saying completed=true, and then every
  task must have an `achieved` event. Otherwise one violation: "mission not complete: N
  tasks not achieved: ...".
- format: an event that is not an object, of unknown kind, missing a required field or
  holding one of the wrong type; an unknown task id (anywhere) or unknown robot id
  (outside a work event: there it is a capability violation); a step that goes backwards
  (the event is then checked as if at the current step); an empty trace, no `start` event
  first, a second `start`, events after `end`; a `start` whose robots / tasks differ from
  the mission's; `robots` / `counted` not sorted and duplicate-free; a work event with no
  robots; two work events for one task in one step (the second is not checked further).

Decisions:
- Step order is event order: "after its kill event" means later in the trace, so a robot
  killed at step s may still appear in work events of step s that precede the kill.
- Membership faults that repeat every step (capability, dead_robot in a work event, the
  coalition_size membership checks) are reported once per (check, task, robot), at their
  first step, so one bad coalition does not flood the report.
- After a progress fault the validator resynchronises on the reported progress, so one
  fault gives one violation, not one per following step.
- Unknown event fields are ignored (forward compatible).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Final

from robot_agent.core.model import MissionSpec, RobotSpec, Task, covers
from services.protocol.states import ROLE_NAMES
from services.protocol.trace import Event

RULES: Final = (
    "hard_dep",
    "soft_dep",
    "capability",
    "coalition_size",
    "joint_skill",
    "role",
    "dead_robot",
    "release",
    "cancelled",
    "retired",
    "complete",
    "format",
    "progress",
)


@dataclass(frozen=True, slots=True)
class Violation:
    step: int
    rule: str
    task: str | None
    robot: str | None
    message: str  # human readable, starts with "step N: "

    def __str__(self) -> str:
        return f"[{self.rule}] {self.message}"


def validate(mission: MissionSpec, trace: Iterable[Event]) -> list[Violation]:
    """All violations of the rules in this module's docstring, in trace order."""
    checker = _Checker(mission)
    checker.run(trace)
    return checker.out


def format_violations(vs: list[Violation]) -> str:
    """A human-readable report: a summary line by rule, then one line per violation."""
    if not vs:
        return "no violations"
    counts = Counter(v.rule for v in vs)
    summary = ", ".join(f"{rule}: {counts[rule]}" for rule in RULES if rule in counts)
    noun = "violation" if len(vs) == 1 else "violations"
    lines = [f"{len(vs)} {noun} ({summary})"]
    lines.extend(f"  [{v.rule}] {v.message}" for v in vs)
    return "\n".join(lines)


# --- field types -----------------------------------------------------------------------


def _is_str(v: object) -> bool:
    return isinstance(v, str)


def _is_opt_str(v: object) -> bool:
    return v is None or isinstance(v, str)


def _is_int(v: object) -> bool:
    return type(v) is int  # not bool


def _is_num(v: object) -> bool:
    return type(v) is int or type(v) is float


def _is_bool(v: object) -> bool:
    return isinstance(v, bool)


def _is_str_list(v: object) -> bool:
    return type(v) is list and all(type(x) is str for x in v)


_Field = tuple[str, Callable[[object], bool], str]

_SCHEMA: Final[dict[str, tuple[_Field, ...]]] = {
    "start": (
        ("mission", _is_str, "a string"),
        ("seed", _is_int, "an integer"),
        ("loss", _is_num, "a number"),
        ("robots", _is_str_list, "a list of strings"),
        ("tasks", _is_str_list, "a list of strings"),
    ),
    "role": (
        ("robot", _is_str, "a string"),
        ("op", _is_str, "a string"),
        ("role", _is_str, "a string"),
        ("task", _is_str, "a string"),
    ),
    "work": (
        ("task", _is_str, "a string"),
        ("robots", _is_str_list, "a list of strings"),
        ("counted", _is_str_list, "a list of strings"),
        ("progress", _is_int, "an integer"),
    ),
    "achieved": (("task", _is_str, "a string"),),
    "release": (("task", _is_str, "a string"),),
    "cancel": (("task", _is_str, "a string"),),
    "join": (
        ("robot", _is_str, "a string"),
        ("capabilities", _is_str_list, "a list of strings"),
        ("speed", _is_num, "a number"),
        ("x", _is_num, "a number"),
        ("y", _is_num, "a number"),
    ),
    "retire": (("robot", _is_str, "a string"),),
    "retired": (("robot", _is_str, "a string"),),
    "kill": (("robot", _is_str, "a string"),),
    "revive": (("robot", _is_str, "a string"),),
    "malfunction": (("robot", _is_str, "a string"),),
    "pose": (
        ("robot", _is_str, "a string"),
        ("x", _is_num, "a number"),
        ("y", _is_num, "a number"),
    ),
    "warning": (
        ("robot", _is_str, "a string"),
        ("precaution", _is_str, "a string"),
        ("task", _is_opt_str, "a string or null"),
        ("reason", _is_str, "a string"),
    ),
    "end": (
        ("completed", _is_bool, "a boolean"),
        ("steps", _is_int, "an integer"),
        ("active_time", _is_num, "a number"),
        ("messages", _is_int, "an integer"),
        ("warnings", _is_int, "an integer"),
    ),
}


def _sorted_unique(ids: list[str]) -> bool:
    return len(ids) < 2 or ids == sorted(set(ids))


def _names(ids: Iterable[str]) -> str:
    return ", ".join(sorted(ids))


# --- the checker -------------------------------------------------------------------------

_Role = tuple[str, str]  # (role, task)


class _Checker:
    def __init__(self, mission: MissionSpec) -> None:
        self.mission = mission
        self.tasks: dict[str, Task] = {t.id: t for t in mission.tasks}
        self.team: dict[str, frozenset[str]] = {r.id: r.capabilities for r in mission.team}
        self.qualified: dict[str, frozenset[str]] = {
            t.id: frozenset(r.id for r in mission.team if r.can_do(t)) for t in mission.tasks
        }
        self.out: list[Violation] = []
        self.once: set[tuple[str, str, str]] = set()
        self.step = 0  # the current step
        self.index = 0  # the current event's index in the trace
        # tasks
        self.started: dict[str, int] = {}
        self.achieved: dict[str, int] = {}
        self.progress: dict[str, int] = {}
        self.work_step: dict[str, int] = {}  # last step with a work event, per task
        self.members: dict[str, tuple[list[str], list[str]]] = {}  # last clean lists, per task
        self.pending_soft: list[tuple[str, str, int]] = []  # (task, soft dep, task start)
        self.pending_achieved: dict[str, int] = {}  # task -> step its progress reached work
        self.cancelled: set[str] = set()
        self.retiring: dict[str, str | None] = {}  # robot -> the task it held when told
        self.left: set[str] = set()  # retired robots that left
        # robots
        self.dead: set[str] = set()
        self.broken: set[str] = set()  # dead or malfunctioning
        self.malfunctioning: set[str] = set()
        self.active: dict[str, list[_Role]] = {}
        self.ended_by_kill: dict[str, list[_Role]] = {}
        # trace structure
        self.first_seen = False
        self.starts = 0
        self.seen_end = False
        self.end_completed: bool | None = None  # from a well-formed end event
        self.handlers: dict[str, Callable[[Event, int], None]] = {
            "start": self._start,
            "role": self._role,
            "work": self._work,
            "achieved": self._achieved,
            "release": self._release,
            "cancel": self._cancel,
            "join": self._join,
            "retire": self._retire,
            "retired": self._retired,
            "kill": self._kill,
            "revive": self._revive,
            "malfunction": self._malfunction,
            "pose": self._pose,
            "warning": self._warning,
            "end": self._end,
        }

    # --- reporting ---

    def report(
        self, step: int, rule: str, task: str | None, robot: str | None, message: str
    ) -> None:
        self.out.append(Violation(step, rule, task, robot, f"step {step}: {message}"))

    def report_once(
        self, step: int, rule: str, task: str, robot: str, check: str, message: str
    ) -> None:
        """Report a membership fault that may repeat every step once per (check, task, robot)."""
        key = (check, task, robot)
        if key not in self.once:
            self.once.add(key)
            self.report(step, rule, task, robot, message)

    def bad_format(
        self, step: int, message: str, task: str | None = None, robot: str | None = None
    ) -> None:
        self.report(step, "format", task, robot, f"event #{self.index}: {message}")

    # --- the pass ---

    def run(self, trace: Iterable[Event]) -> None:
        handlers = self.handlers
        for index, ev in enumerate(trace):
            self.index = index
            if not isinstance(ev, dict):
                self.bad_format(self.step, f"not an object: {ev!r:.60}")
                continue
            step = ev.get("step")
            if type(step) is not int or step < 0:
                self.bad_format(self.step, f"'step' must be a non-negative integer, got {step!r}")
                continue
            if step != self.step:
                if step < self.step:
                    self.bad_format(self.step, f"step {step} goes backwards from {self.step}")
                    step = self.step
                else:
                    self.advance()
                    self.step = step
            kind = ev.get("ev")
            if not self.first_seen:
                self.first_seen = True
                if kind != "start":
                    self.bad_format(step, f"the trace does not begin with a start event ({kind!r})")
            if self.seen_end:
                self.bad_format(step, f"{kind!r} event after the end event")
            handler = handlers.get(kind) if isinstance(kind, str) else None
            if handler is None:
                self.bad_format(step, f"unknown event kind {kind!r}")
                continue
            handler(ev, step)
        self.advance()
        self.finish()

    def fields_ok(self, ev: Event, step: int, kind: str) -> bool:
        ok = True
        for name, check, what in _SCHEMA[kind]:
            if name not in ev:
                self.bad_format(step, f"{kind} event lacks field {name!r}")
                ok = False
            elif not check(ev[name]):
                self.bad_format(step, f"{kind} event field {name!r} must be {what}")
                ok = False
        return ok

    def advance(self) -> None:
        """Close the current step: checks deferred to the end of a step."""
        if self.pending_soft:
            for tid, dep, start in self.pending_soft:
                if dep not in self.started:
                    self.report(
                        start,
                        "soft_dep",
                        tid,
                        None,
                        f"{tid} started before its soft dependency {dep} had started",
                    )
            self.pending_soft.clear()
        if self.pending_achieved:
            for tid, step in self.pending_achieved.items():
                self.report(
                    step,
                    "progress",
                    tid,
                    None,
                    f"{tid} progress reached its work {self.tasks[tid].work} "
                    "but no achieved event followed in that step",
                )
            self.pending_achieved.clear()

    def finish(self) -> None:
        if not self.first_seen:
            self.bad_format(self.step, "the trace is empty")
        missing = [
            t.id
            for t in self.mission.tasks
            if t.id not in self.achieved and t.id not in self.cancelled
        ]
        if self.end_completed is True and not missing:
            return
        if not self.seen_end:
            why = "the trace has no end event"
        elif self.end_completed is None:
            why = "the end event is malformed"
        elif self.end_completed:
            why = "the end event reports completed=true"
        else:
            why = "the end event reports completed=false"
        listed = f": {', '.join(missing)}" if missing else ""
        self.report(
            self.step,
            "complete",
            None,
            None,
            f"mission not complete: {len(missing)} tasks not achieved{listed} ({why})",
        )

    # --- event kinds ---

    def _start(self, ev: Event, step: int) -> None:
        self.starts += 1
        if self.starts > 1:
            self.bad_format(step, "a second start event")
            return
        if not self.fields_ok(ev, step, "start"):
            return
        for field, have, want in (
            ("robots", set(ev["robots"]), set(self.team)),
            ("tasks", set(ev["tasks"]), set(self.tasks)),
        ):
            if have != want:
                self.bad_format(
                    step,
                    f"start event {field} differ from the mission's: "
                    f"missing [{_names(want - have)}], extra [{_names(have - want)}]",
                )

    def _work(self, ev: Event, step: int) -> None:
        # The hot path (most events are work events): cheap type tests first, the field by
        # field report only when one fails. Element types are checked below, for free.
        tid = ev.get("task")
        robots = ev.get("robots")
        counted = ev.get("counted")
        progress = ev.get("progress")
        if not (
            type(tid) is str
            and type(robots) is list
            and type(counted) is list
            and type(progress) is int
        ):
            self.fields_ok(ev, step, "work")
            return
        task = self.tasks.get(tid)
        if task is None:
            self.bad_format(step, f"work event for unknown task {tid!r}", task=tid)
            return
        last = self.members.get(tid)
        if (last is None or robots != last[0] or counted != last[1]) and not self.check_members(
            step, task, robots, counted
        ):
            return
        if self.work_step.get(tid) == step:
            self.bad_format(step, f"a second work event for {tid} in this step", task=tid)
            return
        self.work_step[tid] = step

        if tid in self.cancelled:
            self.report_once(
                step, "cancelled", tid, "", "cancelled", f"{tid} worked on after its cancel"
            )
        if tid not in self.started:
            self.started[tid] = step
            self.check_deps(task, step)
            if step < task.release:
                why = f"{tid} starts before its release at step {task.release}"
                self.report(step, "release", tid, None, why)

        if self.dead and not self.dead.isdisjoint(robots):
            for r in robots:
                if r in self.dead:
                    why = f"{r} works on {tid} after its kill"
                    self.report_once(step, "dead_robot", tid, r, "dead", why)
        if self.left and not self.left.isdisjoint(robots):
            for r in sorted(self.left.intersection(robots)):
                why = f"{r} works on {tid} after it left"
                self.report_once(step, "retired", tid, r, "left", why)
        if counted and self.broken and not self.broken.isdisjoint(counted):
            for r in counted:
                if r in self.dead:
                    why = f"{r} counted on {tid} after its kill"
                    self.report_once(step, "coalition_size", tid, r, "counted_dead", why)
                elif r in self.malfunctioning:
                    why = f"{r} counted on {tid} after its malfunction"
                    self.report_once(step, "coalition_size", tid, r, "counted_broken", why)

        before = self.progress.get(tid, 0)
        delta = progress - before
        fault: str | None = None
        if tid in self.achieved:
            if delta != 0:
                fault = f"{tid} progress changed from {before} to {progress} after achievement"
        elif delta == 1:
            if len(counted) < task.reqno:
                why = (
                    f"{tid} progress went up to {progress} with {len(counted)} counted "
                    f"robots, needs {task.reqno}"
                )
                self.report(step, "coalition_size", tid, None, why)
            elif task.jointcap and not self.joint_ok(task, counted):
                missing = _names(task.jointcap - self.joint_have(counted))
                why = f"{tid} progress went up to {progress}; counted robots lack {missing}"
                self.report(step, "joint_skill", tid, None, why)
        elif delta == 0:
            if len(counted) >= task.reqno and (not task.jointcap or self.joint_ok(task, counted)):
                fault = (
                    f"{tid} progress did not go up (stays {progress}) with {len(counted)} "
                    f"counted robots, reqno {task.reqno}"
                )
        elif delta < 0:
            fault = f"{tid} progress went down from {before} to {progress}"
        else:
            fault = f"{tid} progress jumped from {before} to {progress}"
        if fault is None and progress > task.work:
            fault = f"{tid} progress {progress} exceeds its work {task.work}"
        if fault is not None:
            self.report(step, "progress", tid, None, fault)
        if progress >= task.work > before and tid not in self.achieved:
            self.pending_achieved[tid] = step
        self.progress[tid] = progress

    def joint_have(self, counted: list[Any]) -> frozenset[str]:
        have: set[str] = set()
        for r in counted:
            have |= self.team.get(r, frozenset())
        return frozenset(have)

    def joint_ok(self, task: Task, counted: list[Any]) -> bool:
        return covers([self.team.get(r, frozenset()) for r in counted], task.jointcap)

    def check_members(self, step: int, task: Task, robots: list[Any], counted: list[Any]) -> bool:
        """The static checks of a work event's robots and counted, which only depend on the
        lists: element types, order, capability, counted within robots. Lists that pass
        clean are remembered, so a coalition that keeps working is checked once. False when
        the event is too malformed to check further.
        """
        tid = task.id
        qualified = self.qualified[tid]
        try:  # only strings are qualified, so success also proves the element types
            capable = qualified.issuperset(robots) and qualified.issuperset(counted)
        except TypeError:  # an unhashable element
            capable = False
        if not capable:
            bad = [
                n for n, ids in (("robots", robots), ("counted", counted)) if not _is_str_list(ids)
            ]
            for name in bad:
                self.bad_format(step, f"work event field {name!r} must be a list of strings", tid)
            if bad:
                return False
        if not robots:
            self.bad_format(step, f"work event for {tid} with no robots", task=tid)
            return False
        clean = True
        if not (_sorted_unique(robots) and _sorted_unique(counted)):
            why = f"work event for {tid}: robots and counted must be sorted and duplicate-free"
            self.bad_format(step, why, task=tid)
            clean = False
        if not capable:
            clean = False
            for r in sorted(set(robots).union(counted)):
                if r in qualified:
                    continue
                caps = self.team.get(r)
                if caps is None:
                    why = f"{r} works on {tid} but is not in the team"
                else:
                    lacking = _names(task.reqcap - caps)
                    why = f"{r} works on {tid} without its capabilities {{{lacking}}}"
                self.report_once(step, "capability", tid, r, "capability", why)
        if counted and not set(robots).issuperset(counted):
            clean = False
            for r in counted:
                if r not in robots:
                    why = f"{r} counted on {tid} without executing it (not in robots)"
                    self.report_once(step, "coalition_size", tid, r, "subset", why)
        if clean:
            self.members[tid] = (robots, counted)
        return True

    def check_deps(self, task: Task, step: int) -> None:
        for dep in task.hard_deps:
            at = self.achieved.get(dep)
            if at is None or at >= step:
                when = "was achieved" if at is None else f"was achieved (achieved at step {at})"
                self.report(
                    step,
                    "hard_dep",
                    task.id,
                    None,
                    f"{task.id} executed before its hard dependency {dep} {when}",
                )
        for dep in task.soft_deps:
            if dep not in self.started:  # it may still start in this step
                self.pending_soft.append((task.id, dep, step))

    def _achieved(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "achieved"):
            return
        tid: str = ev["task"]
        task = self.tasks.get(tid)
        if task is None:
            self.bad_format(step, f"achieved event for unknown task {tid!r}", task=tid)
            return
        first = self.achieved.get(tid)
        progress = self.progress.get(tid, 0)
        if first is not None:
            self.report(step, "progress", tid, None, f"{tid} achieved again (first at {first})")
            return
        self.achieved[tid] = step
        if progress < task.work:
            why = f"{tid} achieved with progress {progress} of its work {task.work}"
            self.report(step, "progress", tid, None, why)
        self.pending_achieved.pop(tid, None)

    def robot_ok(self, ev: Event, step: int, kind: str) -> str | None:
        robot: str = ev["robot"]
        if robot not in self.team:
            self.bad_format(step, f"{kind} event for unknown robot {robot!r}", robot=robot)
            return None
        return robot

    def _kill(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "kill"):
            return
        robot = self.robot_ok(ev, step, "kill")
        if robot is None or robot in self.dead:
            return
        self.dead.add(robot)
        self.broken.add(robot)
        self.ended_by_kill[robot] = self.active.pop(robot, [])

    def _revive(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "revive"):
            return
        robot = self.robot_ok(ev, step, "revive")
        if robot is None:
            return
        if robot not in self.dead:
            self.bad_format(step, f"revive of {robot}, which is not dead", robot=robot)
            return
        self.dead.discard(robot)
        if robot not in self.malfunctioning:
            self.broken.discard(robot)

    def _malfunction(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "malfunction"):
            return
        robot = self.robot_ok(ev, step, "malfunction")
        if robot is not None:
            self.malfunctioning.add(robot)
            self.broken.add(robot)

    def _pose(self, ev: Event, step: int) -> None:
        """Poses only feed replays; the invariants do not depend on them."""
        if self.fields_ok(ev, step, "pose"):
            self.robot_ok(ev, step, "pose")

    def _release(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "release"):
            return
        tid: str = ev["task"]
        task = self.tasks.get(tid)
        if task is None:
            self.bad_format(step, f"release of unknown task {tid!r}", task=tid)
        elif step < task.release:
            why = f"{tid} released before its release step {task.release}"
            self.report(step, "release", tid, None, why)

    def _join(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "join"):
            return
        robot: str = ev["robot"]
        if robot in self.team:
            self.bad_format(step, f"{robot} joins but is in the team already", robot=robot)
            return
        spec = RobotSpec.of(robot, ev["capabilities"], float(ev["speed"]), (ev["x"], ev["y"]))
        self.team[robot] = spec.capabilities
        for t in self.mission.tasks:
            if spec.can_do(t):
                self.qualified[t.id] = self.qualified[t.id] | {robot}

    def _retire(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "retire"):
            return
        robot = self.robot_ok(ev, step, "retire")
        if robot is not None and robot not in self.retiring:
            held = self.active.get(robot, [])
            self.retiring[robot] = held[-1][1] if held else None

    def _retired(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "retired"):
            return
        robot = self.robot_ok(ev, step, "retired")
        if robot is not None:
            self.left.add(robot)

    def _cancel(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "cancel"):
            return
        tid: str = ev["task"]
        if tid not in self.tasks:
            self.bad_format(step, f"cancel of unknown task {tid!r}", task=tid)
        else:
            self.cancelled.add(tid)

    def _role(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "role"):
            return
        robot = self.robot_ok(ev, step, "role")
        if robot is None:
            return
        op: str = ev["op"]
        role: str = ev["role"]
        tid: str = ev["task"]
        if tid not in self.tasks:
            self.bad_format(step, f"role event for unknown task {tid!r}", tid, robot)
            return
        if op not in ("begin", "end"):
            why = f"role event op must be 'begin' or 'end', got {op!r}"
            self.bad_format(step, why, tid, robot)
            return
        if role not in ROLE_NAMES:
            self.report(step, "role", tid, robot, f"{robot} {op}s unknown role {role!r} on {tid}")
            return
        held = (role, tid)
        told = self.retiring.get(robot, tid) if robot in self.retiring else tid
        if op == "begin" and (robot in self.left or told != tid):
            why = "after it left" if robot in self.left else "after it was told to retire"
            self.report(step, "retired", tid, robot, f"{robot} begins {role} of {tid} {why}")
        if op == "begin":
            if step < self.tasks[tid].release:
                why = f"{robot} begins {role} of {tid} before its release at step"
                self.report(step, "release", tid, robot, f"{why} {self.tasks[tid].release}")
            if robot in self.dead:
                why = f"{robot} begins {role} of {tid} after its kill"
                self.report(step, "dead_robot", tid, robot, why)
                return
            active = self.active.setdefault(robot, [])
            if active:
                others = ", ".join(f"{r} of {t}" for r, t in active)
                why = f"{robot} begins {role} of {tid} while still {others}"
                self.report(step, "role", tid, robot, why)
            active.append(held)
            return
        active = self.active.get(robot, [])
        if held in active:
            active.remove(held)
            return
        ended = self.ended_by_kill.get(robot, [])
        if held in ended:  # the kill already ended it
            ended.remove(held)
            return
        if active:
            others = ", ".join(f"{r} of {t}" for r, t in active)
            why = f"{robot} ends {role} of {tid} but its active role is {others}"
        else:
            why = f"{robot} ends {role} of {tid} but holds no role"
        self.report(step, "role", tid, robot, why)

    def _warning(self, ev: Event, step: int) -> None:
        if not self.fields_ok(ev, step, "warning"):
            return
        robot = self.robot_ok(ev, step, "warning")
        tid: str | None = ev["task"]
        if robot is not None and tid is not None and tid not in self.tasks:
            self.bad_format(step, f"warning event for unknown task {tid!r}", tid, robot)

    def _end(self, ev: Event, step: int) -> None:
        if self.seen_end:
            return  # "after the end event" is already reported
        self.seen_end = True
        if self.fields_ok(ev, step, "end"):
            self.end_completed = ev["completed"]
