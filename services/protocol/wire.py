"""Wire encoding: JSON with a version field, validated by pydantic on the way in.

Rules:
- Every payload on the fabric is a JSON object with `"v": WIRE_VERSION`. Core coordination
  messages also carry `"kind"` (offer, bid, ..., status) and map one-to-one onto the
  frozen dataclasses of robot_agent.core.messages.
- Decoding never raises anything but WireError, whatever the bytes: oversized, nested
  deeper than MAX_DEPTH (refused by a scan before any parser sees it), not JSON (invalid
  UTF-8, a lone surrogate, NaN or an infinity, an integer beyond Python's 4300 digits),
  wrong version, unknown kind, a field of the wrong type or out of range. Drivers count
  and drop.
- Ids follow the mission model's pattern; numbers must be finite; lists are bounded.
- Sizes: a payload is at most MAX_PAYLOAD bytes, except the mission package (sent once
  per mission, to each robot and the world), at most MAX_PACKAGE: each model's
  `max_bytes`, which `decode` reads, so no caller can ask for the wrong limit. A list
  naming tasks holds at most MAX_TASKS, and some messages name every task of the mission
  (a small team's Status, a robot's state, the world's state): the commander refuses at
  upload a mission that would not fit (`fabric_limits`).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import fields
from typing import Annotated, Any, ClassVar, Literal, Protocol, TypeVar

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from robot_agent.core import messages as core
from robot_agent.core import model as core_model
from services.protocol.states import MissionState, RoleName

WIRE_VERSION: Literal[1] = 1
MAX_PAYLOAD = 256 * 1024
MAX_PACKAGE = 8 * 1024 * 1024
MAX_TASKS = 4096
# What a message naming every task twice (a Status: achieved and started; the world's
# state: progress and achieved) may spend on them, leaving room for its other fields.
MAX_LISTINGS = MAX_PAYLOAD - 16 * 1024

Id = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$", max_length=64)]
Num = Annotated[float, Field(allow_inf_nan=False)]
Step = Annotated[int, Field(ge=-(10**9), le=10**12)]
Point = tuple[Num, Num]
Ids = Annotated[list[Id], Field(max_length=MAX_TASKS)]
# Counters are summed (per mission, over restarts) and shown by the dashboard: bounded by
# what a JavaScript number holds exactly, so no sum outgrows what int-to-text takes.
Count = Annotated[int, Field(ge=0, le=2**53)]
# A start time and a tick from which step = floor((time - start_at) / tick_s) stays a Step.
Epoch = Annotated[float, Field(ge=0.0, le=1e11, allow_inf_nan=False)]
TickS = Annotated[float, Field(ge=0.005, le=60.0, allow_inf_nan=False)]


class WireError(ValueError):
    """A payload that is not a valid mrcf message (the sender's fault, never ours)."""


class WireModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    # the largest payload `decode` accepts for this model
    max_bytes: ClassVar[int] = MAX_PAYLOAD
    # Whether `decode` may parse and validate in one pass, straight from the bytes
    # (pydantic-core): only for a model whose every number its own fields refuse when not
    # finite. A model holding free-form JSON (`Any`) goes through `_load`, which refuses
    # NaN and infinities anywhere (pydantic-core's parser takes them).
    one_pass: ClassVar[bool] = False
    v: Literal[1] = WIRE_VERSION


# --------------------------------------------------------------------- core messages


class _Offer(WireModel):
    kind: Literal["offer"]
    src: Id
    task: Id
    closes_at: Step
    dst: Id | None = None


class _Bid(WireModel):
    kind: Literal["bid"]
    src: Id
    dst: Id | None
    task: Id
    cost: Num


class _Warning(WireModel):
    kind: Literal["warning"]
    src: Id
    dst: Id | None
    task: Id
    reason: Literal["achieved", "executing", "auctioned"]
    detail: Id | None = None


class _Cancel(WireModel):
    kind: Literal["cancel"]
    src: Id
    task: Id
    dst: Id | None = None


class _Award(WireModel):
    kind: Literal["award"]
    src: Id
    task: Id
    coalition: Annotated[list[Id], Field(min_length=1, max_length=256)]
    costs: Annotated[list[Num], Field(min_length=1, max_length=256)]
    dst: Id | None = None


class _Accept(WireModel):
    kind: Literal["accept"]
    src: Id
    dst: Id | None
    task: Id
    cost: Num


class _Join(WireModel):
    kind: Literal["join"]
    src: Id
    dst: Id | None
    task: Id
    cost: Num


class _Release(WireModel):
    kind: Literal["release"]
    src: Id
    dst: Id | None
    task: Id


class _Leave(WireModel):
    kind: Literal["leave"]
    src: Id
    dst: Id | None
    task: Id


class _Achieved(WireModel):
    kind: Literal["achieved"]
    src: Id
    task: Id
    dst: Id | None = None


class _Terminate(WireModel):
    kind: Literal["terminate"]
    src: Id
    task: Id
    dst: Id | None = None


class _Status(WireModel):
    kind: Literal["status"]
    src: Id
    role: RoleName | None
    task: Id | None
    leader: Id | None
    cost: Num
    at_site: bool
    healthy: bool
    position: Point
    achieved: Ids
    started: Ids
    progress: Annotated[int, Field(ge=0)] = 0
    members: Annotated[list[Id], Field(max_length=256)] = []
    maxcost: Num = 0.0
    released: Annotated[list[Id], Field(max_length=256)] = []
    dst: Id | None = None


_MODELS: dict[str, type[WireModel]] = {
    "offer": _Offer,
    "bid": _Bid,
    "warning": _Warning,
    "cancel": _Cancel,
    "award": _Award,
    "accept": _Accept,
    "join": _Join,
    "release": _Release,
    "leave": _Leave,
    "achieved": _Achieved,
    "terminate": _Terminate,
    "status": _Status,
}


def encode_message(msg: core.Message) -> bytes:
    """A core message as versioned JSON (frozensets become sorted lists)."""
    fields: dict[str, Any] = {"v": WIRE_VERSION}
    for name in msg.__slots__:
        value = getattr(msg, name)
        if isinstance(value, frozenset):
            value = sorted(value)
        elif isinstance(value, tuple):
            value = list(value)
        fields[name] = value
    return json.dumps(fields, separators=(",", ":")).encode()


# What no parser sees: nesting deeper than MAX_DEPTH (the deepest payload mrcf sends, a
# MissionPackage, nests 5: package, mission, tasks, task, location), or more than
# MAX_CONTAINERS opening brackets, in strings or not (a package of MAX_TASKS tasks has
# about 6 arrays and objects per task; each costs a parser some 60 to 250 bytes).
MAX_DEPTH = 32
MAX_CONTAINERS = 1 << 17
_SHAPE = b'"[]{}'
_NOT_SHAPE = bytes(b for b in range(256) if b not in _SHAPE)
_STRING = re.compile(rb'"[^"]*"')  # once the escapes are gone
_ONE_KIND = bytes.maketrans(b"{}", b"[]")
_SURROGATE = re.compile(r"\\u[dD][89a-fA-F]")


def check_shape(data: bytes, limit: int = MAX_PAYLOAD) -> None:
    """Refuse, before any parser sees them, bytes over `limit`, holding more than
    MAX_CONTAINERS `[` and `{`, or nesting arrays and objects deeper than MAX_DEPTH outside
    strings (a recursive parser runs out of stack or memory on them); raises WireError.

    Linear, and every pass is one C call over the bytes: the escaped backslashes and
    quotes are cut out, then everything but quotes and brackets; adjacent quotes go (that
    changes no other byte's side of a string: most strings hold no bracket and vanish
    whole), then the strings left; `{}` count as `[]`, and the innermost pairs are removed
    at most MAX_DEPTH times: anything left is nested deeper (or does not match), and so
    is a run of opening brackets as long as the levels not yet removed. Bytes with at
    most MAX_DEPTH opening brackets cannot nest deeper and are not scanned."""
    if len(data) > limit:
        raise WireError(f"payload of {len(data)} bytes exceeds {limit}")
    opened = data.count(b"[") + data.count(b"{")
    if opened <= MAX_DEPTH:
        return
    if opened > MAX_CONTAINERS:
        raise WireError(f"{opened} opening brackets, more than {MAX_CONTAINERS}")
    shape = data.replace(b"\\\\", b"").replace(b'\\"', b"").translate(None, _NOT_SHAPE)
    shape = shape.replace(b'""', b"")
    if b'"' in shape:
        shape = _STRING.sub(b"", shape)
    brackets = shape.translate(_ONE_KIND, b'"')
    for done in range(MAX_DEPTH + 1):
        if not brackets:
            return
        # Every `[` left after `done` passes opens `done` levels or more: a run of them
        # this long is too deep already (a bomb's run is caught before any pass).
        if b"[" * (MAX_DEPTH + 1 - done) in brackets:
            raise WireError(f"nested deeper than {MAX_DEPTH} arrays and objects")
        inner = brackets.replace(b"[]", b"")
        if len(inner) == len(brackets):
            raise WireError("not JSON: brackets that do not match")
        brackets = inner


def _finite(text: str) -> float:
    value = float(text)
    if math.isinf(value):
        raise ValueError(f"number {text[:20]} out of range")
    return value


def _constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


def _brief(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _load(data: bytes, limit: int = MAX_PAYLOAD) -> dict[str, Any]:
    """Parse `data` into the JSON object it must be, or raise WireError: nothing else
    escapes (RecursionError, the integer-digits limit's ValueError, a lone surrogate...).
    Numbers are finite (NaN, Infinity and 1e999 are refused); strings are UTF-8 with no
    lone surrogate (what pydantic-core's own parser, the hot path's, refuses too)."""
    check_shape(data, limit)
    try:
        text = data.decode("utf-8")
        obj = json.loads(text, parse_float=_finite, parse_constant=_constant)
        if "\\u" in text and _SURROGATE.search(text):
            json.dumps(obj, ensure_ascii=False).encode("utf-8")  # a lone one fails to encode
    except (ValueError, RecursionError) as exc:  # UnicodeError and JSONDecodeError included
        raise WireError(f"not JSON: {str(exc)[:200]}") from None
    if not isinstance(obj, dict):
        raise WireError("not a JSON object")
    version = obj.get("v")
    if type(version) is not int or version != WIRE_VERSION:  # not true, not 1.0
        raise WireError(f"unsupported wire version {_brief(version)} (expected {WIRE_VERSION})")
    return obj


_ANY_MESSAGE: TypeAdapter[WireModel] = TypeAdapter(
    Annotated[
        _Offer
        | _Bid
        | _Warning
        | _Cancel
        | _Award
        | _Accept
        | _Join
        | _Release
        | _Leave
        | _Achieved
        | _Terminate
        | _Status,
        Field(discriminator="kind"),
    ]
)
_FIELDS = {kind: tuple(f.name for f in fields(cls)) for kind, cls in core.MESSAGE_TYPES.items()}
_FROZENSETS = {"achieved", "started"}
_TUPLES = {"coalition", "costs", "members", "released", "position"}


def decode_message(data: bytes) -> core.Message:
    """Validate a payload into the core message it encodes, or raise WireError.

    The hot path parses and validates in one pass (pydantic-core, straight from the
    bytes); only a payload that fails goes through the slower path that explains why, and
    that path's `check_shape` runs first. The hot path needs no such guard: pydantic-core's
    parser refuses nesting beyond 200 and integers beyond 4300 digits by itself (as a
    ValidationError), and no field of a core message takes NaN or an infinity."""
    if len(data) > MAX_PAYLOAD:
        raise WireError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD}")
    try:
        if not _ours(data):
            _explain(data)  # `_load` checks the version
        m = _ANY_MESSAGE.validate_json(data)
    except ValidationError:
        _explain(data)
        raise WireError("invalid message") from None  # _explain raises first, but may not
    kind: str = m.kind  # type: ignore[attr-defined]
    cls = core.MESSAGE_TYPES[kind]
    values: dict[str, Any] = {}
    for name in _FIELDS[kind]:
        value = getattr(m, name)
        if name in _FROZENSETS:
            value = frozenset(value)
        elif name in _TUPLES:
            value = tuple(value)
        values[name] = value
    if cls is core.Award and len(values["coalition"]) != len(values["costs"]):
        raise WireError("award: coalition and costs differ in length")
    msg: core.Message = cls(**values)
    return msg


def _explain(data: bytes) -> None:
    """Raise the WireError that says, for a person, what is wrong with `data`."""
    obj = _load(data)
    kind = obj.get("kind")
    model = _MODELS.get(kind) if isinstance(kind, str) else None
    if model is None:
        raise WireError(f"unknown message kind {_brief(kind)}")
    try:
        model.model_validate(obj)
    except ValidationError as exc:
        raise WireError(_short(exc)) from None


def _short(exc: ValidationError) -> str:
    first = exc.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    return f"{loc}: {first['msg']}" + (
        f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    )


# --------------------------------------------------------------------- deployment payloads

M = TypeVar("M", bound=WireModel)


def encode(model: WireModel) -> bytes:
    return model.model_dump_json().encode()


# How every payload mrcf encodes begins (the version is the first field of each model and
# of `encode_message`). The one-pass paths take only a payload that begins so and names
# the version once: one without it, with another (`true` and `1.0` pass pydantic's
# Literal[1]), or written by hand goes through `_load`, which checks it.
_OURS = b'{"v":1,'


def _ours(data: bytes) -> bool:
    return data.startswith(_OURS) and data.count(b'"v":') == 1


def decode(model: type[M], data: bytes) -> M:
    """Validate `data` into `model`, or raise WireError (a payload over the model's
    `max_bytes` included).

    A `one_pass` model's payload is parsed and validated in one pass; only one that fails
    goes through `_load` and the model's validation, which say why (and refuse it even if
    they would take it: the two paths never disagree to the sender's benefit)."""
    if model.one_pass and len(data) <= model.max_bytes and _ours(data):
        try:
            return model.model_validate_json(data)
        except ValidationError:
            pass
        _decode_slowly(model, data)
        raise WireError(f"{model.__name__}: invalid")
    return _decode_slowly(model, data)


def _decode_slowly(model: type[M], data: bytes) -> M:
    obj = _load(data, model.max_bytes)
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        raise WireError(f"{model.__name__}: {_short(exc)}") from None


class RobotAnnounce(WireModel):
    """An agent's spec, announced at start and every few seconds."""

    one_pass: ClassVar[bool] = True
    id: Id
    capabilities: Annotated[list[Id], Field(max_length=64)]
    speed: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    start: Point
    pid: int
    host: str


class RobotState(WireModel):
    """Published by every agent every tick: what the dashboard and commander show."""

    one_pass: ClassVar[bool] = True
    robot: Id
    mission: Id | None
    mission_version: Count = 0  # the version of the mission package it holds (the echo)
    step: Step
    role: RoleName | None
    task: Id | None
    leader: Id | None
    members: list[Id] = []
    maxcost: Num = 0.0
    cost: Num
    position: Point
    healthy: bool
    capabilities: list[Id]
    sent: Count = 0
    received: Count = 0
    dropped: Count = 0
    malformed: Count = 0
    # large teams: task broadcasts received by region (of `received`; see
    # robot_agent/hearing.py), and those the core did not take in (not near this robot)
    region_received: Count = 0
    ignored: Count = 0
    warnings: Count = 0
    tick_overruns: Count = 0
    ticks: Count = 0
    incarnation: Count = 0
    achieved: Ids = []
    task_states: dict[Id, str] = {}
    retiring: bool = False  # told to retire: it finishes its role and takes nothing new
    retired: bool = False  # retired and holding no role: out of the mission
    trace_count: Count = 0  # events in its trace of the mission (services/protocol/tracelog.py)


class AgentEvents(WireModel):
    """Trace events of one agent (role changes and warnings), in its step numbering;
    `seq` is the first one's number in its trace (services/protocol/tracelog.py)."""

    robot: Id
    mission: Id
    events: Annotated[list[dict[str, Any]], Field(max_length=1024)]
    seq: Count | None = None


class RobotLike(Protocol):
    """What describes one robot of a team, wherever it comes from."""

    @property
    def id(self) -> str: ...
    @property
    def capabilities(self) -> Iterable[str]: ...
    @property
    def speed(self) -> float: ...
    @property
    def start(self) -> Sequence[float]: ...


class RosterEntry(WireModel):
    """One robot of a mission's team as the package carries it; the one conversion between
    the roster and the core's RobotSpec, both ways."""

    id: Id
    capabilities: list[Id]
    speed: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    start: Point

    @classmethod
    def of(cls, spec: RobotLike) -> RosterEntry:
        """The entry of a robot described by the core's RobotSpec, a mission file's team
        member or an agent's announcement (capabilities sorted)."""
        return cls(
            id=spec.id,
            capabilities=sorted(spec.capabilities),
            speed=spec.speed,
            start=(float(spec.start[0]), float(spec.start[1])),
        )

    def to_core(self) -> core_model.RobotSpec:
        return core_model.RobotSpec.of(self.id, self.capabilities, self.speed, self.start)


class MissionPackage(WireModel):
    """What the commander distributes to every robot before the start, and again, whole,
    at each revision of the mission (docs/design.md § "Missions that change")."""

    max_bytes: ClassVar[int] = MAX_PACKAGE  # sent once per version, to each robot and the world

    mission_id: Id
    mission: dict[str, Any]  # the mission JSON (services.protocol.mission.Mission)
    roster: list[RosterEntry]
    tick_s: TickS
    seed: int = 0
    # 0 as uploaded, one more per revision (tasks added, cancelled, changed); a holder
    # takes a package only when its version is newer than the one it holds
    version: Count = 0
    # the tasks cancelled so far: not in `mission` (a task never comes back)
    cancelled: Ids = []
    # roster robots told to retire (they finish their role and take nothing new)
    retiring: Ids = []
    # the mission's step 0 once it runs: a robot given a running mission (it joins)
    # starts at once, without waiting for a start order
    start_at: Epoch | None = None


class Control(WireModel):
    one_pass: ClassVar[bool] = True

    op: Literal["start", "abort"]
    mission_id: Id
    start_at: Epoch = 0.0  # epoch seconds at which step 0 begins


class Ack(WireModel):
    one_pass: ClassVar[bool] = True

    robot: Id  # the robot id, or "world"
    mission_id: Id
    op: Literal["mission", "start", "abort"]
    ok: bool = True
    detail: str = ""


def control_reply(holder: str, control: Control, mine: bool) -> Ack:
    """How every holder of a mission package (an agent, the world) answers a Control.

    `mine`: the control names the mission the holder has (the holder then acts on it:
    keeps its first start time, or drops the mission on abort). An abort of a mission it
    does not have is done already (idempotent); a start of one is refused."""
    if mine or control.op == "abort":
        return Ack(robot=holder, mission_id=control.mission_id, op=control.op)
    return Ack(
        robot=holder,
        mission_id=control.mission_id,
        op=control.op,
        ok=False,
        detail="mission not received",
    )


class Effort(WireModel):
    """An agent's executor to the world, every tick: where I am and what I execute."""

    one_pass: ClassVar[bool] = True
    robot: Id
    mission: Id
    step: Step
    position: Point
    task: Id | None
    executing: bool
    capabilities: list[Id]
    # which life of this agent on the mission: a robot presumed dead (its lease ran out,
    # say while it was paused) comes back as the next incarnation (robot_agent/agent.py)
    incarnation: Annotated[int, Field(ge=0, le=10**6)] = 0


class WorldState(WireModel):
    one_pass: ClassVar[bool] = True

    mission: Id
    mission_version: Count = 0  # the version of the mission package it holds (the echo)
    step: Step
    progress: dict[Id, int]
    achieved: Ids
    dead: list[Id] = []
    # the incarnation each dead robot died in: that agent, alive again, starts the next
    dead_incarnations: dict[Id, int] = {}
    malfunctioning: list[Id] = []
    active_time: int = 0  # robot-steps spent executing at task sites so far
    completed: bool = False
    malformed: Count = 0  # payloads the world dropped as not valid
    trace_count: Count = 0  # events in its trace of the mission (services/protocol/tracelog.py)


class WorldEvents(WireModel):
    mission: Id
    events: Annotated[list[dict[str, Any]], Field(max_length=4096)]
    seq: Count | None = None  # the first one's number in the world's trace


class TracePull(WireModel):
    """The recorder asks a source for the events of its trace of `mission` from `first`
    on (a query on keys.trace_query / keys.WORLD_TRACE)."""

    mission: Id
    first: Count


class TraceLines(WireModel):
    """A source's answer to a TracePull: `events` are numbers `first`, `first + 1`, ...
    of its trace, which holds `count` events in all."""

    source: Id
    mission: Id
    first: Count
    events: Annotated[list[dict[str, Any]], Field(max_length=1024)]
    count: Count


class KillOrder(WireModel):
    one_pass: ClassVar[bool] = True

    robot: Id


class MissionAnnounce(WireModel):
    mission_id: Id
    state: MissionState
    start_at: float = 0.0
    tick_s: float = 0.1


def listing_bytes(tasks: list[tuple[str, int]]) -> int:
    """What naming every task of (id, work) twice costs a message at most: once in a list
    (`"id",`) and once in a map to its progress (`"id":work,`), as the world's state
    does; a Status's achieved and started lists cost less."""
    return sum(2 * len(t) + len(str(work)) + 7 for t, work in tasks)


def fabric_limits(tasks: list[tuple[str, int]], package_bytes: int) -> list[tuple[str, str, str]]:
    """Why a mission cannot run on the fabric: (where, type, message) for each limit it
    exceeds; empty if it fits. `tasks`: (id, work) of each; `package_bytes`: its encoded
    MissionPackage."""
    out = []
    n = len(tasks)
    if n > MAX_TASKS:
        out.append(
            (
                "tasks",
                "too_many_tasks",
                f"tasks: {n} tasks; a deployment runs at most {MAX_TASKS} (robots and the"
                " world name every task in their states); split the mission, or run it in"
                " the simulator (mrcf sim)",
            )
        )
    listing = listing_bytes(tasks)
    if listing > MAX_LISTINGS:
        out.append(
            (
                "tasks",
                "task_ids_too_long",
                f"tasks: naming every task twice takes {listing} bytes, more than the"
                f" {MAX_LISTINGS} a message has for them (robots and the world list every"
                " task achieved, started or in progress); use shorter task ids or fewer"
                " tasks",
            )
        )
    if package_bytes > MAX_PACKAGE:
        out.append(
            (
                "",
                "mission_too_large",
                f"the mission is {package_bytes} bytes as distributed, more than the"
                f" {MAX_PACKAGE} a mission package may take; split the mission",
            )
        )
    return out
