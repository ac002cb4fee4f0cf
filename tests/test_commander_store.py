"""The commander's SQLite store: missions and the event log round-trip and survive reopening."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission_commander.store import MissionRow, Store, StoreError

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
