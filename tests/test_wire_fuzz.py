"""Hostile bytes against the wire decoders: nothing but WireError ever comes out.

Every payload on the fabric reaches `decode_message` (coordination keys) or `decode(M, ...)`
(every other key), so whatever bytes anyone puts there must end as a WireError, which
the drivers count and drop. A RecursionError or ValueError escaping instead kills the
receiving process (before services/protocol/wire.py's depth guard, one 100 kB bracket bomb on a
coordination key made 8 of 9 agents exit).

- `HOSTILE`: a corpus of the payloads known to hurt (nesting bombs, huge numbers, NaN,
  invalid UTF-8, lone surrogates, oversized strings, wrong versions, ...), tried against
  every decoder; tests/test_handler_fuzz.py and tests/test_hostile_fabric.py reuse it.
- Hypothesis properties (derandomized, so every run tries the same cases): arbitrary
  bytes, generated JSON-ish structures, and mutations of valid encoded messages, for
  `decode_message` and for `decode` of every WireModel subclass; every core message
  and every model example encodes and decodes to itself; `check_shape` agrees with the
  depth of generated JSON; `parse_mission` raises nothing but MissionError.

The cases run per decoder are counted in `CASES` and written to the terminal at the end
of the module ("cases run per decoder").
"""

from __future__ import annotations

import contextlib
import json
import math
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_agent.core import messages as core
from services.protocol import wire
from services.protocol.faults import FaultRule, FaultRules
from services.protocol.mission import MissionError, parse_mission
from services.protocol.wire import (
    MAX_PACKAGE,
    MAX_PAYLOAD,
    MAX_TASKS,
    Ack,
    AgentEvents,
    Control,
    Effort,
    KillOrder,
    MissionAnnounce,
    MissionPackage,
    RobotAnnounce,
    RobotState,
    RosterEntry,
    TraceLines,
    TracePull,
    WireError,
    WireModel,
    WorldEvents,
    WorldState,
    decode,
    decode_message,
    encode,
    encode_message,
)

CASES: Counter[str] = Counter()
FUZZ = settings(
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.fixture(scope="module", autouse=True)
def _report_cases(request: pytest.FixtureRequest) -> Iterator[None]:
    yield
    report_cases(request, "test_wire_fuzz: cases run per decoder, zero crashes", CASES)


def report_cases(request: pytest.FixtureRequest, title: str, cases: Counter[str]) -> None:
    """Write `cases` to the terminal, past the output capture, one decoder or handler a
    line."""
    lines = [f"{title} ({sum(cases.values())} in all):"]
    lines += [f"  {name:44s} {n:7d}" for name, n in sorted(cases.items())]
    capture = request.config.pluginmanager.getplugin("capturemanager")
    reporter = request.config.pluginmanager.getplugin("terminalreporter")
    if capture is None or reporter is None:  # pragma: no cover - plugins disabled
        print("\n".join(lines))
        return
    with capture.global_and_fixture_disabled():
        reporter.write_line("")
        for line in lines:
            reporter.write_line(line)


# --------------------------------------------------------------------- valid examples

STATUS = core.Status(
    src="r3",
    role="leader",
    task="push_b2",
    leader="r3",
    cost=12.5,
    at_site=True,
    healthy=True,
    position=(22.0, 35.5),
    achieved=frozenset({"find_a", "find_b"}),
    started=frozenset({"push_b2"}),
    progress=3,
    members=("r3", "r6"),
    maxcost=14.25,
)
CORE_EXAMPLES: list[core.Message] = [
    core.Offer("r1", "find_a", 12),
    core.Bid("r2", "r1", "find_a", 3.5),
    core.Warning("r1", "r2", "find_a", "executing", "r4"),
    core.Cancel("r1", "find_a"),
    core.Award("r1", "push_b2", ("r1", "r2"), (1.0, 2.5)),
    core.Accept("r2", "r1", "push_b2", 2.5),
    core.Join("r5", "r1", "push_b2", 4.0),
    core.Release("r1", "r2", "push_b2"),
    core.Leave("r2", "r1", "push_b2"),
    core.Achieved("r1", "find_a"),
    core.Terminate("r1", "push_b2"),
    STATUS,
]
MISSION: dict[str, Any] = {
    "name": "m",
    "tasks": [
        {"id": "scan", "kind": "find", "reqcap": ["sense"], "reqno": 1, "location": [1, 2]}
        | {"work": 3},
        {"id": "lift", "kind": "lift", "reqcap": ["lift"], "reqno": 2, "location": [4.5, 2]}
        | {"work": 2, "hard_deps": ["scan"]},
    ],
}
ROSTER = [
    RosterEntry(id="r1", capabilities=["sense", "lift"], speed=1.5, start=(0.0, 0.0)),
    RosterEntry(id="r2", capabilities=["lift"], speed=1.0, start=(1.0, 0.0)),
]
MODEL_EXAMPLES: dict[type[WireModel], WireModel] = {
    RobotAnnounce: RobotAnnounce(
        id="r1", capabilities=["sense"], speed=1.5, start=(0.0, 1.0), pid=4242, host="h"
    ),
    RobotState: RobotState(
        robot="r1",
        mission="m-1",
        step=7,
        role="leader",
        task="lift",
        leader="r1",
        members=["r1", "r2"],
        cost=2.0,
        position=(1.0, 2.0),
        healthy=True,
        capabilities=["lift"],
        sent=10,
        malformed=1,
        achieved=["scan"],
        task_states={"lift": "own"},
    ),
    AgentEvents: AgentEvents(
        robot="r1", mission="m-1", events=[{"ev": "role", "step": 3, "robot": "r1"}], seq=4
    ),
    TracePull: TracePull(mission="m-1", first=12),
    TraceLines: TraceLines(
        source="r1",
        mission="m-1",
        first=12,
        events=[{"ev": "warning", "step": 40, "robot": "r1"}],
        count=13,
    ),
    RosterEntry: ROSTER[0],
    MissionPackage: MissionPackage(mission_id="m-1", mission=MISSION, roster=ROSTER, tick_s=0.1),
    Control: Control(op="start", mission_id="m-1", start_at=1_700_000_000.5),
    Ack: Ack(robot="r1", mission_id="m-1", op="mission"),
    Effort: Effort(
        robot="r1",
        mission="m-1",
        step=4,
        position=(1.0, 2.0),
        task="scan",
        executing=True,
        capabilities=["sense"],
    ),
    WorldState: WorldState(
        mission="m-1", step=9, progress={"scan": 3, "lift": 1}, achieved=["scan"], dead=["r2"]
    ),
    WorldEvents: WorldEvents(
        mission="m-1", events=[{"ev": "work", "step": 2, "task": "scan"}], seq=0
    ),
    KillOrder: KillOrder(robot="r4"),
    MissionAnnounce: MissionAnnounce(mission_id="m-1", state="running", start_at=5.0),
    FaultRule: FaultRule(id="f1", type="drop", rate=0.3, kinds=["status"], created_at=1.0),
    FaultRules: FaultRules(
        version=1_700_000_000_000,
        rules=[FaultRule(id="f1", type="delay", targets=["r1"], ms=200, expires_at=9e9)],
    ),
}


def _subclasses(cls: type[WireModel]) -> list[type[WireModel]]:
    out = []
    for sub in cls.__subclasses__():
        out += [sub, *_subclasses(sub)]
    return out


# Every model a decoder is asked for: the deployment's and the core messages' (decode_message
# validates into those first), wherever they are defined (services.protocol.wire, .faults).
WIRE_MODELS = sorted(
    {
        m
        for m in _subclasses(WireModel)
        if m.__module__ in ("services.protocol.wire", "services.protocol.faults")
    },
    key=lambda m: m.__name__,
)
CORE_MODELS = [wire._MODELS[m.kind] for m in CORE_EXAMPLES]


def test_every_wire_model_has_an_example_and_every_core_kind_is_covered() -> None:
    deployment = [m for m in WIRE_MODELS if m not in CORE_MODELS]
    assert set(deployment) == set(MODEL_EXAMPLES), "a WireModel without an example here"
    assert set(CORE_MODELS) == set(wire._MODELS.values())
    assert {m.kind for m in CORE_EXAMPLES} == set(core.MESSAGE_TYPES)


# --------------------------------------------------------------------- the corpus

BOMB = b"[" * 50_000 + b"]" * 50_000


def _status_json(**fields: Any) -> bytes:
    obj: dict[str, Any] = json.loads(encode_message(STATUS))
    obj.update(fields)
    return json.dumps(obj).encode()


def _with(model: type[WireModel], field: str, raw: bytes) -> bytes:
    """A valid example of `model` with `raw` as the value of `field`."""
    obj = json.loads(encode(MODEL_EXAMPLES[model]))
    obj.pop(field, None)
    return json.dumps(obj).encode()[:-1] + b', "' + field.encode() + b'": ' + raw + b"}"


_many_ids = sorted(f"t{i}" for i in range(5000))
HOSTILE: list[tuple[str, bytes]] = [
    ("bracket bomb 100 kB", BOMB),
    ("object bomb", b'{"a":' * 50_000),
    ("closed object bomb", b'{"a":' * 20_000 + b"0" + b"}" * 20_000),
    ("bomb in a status", _status_json()[:-1] + b',"achieved":' + BOMB + b"}"),
    ("bomb in a package", encode(MODEL_EXAMPLES[MissionPackage])[:-1] + b',"x":' + BOMB + b"}"),
    ("mixed bomb", b"[{" * 30_000 + b"}]" * 30_000),
    ("depth 150 (under pydantic's limit)", b"[" * 150 + b"]" * 150),
    ("depth 150 in a status", _status_json()[:-1] + b',"x":' + b"[" * 150 + b"]" * 150 + b"}"),
    ("depth 33", b'{"v":1,"x":' + b"[" * 32 + b"]" * 32 + b"}"),
    ("depth 990", b"[" * 990 + b"]" * 990),
    ("unclosed bomb", b"[" * 200_000),
    ("unmatched closers", b"[]]" * 40),
    ("huge int 5000 digits", b"9" * 5000),
    ("huge int 100000 digits", b"1" + b"0" * 100_000),
    ("huge int as version", b'{"v":' + b"1" * 5000 + b"}"),
    ("huge int as a step", _status_json()[:-1] + b',"progress":' + b"7" * 5000 + b"}"),
    ("huge int as a pid", _with(RobotAnnounce, "pid", b"1" * 4400)),
    ("huge int at 4300 digits", _with(RobotState, "sent", b"9" * 4300)),
    ("1e999999", b"1e999999"),
    ("-1e999999 as start_at", b'{"v":1,"op":"start","mission_id":"m-1","start_at":-1e999999}'),
    ("1e999 as a cost", _status_json(kind="bid")[:-1] + b',"cost":1e999}'),
    ("NaN", b"NaN"),
    ("NaN as start_at", b'{"v":1,"op":"start","mission_id":"m-1","start_at":NaN}'),
    ("Infinity as a position", _status_json()[:-1] + b',"position":[Infinity,-Infinity]}'),
    ("NaN in events", b'{"v":1,"robot":"r1","mission":"m","events":[{"ev":NaN}]}'),
    ("invalid UTF-8", b"\xff\xfe\xfd"),
    ("invalid UTF-8 in a string", b'{"v":1,"robot":"r\xc3\x28"}'),
    ("UTF-8 encoded surrogate", b'{"v":1,"robot":"\xed\xa0\x80"}'),
    ("overlong UTF-8", b'{"v":1,"robot":"\xc0\xaf"}'),
    ("lone surrogate", b'{"v":1,"robot":"\\ud800"}'),
    ("lone surrogate in a host", _with(RobotAnnounce, "host", b'"\\udfff"')),
    ("lone surrogate in events", b'{"v":1,"mission":"m","events":[{"ev":"\\udc00x"}]}'),
    ("lone surrogate as a key", b'{"v":1,"\\ud800":1}'),
    ("UTF-16", encode_message(STATUS).decode().encode("utf-16")),
    ("BOM", b"\xef\xbb\xbf" + encode_message(STATUS)),
    ("300 kB string", b'"' + b"a" * 300_000 + b'"'),
    ("250 kB string", b'{"v":1,"kind":"status","src":"' + b"a" * 250_000 + b'"}'),
    ("8 MiB + 1", b" " * (MAX_PACKAGE + 1)),
    ("wrong version 0", b'{"v":0,"kind":"offer","src":"a","task":"b","closes_at":1}'),
    ("wrong version 2", _status_json(v=2)),
    ("version as a string", _status_json(v="1")),
    ("version a list", b'{"v":[1]}'),
    ("version a bomb", b'{"v":' + b"[" * 2000 + b"]" * 2000 + b"}"),
    ("no version", b'{"kind":"status"}'),
    ("kind a list", b'{"v":1,"kind":["status"]}'),
    ("kind an object", b'{"v":1,"kind":{"status":1}}'),
    ("unknown kind", _status_json(kind="nuke")),
    ("status with 5000 achieved ids", _status_json(achieved=_many_ids)),
    ("award with costs missing", b'{"v":1,"kind":"award","src":"a","task":"t","coalition":["a"]}'),
    ("award of unequal lengths", encode_message(CORE_EXAMPLES[4]).replace(b"2.5", b"2.5,3")),
    ("duplicate keys", b'{"v":1,"v":2,"kind":"cancel","src":"a","task":"b","src":"c"}'),
    ("a bad id", _status_json(src="../../etc")),
    ("an id of 65 chars", _status_json(src="a" * 65)),
    ("empty", b""),
    ("whitespace", b" \t\r\n" * 1000),
    ("NUL bytes", b"\x00" * 1000),
    ("null", b"null"),
    ("array", b"[]"),
    ("object", b"{}"),
    ("string", b'"status"'),
    ("number", b"1"),
    ("truncated status", encode_message(STATUS)[:-7]),
    ("truncated package", encode(MODEL_EXAMPLES[MissionPackage])[:-3]),
    ("escapes", b'{"v":1,"robot":"' + b"\\\\" * 10_000 + b'\\"' * 10_000 + b'"}'),
    ("unterminated escapes", b'{"v":1,"robot":"' + b'\\"' * 50_000),
    ("brackets in strings", b'{"v":1,"robot":"' + b"[{" * 50_000 + b'"}'),
    ("control characters", b'{"v":1,"robot":"a\x01\x02b"}'),
    ("a mission that is a list", _with(MissionPackage, "mission", b"[1,2]")),
    ("a tick of 1e-300", _with(MissionPackage, "tick_s", b"1e-300")),
    ("a start at -1e308", _with(Control, "start_at", b"-1e308")),
]
HOSTILE_NAMES = [name for name, _ in HOSTILE]


def _decoders() -> list[tuple[str, Callable[[bytes], object]]]:
    out: list[tuple[str, Callable[[bytes], object]]] = [("decode_message", decode_message)]
    for model in WIRE_MODELS:

        def dec(data: bytes, model: type[WireModel] = model) -> object:
            return decode(model, data)

        out.append((f"decode({model.__name__})", dec))
    return out


DECODERS = _decoders()


def refused(fn: Callable[[bytes], object], data: bytes) -> bool:
    """Whether `fn` refuses `data` with a WireError; any other exception fails the test."""
    try:
        fn(data)
    except WireError:
        return True
    return False


@pytest.mark.parametrize(("name", "data"), HOSTILE, ids=HOSTILE_NAMES)
def test_the_hostile_corpus_is_refused_with_a_wire_error_by_every_decoder(
    name: str, data: bytes
) -> None:
    for label, fn in DECODERS:
        CASES[label] += 1
        try:
            fn(data)
        except WireError:
            continue
        except BaseException as exc:  # what the drivers would not catch
            pytest.fail(f"{label} on {name!r}: {type(exc).__name__}: {str(exc)[:200]}")
        # Accepted: fine only if it is a valid payload of that decoder's type (none of
        # the corpus is, but for a model whose every field has a default, `{"v":1}` is).
        assert label != "decode_message", f"decode_message accepted {name!r}"


def test_the_corpus_is_refused_for_the_reason_it_is_hostile() -> None:
    """Not any WireError: the guard, the parser or the version check speak first."""
    why = {name: _reason(data) for name, data in HOSTILE}
    assert "nested deeper than 32" in why["bracket bomb 100 kB"]
    assert "nested deeper than 32" in why["bomb in a status"]
    assert "nested deeper than 32" in why["depth 150 in a status"]
    assert "nested deeper than 32" in why["depth 33"]
    assert "nested deeper than 32" in why["object bomb"]
    assert "brackets that do not match" in why["unmatched closers"]
    assert "opening brackets, more than" in why["unclosed bomb"]
    assert "4300 digits" in why["huge int as version"]
    assert "out of range" in why["1e999 as a cost"]
    assert "NaN is not a number" in why["NaN as start_at"]
    assert "Infinity is not a number" in why["Infinity as a position"]
    assert "utf-8" in why["invalid UTF-8 in a string"].lower()
    assert "surrogate" in why["lone surrogate in events"]
    assert "exceeds" in why["300 kB string"]
    assert "unsupported wire version" in why["version as a string"]
    assert "unknown message kind" in why["kind a list"]


def test_numbers_that_would_overflow_what_follows_are_refused() -> None:
    """Bounds where a valid-looking number would break its receiver later: summed
    counters (the commander's Tally; int-to-text stops at 4300 digits), a start time or a
    tick from which `floor((now - start_at) / tick_s)` overflows or leaves Step."""
    cases: list[tuple[type[WireModel], str, str]] = [
        (RobotState, "huge int at 4300 digits", "less than or equal to 9007199254740992"),
        (MissionPackage, "a tick of 1e-300", "greater than or equal to 0.005"),
        (Control, "a start at -1e308", "greater than or equal to 0"),
    ]
    corpus = dict(HOSTILE)
    for model, name, why in cases:
        with pytest.raises(WireError, match=why):
            decode(model, corpus[name])


def _without_v(obj: dict[str, Any]) -> dict[str, Any]:
    return {k: x for k, x in obj.items() if k != "v"}


def test_versions_spelt_true_or_1_0_or_missing_are_refused() -> None:
    """Version 1 only as the integer 1, first: pydantic's Literal[1], which the one-pass
    paths validate with, also takes `true` and `1.0` (1 == True == 1.0) and a missing
    version (its default), so those paths take only payloads that begin `{"v":1,` and
    name the version once; the others go through `_load`, which refuses them."""
    for v in (True, 1.0, None):
        CASES["decode_message"] += 1
        status = json.loads(_status_json())
        status = status | {"v": v} if v is not None else _without_v(status)
        with pytest.raises(WireError, match="unsupported wire version"):
            decode_message(json.dumps(status, separators=(",", ":")).encode())
        for model, example in MODEL_EXAMPLES.items():
            CASES[f"decode({model.__name__})"] += 1
            obj = json.loads(encode(example))
            obj = obj | {"v": v} if v is not None else _without_v(obj)
            for data in (json.dumps(obj).encode(), json.dumps(obj, separators=(",", ":")).encode()):
                with pytest.raises(WireError, match="unsupported wire version"):
                    decode(model, data)
    # a second version after the first: the last one counts, and it is not 1
    doubled = encode(next(iter(MODEL_EXAMPLES.values())))[:-1] + b',"v":true}'
    with pytest.raises(WireError, match="unsupported wire version"):
        decode(next(iter(MODEL_EXAMPLES)), doubled)


def _reason(data: bytes) -> str:
    try:
        decode_message(data)
    except WireError as exc:
        return str(exc)
    return "accepted"


def test_a_large_valid_package_is_not_refused_by_the_guard() -> None:
    """The guard refuses nothing mrcf sends: a package of MAX_TASKS tasks, with brackets,
    quotes and backslashes in its strings, decodes."""
    tasks = [
        {"id": f"t{i}", "kind": 'k[{"\\', "reqcap": ["c"], "reqno": 1, "location": [i, 0]}
        | {"work": 1, "hard_deps": [f"t{i - 1}"] if i else []}
        for i in range(MAX_TASKS)
    ]
    package = MissionPackage(
        mission_id="big", mission={"name": "]]]}}}", "tasks": tasks}, roster=ROSTER, tick_s=0.1
    )
    data = encode(package)
    assert MAX_PAYLOAD < len(data) <= MAX_PACKAGE
    assert decode(MissionPackage, data) == package
    assert parse_mission(decode(MissionPackage, data).mission).tasks[-1].id == f"t{MAX_TASKS - 1}"


# --------------------------------------------------------------------- generated structures


class Raw(str):
    """JSON text inserted as it is (a number Python's json would refuse to write)."""


_ALPHABET = st.sampled_from('ab[]{}"\\:,\x00\x7fé€😀') | st.characters(
    min_codepoint=0xD800, max_codepoint=0xDFFF
)
_scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=10**18, max_value=10**40)
    | st.floats()
    | st.text(_ALPHABET, max_size=8)
    | st.from_regex(r"\A[a-z][a-z0-9_.-]{0,8}\Z")
    | st.sampled_from(
        [Raw("1e999999"), Raw("-1e400"), Raw("9" * 4400), Raw("1" * 4300), Raw("-0"), Raw("1E5")]
    )
)
_FIELD_NAMES = sorted(
    {name for model in WIRE_MODELS for name in model.model_fields} | {"kind", "v"}
)
JSONISH = st.recursive(
    _scalars,
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(st.text(_ALPHABET, max_size=5) | st.sampled_from(_FIELD_NAMES), inner)
    ),
    max_leaves=12,
)


def dump(value: object, ascii_only: bool = True) -> bytes:
    """`value` as JSON text, NaN, lone surrogates and Raw numbers included; non-ASCII as
    escapes (`ascii_only`) or as UTF-8 (lone surrogates then as invalid UTF-8)."""
    return _dump(value, ascii_only).encode("utf-8", "surrogatepass")


def _dump(value: object, ascii_only: bool) -> str:
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, dict):
        items = (f"{_dump(str(k), ascii_only)}:{_dump(v, ascii_only)}" for k, v in value.items())
        return "{" + ",".join(items) + "}"
    if isinstance(value, list | tuple):
        return "[" + ",".join(_dump(v, ascii_only) for v in value) + "]"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**4000:
        return str(value)  # pragma: no cover - the strategies stay below
    return json.dumps(value, ensure_ascii=ascii_only)


def nest(depth: int, inner: object, key: str = "a") -> object:
    """`inner` wrapped in `depth` arrays and objects, alternating."""
    for i in range(depth):
        inner = [inner] if i % 2 else {key: inner}
    return inner


def json_depth(value: object) -> int:
    """How deep arrays and objects nest in `value` (a scalar: 0), without recursion."""
    best, stack = 0, [(value, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            depth += 1
            best = max(best, depth)
            stack.extend((child, depth) for child in _children(node))
    return best


def _children(node: dict[Any, Any] | list[Any]) -> list[Any]:
    return list(node.values()) if isinstance(node, dict) else node


@st.composite
def envelopes(draw: st.DrawFn) -> bytes:
    """A JSON object that looks like a message (version, kind, known field names) with
    generated values, some wrapped deep."""
    obj: dict[str, Any] = {"v": draw(st.sampled_from([1, 1, 1, 0, 2, "1", True, None]))}
    if draw(st.booleans()):
        obj["kind"] = draw(st.sampled_from([*wire._MODELS, "nope"]))
    for name in draw(st.lists(st.sampled_from(_FIELD_NAMES), max_size=6)):
        value: object = draw(JSONISH)
        if draw(st.integers(0, 9)) == 0:
            value = nest(draw(st.integers(20, 120)), value)
        obj[name] = value
    return dump(obj, ascii_only=draw(st.booleans()))


@settings(FUZZ, max_examples=400)
@given(st.binary(max_size=3000))
def test_arbitrary_bytes_are_refused_with_a_wire_error(data: bytes) -> None:
    for label, fn in DECODERS:
        CASES[label] += 1
        refused(fn, data)


@settings(FUZZ, max_examples=400)
@given(JSONISH, st.booleans())
def test_generated_json_is_refused_or_valid_never_a_crash(value: object, ascii_only: bool) -> None:
    data = dump(value, ascii_only)
    for label, fn in DECODERS:
        CASES[label] += 1
        refused(fn, data)


@settings(FUZZ, max_examples=300)
@given(envelopes())
def test_message_like_objects_are_refused_or_valid_never_a_crash(data: bytes) -> None:
    for label, fn in DECODERS:
        CASES[label] += 1
        refused(fn, data)


_INSERTS = st.sampled_from(
    [
        *(b"[", b"]" * 40, b"[" * 300, b"{", b'{"a":' * 40, b'"', b"\\", b"\\u", b"\\ud800"),
        *(b"\xff", b"NaN", b"-Infinity", b"1e999", b"9" * 4400, b"null", b",", b":", b"\x00"),
    ]
) | st.binary(min_size=1, max_size=8)


@st.composite
def mutated(draw: st.DrawFn, valid: list[bytes]) -> bytes:
    """One of `valid`, with a few bytes replaced, inserted, deleted or repeated."""
    data = bytearray(draw(st.sampled_from(valid)))
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(data)))
        op = draw(st.sampled_from(["insert", "replace", "delete", "repeat"]))
        if op == "insert":
            data[at:at] = draw(_INSERTS)
        elif op == "replace" and at < len(data):
            data[at] = draw(st.integers(0, 255))
        elif op == "delete":
            del data[at : at + draw(st.integers(1, 8))]
        else:
            data[at:at] = data[at : at + draw(st.integers(1, 40))] * draw(st.integers(1, 30))
    return bytes(data)


@st.composite
def json_mutated(draw: st.DrawFn, valid: list[bytes]) -> bytes:
    """One of `valid`, one of its fields (at any depth) given a generated value, or dropped."""
    obj = json.loads(draw(st.sampled_from(valid)))
    node = obj
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        if not keys:
            break
        key = draw(st.sampled_from(keys))
        child = node[key]
        if isinstance(child, dict | list) and child and draw(st.booleans()):
            node = child
            continue
        if isinstance(node, dict) and draw(st.integers(0, 4)) == 0:
            del node[key]
        else:
            node[key] = draw(JSONISH)
        break
    return dump(obj, ascii_only=draw(st.booleans()))


VALID_MESSAGES = [encode_message(m) for m in CORE_EXAMPLES]
VALID_PAYLOADS = [encode(m) for m in MODEL_EXAMPLES.values()]


@settings(FUZZ, max_examples=1000)
@given(mutated(VALID_MESSAGES) | json_mutated(VALID_MESSAGES))
def test_mutated_messages_are_refused_or_valid_never_a_crash(data: bytes) -> None:
    CASES["decode_message"] += 1
    refused(decode_message, data)


@settings(FUZZ, max_examples=600)
@given(mutated(VALID_PAYLOADS) | json_mutated(VALID_PAYLOADS))
def test_mutated_payloads_are_refused_or_valid_never_a_crash(data: bytes) -> None:
    for label, fn in DECODERS[1:]:
        CASES[label] += 1
        refused(fn, data)


# --------------------------------------------------------------------- round trips

_ID_CHARS = "abcXYZ019_.-"
ids = st.builds(
    str.__add__, st.sampled_from("aZ7"), st.text(st.sampled_from(_ID_CHARS), max_size=15)
)
maybe_ids = st.none() | ids
finite = st.floats(allow_nan=False, allow_infinity=False)
steps = st.integers(-(10**9), 10**12)
id_sets = st.frozensets(ids, max_size=12)
id_tuples = st.lists(ids, max_size=6).map(tuple)


@st.composite
def awards(draw: st.DrawFn) -> core.Award:
    pairs = draw(st.lists(st.tuples(ids, finite), min_size=1, max_size=8))
    return core.Award(
        draw(ids),
        draw(ids),
        tuple(p[0] for p in pairs),
        tuple(p[1] for p in pairs),
        draw(maybe_ids),
    )


CORE_MESSAGES = st.one_of(
    st.builds(core.Offer, ids, ids, steps, maybe_ids),
    st.builds(core.Bid, ids, maybe_ids, ids, finite),
    st.builds(
        core.Warning,
        ids,
        maybe_ids,
        ids,
        st.sampled_from(["achieved", "executing", "auctioned"]),
        maybe_ids,
    ),
    st.builds(core.Cancel, ids, ids, maybe_ids),
    awards(),
    st.builds(core.Accept, ids, maybe_ids, ids, finite),
    st.builds(core.Join, ids, maybe_ids, ids, finite),
    st.builds(core.Release, ids, maybe_ids, ids),
    st.builds(core.Leave, ids, maybe_ids, ids),
    st.builds(core.Achieved, ids, ids, maybe_ids),
    st.builds(core.Terminate, ids, ids, maybe_ids),
    st.builds(
        core.Status,
        src=ids,
        role=st.sampled_from([None, "auctioneer", "leader", "member"]),
        task=maybe_ids,
        leader=maybe_ids,
        cost=finite,
        at_site=st.booleans(),
        healthy=st.booleans(),
        position=st.tuples(finite, finite),
        achieved=id_sets,
        started=id_sets,
        progress=st.integers(0, 10**15),
        members=id_tuples,
        maxcost=finite,
        released=id_tuples,
        dst=maybe_ids,
    ),
)


@settings(FUZZ, max_examples=600)
@given(CORE_MESSAGES)
def test_every_core_message_encodes_and_decodes_to_itself(msg: core.Message) -> None:
    CASES["decode_message (round trip)"] += 1
    data = encode_message(msg)
    assert decode_message(data) == msg


@pytest.mark.parametrize("model", list(MODEL_EXAMPLES), ids=lambda m: m.__name__)
def test_every_model_example_encodes_and_decodes_to_itself(model: type[WireModel]) -> None:
    example = MODEL_EXAMPLES[model]
    assert decode(model, encode(example)) == example


# --------------------------------------------------------------------- the guard itself

_SHAPE_TEXT = st.text(st.sampled_from('ab[]{}"\\/é'), max_size=6)
_SHAPE_TREES = st.recursive(
    st.none() | st.integers() | _SHAPE_TEXT,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_SHAPE_TEXT, inner, max_size=3),
    max_leaves=12,
)


@settings(FUZZ, max_examples=800)
@given(_SHAPE_TREES, st.integers(0, 45), _SHAPE_TEXT, st.booleans())
def test_check_shape_refuses_exactly_the_json_nested_deeper_than_max_depth(
    tree: object, extra: int, key: str, ascii_only: bool
) -> None:
    """On valid JSON (strings full of brackets, quotes and backslashes), the byte scan
    agrees with the depth of the structure it encodes."""
    value = nest(extra, tree, key)
    data = json.dumps(value, ensure_ascii=ascii_only).encode()
    CASES["check_shape (against the true depth)"] += 1
    deep = json_depth(value) > wire.MAX_DEPTH
    assert refused(wire.check_shape, data) == deep, (json_depth(value), data[:200])


def test_check_shape_counts_what_pydantic_would_parse() -> None:
    assert not refused(wire.check_shape, json.dumps(nest(32, 0)).encode())
    assert refused(wire.check_shape, json.dumps(nest(33, 0)).encode())
    # brackets and escaped quotes inside strings are not structure ...
    assert not refused(wire.check_shape, json.dumps(["[" * 100, '\\"[' * 100]).encode())
    # ... nor do string closers hide real depth
    assert refused(wire.check_shape, b'["]"' * 40 + b'"["]' * 40)
    assert refused(wire.check_shape, b'[ "\\\\" ' * 40 + b"]" * 40)
    assert refused(lambda data: wire.check_shape(data, limit=10), b"x" * 11)


# --------------------------------------------------------------------- parse_mission


@st.composite
def hostile_missions(draw: st.DrawFn) -> object:
    """A mission dict (as a decoded package carries it) with a field replaced by anything."""
    mission = json.loads(json.dumps(MISSION))
    if draw(st.booleans()):
        mission["team"] = [r.model_dump(exclude={"v"}) for r in ROSTER]
    node: Any = mission
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        key = draw(st.sampled_from(keys))
        child = node[key]
        if isinstance(child, dict | list) and child and draw(st.booleans()):
            node = child
            continue
        node[key] = draw(JSONISH | st.sampled_from([math.nan, math.inf, -(10**4299), 10**4299]))
        break
    return draw(st.sampled_from([mission, mission, mission, [mission], None, "m", 1]))


@settings(FUZZ, max_examples=400)
@given(hostile_missions())
def test_parse_mission_raises_nothing_but_mission_error(data: object) -> None:
    CASES["parse_mission"] += 1
    with contextlib.suppress(MissionError):
        parse_mission(data)


def test_parse_mission_on_the_corpus_of_missions() -> None:
    corpus: list[object] = [
        {},
        {"name": "m", "tasks": []},
        {"name": "m", "tasks": [{}] * 5000},
        {"name": "m", "tasks": [MISSION["tasks"][0] | {"hard_deps": ["scan"]}]},
        {"name": "m", "tasks": MISSION["tasks"], "team": []},
        {"name": "m", "tasks": MISSION["tasks"], "params": {"x": math.nan}},
        {"name": "m", "tasks": [MISSION["tasks"][0] | {"reqno": 10**4299}]},
        {"name": "m", "tasks": [MISSION["tasks"][0] | {"location": [1e308, -1e308]}]},
        {"name": "\ud800", "tasks": MISSION["tasks"]},
        {"name": "m", "tasks": [MISSION["tasks"][0] | {"id": "{x}"}]},
        nest(32, MISSION),
        {"name": nest(30, "m"), "tasks": nest(30, [1])},
    ]
    for data in corpus:
        CASES["parse_mission"] += 1
        with contextlib.suppress(MissionError):
            parse_mission(data)


# --------------------------------------------------------------------- the hot path, timed


def main(argv: list[str] | None = None) -> int:
    """`python -m tests.test_wire_fuzz [COMMIT]`: decode_message on a typical Status with
    the working tree's services/protocol/wire.py against the one of COMMIT (default 3a82ad3, before
    the depth guard), alternating in one process, best of 400 rounds of 500 calls each."""
    import importlib.util
    import subprocess
    import sys
    import tempfile
    import timeit
    from functools import partial
    from pathlib import Path

    commit = (argv if argv is not None else sys.argv[1:])[:1] or ["3a82ad3"]
    source = subprocess.run(
        ["git", "show", f"{commit[0]}:services/protocol/wire.py"],
        capture_output=True,
        check=True,
        cwd=Path(__file__).parent,
    ).stdout
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "wire_before.py"
        path.write_bytes(source)
        spec = importlib.util.spec_from_file_location("wire_before", path)
        assert spec is not None and spec.loader is not None
        before = importlib.util.module_from_spec(spec)
        sys.modules["wire_before"] = before
        spec.loader.exec_module(before)
    data = encode_message(STATUS)
    assert before.decode_message(data) == decode_message(data) == STATUS
    best = {"before": math.inf, "after": math.inf}
    calls: dict[str, Callable[[bytes], object]] = {
        "before": before.decode_message,
        "after": decode_message,
    }
    for _ in range(400):
        for name, fn in calls.items():
            best[name] = min(best[name], timeit.timeit(partial(fn, data), number=500) / 500)
    print(
        f"decode_message, a Status of {len(data)} bytes: before ({commit[0]})"
        f" {best['before'] * 1e6:.2f} us, after {best['after'] * 1e6:.2f} us,"
        f" ratio {best['after'] / best['before']:.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
