"""The mission file: pydantic models, validation, loading and conversion to the core model.

A mission file is one JSON object::

    {"name": "construction-9",
     "tasks": [{"id": "find_a", "kind": "find", "reqcap": ["sense"], "reqno": 1,
                "hard_deps": [], "soft_deps": [], "location": [22, 35], "work": 4,
                "deadline": 300, "priority": 0}, ...],
     "team": [{"id": "r1", "capabilities": ["sense", "push"], "speed": 1.5,
               "start": [5, 5]}, ...],
     "params": {}}

Rules:
- Unknown fields are rejected everywhere (`extra="forbid"`): a typo is an error, not a no-op.
- Numbers are not coerced from strings or booleans; integers are accepted where floats are
  expected. Coordinates, speeds and params must be finite.
- `params` holds numbers, and optionally `strategy`: "plan" or "paper" (the core's
  STRATEGIES; anything else is an error at `params.strategy`). Absent, the drivers run
  the default strategy.
- Ids (task and robot) are non-empty and match `ID_PATTERN` (letters, digits, `_ . -`, starting
  with a letter or digit): they end up in Zenoh key expressions and trace files, where `/`,
  `*`, `$`, `?`, `#` and spaces would break things.
- `reqno` (robots that must execute together) >= 1; `work` (steps executed while at least
  `reqno` coalition members execute together) >= 1; `deadline`, when given, >= 0 (a step).
- `release` (default 0) is the step from which the team knows of the task (it arrives
  then); no task depends (hard or soft) on one released later than itself.
- Task ids are unique; robot ids are unique.
- Every dependency (hard: must be completed before the task may start; soft: must have
  started, i.e. be under execution or completed) names a task of the mission.
- The dependency graph over hard and soft deps together is acyclic (a soft-only cycle is
  rejected too: it can only be started by starting its tasks in the same step, which the
  protocol does not guarantee). A self-dependency is a cycle.
- `team` is optional: in a deployment the live robots are the team. When it is given, every
  task must be staffable: at least `reqno` robots whose capabilities are a superset of
  `reqcap` and, for a joint-skill task (`jointcap`), `reqno` of them that together hold
  every skill of `jointcap`. When it is not, staffing is checked when the team becomes
  known (`Mission.to_spec(team=...)`).
- Every rejection is a pydantic validation error with a location (`tasks.3.reqno`) and a message
  naming the task (or robot) id and the reason, so a FastAPI endpoint answers 422 with both.
  `load_mission` / `parse_mission` wrap them in `MissionError`, one readable line per problem.

Robustness against robot loss is not a validity rule (a mission may legitimately need every
robot); `staffable_after_failures` reports it, and the shipped missions are tested with it.
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Iterable, Sequence
from typing import Annotated, Any, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from robot_agent.core import model as core

__all__ = [
    "ID_PATTERN",
    "Mission",
    "MissionError",
    "MissionParams",
    "RobotSpec",
    "Task",
    "format_validation_error",
    "load_mission",
    "parse_mission",
    "staffable_after_failures",
    "validate_file",
]

ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$"

Id = Annotated[str, Field(strict=True, min_length=1, max_length=64, pattern=ID_PATTERN)]
# a mission's, a task kind's or a capability's name (listed by GET /missions; 1 MB names were)
Name = Annotated[str, Field(strict=True, min_length=1, max_length=128)]
Coord = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Point = tuple[Coord, Coord]

_MAX_LISTED = 6  # robot combinations listed per task by staffable_after_failures
_MAX_EXACT_COVER = 16  # qualified robots up to which joint-skill cover is checked exactly


class MissionError(Exception):
    """A mission that cannot be loaded or used; `errors` holds one readable line per problem."""

    def __init__(self, errors: str | Iterable[str], source: str | None = None) -> None:
        self.errors: list[str] = [errors] if isinstance(errors, str) else list(errors)
        self.source = source
        head = f"invalid mission {source}" if source else "invalid mission"
        super().__init__(head + ":\n" + "\n".join(f"  - {e}" for e in self.errors))


def _error(kind: str, loc: tuple[str | int, ...], value: object, msg: str) -> InitErrorDetails:
    # No ctx: the message is final text (it may contain braces from user data).
    return {"type": PydanticCustomError(kind, msg), "loc": loc, "input": value}


def _at_least(value: int | None, minimum: int, info: ValidationInfo, what: str) -> None:
    if value is not None and value < minimum:
        tid = info.data.get("id")
        who = f"task {tid!r}: " if isinstance(tid, str) else ""
        raise PydanticCustomError(
            "greater_than_equal",
            f"{who}{info.field_name} must be >= {minimum} ({what}), got {value}",
        )


class Task(BaseModel):
    """One task of the mission DAG (see the module rules)."""

    model_config = ConfigDict(extra="forbid")

    id: Id
    kind: Name
    reqcap: list[Name]
    reqno: Annotated[int, Field(strict=True, json_schema_extra={"minimum": 1})]
    hard_deps: list[Id] = Field(default_factory=list)
    soft_deps: list[Id] = Field(default_factory=list)
    location: Point
    work: Annotated[int, Field(strict=True, json_schema_extra={"minimum": 1})]
    deadline: Annotated[int | None, Field(strict=True, json_schema_extra={"minimum": 0})] = None
    priority: Annotated[int, Field(strict=True)] = 0
    # the step the task arrives at: the team knows of it only from then on
    release: Annotated[int, Field(strict=True, json_schema_extra={"minimum": 0})] = 0
    # skills the coalition must hold jointly (each by at least one member); optional
    jointcap: list[Name] = Field(default_factory=list)

    @field_validator("reqno")
    @classmethod
    def _reqno_positive(cls, v: int, info: ValidationInfo) -> int:
        _at_least(v, 1, info, "robots that must execute together")
        return v

    @field_validator("work")
    @classmethod
    def _work_positive(cls, v: int, info: ValidationInfo) -> int:
        _at_least(v, 1, info, "steps of joint execution")
        return v

    @field_validator("release")
    @classmethod
    def _release_not_negative(cls, v: int, info: ValidationInfo) -> int:
        _at_least(v, 0, info, "a step number")
        return v

    @field_validator("deadline")
    @classmethod
    def _deadline_not_negative(cls, v: int | None, info: ValidationInfo) -> int | None:
        _at_least(v, 0, info, "a step number")
        return v

    def to_core(self) -> core.Task:
        return core.Task(
            id=self.id,
            kind=self.kind,
            reqcap=frozenset(self.reqcap),
            reqno=self.reqno,
            location=(float(self.location[0]), float(self.location[1])),
            work=self.work,
            hard_deps=tuple(self.hard_deps),
            soft_deps=tuple(self.soft_deps),
            deadline=self.deadline,
            priority=self.priority,
            jointcap=frozenset(self.jointcap),
            release=self.release,
        )


class RobotSpec(BaseModel):
    """One robot of the team: capabilities, speed (world units per step) and start pose."""

    model_config = ConfigDict(extra="forbid")

    id: Id
    capabilities: list[Name]
    speed: Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
    start: Point

    def to_core(self) -> core.RobotSpec:
        return core.RobotSpec.of(self.id, self.capabilities, self.speed, self.start)


class MissionParams(BaseModel):
    """A mission's run parameters: numbers, and `strategy` (how the team coordinates:
    one of the core's STRATEGIES; absent, the drivers' default)."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, Coord] = Field(init=False)

    strategy: core.Strategy | None = None

    def numbers(self) -> dict[str, float]:
        """The numeric parameters (every one but `strategy`)."""
        return {k: float(v) for k, v in (self.model_extra or {}).items()}


class Mission(BaseModel):
    """A mission: a non-empty task DAG, optionally the team, and run parameters."""

    model_config = ConfigDict(extra="forbid")

    name: Name
    tasks: Annotated[list[Task], Field(min_length=1)]
    team: Annotated[list[RobotSpec] | None, Field(min_length=1)] = None
    params: MissionParams = Field(default_factory=MissionParams)

    @model_validator(mode="after")
    def _check_graph_and_team(self) -> Self:
        errors = _graph_errors(self.tasks)
        if self.team is not None:
            errors += _team_errors(self.team)
            errors += [
                _error("unstaffable", ("tasks", i, "reqno"), self.tasks[i].reqno, msg)
                for i, msg in _staffing_problems(
                    [t.to_core() for t in self.tasks], [r.to_core() for r in self.team]
                )
            ]
        if errors:
            raise ValidationError.from_exception_data(type(self).__name__, errors)
        return self

    def to_spec(self, team: Sequence[core.RobotSpec] | None = None) -> core.MissionSpec:
        """The mission as the core sees it (tasks in file order).

        `team` replaces the file's team (in a deployment: the live robots); it is checked for
        duplicate ids and for staffing like a team in the file. Raises MissionError when there
        is no team at all or the given one cannot staff the mission.
        """
        tasks = tuple(t.to_core() for t in self.tasks)
        if team is None:
            if self.team is None:
                raise MissionError(
                    "the mission has no team: give one in the file or pass the live robots",
                    self.name,
                )
            team = tuple(r.to_core() for r in self.team)
        else:
            problems = [f"duplicate robot id {rid!r}" for rid in _duplicates(r.id for r in team)]
            problems += [msg for _, msg in _staffing_problems(tasks, team)]
            if problems:
                raise MissionError(problems, self.name)
        return core.MissionSpec(
            self.name, tasks, tuple(team), self.params.numbers(), self.params.strategy
        )


def _duplicates(ids: Iterable[str]) -> list[str]:
    seen: set[str] = set()
    dups: list[str] = []
    for i in ids:
        if i in seen and i not in dups:
            dups.append(i)
        seen.add(i)
    return dups


def _team_errors(team: Sequence[RobotSpec]) -> list[InitErrorDetails]:
    first: dict[str, int] = {}
    errors: list[InitErrorDetails] = []
    for i, r in enumerate(team):
        if r.id in first:
            msg = f"duplicate robot id {r.id!r} (first at team[{first[r.id]}])"
            errors.append(_error("duplicate_id", ("team", i, "id"), r.id, msg))
        else:
            first[r.id] = i
    return errors


# Problems reported at most: past them a mission is garbage, and building, formatting and
# answering every one of 80,000 unknown dependencies took 20 s and 700 MiB.
MAX_ERRORS = 100


def _graph_errors(tasks: Sequence[Task]) -> list[InitErrorDetails]:
    """Duplicate task ids, unknown dependencies and dependency cycles (hard + soft); at
    most MAX_ERRORS in all, the last then saying that more were not listed (and no cycle
    search)."""
    errors = _Capped()
    index: dict[str, int] = {}
    for i, t in enumerate(tasks):
        if t.id in index:
            msg = f"duplicate task id {t.id!r} (first at tasks[{index[t.id]}])"
            errors.append(_error("duplicate_id", ("tasks", i, "id"), t.id, msg))
        else:
            index[t.id] = i
    if errors.full:
        return errors.items
    edges: dict[str, list[str]] = {t.id: [] for t in tasks}
    for i, t in enumerate(tasks):
        for field in ("hard_deps", "soft_deps"):
            deps: list[str] = getattr(t, field)
            for j, dep in enumerate(deps):
                if dep in index:
                    edges[t.id].append(dep)
                    released = tasks[index[dep]].release
                    if released > t.release:
                        kind = field.removesuffix("_deps")
                        msg = (
                            f"task {t.id!r} (released at step {t.release}) has {kind}"
                            f" dependency {dep!r} released later (step {released})"
                        )
                        errors.append(_error("released_later", ("tasks", i, field, j), dep, msg))
                else:
                    if errors.full:
                        return errors.items
                    kind = field.removesuffix("_deps")
                    msg = f"task {t.id!r} has unknown {kind} dependency {dep!r}"
                    errors.append(_error("unknown_dependency", ("tasks", i, field, j), dep, msg))
    if errors.full:
        return errors.items
    for cycle in _cycles(list(index), edges):
        path = " -> ".join([*cycle, cycle[0]])
        msg = f"task {cycle[0]!r} is in a dependency cycle (hard and soft deps): {path}"
        errors.append(_error("dependency_cycle", ("tasks", index[cycle[0]]), list(cycle), msg))
    return errors.items


class _Capped:
    """At most MAX_ERRORS problems: the first MAX_ERRORS - 1, then one that says more
    were found (`full` from then on)."""

    def __init__(self) -> None:
        self.items: list[InitErrorDetails] = []
        self.full = False

    def append(self, err: InitErrorDetails) -> None:
        if self.full:
            return
        if len(self.items) < MAX_ERRORS - 1:
            self.items.append(err)
            return
        msg = f"more problems than the {MAX_ERRORS - 1} listed; mend those and try again"
        self.items.append(_error("too_many_errors", ("tasks",), None, msg))
        self.full = True


def _cycles(order: Sequence[str], edges: dict[str, list[str]]) -> list[tuple[str, ...]]:
    """One cycle per back edge found by a DFS in file order, deduplicated, each rotated to start
    at its earliest task in file order. Empty exactly when the graph is acyclic."""
    rank = {tid: i for i, tid in enumerate(order)}
    state: dict[str, int] = {}  # 1 on the DFS stack, 2 finished
    found: list[tuple[str, ...]] = []
    seen: set[tuple[str, ...]] = set()
    for root in order:
        if root in state:
            continue
        stack: list[tuple[str, int]] = [(root, 0)]
        path: list[str] = [root]
        state[root] = 1
        while stack:
            node, k = stack[-1]
            succ = edges[node]
            if k == len(succ):
                stack.pop()
                path.pop()
                state[node] = 2
                continue
            stack[-1] = (node, k + 1)
            nxt = succ[k]
            if state.get(nxt) == 1:
                cyc = path[path.index(nxt) :]
                start = min(range(len(cyc)), key=lambda i: rank[cyc[i]])
                canon = tuple(cyc[start:] + cyc[:start])
                if canon not in seen:
                    seen.add(canon)
                    found.append(canon)
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, 0))
                path.append(nxt)
    return found


def _fmt_set(items: Iterable[str]) -> str:
    return "[" + ", ".join(sorted(items)) + "]"


def _staffing_problems(
    tasks: Sequence[core.Task], team: Sequence[core.RobotSpec]
) -> list[tuple[int, str]]:
    """(task index, message) for each task fewer than reqno robots of `team` qualify for."""
    problems: list[tuple[int, str]] = []
    for i, t in enumerate(tasks):
        able = [r for r in team if r.can_do(t)]
        if len(able) < t.reqno:
            who = ", ".join(r.id for r in able) if able else "none"
            problems.append(
                (
                    i,
                    f"task {t.id!r} cannot be staffed: needs {t.reqno} robot(s) with capabilities"
                    f" {_fmt_set(t.reqcap)}, the team has {len(able)} ({who})",
                )
            )
        elif t.jointcap and not _covered(t, able):
            held = frozenset().union(*(r.capabilities for r in able)) & t.jointcap
            missing = t.jointcap - held
            why = (
                f"no robot holds {_fmt_set(missing)}"
                if missing
                else f"no {t.reqno} of them hold all of it together"
            )
            problems.append(
                (
                    i,
                    f"task {t.id!r} cannot be staffed: needs {t.reqno} robot(s) that together hold"
                    f" the skills {_fmt_set(t.jointcap)}; {why}",
                )
            )
    return problems


def _covered(t: core.Task, able: Sequence[core.RobotSpec]) -> bool:
    """Whether `reqno` of these robots together hold every skill of `t.jointcap`.

    Exact over the combinations while there are at most _MAX_EXACT_COVER qualified robots;
    beyond that only the skills' union is checked (a large team rarely fails that way)."""
    need = t.jointcap
    if not need:
        return len(able) >= t.reqno
    if len(able) < t.reqno or not need <= frozenset().union(*(r.capabilities for r in able)):
        return False
    if len(able) > _MAX_EXACT_COVER:
        return True
    return any(
        core.covers([r.capabilities for r in combo], need)
        for combo in itertools.combinations(able, t.reqno)
    )


def staffable_after_failures(spec: core.MissionSpec, k: int) -> list[str]:
    """Problems if some `k` robots of the team die: empty when every task stays staffable.

    Every combination of k dead robots is checked (all of them when k >= team size). Per task
    that some combination leaves with fewer than reqno qualified survivors, one line names the
    minimal sets of its qualified robots whose loss is fatal (at most a few, then a count).
    """
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    ids = [r.id for r in spec.team]
    problems: list[str] = []
    for t in spec.tasks:
        qualified = [r for r in spec.team if r.can_do(t)]
        able = {r.id for r in qualified}
        skills = f", together {_fmt_set(t.jointcap)}" if t.jointcap else ""
        head = (
            f"task {t.id!r} (needs {t.reqno} robot(s) with {_fmt_set(t.reqcap)}{skills};"
            f" {len(able)} qualify: {', '.join(sorted(able)) or 'none'})"
        )
        if not _covered(t, qualified):
            problems.append(f"{head} is unstaffable even with no failures")
            continue
        fatal: set[tuple[str, ...]] = set()
        for dead in itertools.combinations(ids, min(k, len(ids))):
            lost = able.intersection(dead)
            if not _covered(t, [r for r in qualified if r.id not in lost]):
                fatal.add(tuple(sorted(lost)))
        if not fatal:
            continue
        minimal = sorted(
            (s for s in fatal if not any(set(o) < set(s) for o in fatal)),
            key=lambda s: (len(s), s),
        )
        shown = " or ".join("{" + ", ".join(s) + "}" for s in minimal[:_MAX_LISTED])
        more = (
            f" (and {len(minimal) - _MAX_LISTED} more sets)" if len(minimal) > _MAX_LISTED else ""
        )
        problems.append(f"{head} is unstaffable after {k} failure(s) that include {shown}{more}")
    return problems


def _locate(loc: tuple[int | str, ...], data: object) -> tuple[str, str, str | None]:
    """('tasks', 3, 'reqno') -> ('tasks[3]', '.reqno', id of tasks[3] in the raw input)."""
    head, tail, ident = "", "", None
    node: object = data
    for depth, part in enumerate(loc):
        if isinstance(part, int):
            item = node[part] if isinstance(node, list) and 0 <= part < len(node) else None
            if depth == 1 and isinstance(item, dict) and isinstance(item.get("id"), str):
                ident = item["id"]
            node = item
            text = f"[{part}]"
        else:
            node = node.get(part) if isinstance(node, dict) else None
            text = f".{part}" if depth else part
        if depth < 2:
            head += text
        else:
            tail += text
    return head or "mission", tail, ident


def format_validation_error(exc: ValidationError, data: object = None) -> list[str]:
    """One line per pydantic error: location, the task/robot id when known, and the reason,
    e.g. ``tasks[3] (id 'push_b2').work: Input should be a valid integer``. `data` is the raw
    input the error came from (used to look the ids up)."""
    lines: list[str] = []
    if exc.error_count() > MAX_ERRORS:
        lines.append(f"mission: {exc.error_count()} problems; the first {MAX_ERRORS} follow")
    for err in exc.errors(include_url=False)[:MAX_ERRORS]:
        head, tail, ident = _locate(tuple(err["loc"]), data)
        msg = err["msg"].removeprefix("Value error, ")
        if ident is not None and repr(ident) not in msg:
            head += f" (id {ident!r})"
        lines.append(f"{head}{tail}: {msg}")
    return lines


def parse_mission(data: Any, source: str | None = None) -> Mission:
    """Validate already-decoded JSON; raises MissionError with one line per problem."""
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(format_validation_error(exc, data), source) from exc


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj: dict[str, Any] = {}
    for key, value in pairs:
        if key in obj:
            raise ValueError(f"duplicate key {key!r} in a JSON object")
        obj[key] = value
    return obj


def _no_constants(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def load_mission(path: str | os.PathLike[str]) -> Mission:
    """Read and validate a mission file; raises MissionError with a readable line per problem."""
    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise MissionError(f"mission file not found: {source}", source) from None
    except IsADirectoryError:
        raise MissionError(f"mission path is a directory, not a file: {source}", source) from None
    except OSError as exc:
        raise MissionError(f"mission file not readable: {exc.strerror}: {source}", source) from None
    except UnicodeDecodeError as exc:
        raise MissionError(f"mission file is not UTF-8 text: {exc.reason}", source) from None
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicate_keys, parse_constant=_no_constants)
    except json.JSONDecodeError as exc:
        raise MissionError(
            f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}", source
        ) from None
    except ValueError as exc:  # from the hooks above
        raise MissionError(f"not valid JSON: {exc}", source) from None
    return parse_mission(data, source)


def validate_file(path: str | os.PathLike[str]) -> list[str]:
    """The problems of a mission file, one readable line each; empty when it is valid."""
    try:
        load_mission(path)
    except MissionError as exc:
        return exc.errors
    return []
