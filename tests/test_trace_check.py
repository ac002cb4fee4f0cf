"""`mrcf trace check DIR`: a deployment's trace directory merged and validated.

Hand-written trace directories of a two-task mission (world.jsonl + r1.jsonl + r2.jsonl):
1. A clean run passes: "ok", exit 0; --json gives the mission id, no violations,
   completed and the end event's steps; a mission with deadlines gets its misses
   counted from the trace.
2. A robot that keeps working after the world saw it die is a violation: the report
   names dead_robot, exit 1; an unfinished run is one too (the `complete` rule).
3. The mission comes from --mission, else the commander's store beside the directory
   (DATA_DIR/commander.sqlite, with the roster that ran), else the missions/ file named
   like the directory; none of them, or not a directory at all, is a usage error: exit 2.

The check of a real deployment's trace is in tests/test_chaos.py (the campaign runs it).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from mission_commander.store import MissionRow, Store
from services.devtools.testbed import ROOT
from services.devtools.trace_check import TraceCheckError, check_dir

MINI: dict[str, Any] = {
    "name": "mini",
    "tasks": [
        {"id": "scan", "kind": "find", "reqcap": ["sense"], "reqno": 1, "location": [10, 10],
         "work": 2},
        {"id": "lift", "kind": "push", "reqcap": ["push"], "reqno": 2, "location": [20, 10],
         "work": 2, "hard_deps": ["scan"]},
    ],
    "team": [
        {"id": "r1", "capabilities": ["sense", "push"], "speed": 1.0, "start": [0, 0]},
        {"id": "r2", "capabilities": ["push"], "speed": 1.0, "start": [30, 0]},
    ],
}  # fmt: skip
R1 = [
    {"ev": "role", "op": "begin", "robot": "r1", "role": "leader", "step": 1, "task": "scan"},
    {"ev": "role", "op": "end", "robot": "r1", "role": "leader", "step": 6, "task": "scan"},
    {"ev": "role", "op": "begin", "robot": "r1", "role": "leader", "step": 7, "task": "lift"},
    {"ev": "role", "op": "end", "robot": "r1", "role": "leader", "step": 13, "task": "lift"},
]  # fmt: skip
R2 = [
    {"ev": "role", "op": "begin", "robot": "r2", "role": "member", "step": 8, "task": "lift"},
    {"ev": "role", "op": "end", "robot": "r2", "role": "member", "step": 13, "task": "lift"},
]  # fmt: skip
SCAN = [
    {"ev": "work", "step": 4, "task": "scan", "robots": ["r1"], "counted": ["r1"], "progress": 1},
    {"ev": "work", "step": 5, "task": "scan", "robots": ["r1"], "counted": ["r1"], "progress": 2},
    {"ev": "achieved", "step": 5, "task": "scan"},
]  # fmt: skip
LIFT = [
    {"ev": "work", "step": 11, "task": "lift", "robots": ["r1", "r2"], "counted": ["r1", "r2"],
     "progress": 1},
    {"ev": "work", "step": 12, "task": "lift", "robots": ["r1", "r2"], "counted": ["r1", "r2"],
     "progress": 2},
    {"ev": "achieved", "step": 12, "task": "lift"},
]  # fmt: skip
END = {"ev": "end", "step": 12, "completed": True, "steps": 13, "active_time": 6, "messages": 0,
       "warnings": 0}  # fmt: skip


def _jsonl(events: list[dict[str, Any]]) -> str:
    return "".join(json.dumps(e) + "\n" for e in events)


def trace_dir(root: Path, mission_id: str, world: list[dict[str, Any]]) -> Path:
    d = root / "data" / "traces" / mission_id
    d.mkdir(parents=True)
    (d / "world.jsonl").write_text(_jsonl(world))
    (d / "r1.jsonl").write_text(_jsonl(R1))
    (d / "r2.jsonl").write_text(_jsonl(R2))
    return d


def mission_file(root: Path) -> Path:
    path = root / "mini.json"
    path.write_text(json.dumps(MINI))
    return path


def mrcf(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.devtools.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_a_clean_trace_passes(tmp_path: Path) -> None:
    d = trace_dir(tmp_path, "mini-0badc0de", [*SCAN, *LIFT, END])
    mission = str(mission_file(tmp_path))
    done = mrcf("trace", "check", str(d), "--mission", mission)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip() == "ok"
    done = mrcf("trace", "check", str(d), "--mission", mission, "--json")
    assert done.returncode == 0, done.stderr
    verdict = json.loads(done.stdout)
    assert verdict == {
        "mission": "mini-0badc0de",
        "name": "mini",
        "violations": [],
        "completed": True,
        "steps": 13,
        "deadline_misses": 0,
        "lateness": 0,
    }


def test_every_deadline_miss_is_counted(tmp_path: Path) -> None:
    """scan (achieved at step 5) is due at 5, lift (achieved at 12) at 9: one miss, 3
    steps late; the same rule as the simulator and the commander's status."""
    d = trace_dir(tmp_path, "mini-0badc0de", [*SCAN, *LIFT, END])
    dated = json.loads(json.dumps(MINI))
    dated["tasks"][0]["deadline"], dated["tasks"][1]["deadline"] = 5, 9
    path = tmp_path / "dated.json"
    path.write_text(json.dumps(dated))
    done = mrcf("trace", "check", str(d), "--mission", str(path))
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.splitlines() == ["ok", "deadline misses 1 (3 steps late)"]
    verdict = check_dir(d, path)
    assert (verdict.deadline_misses, verdict.lateness) == (1, 3)


def test_work_after_a_kill_is_a_violation(tmp_path: Path) -> None:
    killed = [*SCAN, {"ev": "kill", "step": 10, "robot": "r2"}, *LIFT, END]
    d = trace_dir(tmp_path, "mini-0badc0de", killed)
    mission = str(mission_file(tmp_path))
    done = mrcf("trace", "check", str(d), "--mission", mission)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "[dead_robot]" in done.stdout and "r2" in done.stdout, done.stdout
    done = mrcf("trace", "check", str(d), "--mission", mission, "--json")
    assert done.returncode == 1
    verdict = json.loads(done.stdout)
    rules = {v["rule"] for v in verdict["violations"]}
    assert "dead_robot" in rules, verdict
    dead = next(v for v in verdict["violations"] if v["rule"] == "dead_robot")
    assert dead["robot"] == "r2" and dead["task"] == "lift" and dead["step"] == 11
    assert verdict["completed"] is True  # complete, but not valid


def test_an_unfinished_run_is_not_complete(tmp_path: Path) -> None:
    d = trace_dir(tmp_path, "mini-0badc0de", SCAN)
    result = check_dir(d, mission_file(tmp_path))
    assert not result.completed and result.steps == 13  # the agents' last step
    assert [v.rule for v in result.violations] == ["complete"]


def test_the_mission_comes_from_the_commander_store_beside(tmp_path: Path) -> None:
    """No --mission and no missions/ file named "mini": the store has the mission (without
    a team, as uploaded to a deployment) and the roster that ran it."""
    mission_id = "mini-0badc0de"
    d = trace_dir(tmp_path, mission_id, [*SCAN, *LIFT, END])
    body = {k: v for k, v in MINI.items() if k != "team"}
    store = Store(tmp_path / "data" / "commander.sqlite")
    try:
        store.insert_mission(
            MissionRow(
                id=mission_id,
                name="mini",
                body=body,
                state="completed",
                created_at=0.0,
                package={"roster": MINI["team"], "tick_s": 0.1, "seed": 3},
            )
        )
    finally:
        store.close()
    done = mrcf("trace", "check", str(d), "--json")
    assert done.returncode == 0, done.stdout + done.stderr
    assert json.loads(done.stdout)["mission"] == mission_id


def test_no_mission_or_no_directory_is_a_usage_error(tmp_path: Path) -> None:
    d = trace_dir(tmp_path, "nowhere-0badc0de", [*SCAN, *LIFT, END])
    with pytest.raises(TraceCheckError, match="no mission file named 'nowhere'"):
        check_dir(d)
    done = mrcf("trace", "check", str(d))
    assert done.returncode == 2 and "nowhere" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    done = mrcf("trace", "check", str(tmp_path / "absent"))
    assert done.returncode == 2 and "not a directory" in done.stderr, done.stderr
    (d / "world.jsonl").unlink()
    done = mrcf("trace", "check", str(d), "--mission", str(mission_file(tmp_path)))
    assert done.returncode == 2 and "world.jsonl" in done.stderr, done.stderr
