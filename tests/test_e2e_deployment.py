"""The whole deployment, end to end: `mrcf up` starts the router, world, commander, fault
injector and the 9 agents of construction-9 as real processes; the test drives them over
real HTTP, injects faults, and checks the outcome and the recorded trace.

1. 20% message drop on every robot, one heavy robot SIGKILLed mid-mission: the mission
   completes, GET /missions/{id} says so, the trace passes the validator, and stopping
   the launcher leaves no process behind.
2. The commander is SIGKILLed mid-mission: the robots finish anyway, the launcher
   restarts the commander (restart: unless-stopped) and it shows the mission completed.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.devtools.testbed import wait_for
from services.protocol.wire import MAX_PAYLOAD, MAX_TASKS
from tests.deployment import (
    Deployment,
    achieved_at_least,
    deployed,
    mission,
    running,
    upload,
    valid_trace,
)

HEAVY = ("r6", "r7", "r8", "r9")


@pytest.fixture
def deployment(tmp_path: Path) -> Iterator[Deployment]:
    with deployed(tmp_path) as dep:
        yield dep


def test_mission_completes_under_drops_and_a_killed_heavy_robot(deployment: Deployment) -> None:
    dep = deployment
    r = httpx.post(
        f"{dep.faults}/api/v1/faults",
        json={"type": "drop", "rate": 0.2, "targets": ["*"]},
        headers=dep.auth,
    )
    assert r.status_code == 201, r.text
    mission_id = upload(dep)
    wait_for("four tasks achieved", lambda: achieved_at_least(dep, mission_id, 4), 120)
    # The heavy robot leading or in a coalition right now, if any: the hardest case.
    robots = {rb["id"]: rb for rb in dep.get("/api/v1/robots")}
    victim = next((h for h in HEAVY if robots[h].get("task")), "r7")
    r = httpx.post(
        f"{dep.faults}/api/v1/faults", json={"type": "kill", "targets": [victim]}, headers=dep.auth
    )
    assert r.status_code == 201, r.text
    wait_for(
        f"{victim} to be seen dead",
        lambda: any(rb["id"] == victim and not rb["alive"] for rb in dep.get("/api/v1/robots")),
        15,
    )
    done = wait_for(
        "the mission to complete",
        lambda: (m := mission(dep, mission_id)) is not None and m["state"] == "completed" and m,
        300,
        every=0.5,
    )
    assert done["achieved"] == len(done["tasks"])
    assert all(t["state"] == "achieved" for t in done["tasks"])
    trace = valid_trace(dep, mission_id)
    assert any(e["ev"] == "kill" and e["robot"] == victim for e in trace)


def test_robots_finish_while_the_commander_is_killed_and_restarted(
    deployment: Deployment,
) -> None:
    dep = deployment
    mission_id = upload(dep)
    wait_for("three tasks achieved", lambda: achieved_at_least(dep, mission_id, 3), 120)
    before = dep.pid("commander")
    os.kill(before, signal.SIGKILL)
    wait_for(
        "the launcher to restart the commander",
        lambda: running(dep.pid("commander")) and dep.pid("commander") != before,
        60,
    )
    done = wait_for(
        "the restarted commander to show the mission completed",
        lambda: (m := mission(dep, mission_id)) is not None and m["state"] == "completed" and m,
        300,
        every=0.5,
    )
    assert done["achieved"] == len(done["tasks"])
    valid_trace(dep, mission_id)


def _large_mission(n: int) -> dict[str, Any]:
    """`n` one-robot sensing tasks spread over construction-9's field."""
    return {
        "name": "large",
        "tasks": [
            {
                "id": f"s{i}",
                "kind": "sense",
                "reqcap": ["sense"],
                "reqno": 1,
                "location": [float(i % 97 + 1), float(i // 97 % 97 + 1)],
                "work": 1,
            }
            for i in range(n)
        ],
    }


def test_a_mission_larger_than_a_message_is_distributed_and_a_too_large_one_refused(
    deployment: Deployment,
) -> None:
    """The mission package crosses the fabric as one query payload: 3,000 tasks make it
    larger than a coordination message may be (MAX_PAYLOAD), and every robot and the
    world still take it and run the mission. One task more than MAX_TASKS is refused at
    upload, naming the field, and the deployment stays as it was."""
    dep = deployment
    r = httpx.post(
        f"{dep.api}/api/v1/missions", json=_large_mission(MAX_TASKS + 1), headers=dep.auth
    )
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body", "tasks"] and err["type"] == "too_many_tasks", err
    assert dep.get("/api/v1/missions") == []

    body = _large_mission(3000)
    assert len(json.dumps(body)) > MAX_PAYLOAD
    r = httpx.post(f"{dep.api}/api/v1/missions", json=body, headers=dep.auth, timeout=30)
    assert r.status_code == 202, r.text
    mission_id = r.json()["id"]
    wait_for("ten tasks achieved", lambda: achieved_at_least(dep, mission_id, 10), 120)
    robots = dep.get("/api/v1/robots")
    assert len(robots) == 9 and all(rb["alive"] for rb in robots)
    r = httpx.post(f"{dep.api}/api/v1/missions/{mission_id}/abort", headers=dep.auth)
    assert r.status_code == 202, r.text
    wait_for(
        "the mission to be aborted",
        lambda: (m := mission(dep, mission_id)) is not None and m["state"] == "aborted",
        30,
    )
