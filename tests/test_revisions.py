"""Missions that change (mission_commander/revisions.py, the world's `WorldModel.revise`,
the validator's `cancel`), without a fabric:

1. Added tasks are validated with the whole mission; every problem of an added task is
   at `body.tasks.K...` (K its index in the request), and nothing is applied: the body
   given back is the only change. An added task arrives no earlier than the step it was
   accepted at. A hard dependency on a cancelled task is refused.
2. Cancelling needs a task not started that no live task depends on hard (409 naming
   them); a cancelled task leaves the distributed mission, and soft dependencies on it go.
3. A change of priority or deadline is validated (422 naming the field).
4. The world takes only a newer version; a cancelled task counts no work and is not
   needed for completion, and its `cancel` and the arrivals' `release` events are logged.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from mission_commander.errors import MissionConflict, UnknownTask, UploadRejected
from mission_commander.lifecycle import MissionRecord, distributed_mission
from mission_commander.revisions import add_tasks, cancel, patch
from services.lab.validator import validate
from services.protocol.mission import Mission, parse_mission
from services.protocol.wire import Effort, MissionPackage, RosterEntry
from services.world import WorldModel

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "construction-9.json"


def _body() -> tuple[dict[str, Any], list[RosterEntry]]:
    body: dict[str, Any] = json.loads(MISSION.read_text())
    roster = [RosterEntry.model_validate(r) for r in body.pop("team")]
    return body, roster


def _task(tid: str, **kw: Any) -> dict[str, Any]:
    return (
        {"id": tid, "kind": "push", "reqcap": ["push"], "reqno": 1}
        | {
            "location": [10, 10],
            "work": 3,
        }
        | kw
    )


def test_added_tasks_join_with_dependencies_on_old_and_new_ones() -> None:
    body, roster = _body()
    request = {"tasks": [_task("x1", hard_deps=["find_a"]), _task("x2", soft_deps=["x1"])]}
    revised, mission = add_tasks(body, roster, set(), request, step=40)
    assert [t.id for t in mission.tasks][-2:] == ["x1", "x2"]
    assert {t["id"]: t["release"] for t in revised["tasks"][-2:]} == {"x1": 40, "x2": 40}
    assert body == _body()[0]  # the body given is untouched
    later, _ = add_tasks(body, roster, set(), {"tasks": [_task("x3", release=90)]}, step=40)
    assert later["tasks"][-1]["release"] == 90  # a later release is kept


def test_a_teamless_mission_stays_open_to_joiners_after_a_revision() -> None:
    """A revision validates the mission against its roster (which then stands in as its
    team); whether robots that come up may join is still the file's word."""
    body, roster = _body()
    revised, mission = add_tasks(body, roster, set(), {"tasks": [_task("x1")]}, step=40)
    rec = MissionRecord(
        id="m",
        name="m",
        body=revised,
        mission=mission,
        roster=roster,
        seed=1,
        tick_s=0.1,
        state="running",
        created_at=0.0,
    )
    assert mission.team is not None and not rec.names_team
    named = dataclasses.replace(rec, body=json.loads(MISSION.read_text()))
    assert named.names_team


@pytest.mark.parametrize(
    ("request_tasks", "loc", "text"),
    [
        ([_task("ok"), _task("bad", reqno=0)], ["body", "tasks", 1, "reqno"], "task 'bad'"),
        ([_task("find_a")], ["body", "tasks", 0, "id"], "duplicate task id 'find_a'"),
        ([_task("y", hard_deps=["nope"])], ["body", "tasks", 0, "hard_deps", 0], "'nope'"),
        ([_task("z", reqcap=["fly"])], ["body", "tasks", 0, "reqno"], "z"),
        ([{"id": "w"}], ["body", "tasks", 0, "kind"], "kind"),
    ],
)
def test_a_bad_added_task_is_a_422_at_its_index_and_nothing_is_applied(
    request_tasks: list[dict[str, Any]], loc: list[Any], text: str
) -> None:
    body, roster = _body()
    before = copy.deepcopy(body)
    with pytest.raises(UploadRejected) as err:
        add_tasks(body, roster, set(), {"tasks": request_tasks}, step=5)
    locs = [e["loc"] for e in err.value.errors]
    assert loc in locs, err.value.errors
    assert any(text in e["msg"] for e in err.value.errors), err.value.errors
    assert body == before


def test_a_request_that_is_not_a_task_list_is_refused() -> None:
    body, roster = _body()
    requests: list[object] = [{}, {"tasks": []}, {"tasks": [], "extra": 1}, []]
    for request in requests:
        with pytest.raises(UploadRejected):
            add_tasks(body, roster, set(), request, step=0)


def test_no_added_task_depends_on_a_cancelled_one() -> None:
    body, roster = _body()
    with pytest.raises(UploadRejected) as err:
        add_tasks(body, roster, {"push_d3"}, {"tasks": [_task("n", hard_deps=["push_d3"])]}, 0)
    assert err.value.errors[0]["loc"] == ["body", "tasks", 0, "hard_deps", 0]
    assert "cancelled" in err.value.errors[0]["msg"]


def test_cancel_rules() -> None:
    body, roster = _body()
    mission = Mission.model_validate(body)
    assert cancel(mission, set(), "push_d3", started=set()) == {"push_d3"}
    with pytest.raises(MissionConflict, match="has started"):
        cancel(mission, set(), "find_a", started={"find_a"})
    with pytest.raises(MissionConflict, match="hard dependency of push_a1"):
        cancel(mission, set(), "find_a", started=set())
    with pytest.raises(MissionConflict, match="cancelled already"):
        cancel(mission, {"push_d3"}, "push_d3", started=set())
    with pytest.raises(UnknownTask):
        cancel(mission, set(), "nope", started=set())
    # push_d2 is a hard dependency of nobody once push_d3 is cancelled: its soft one goes
    out = distributed_mission(mission, roster, {"push_d3", "push_d2"})
    ids = [t["id"] for t in out["tasks"]]
    assert "push_d3" not in ids and "push_d2" not in ids
    assert all("push_d2" not in t.get("soft_deps", []) for t in out["tasks"])
    parse_mission(out)  # what the robots get validates on its own


def test_patch_rules() -> None:
    body, roster = _body()
    revised, mission = patch(body, roster, set(), "push_a3", {"priority": 5, "deadline": 120})
    task = next(t for t in mission.tasks if t.id == "push_a3")
    assert (task.priority, task.deadline) == (5, 120)
    _cleared, mission = patch(revised, roster, set(), "push_a3", {"deadline": None})
    assert next(t for t in mission.tasks if t.id == "push_a3").deadline is None
    for bad, field in (({"priority": "high"}, "priority"), ({"deadline": -3}, "deadline")):
        with pytest.raises(UploadRejected) as err:
            patch(body, roster, set(), "push_a3", bad)
        assert err.value.errors[0]["loc"] == ["body", field]
    with pytest.raises(UploadRejected):
        patch(body, roster, set(), "push_a3", {"reqno": 3})  # not a field one may change
    with pytest.raises(UploadRejected):
        patch(body, roster, set(), "push_a3", {})
    with pytest.raises(UnknownTask):
        patch(body, roster, set(), "nope", {"priority": 1})
    with pytest.raises(MissionConflict):
        patch(body, roster, {"push_a3"}, "push_a3", {"priority": 1})


def _package(
    body: dict[str, Any], roster: list[RosterEntry], version: int, cancelled: set[str]
) -> MissionPackage:
    mission = Mission.model_validate(body)
    return MissionPackage(
        mission_id="m-1",
        mission=distributed_mission(mission, roster, cancelled),
        roster=roster,
        tick_s=0.1,
        version=version,
        cancelled=sorted(cancelled),
    )


def test_the_world_takes_a_newer_version_and_a_cancelled_task_counts_no_work() -> None:
    body, roster = _body()
    world = WorldModel(_package(body, roster, 0, set()))
    control = WorldModel(_package(body, roster, 0, set()))  # the same, x0 not cancelled
    sense = _task("x0", kind="find", reqcap=["sense"], location=[50, 50])
    request = {"tasks": [_task("x1", release=12), sense]}
    revised, _ = add_tasks(body, roster, set(), request, step=3)
    assert world.revise(_package(revised, roster, 1, {"x0"}))
    assert control.revise(_package(revised, roster, 1, set()))
    assert not world.revise(_package(body, roster, 1, set()))  # not newer: ignored
    assert world.state().mission_version == 1 and "x1" in world.tasks
    # r1 (sense) stands at x0's site executing it: in `world` no work counts
    r1 = next(r for r in roster if r.id == "r1")
    effort = Effort(
        robot="r1",
        mission="m-1",
        step=5,
        position=(50.0, 50.0),
        task="x0",
        executing=True,
        capabilities=sorted(r1.capabilities),
    )
    world.effort(effort, 5)
    control.effort(effort, 5)
    events = world.advance(5)
    assert {"ev": "cancel", "step": 5, "task": "x0"} in events
    assert not [e for e in events if e["ev"] == "work"]
    assert [e["task"] for e in control.advance(5) if e["ev"] == "work"] == ["x0"]
    assert not [e for e in events if e["ev"] == "release" and e["task"] == "x1"]
    later = world.advance(12)
    assert {"ev": "release", "step": 12, "task": "x1"} in later
    world.achieved = [t for t in world.tasks if t != "x0"]
    assert world.completed  # the cancelled task is not needed


def test_the_validator_refuses_work_after_a_cancel_and_does_not_need_it_done() -> None:
    body, roster = _body()
    spec = parse_mission(body | {"team": [r.model_dump(exclude={"v"}) for r in roster]})
    mission = spec.to_spec()
    start = {
        "ev": "start",
        "step": 0,
        "mission": mission.name,
        "seed": 0,
        "loss": 0.0,
        "robots": sorted(r.id for r in mission.team),
        "tasks": [t.id for t in mission.tasks],
    }
    end = {"ev": "end", "step": 9, "completed": False, "steps": 9, "active_time": 0}
    end |= {"messages": 0, "warnings": 0}
    cancel_ev = {"ev": "cancel", "step": 2, "task": "find_d"}
    work = {"ev": "work", "step": 3, "task": "find_d", "robots": ["r1"], "counted": ["r1"]}
    rules = {v.rule for v in validate(mission, [start, cancel_ev, work | {"progress": 1}, end])}
    assert "cancelled" in rules
    missing = [v for v in validate(mission, [start, cancel_ev, end]) if v.rule == "complete"]
    assert missing and "find_d" not in missing[0].message
