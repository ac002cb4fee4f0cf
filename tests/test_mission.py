"""Tests of the mission file model (services/protocol/mission.py) and of the shipped missions.

The shipped missions must load and validate and have the promised shape and robustness:
construction-9 (the paper's domain) stays staffable after any 2 robot failures, warehouse-5
after any 1. Each rejection rule is exercised twice: through `Mission.model_validate` (what a
FastAPI endpoint turns into a 422) and through `load_mission` on a file (what the CLI shows);
both messages must name the offending task (or robot) and the reason.
"""

from __future__ import annotations

import copy
import itertools
import json
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from robot_agent.core import model as core
from services.protocol.mission import (
    MAX_ERRORS,
    Mission,
    MissionError,
    load_mission,
    parse_mission,
    staffable_after_failures,
    validate_file,
)

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
CONSTRUCTION = MISSIONS / "construction-9.json"
WAREHOUSE = MISSIONS / "warehouse-5.json"


def task(tid: str, **kw: Any) -> dict[str, Any]:
    t: dict[str, Any] = {
        "id": tid,
        "kind": "push",
        "reqcap": ["push"],
        "reqno": 1,
        "location": [0, 0],
        "work": 3,
    }
    t.update(kw)
    return t


def robot(rid: str, *caps: str) -> dict[str, Any]:
    return {"id": rid, "capabilities": list(caps), "speed": 1.0, "start": [0, 0]}


def mission(*tasks: dict[str, Any], team: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {"name": "t", "tasks": list(tasks)}
    if team is not None:
        doc["team"] = team
    return doc


TEAM = [robot("r1", "push", "sense"), robot("r2", "push"), robot("r3", "push", "heavy")]


# ---------------------------------------------------------------- shipped missions


@pytest.mark.parametrize("path", [CONSTRUCTION, WAREHOUSE], ids=lambda p: p.stem)
def test_shipped_mission_loads_and_validates(path: Path) -> None:
    assert validate_file(path) == []
    m = load_mission(path)
    assert m.name == path.stem
    assert m.team is not None
    spec = m.to_spec()
    assert [t.id for t in spec.tasks] == [t.id for t in m.tasks]
    assert staffable_after_failures(spec, 0) == []


def test_construction_9_team() -> None:
    spec = load_mission(CONSTRUCTION).to_spec()
    caps = {r.id: (r.capabilities, r.speed) for r in spec.team}
    sense_push = (frozenset({"sense", "push"}), 1.5)
    push = (frozenset({"push"}), 1.0)
    heavy = (frozenset({"push", "heavy"}), 0.8)
    assert caps == {
        "r1": sense_push,
        "r2": sense_push,
        "r3": sense_push,
        "r4": push,
        "r5": push,
        "r6": heavy,
        "r7": heavy,
        "r8": heavy,
        "r9": heavy,
    }
    for r in spec.team:  # starts on the edges of the 100 x 100 world
        x, y = r.start
        assert 0 <= x <= 100 and 0 <= y <= 100
        assert min(x, y, 100 - x, 100 - y) <= 5, r.id


def test_construction_9_tasks() -> None:
    spec = load_mission(CONSTRUCTION).to_spec()
    assert len(spec.tasks) >= 14
    shapes = Counter((t.kind, t.reqcap, t.reqno) for t in spec.tasks)
    assert shapes[("find", frozenset({"sense"}), 1)] >= 3
    for n in (1, 2, 3):
        assert shapes[("push", frozenset({"push"}), n)] >= 1, n
    assert shapes[("push_heavy", frozenset({"push", "heavy"}), 2)] >= 2
    assert sum(shapes.values()) == len(spec.tasks)
    assert {t.kind for t in spec.tasks} == {"find", "push", "push_heavy"}
    for t in spec.tasks:
        assert 4 <= t.work <= 12, t.id
        assert all(0 <= c <= 100 for c in t.location), t.id
        if t.kind != "find":  # each push hard-depends on the find of its object
            finds = [d for d in t.hard_deps if spec.task(d).kind == "find"]
            assert finds == ["find_" + t.id.removeprefix("push_")[0]], t.id
    assert any(t.soft_deps for t in spec.tasks)
    # finds, then three layers of pushes, each hard-depending on every push of the one below
    layer: dict[str, int] = {}
    for t in spec.tasks:  # file order is a topological order of the hard deps
        layer[t.id] = 1 + max((layer[d] for d in t.hard_deps), default=-1)
    for t in spec.tasks:
        below = {u.id for u in spec.tasks if u.kind != "find" and layer[u.id] == layer[t.id] - 1}
        if layer[t.id] >= 2:
            assert below <= set(t.hard_deps), t.id
        for d in t.soft_deps:  # soft deps tie parts of one layer
            assert layer[d] == layer[t.id], t.id
    assert Counter(layer.values()) == {0: 4, 1: 3, 2: 4, 3: 5}


def test_construction_9_survives_any_two_failures() -> None:
    spec = load_mission(CONSTRUCTION).to_spec()
    assert staffable_after_failures(spec, 2) == []
    assert staffable_after_failures(spec, 3) != []  # 3 heavy robots lost: no heavy push


def test_warehouse_5_shape_and_robustness() -> None:
    spec = load_mission(WAREHOUSE).to_spec()
    assert len(spec.team) == 5
    assert len({r.capabilities for r in spec.team}) >= 4
    assert 25 <= len(spec.tasks) <= 35
    reqnos = Counter(t.reqno for t in spec.tasks)
    assert reqnos[3] == 1 and reqnos[2] >= 2 and set(reqnos) == {1, 2, 3}
    assert staffable_after_failures(spec, 1) == []
    roots = [t for t in spec.tasks if not t.hard_deps and not t.soft_deps]
    assert len(roots) >= 6  # wide
    depth: dict[str, int] = {}
    for t in spec.tasks:  # file order is a topological order
        depth[t.id] = 1 + max((depth[d] for d in t.hard_deps), default=-1)
    assert max(depth.values()) == 2  # shallow: 3 levels of hard dependencies


# ---------------------------------------------------------------- rejections

REJECTIONS: dict[str, tuple[dict[str, Any], list[str]]] = {
    "cycle": (
        mission(
            task("a", hard_deps=["c"]),
            task("b", hard_deps=["a"]),
            task("c", soft_deps=["b"]),
            task("d"),
        ),
        ["'a'", "dependency cycle", "a -> c -> b -> a"],
    ),
    "self_dependency": (
        mission(task("a"), task("b", soft_deps=["b"])),
        ["'b'", "dependency cycle", "b -> b"],
    ),
    "unknown_hard_dep": (
        mission(task("a"), task("b", hard_deps=["a", "ghost"])),
        ["'b'", "unknown hard dependency 'ghost'"],
    ),
    "unknown_soft_dep": (
        mission(task("a", soft_deps=["ghost"])),
        ["'a'", "unknown soft dependency 'ghost'"],
    ),
    "duplicate_task_id": (
        mission(task("a"), task("b"), task("a")),
        ["'a'", "duplicate task id"],
    ),
    "duplicate_robot_id": (
        mission(task("a"), team=[robot("r1", "push"), robot("r1", "push")]),
        ["'r1'", "duplicate robot id"],
    ),
    "reqno_zero": (
        mission(task("a"), task("push_b2", reqno=0)),
        ["'push_b2'", "reqno must be >= 1"],
    ),
    "work_zero": (
        mission(task("a", work=0)),
        ["'a'", "work must be >= 1"],
    ),
    "unstaffable": (
        mission(task("a"), task("lift", reqcap=["push", "heavy"], reqno=2), team=TEAM),
        ["'lift'", "cannot be staffed", "needs 2 robot(s)", "[heavy, push]", "has 1 (r3)"],
    ),
    "extra_field": (
        mission(task("a"), task("b", colour="red")),
        ["'b'", "colour", "Extra inputs are not permitted"],
    ),
    "string_number": (
        mission(task("a", reqno="2")),
        ["'a'", "reqno", "valid integer"],
    ),
    "empty_tasks": (mission(), ["tasks", "at least 1"]),
    "bad_speed": (
        mission(task("a"), team=[{**robot("r1", "push"), "speed": 0}]),
        ["'r1'", "speed", "greater than 0"],
    ),
}


@pytest.mark.parametrize("case", list(REJECTIONS))
def test_rejection_validation_error(case: str) -> None:
    doc, needles = REJECTIONS[case]
    with pytest.raises(ValidationError) as exc:
        Mission.model_validate(copy.deepcopy(doc))
    text = str(exc.value)
    for needle in needles:
        if needle.startswith("'") and case in ("extra_field", "string_number", "bad_speed"):
            continue  # pydantic's own messages give the location, the id comes from formatting
        assert needle in text, (needle, text)


@pytest.mark.parametrize("case", list(REJECTIONS))
def test_rejection_mission_error(case: str, tmp_path: Path) -> None:
    doc, needles = REJECTIONS[case]
    path = tmp_path / "m.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(MissionError) as exc:
        load_mission(path)
    assert exc.value.errors and exc.value.source == str(path)
    text = str(exc.value)
    assert str(path) in text
    for needle in needles:
        assert needle in text, (needle, text)
    assert validate_file(path) == exc.value.errors


def test_errors_locate_the_field() -> None:
    with pytest.raises(MissionError) as exc:
        parse_mission(mission(task("a"), task("b"), task("push_b2", reqno=0, work="x")))
    assert exc.value.errors == [
        "tasks[2].reqno: task 'push_b2': reqno must be >= 1 (robots that must execute together),"
        " got 0",
        "tasks[2] (id 'push_b2').work: Input should be a valid integer",
    ]
    with pytest.raises(MissionError) as exc:
        parse_mission(mission(task("a"), task("b", hard_deps=["a", "zz"])))
    assert exc.value.errors == ["tasks[1].hard_deps[1]: task 'b' has unknown hard dependency 'zz'"]


def test_validation_error_locations() -> None:
    doc = mission(
        task("a", hard_deps=["b"]), task("b", hard_deps=["a"]), task("c", soft_deps=["x"])
    )
    with pytest.raises(ValidationError) as exc:
        Mission.model_validate(doc)
    assert [(e["type"], e["loc"]) for e in exc.value.errors()] == [
        ("unknown_dependency", ("tasks", 2, "soft_deps", 0)),
        ("dependency_cycle", ("tasks", 0)),
    ]


def test_all_problems_reported_together() -> None:
    doc = mission(
        task("a", hard_deps=["b"]),
        task("b", hard_deps=["a"]),
        task("a", reqcap=["fly"]),
        team=TEAM,
    )
    with pytest.raises(MissionError) as exc:
        parse_mission(doc)
    kinds = " | ".join(exc.value.errors)
    assert "duplicate task id 'a'" in kinds
    assert "dependency cycle" in kinds
    assert "cannot be staffed" in kinds


def test_staffing_not_checked_without_team() -> None:
    m = parse_mission(mission(task("a", reqcap=["fly"], reqno=5)))
    assert m.team is None
    with pytest.raises(MissionError, match="no team"):
        m.to_spec()


def test_bad_json_reports_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{\n  "name": "x",\n  "tasks": [}\n')
    with pytest.raises(MissionError) as exc:
        load_mission(path)
    (msg,) = exc.value.errors
    assert msg.startswith("not valid JSON:")
    assert "line 3 column 13" in msg


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('{"name": "x", "name": "y", "tasks": []}', "duplicate key 'name'"),
        ('{"name": "x", "tasks": [], "params": {"a": NaN}}', "NaN is not valid JSON"),
    ],
)
def test_json_pitfalls_rejected(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "m.json"
    path.write_text(text)
    assert any(needle in e for e in validate_file(path))


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.json"
    with pytest.raises(MissionError) as exc:
        load_mission(path)
    assert exc.value.errors == [f"mission file not found: {path}"]
    assert validate_file(path) == exc.value.errors
    assert validate_file(tmp_path) != []  # a directory


def test_not_an_object(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    path.write_text("[1, 2]")
    (msg,) = validate_file(path)
    assert msg.startswith("mission: ")


def test_json_schema_for_the_api() -> None:
    schema = Mission.model_json_schema()
    task_schema = schema["$defs"]["Task"]
    assert task_schema["properties"]["reqno"]["minimum"] == 1
    assert task_schema["additionalProperties"] is False
    assert set(task_schema["required"]) == {"id", "kind", "reqcap", "reqno", "location", "work"}


# ---------------------------------------------------------------- conversion


def test_to_spec_round_trip() -> None:
    doc = mission(
        task("find", kind="find", reqcap=["sense"], location=[1, 2.5], work=4),
        task(
            "lift",
            reqcap=["push", "heavy", "push"],
            reqno=2,
            hard_deps=["find"],
            soft_deps=["find"],
            deadline=90,
            priority=3,
        ),
        team=[*TEAM, robot("r4", "push", "heavy")],
    )
    doc["params"] = {"loss": 0.2, "max_steps": 500}
    spec = parse_mission(doc).to_spec()
    assert spec == core.MissionSpec(
        name="t",
        tasks=(
            core.Task("find", "find", frozenset({"sense"}), 1, (1.0, 2.5), 4),
            core.Task(
                "lift",
                "push",
                frozenset({"push", "heavy"}),
                2,
                (0.0, 0.0),
                3,
                hard_deps=("find",),
                soft_deps=("find",),
                deadline=90,
                priority=3,
            ),
        ),
        team=(
            core.RobotSpec("r1", frozenset({"push", "sense"}), 1.0, (0.0, 0.0)),
            core.RobotSpec("r2", frozenset({"push"}), 1.0, (0.0, 0.0)),
            core.RobotSpec("r3", frozenset({"push", "heavy"}), 1.0, (0.0, 0.0)),
            core.RobotSpec("r4", frozenset({"push", "heavy"}), 1.0, (0.0, 0.0)),
        ),
        params={"loss": 0.2, "max_steps": 500.0},
    )
    t = spec.task("lift")
    assert isinstance(t.reqcap, frozenset) and isinstance(t.hard_deps, tuple)
    assert isinstance(t.soft_deps, tuple) and isinstance(t.location, tuple)
    assert all(isinstance(c, float) for c in (*t.location, *spec.robot("r1").start))
    assert isinstance(spec.robot("r1").capabilities, frozenset)
    assert isinstance(spec.robot("r1").speed, float)
    assert spec.robot("r3").can_do(t) and not spec.robot("r1").can_do(t)


def test_to_spec_with_live_team() -> None:
    m = parse_mission(mission(task("a", reqno=2)))
    live = (
        core.RobotSpec("x", frozenset({"push"}), 1.0, (0.0, 0.0)),
        core.RobotSpec("y", frozenset({"push"}), 1.0, (1.0, 0.0)),
    )
    assert m.to_spec(team=live).team == live
    with pytest.raises(MissionError, match="'a' cannot be staffed"):
        m.to_spec(team=live[:1])
    with pytest.raises(MissionError, match="duplicate robot id 'x'"):
        m.to_spec(team=(live[0], live[0]))


def test_params_strategy_reaches_the_spec_and_the_other_params_stay_numbers() -> None:
    doc = mission(task("a"), team=TEAM)
    assert parse_mission(doc).to_spec().strategy is None  # the drivers' default
    for name in core.STRATEGIES:
        m = parse_mission(doc | {"params": {"strategy": name, "loss": 0.2}})
        spec = m.to_spec()
        assert spec.strategy == name and spec.params == {"loss": 0.2}
        # what the commander distributes keeps it, for the agents
        assert m.model_dump(mode="json", exclude_none=True)["params"]["strategy"] == name
        assert m.to_spec(team=spec.team).strategy == name
    assert "strategy" not in parse_mission(doc).model_dump(mode="json", exclude_none=True)["params"]


@pytest.mark.parametrize("bad", ["greedy", "PLAN", "", 1, True, ["plan"]])
def test_a_bad_params_strategy_is_an_error_naming_the_field(bad: object) -> None:
    doc = mission(task("a"), team=TEAM) | {"params": {"strategy": bad}}
    with pytest.raises(ValidationError) as exc:
        Mission.model_validate(doc)
    (err,) = exc.value.errors()
    assert err["loc"] == ("params", "strategy")
    with pytest.raises(MissionError) as mexc:
        parse_mission(doc)
    (line,) = mexc.value.errors
    assert line.startswith("params.strategy: ") and "'plan' or 'paper'" in line
    # the other params are numbers: a string there is still an error
    with pytest.raises(MissionError, match=r"params\.loss: Input should be a valid number"):
        parse_mission(mission(task("a")) | {"params": {"loss": "plan"}})


# ---------------------------------------------------------------- robustness


def _brute_force_fragile(spec: core.MissionSpec, k: int) -> set[str]:
    fragile = set()
    for dead in itertools.combinations([r.id for r in spec.team], min(k, len(spec.team))):
        alive = [r for r in spec.team if r.id not in dead]
        for t in spec.tasks:
            if sum(r.can_do(t) for r in alive) < t.reqno:
                fragile.add(t.id)
    return fragile


SMALL = parse_mission(
    mission(
        task("any"),
        task("pair", reqno=2),
        task("heavy", reqcap=["push", "heavy"]),
        task("sense", reqcap=["sense"]),
        team=[*TEAM, robot("r4", "push", "heavy")],
    )
).to_spec()


@pytest.mark.parametrize("k", [0, 1, 2, 3, 4, 5])
def test_staffable_after_failures_matches_brute_force(k: int) -> None:
    problems = staffable_after_failures(SMALL, k)
    named = {p.split("'")[1] for p in problems}
    assert named == _brute_force_fragile(SMALL, k)


def test_staffable_after_failures_names_fatal_robots() -> None:
    assert staffable_after_failures(SMALL, 0) == []
    (p,) = staffable_after_failures(SMALL, 1)
    assert p.startswith("task 'sense' (needs 1 robot(s) with [sense]; 1 qualify: r1)")
    assert p.endswith("after 1 failure(s) that include {r1}")
    heavy = [p for p in staffable_after_failures(SMALL, 2) if p.startswith("task 'heavy'")]
    assert heavy == [
        "task 'heavy' (needs 1 robot(s) with [heavy, push]; 2 qualify: r3, r4) is unstaffable"
        " after 2 failure(s) that include {r3, r4}"
    ]


def test_staffable_after_failures_unstaffable_spec() -> None:
    spec = core.MissionSpec(
        "hand-built",
        (core.Task("fly", "fly", frozenset({"wings"}), 1, (0.0, 0.0), 1),),
        (core.RobotSpec("r1", frozenset({"push"}), 1.0, (0.0, 0.0)),),
    )
    for k in (0, 1, 2):
        (p,) = staffable_after_failures(spec, k)
        assert p == (
            "task 'fly' (needs 1 robot(s) with [wings]; 0 qualify: none) is unstaffable even"
            " with no failures"
        )
    with pytest.raises(ValueError):
        staffable_after_failures(spec, -1)


# ---------------------------------------------------------------- joint-skill staffing


def _joint(reqno: int, *skills: str) -> dict[str, Any]:
    return task("j", reqcap=[], reqno=reqno, jointcap=list(skills))


JOINT_TEAM = [robot("a", "weld"), robot("b", "lift"), robot("c", "weld", "scan")]


def test_joint_skill_task_nobody_holds_is_unstaffable_with_its_location() -> None:
    with pytest.raises(ValidationError) as exc:
        Mission.model_validate(mission(_joint(2, "weld", "fly"), team=JOINT_TEAM))
    (err,) = exc.value.errors()
    assert err["type"] == "unstaffable" and err["loc"] == ("tasks", 0, "reqno")
    assert "no robot holds [fly]" in err["msg"]


def test_joint_skills_held_but_not_by_reqno_robots_together() -> None:
    # one skill each: weld + lift + scan takes all three robots, not two
    team = [robot("a", "weld"), robot("b", "lift"), robot("c", "scan")]
    with pytest.raises(MissionError, match="no 2 of them hold all of it together"):
        parse_mission(mission(_joint(2, "weld", "lift", "scan"), team=team))
    assert parse_mission(mission(_joint(3, "weld", "lift", "scan"), team=team)).team


def test_joint_skill_staffing_after_failures_counts_cover() -> None:
    spec = parse_mission(mission(_joint(2, "weld", "lift"), team=JOINT_TEAM)).to_spec()
    assert staffable_after_failures(spec, 0) == []
    (line,) = staffable_after_failures(spec, 1)
    assert "together [lift, weld]" in line and "{b}" in line  # b alone holds lift


def test_a_mission_with_thousands_of_problems_reports_the_first_hundred() -> None:
    """80,000 unknown dependencies: refused at once, with MAX_ERRORS lines, not 80,000."""
    task = {"id": "t0", "kind": "k", "reqcap": ["a"], "reqno": 1, "location": [0, 0]}
    unknown = [f"u{i}" for i in range(80000)]
    body = {"name": "x", "tasks": [task | {"work": 1, "hard_deps": unknown}]}
    with pytest.raises(MissionError) as info:
        parse_mission(body)
    assert len(info.value.errors) == MAX_ERRORS
    bad = [task | {"id": f"t{i}", "work": 0} for i in range(300)]
    with pytest.raises(MissionError) as info:
        parse_mission({"name": "x", "tasks": bad})
    assert len(info.value.errors) == MAX_ERRORS + 1
    assert info.value.errors[0] == f"mission: 300 problems; the first {MAX_ERRORS} follow"


def test_names_are_bounded() -> None:
    task = {"id": "t0", "kind": "k" * 129, "reqcap": ["a"], "reqno": 1, "location": [0, 0]}
    with pytest.raises(MissionError, match="kind"):
        parse_mission({"name": "x", "tasks": [task | {"work": 1}]})
