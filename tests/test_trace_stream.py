"""Traces over the fabric (issue 23 part 1): each source keeps its trace on its own disk,
numbered (services/protocol/tracelog.py), and the recorder (mission_commander/
recorder.py) keeps a copy that is the source's trace, in order, once.

1. The source's log: numbers survive a restart of the source, a line cut short by a
   kill is cut off, `read` answers a pull from the file.
2. The recorder: an event held already is dropped, one after a gap waits for the pull
   that fills the gap, a pull is asked while the copy lacks what the source announced,
   again after an unanswered one, and a restarted recorder goes on from its copy.
3. A real `mrcf up` deployment: r3 is partitioned from everyone, the commander too, for
   15 s mid-mission (what it writes meanwhile never reaches the recorder live). The
   mission completes; afterwards the recorder's copy of every source equals the
   source's own trace, event by event (no loss, no duplicate), r3's missing events came
   by pulls, and the merged copy passes `mrcf trace check`.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from mission_commander.recorder import PULL_RETRY_S, Recorder
from services.devtools.testbed import wait_for
from services.protocol.tracelog import TraceLog
from tests.deployment import (
    Deployment,
    achieved_at_least,
    completed,
    deployed,
    recorded,
    trace_check_cli,
    upload,
)


def _ev(i: int) -> dict[str, Any]:
    return {"ev": "warning", "step": i, "robot": "r1", "reason": f"w{i}"}


# --------------------------------------------------------------------------- the source


def test_a_source_numbers_its_events_across_restarts(tmp_path: Path) -> None:
    path = tmp_path / "traces" / "m-1" / "r1.jsonl"
    log = TraceLog(path)
    assert (log.count, log.append([_ev(0), _ev(1)]), log.append([_ev(2)])) == (0, 0, 2)
    log.close()
    with path.open("ab") as f:
        f.write(b'{"ev": "warn')  # a write cut short by a SIGKILL
    again = TraceLog(path)
    assert again.count == 3
    assert again.append([_ev(3)]) == 3
    assert again.read(1, 2) == [_ev(1), _ev(2)]
    assert again.read(3) == [_ev(3)] and again.read(4) == [] and again.read(-1) == []
    again.close()
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert lines == [_ev(i) for i in range(4)]


# --------------------------------------------------------------------------- the recorder


def test_the_recorder_keeps_each_event_once_and_in_order(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    assert rec.take("m-1", "r1", 0, [_ev(0), _ev(1)]) == [_ev(0), _ev(1)]
    assert rec.take("m-1", "r1", 1, [_ev(1)]) == []  # held already
    assert rec.take("m-1", "r1", 4, [_ev(4)]) == [_ev(4)]  # after a gap: new, not written
    copy = tmp_path / "recorded" / "m-1" / "r1.jsonl"
    assert len(copy.read_text().splitlines()) == 2
    # the gap is asked for, once while in flight, again after PULL_RETRY_S
    assert rec.due_pulls(100.0, ["m-1"]) == [("m-1", "r1", 2)]
    assert rec.due_pulls(100.0 + PULL_RETRY_S / 2, ["m-1"]) == []
    assert rec.due_pulls(100.0 + PULL_RETRY_S, ["m-1"]) == [("m-1", "r1", 2)]
    rec.answered("m-1", "r1", progressed=False)  # nothing came: it waits out the retry
    assert rec.due_pulls(100.0 + PULL_RETRY_S * 1.5, ["m-1"]) == []
    assert rec.due_pulls(200.0, ["m-2"]) == []  # only the missions asked about
    # the pull's reply fills it: what was new is returned, the rest written in order
    assert rec.take("m-1", "r1", 2, [_ev(2), _ev(3), _ev(4)]) == [_ev(2), _ev(3)]
    rec.answered("m-1", "r1", progressed=True)
    assert [json.loads(x) for x in copy.read_text().splitlines()] == [_ev(i) for i in range(5)]
    assert rec.due_pulls(300.0, ["m-1"]) == []
    status = rec.status("m-1")
    assert status["complete"] is True
    assert status["sources"]["r1"]["recorded"] == 5
    assert status["sources"]["r1"]["duplicates"] == 2
    # a loss at the end of the stream: only the source's count says so
    rec.announce("m-1", "r1", 7)
    assert rec.status("m-1")["complete"] is False
    # ... unless the source is dead: what it had not sent is on its own disk only
    dead = rec.status("m-1", gone={"r1"})
    assert (dead["complete"], dead["unreachable"]) == (True, {"r1": 2})
    assert rec.due_pulls(400.0, ["m-1"]) == [("m-1", "r1", 5)]


def test_a_restarted_recorder_goes_on_from_its_copy(tmp_path: Path) -> None:
    first = Recorder(tmp_path)
    first.take("m-1", "world", 0, [_ev(0), _ev(1)])
    copy = tmp_path / "recorded" / "m-1" / "world.jsonl"
    with copy.open("a") as f:
        f.write('{"ev": "wo')  # the commander killed mid-write
    again = Recorder(tmp_path)
    assert again.status("m-1")["sources"]["world"]["recorded"] == 2
    assert again.take("m-1", "world", 0, [_ev(0), _ev(1), _ev(2)]) == [_ev(2)]
    assert [json.loads(x) for x in copy.read_text().splitlines()] == [_ev(i) for i in range(3)]


# --------------------------------------------------------------------------- deployed


@pytest.fixture
def dep(tmp_path: Path) -> Iterator[Deployment]:
    with deployed(tmp_path) as d:
        yield d


CUT_S = 15.0


def test_a_robot_cut_off_for_15_s_loses_nothing(dep: Deployment) -> None:
    mission_id = upload(dep)
    wait_for("two tasks achieved", lambda: achieved_at_least(dep, mission_id, 2), 120)
    rule = {"type": "partition", "targets": ["r3"], "duration_s": CUT_S}
    r = httpx.post(f"{dep.faults}/api/v1/faults", json=rule, headers=dep.auth, timeout=10)
    assert r.status_code == 201, r.text
    done = completed(dep, mission_id)
    assert {t["state"] for t in done["tasks"]} == {"achieved"}
    trace_dir = recorded(dep, mission_id)  # every copy equal to its source's own trace
    own = dep.own_trace("r3", mission_id).read_text().splitlines()
    copy = (trace_dir / "r3.jsonl").read_text().splitlines()
    assert len(copy) >= len(own) > 0 and len(set(copy)) == len(copy)  # nothing doubled
    status = dep.get(f"/api/v1/missions/{mission_id}/trace")
    r3 = status["sources"]["r3"]
    # what r3 wrote while cut off reached the recorder by pulls
    assert r3["pulled"] > 0 and r3["pulls"] > 0, status
    events = dep.get(f"/api/v1/missions/{mission_id}/events?limit=10000")
    assert any(e["kind"] == "recovered" and e["data"]["why"] == "pulled from r3" for e in events)
    print(f"\nr3: {len(own)} events on its disk, {r3}")
    trace_check_cli(dep, mission_id)
