"""A mission that changes while it runs, end to end on `mrcf up` (issue 21): real agents,
world, commander and fault injector, over real HTTP, under a 20% drop rule.

While construction-9 runs: two tasks are added over REST (one depending hard on a task
of the running mission, the other soft on the first), a bad addition is refused with a
422 naming the task and field and changes nothing, push_d3 is cancelled (409 for a task
that started and for one others depend on), push_a3's priority and deadline change.
Every live robot and the world echo the last version; every remaining task completes,
the cancelled one never starts, no added task starts before it was accepted, and the
merged trace passes the validator with the mission as revised (`mrcf trace check`).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.devtools.testbed import ROOT, wait_for
from services.devtools.trace_check import check_dir
from services.protocol.deploy_trace import merge
from services.protocol.mission import Mission
from services.protocol.wire import RosterEntry
from tests.deployment import (
    Deployment,
    achieved_at_least,
    completed,
    deployed,
    recorded,
    trace_check_cli,
    upload,
)


@pytest.fixture
def dep(tmp_path: Path) -> Iterator[Deployment]:
    with deployed(tmp_path) as d:
        yield d


def _call(dep: Deployment, method: str, path: str, body: object = None) -> httpx.Response:
    return httpx.request(method, f"{dep.api}/api/v1{path}", json=body, headers=dep.auth, timeout=10)


def _extra() -> list[dict[str, Any]]:
    scout = {"id": "scout_e", "kind": "find", "reqcap": ["sense"], "reqno": 1}
    scout |= {"location": [50, 50], "work": 4}
    shove = {"id": "shove_e", "kind": "push", "reqcap": ["push"], "reqno": 2}
    shove |= {"location": [55, 52], "work": 5, "hard_deps": ["push_a1"], "soft_deps": ["scout_e"]}
    return [scout, shove]


def test_tasks_arrive_are_cancelled_and_change_while_the_mission_runs(dep: Deployment) -> None:
    r = httpx.post(
        f"{dep.faults}/api/v1/faults",
        json={"type": "drop", "rate": 0.2, "targets": ["*"]},
        headers=dep.auth,
    )
    assert r.status_code == 201, r.text
    mission_id = upload(dep)
    wait_for("two tasks achieved", lambda: achieved_at_least(dep, mission_id, 2), 120)
    base = f"/missions/{mission_id}"

    bad = _call(dep, "POST", f"{base}/tasks", {"tasks": [_extra()[0] | {"reqno": 0}]})
    assert bad.status_code == 422, bad.text
    assert ["body", "tasks", 0, "reqno"] in [e["loc"] for e in bad.json()["detail"]]
    assert dep.get(f"/api/v1{base}")["version"] == 0  # nothing of it applied

    status = dep.get(f"/api/v1{base}")

    def step_now() -> int:  # the mission's step by the clock the commander uses
        return math.floor((time.time() - float(status["start_at"])) / float(status["tick_s"]))

    before = step_now()
    added = _call(dep, "POST", f"{base}/tasks", {"tasks": _extra()})
    assert added.status_code == 202, added.text
    assert added.json()["version"] == 1
    after = step_now()

    assert _call(dep, "DELETE", f"{base}/tasks/find_a").status_code == 409  # started
    refused = _call(dep, "DELETE", f"{base}/tasks/push_d1")  # push_a3 needs it (hard)
    assert refused.status_code == 409 and "push_a3" in refused.text, refused.text
    assert _call(dep, "DELETE", f"{base}/tasks/nope").status_code == 404
    cancelled = _call(dep, "DELETE", f"{base}/tasks/push_d3")
    assert cancelled.status_code == 202, cancelled.text
    changed = _call(dep, "PATCH", f"{base}/tasks/push_a3", {"priority": 7, "deadline": 400})
    assert changed.status_code == 202 and changed.json()["version"] == 3, changed.text
    assert _call(dep, "PATCH", f"{base}/tasks/push_a3", {"priority": "x"}).status_code == 422

    def echoed() -> bool:
        robots = dep.get("/api/v1/robots")
        live = [r for r in robots if r["alive"] and r["mission"] == mission_id]
        return len(live) == 9 and all(r["mission_version"] == 3 for r in live)

    wait_for("every robot to echo version 3", echoed, 30, every=0.5)

    done = completed(dep, mission_id)
    states = {t["id"]: t["state"] for t in done["tasks"]}
    assert states.pop("push_d3") == "cancelled"
    assert set(states.values()) == {"achieved"} and {"scout_e", "shove_e"} <= set(states)

    trace_dir = recorded(dep, mission_id)
    check = check_dir(trace_dir)
    assert check.ok and check.completed, check.violations
    body = dep.get(f"/api/v1{base}")
    assert body["version"] == 3
    # every deadline miss counted alike by the commander and from the trace
    assert (check.deadline_misses, check.lateness) == (body["deadline_misses"], body["lateness"])
    # the revised mission as the store keeps it, and what the trace says happened
    store_mission = _revised_spec(dep, mission_id)
    trace = merge(store_mission, trace_dir)
    assert {"ev": "cancel", "task": "push_d3"}.items() <= next(
        e for e in trace if e["ev"] == "cancel"
    ).items()
    assert not [e for e in trace if e.get("task") == "push_d3" and e["ev"] == "work"]
    first = {e["task"]: e["step"] for e in reversed(trace) if e["ev"] == "work"}
    for tid in ("scout_e", "shove_e"):
        release = store_mission.task(tid).release
        assert before <= release <= after  # the step it was accepted at
        assert first[tid] >= release


def _revised_spec(dep: Deployment, mission_id: str) -> Any:
    from mission_commander.store import Store

    store = Store(dep.store)
    try:
        row = store.get_mission(mission_id)
    finally:
        store.close()
    assert row is not None
    team = [RosterEntry.model_validate(r) for r in row.package["roster"]]
    body = json.loads(json.dumps(row.body)) | {"team": [r.model_dump(exclude={"v"}) for r in team]}
    return Mission.model_validate(body).to_spec()


def _environ(pid: int) -> tuple[dict[str, str], str]:
    """The environment and working directory of a running process (Linux /proc)."""
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    env = dict(item.decode().split("=", 1) for item in raw if b"=" in item)
    return env, os.readlink(f"/proc/{pid}/cwd")


def test_everything_changes_at_once_under_a_20_percent_drop(dep: Deployment) -> None:
    """Under a 20% drop rule, r9 is down at the upload (the team is the live robots:
    r1..r8); mid-mission two tasks arrive (one depending on a task of the running
    mission), push_d3 is cancelled, push_a3's priority changes, r5 is told to retire and
    r9's agent starts again: it is given the running mission, joins and works; r5
    finishes its role, takes nothing new, leaves, and is `retired`; every remaining task
    completes and `mrcf trace check` passes on the merged trace."""
    r = httpx.post(
        f"{dep.faults}/api/v1/faults",
        json={"type": "drop", "rate": 0.2, "targets": ["*"]},
        headers=dep.auth,
    )
    assert r.status_code == 201, r.text
    pid = dep.pid("r9")
    env, cwd = _environ(pid)
    os.kill(pid, signal.SIGKILL)
    wait_for(
        "r9 seen dead",
        lambda: any(r["id"] == "r9" and not r["alive"] for r in dep.get("/api/v1/robots")),
        15,
    )
    body = json.loads((ROOT / "missions" / "construction-9.json").read_text())
    body.pop("team")
    r = httpx.post(f"{dep.api}/api/v1/missions", json=body, headers=dep.auth, timeout=10)
    assert r.status_code == 202, r.text
    mission_id = r.json()["id"]
    assert "r9" not in r.json()["team"]
    wait_for("two tasks achieved", lambda: achieved_at_least(dep, mission_id, 2), 120)
    base = f"/missions/{mission_id}"
    assert _call(dep, "POST", f"{base}/tasks", {"tasks": _extra()}).status_code == 202
    assert _call(dep, "DELETE", f"{base}/tasks/push_d3").status_code == 202
    assert _call(dep, "PATCH", f"{base}/tasks/push_a3", {"priority": 7}).status_code == 202

    retired = _call(dep, "POST", "/robots/r5/retire")
    assert retired.status_code == 202 and retired.json()["id"] == mission_id, retired.text
    assert _call(dep, "POST", "/robots/r5/retire").status_code == 409  # retiring already
    assert _call(dep, "POST", "/robots/nope/retire").status_code == 404
    command = [sys.executable, "-m", "robot_agent", "--id", "r9", "--capabilities"]
    command += ["push,heavy", "--speed", "0.8", "--start", "95,45"]
    with (dep.data / "logs" / "r9-joined.log").open("w") as log:
        joiner = subprocess.Popen(command, env=env, cwd=cwd, stdout=log, stderr=subprocess.STDOUT)
    try:

        def joined() -> bool:
            rows = {r["id"]: r for r in dep.get("/api/v1/robots")}
            return bool(rows["r9"]["alive"] and rows["r9"]["mission"] == mission_id)

        wait_for("r9 to join the mission", joined, 30, every=0.5)
        done = completed(dep, mission_id)
        assert "r9" in done["team"] and done["version"] >= 3
        states = {t["id"]: t["state"] for t in done["tasks"]}
        assert states.pop("push_d3") == "cancelled"
        assert set(states.values()) == {"achieved"} and {"scout_e", "shove_e"} <= set(states)
        rows = {r["id"]: r for r in dep.get("/api/v1/robots")}
        assert rows["r5"]["state"] in ("retiring", "retired")
        wait_for(
            "r5 retired",
            lambda: {r["id"]: r for r in dep.get("/api/v1/robots")}["r5"]["state"] == "retired",
            15,
        )
        assert rows["r9"]["state"] == "active"
        trace_check_cli(dep, mission_id)
        trace = merge(_revised_spec(dep, mission_id), recorded(dep, mission_id))
        assert not [e for e in trace if e.get("task") == "push_d3" and e["ev"] == "work"]
        assert any(e["ev"] == "work" and "r9" in e["counted"] for e in trace)  # it worked
        assert [e["ev"] for e in trace if e.get("robot") == "r5" and e["ev"].startswith("retire")][
            :2
        ] == ["retire", "retired"]
    finally:
        joiner.kill()
        joiner.wait(10)
