"""The commander's SQLite store: missions and the event log round-trip and survive reopening;
the deployment's trace read as log events, and what the log misses of it appended once."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from mission_commander.store import MissionRow, Store, StoreError, trace_log_events

BODY = {
    "name": "m",
    "tasks": [{"id": "a", "kind": "k", "reqcap": [], "reqno": 1, "location": [0, 0], "work": 1}],
}


def test_round_trip_and_reopen(tmp_path: Path) -> None:
    path = tmp_path / "data" / "commander.sqlite"
    store = Store(path)
    try:
        row = MissionRow(
            id="m-1",
            name="m",
            body=BODY,
            state="distributing",
            created_at=100.0,
            package={"roster": [], "seed": 7, "tick_s": 0.1},
        )
        store.insert_mission(row)
        assert store.get_mission("m-1") == row
        store.update_mission("m-1", state="running", start_at=101.5)
        assert store.append_events("m-1", [(1.0, "state", {"state": "distributing"})]) == [1]
        assert store.append_events(
            "m-1", [(2.0, "ack", {"target": "r1"}), (3.0, "ack", {"target": "r2"})]
        ) == [2, 3]
        store.update_mission(
            "m-1", state="completed", finished_at=110.0, summary={"steps": 42}, reason=""
        )
        store.insert_mission(
            MissionRow(id="m-2", name="n", body=BODY, state="failed", created_at=200.0)
        )
    finally:
        store.close()

    again = Store(path)
    try:
        got = again.get_mission("m-1")
        assert got is not None
        assert (got.state, got.start_at, got.finished_at) == ("completed", 101.5, 110.0)
        assert got.summary == {"steps": 42}
        assert got.body == BODY
        assert got.package["seed"] == 7
        assert [m.id for m in again.list_missions()] == ["m-1", "m-2"]
        events = again.events("m-1")
        assert [(e.seq, e.kind, e.data) for e in events] == [
            (1, "state", {"state": "distributing"}),
            (2, "ack", {"target": "r1"}),
            (3, "ack", {"target": "r2"}),
        ]
        assert [e.seq for e in again.events("m-1", after=1, limit=1)] == [2]
        # Sequence numbers continue after a reopen.
        assert again.append_events("m-1", [(4.0, "warning", {})]) == [4]
        assert again.count_events("m-1") == 4
        assert again.get_mission("nope") is None
    finally:
        again.close()


def test_rejects_duplicates_and_unknown_fields(tmp_path: Path) -> None:
    store = Store(tmp_path / "c.sqlite")
    try:
        row = MissionRow(id="x", name="x", body={}, state="failed", created_at=1.0)
        store.insert_mission(row)
        with pytest.raises(StoreError, match="exists already"):
            store.insert_mission(row)
        with pytest.raises(ValueError, match="not updatable"):
            store.update_mission("x", name="y")
        with pytest.raises(StoreError, match="no mission"):
            store.update_mission("y", state="failed")
    finally:
        store.close()


def _write(path: Path, events: list[dict[str, Any]], cut: str = "") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(e, sort_keys=True) + "\n" for e in events) + cut)


WORLD = [
    {"ev": "pose", "step": 0, "robot": "r1", "x": 5.0, "y": 5.5},
    {"ev": "work", "step": 3, "task": "a", "robots": ["r1"], "counted": ["r1"], "progress": 1},
    {"ev": "achieved", "step": 3, "task": "a"},
    {"ev": "kill", "step": 4, "robot": "r2", "incarnation": 0},
    {"ev": "revive", "step": 9, "robot": "r2", "incarnation": 1},
    {"ev": "end", "step": 9, "completed": True, "steps": 4, "active_time": 1},
]
R1 = [
    {"ev": "role", "step": 1, "robot": "r1", "op": "begin", "role": "leader", "task": "a"},
    {"ev": "role", "step": 4, "robot": "r1", "op": "end", "role": "leader", "task": "a"},
]
R2 = [
    {"ev": "warning", "step": 3, "robot": "r2", "precaution": 4, "task": "a", "reason": "x"},
    {"ev": "warning", "step": 3, "robot": "r2", "precaution": 4, "task": "a", "reason": "x"},
]


def test_trace_events_read_as_log_events_in_step_order(tmp_path: Path) -> None:
    trace = tmp_path / "traces" / "m-1"
    _write(trace / "world.jsonl", WORLD)
    _write(trace / "r1.jsonl", R1)
    _write(trace / "r2.jsonl", R2, cut='{"ev": "role", "st')  # a SIGKILL mid-line
    got = trace_log_events(trace, "m-1", ["r1", "r2"], start_at=1000.0, tick_s=0.1)
    assert [(d["source"], kind, d["step"]) for _, kind, d in got] == [
        ("world", "pose", 0),
        ("r1", "role", 1),
        ("r2", "warning", 3),
        ("r2", "warning", 3),
        ("world", "work", 3),
        ("world", "achieved", 3),
        ("r1", "role", 4),
        ("world", "kill", 4),
        ("world", "revive", 9),
        ("world", "end", 9),
    ]
    ts, kind, data = got[5]
    assert ts == pytest.approx(1000.3)
    # What the commander logs of the live event: {"source", "mission"} | the event.
    assert (kind, data) == ("achieved", {"source": "world", "mission": "m-1"} | WORLD[2])
    assert trace_log_events(tmp_path / "nowhere", "m-1", ["r1"], 1000.0, 0.1) == []


def test_missing_events_are_appended_once_however_often_it_runs(tmp_path: Path) -> None:
    """A commander killed mid-mission logged the first events live; the rest, and the
    second of two identical warnings, are missing; appending what missing_events returns
    is idempotent across restarts and keeps the trace's order."""
    trace = tmp_path / "traces" / "m-1"
    _write(trace / "world.jsonl", WORLD)
    _write(trace / "r1.jsonl", R1)
    _write(trace / "r2.jsonl", R2)
    events = trace_log_events(trace, "m-1", ["r1", "r2"], 1000.0, 0.1)
    path = tmp_path / "commander.sqlite"
    store = Store(path)
    try:
        store.insert_mission(MissionRow(id="m-1", name="m", body=BODY, state="running",
                                        created_at=1.0))  # fmt: skip
        live = [events[0], events[2], (5.0, "state", {"state": "running"})]
        # Live, it logged the same event with another timestamp: content is what counts.
        store.append_events("m-1", [(ts + 0.01, kind, data) for ts, kind, data in live])
        missing = store.missing_events("m-1", events)
        assert missing == [events[1], *events[3:]]
        store.append_events("m-1", missing)
        assert store.missing_events("m-1", events) == []
    finally:
        store.close()
    again = Store(path)  # restarted once more
    try:
        assert again.missing_events("m-1", events) == []
        logged = [(e.kind, e.data) for e in again.events("m-1")]
        assert logged.count(("warning", events[2][2])) == 2
        assert [k for k, d in logged if d.get("source") == "world"] == [
            "pose", "work", "achieved", "kill", "revive", "end",
        ]  # fmt: skip
    finally:
        again.close()


def test_a_revision_survives_reopening(tmp_path: Path) -> None:
    """What `Missions._revise` saves before it answers (the body with the added task, the
    version and the cancelled tasks in `package`) is what a restarted commander loads."""
    from mission_commander.lifecycle import MissionRecord

    path = tmp_path / "commander.sqlite"
    store = Store(path)
    task: dict[str, Any] = {"id": "b", "kind": "k", "reqcap": [], "reqno": 1}
    revised: dict[str, Any] = {
        "name": "m",
        "tasks": [*BODY["tasks"], task | {"location": [1, 1], "work": 1}],
    }
    try:
        store.insert_mission(
            MissionRow(
                id="m-1",
                name="m",
                body=BODY,
                state="running",
                created_at=1.0,
                package={"roster": [], "seed": 7, "tick_s": 0.1},
            )
        )
        package = {"roster": [], "seed": 7, "tick_s": 0.1, "version": 2, "cancelled": ["a"]}
        store.update_mission("m-1", body=revised, package=package)
    finally:
        store.close()
    again = Store(path)
    try:
        row = again.get_mission("m-1")
        assert row is not None
        rec = MissionRecord.of_row(row)
    finally:
        again.close()
    assert rec.version == 2 and rec.cancelled == {"a"}
    assert [t.id for t in rec.mission.tasks] == ["a", "b"] and rec.task_ids == ["b"]
    assert rec.package().version == 2 and rec.package().cancelled == ["a"]
    assert [t["id"] for t in rec.package().mission["tasks"]] == ["b"]
