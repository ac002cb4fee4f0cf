"""`mrcf replay`: the dashboard's stream and controls over a recorded trace.

1. Over a `mrcf sim --trace` file, through the real server on a free port: the SSE stream
   opens with a snapshot in the commander's shapes (9 robots, the mission running at step
   0, message counters recovered by re-simulating); play advances the step, seek jumps
   (and sends a fresh snapshot), pause stops the clock, and playing on reaches the end
   with the mission completed.
2. Over a deployment's trace directory (a hand-written world.jsonl + r1.jsonl, no poses):
   roles, coalitions, achievements, the kill and positions from work events fold as the
   rules say; the mission file is found by the directory's name; the server streams it.
3. Bad input is one line and exit 1.

Rules: servers are real processes on free ports, stopped in a finally; waits poll against
deadlines (the "pause stops" check watches the clock for a while against a deadline).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from mission_commander.schemas import CoalitionOut, MissionOut, RobotOut
from services.devtools.replay import Player, load_source
from services.devtools.testbed import ROOT, free_port, wait_for

Message = tuple[str, dict[str, Any]]

MINI = {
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
MINI_ID = "mini-0badc0de"
R1 = [
    {"ev": "role", "op": "begin", "robot": "r1", "role": "auctioneer", "step": 0, "task": "scan"},
    {"ev": "role", "op": "end", "robot": "r1", "role": "auctioneer", "step": 1, "task": "scan"},
    {"ev": "role", "op": "begin", "robot": "r1", "role": "leader", "step": 1, "task": "scan"},
    {"ev": "role", "op": "end", "robot": "r1", "role": "leader", "step": 6, "task": "scan"},
    {"ev": "role", "op": "begin", "robot": "r1", "role": "auctioneer", "step": 6, "task": "lift"},
    {"ev": "role", "op": "end", "robot": "r1", "role": "auctioneer", "step": 7, "task": "lift"},
    {"ev": "role", "op": "begin", "robot": "r1", "role": "leader", "step": 7, "task": "lift"},
    {"ev": "warning", "precaution": "member_silent", "reason": "r2 stopped reporting",
     "robot": "r1", "step": 13, "task": "lift"},
]  # fmt: skip
WORLD = [
    {"ev": "work", "step": 4, "task": "scan", "robots": ["r1"], "counted": ["r1"], "progress": 1},
    {"ev": "work", "step": 5, "task": "scan", "robots": ["r1"], "counted": ["r1"], "progress": 2},
    {"ev": "achieved", "step": 5, "task": "scan"},
    {"ev": "work", "step": 11, "task": "lift", "robots": ["r1", "r2"], "counted": ["r1", "r2"],
     "progress": 1},
    {"ev": "work", "step": 12, "task": "lift", "robots": ["r1", "r2"], "counted": ["r1", "r2"],
     "progress": 2},
    {"ev": "achieved", "step": 12, "task": "lift"},
    {"ev": "kill", "step": 13, "robot": "r2"},
    {"ev": "end", "step": 13, "completed": True, "steps": 13, "active_time": 6, "messages": 0,
     "warnings": 0},
]  # fmt: skip


# --------------------------------------------------------------------------- helpers


@contextmanager
def replay_server(tmp_path: Path, *args: str) -> Iterator[str]:
    """`mrcf replay ARGS --port P --paused` running; yields its base URL."""
    port = free_port()
    log = tmp_path / f"replay-{port}.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.devtools.cli",
            "replay",
            *args,
            "--port",
            str(port),
            "--paused",
        ],
        cwd=ROOT,
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:

        def up() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"replay server exited: {log.read_text()}")
            try:
                return httpx.get(f"{base}/api/v1/health", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for("the replay server", up, 120)
        yield base
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)


class Stream:
    """The SSE stream of `base`, read on a daemon thread into a queue."""

    def __init__(self, base: str) -> None:
        self.q: queue.Queue[Message] = queue.Queue()
        self.thread = threading.Thread(target=self._read, args=(base,), daemon=True)
        self.thread.start()

    def _read(self, base: str) -> None:
        event, data = "message", ""
        try:
            with httpx.stream("GET", f"{base}/api/v1/events", timeout=None) as r:
                for line in r.iter_lines():
                    if line.startswith("event:"):
                        event = line[6:].strip()
                    elif line.startswith("data:"):
                        data += line[5:].strip()
                    elif not line and data:
                        self.q.put((event, json.loads(data)))
                        event, data = "message", ""
        except httpx.HTTPError:
            return

    def next(self, kind: str, timeout: float = 20.0, where: Any = None) -> dict[str, Any]:
        """The next message of `kind` (for which `where(data)` holds, if given)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no {kind!r} message within {timeout:.0f} s")
            try:
                event, data = self.q.get(timeout=left)
            except queue.Empty:
                continue
            if event == kind and (where is None or where(data)):
                return data


def control(base: str, **body: Any) -> dict[str, Any]:
    r = httpx.post(f"{base}/api/v1/replay", json=body, timeout=5)
    assert r.status_code == 200, r.text
    status: dict[str, Any] = r.json()
    return status


def status(base: str) -> dict[str, Any]:
    body: dict[str, Any] = httpx.get(f"{base}/api/v1/replay", timeout=5).json()
    return body


def check_shapes(snapshot: dict[str, Any]) -> None:
    """Every field the commander's models promise is there (replays add a few)."""
    for row in snapshot["robots"]:
        assert set(RobotOut.model_fields) <= set(row), row
    for c in snapshot["coalitions"]:
        CoalitionOut.model_validate(c)
    assert set(MissionOut.model_fields) <= set(snapshot["mission"])
    for t in snapshot["mission"]["tasks"]:
        assert {"id", "kind", "reqno", "state", "leader", "members", "progress", "work"} <= set(t)


@pytest.fixture
def sim_trace(tmp_path: Path) -> Path:
    trace = tmp_path / "run.jsonl"
    proc = subprocess.run(
        [sys.executable, "-m", "services.devtools.cli", "sim",
         "--mission", "missions/construction-9.json", "--seed", "2", "--loss", "0.1",
         "--kill", "r7@40", "--trace", str(trace)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return trace


@pytest.fixture
def deploy_dir(tmp_path: Path) -> Path:
    d = tmp_path / "data" / "traces" / MINI_ID
    d.mkdir(parents=True)
    (d / "world.jsonl").write_text("".join(json.dumps(e) + "\n" for e in WORLD))
    (d / "r1.jsonl").write_text("".join(json.dumps(e) + "\n" for e in R1))
    return d


# --------------------------------------------------------------------------- 1. sim trace


def test_replay_of_a_sim_trace_plays_seeks_and_pauses(sim_trace: Path, tmp_path: Path) -> None:
    with replay_server(tmp_path, str(sim_trace)) as base:
        stream = Stream(base)
        snap = stream.next("snapshot")
        check_shapes(snap)
        assert sorted(r["id"] for r in snap["robots"]) == [f"r{i}" for i in range(1, 10)]
        assert snap["mission"]["state"] == "running" and snap["mission"]["name"] == "construction-9"
        assert snap["replay"]["step"] == 0 and snap["replay"]["playing"] is False
        assert snap["replay"]["counters"] is True  # the re-simulation reproduced the trace
        assert all(isinstance(r["sent"], int) for r in snap["robots"])
        steps = snap["replay"]["steps"]
        assert steps > 100
        page = httpx.get(f"{base}/", timeout=5)
        assert page.status_code == 200 and "static/app.js" in page.text
        config = httpx.get(f"{base}/api/v1/dashboard/config", timeout=5).json()
        assert config["mode"] == "replay" and config["faults"] is False
        mission_id = snap["mission"]["id"]
        definition = httpx.get(f"{base}/api/v1/dashboard/missions/{mission_id}", timeout=5).json()
        assert len(definition["mission"]["tasks"]) == 16 and len(definition["mission"]["team"]) == 9

        # Play: the step advances, robots and replay messages stream.
        assert control(base, action="play", speed=20)["playing"] is True
        wait_for("the step to advance", lambda: status(base)["step"] > 10, 20)
        stream.next("replay", where=lambda d: d["step"] > 0)
        stream.next("robot", where=lambda d: d["step"] > 0)

        # Seek: the status says so and every client gets a fresh snapshot.
        assert control(base, action="seek", step=150)["step"] >= 150
        seeked = stream.next("snapshot", where=lambda d: d["replay"]["step"] >= 150)
        check_shapes(seeked)
        assert seeked["history"] and seeked["history"][-1]["t"] <= seeked["replay"]["elapsed_s"]
        assert any(e["data"]["ev"] == "kill" for e in seeked["log"])  # r7 died at step 40
        r7 = next(r for r in seeked["robots"] if r["id"] == "r7")
        assert r7["alive"] is False and r7["died_step"] == 40

        # Pause: the clock stops.
        paused = control(base, action="pause")
        assert paused["playing"] is False
        held = paused["step"]
        deadline = time.monotonic() + 0.6
        while time.monotonic() < deadline:
            assert status(base)["step"] == held

        bad = httpx.post(f"{base}/api/v1/replay", json={"action": "seek"}, timeout=5)
        assert bad.status_code == 422
        bad = httpx.post(f"{base}/api/v1/replay", json={"action": "jump"}, timeout=5)
        assert bad.status_code == 422

        # Play to the end: the mission completes and the clock stops there.
        control(base, action="play", speed=200)
        done = stream.next("mission", timeout=30, where=lambda d: d["state"] == "completed")
        assert done["achieved"] == 16
        end = wait_for(
            "the replay to stop at the end",
            lambda: (s := status(base))["step"] == steps and not s["playing"] and s,
            20,
        )
        assert end["elapsed_s"] == pytest.approx(steps * 0.1)


# --------------------------------------------------------------------------- 2. deployment


def test_replay_of_a_deployment_trace_directory(
    deploy_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The mission file is found by the directory's name under ./missions/.
    (tmp_path / "missions").mkdir()
    mission_file = tmp_path / "missions" / "mini.json"
    mission_file.write_text(json.dumps(MINI))
    monkeypatch.chdir(tmp_path)
    source = load_source(deploy_dir)
    assert source.mission_id == MINI_ID and source.counters is None
    player = Player(source, playing=False)
    assert player.last == 13
    assert [r.position for r in player.snapshot().robots] == [[0.0, 0.0], [30.0, 0.0]]

    player.seek(3)
    assert [c.model_dump() for c in player.state.coalitions()] == [
        {"task": "scan", "leader": "r1", "members": ["r1"], "max_cost": pytest.approx(16.142, 1e-3),
         "mission": MINI_ID, "step": 3}
    ]  # fmt: skip
    rows = {t.id: t for t in player.state.task_rows()}
    assert rows["scan"].state == "executing" and rows["lift"].state == "free"

    player.seek(6)
    rows = {t.id: t for t in player.state.task_rows()}
    assert rows["scan"].state == "achieved" and rows["lift"].state == "auctioned"
    assert player.state.robot_row("r1").position == [10.0, 10.0]  # at scan's site (work)

    player.seek(12)
    st = player.state
    assert st.robot_row("r2").position == [20.0, 10.0]
    assert st.mission().state == "running" and st.mission().achieved == 2

    player.seek(13)
    st = player.state
    mission = st.mission()
    assert mission.state == "completed" and mission.steps == 13
    assert mission.messages is None and mission.warnings == 1
    r2 = st.robot_row("r2")
    assert r2.alive is False and r2.died_step == 13 and r2.role is None
    kinds = [d["ev"] for _, d in player.log]
    assert kinds.count("role") == 7 and "kill" in kinds and "warning" in kinds
    assert "pose" not in kinds and "work" not in kinds

    # The same directory through the server, with the mission given on the command line.
    with replay_server(tmp_path, str(deploy_dir), "--mission", str(mission_file)) as base:
        stream = Stream(base)
        snap = stream.next("snapshot")
        check_shapes(snap)
        assert snap["mission"]["id"] == MINI_ID and snap["replay"]["counters"] is False
        control(base, action="play", speed=50)
        # Within a clock tick: the trace's events first, then robots, coalitions, mission.
        warning = stream.next("warning", where=lambda d: d["ev"] == "warning")
        assert warning["precaution"] == "member_silent" and warning["source"] == "r1"
        done = stream.next("mission", where=lambda d: d["state"] == "completed")
        assert [t["state"] for t in done["tasks"]] == ["achieved", "achieved"]


# --------------------------------------------------------------------------- 3. errors


def test_replay_refuses_what_it_cannot_replay(tmp_path: Path, deploy_dir: Path) -> None:
    def replay(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [
                sys.executable,
                "-m",
                "services.devtools.cli",
                "replay",
                *args,
                "--port",
                str(free_port()),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )

    missing = replay(str(tmp_path / "nope.jsonl"))
    assert missing.returncode == 1 and "no such trace" in missing.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    not_a_trace = replay(str(empty))
    assert not_a_trace.returncode == 1 and "world.jsonl" in not_a_trace.stderr
    no_mission = replay(str(deploy_dir))  # cwd is the project: no missions/mini.json there
    assert no_mission.returncode == 1 and "--mission" in no_mission.stderr
    garbage = tmp_path / "garbage.jsonl"
    garbage.write_text('{"ev": "role", "step": 0}\n')
    bad = replay(str(garbage))
    assert bad.returncode == 1 and "start" in bad.stderr
