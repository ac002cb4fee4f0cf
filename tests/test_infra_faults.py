"""The deployment's own infrastructure fails mid-mission, end to end (`mrcf up`, real
processes, real HTTP), on one deployment, one construction-9 mission per fault in a row:

1. 20% drop, the world SIGKILLed, then the fault injector: the launcher restarts both;
   the world takes its mission back (package, progress, achievements), the injector its
   drop rule, and the mission completes with a valid trace.
2. A robot leading a coalition is SIGSTOPped past its lease, then SIGCONTed: the world
   takes it for dead, it comes back as its next incarnation (`revive`), shows alive, and
   the mission completes with a valid trace. The mission's figures start from zero: no
   drop rule now, so nothing is counted as dropped (the first mission's drops are its).
3. The Zenoh router SIGKILLed: everyone reconnects to the restarted router, nobody is
   taken for dead, the mission completes with a valid trace.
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
from tests.deployment import (
    Deployment,
    achieved_at_least,
    completed,
    deployed,
    mission,
    running,
    upload,
    valid_trace,
)


@pytest.fixture(scope="module")
def dep(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Deployment]:
    with deployed(tmp_path_factory.mktemp("infra")) as d:
        yield d


def restarted(dep: Deployment, service: str, before: int) -> bool:
    pid = dep.pid(service)
    return pid != before and running(pid)


def test_the_world_killed_mid_mission_resumes_it(dep: Deployment) -> None:
    r = httpx.post(
        f"{dep.faults}/api/v1/faults",
        json={"type": "drop", "rate": 0.2, "targets": ["*"]},
        headers=dep.auth,
    )
    assert r.status_code == 201, r.text
    try:
        mission_id = upload(dep)
        wait_for("four tasks achieved", lambda: achieved_at_least(dep, mission_id, 4), 120)
        before = dep.pid("world")
        achieved_before = mission(dep, mission_id)["achieved"]  # type: ignore[index]
        os.kill(before, signal.SIGKILL)
        wait_for("the launcher to restart the world", lambda: restarted(dep, "world", before), 30)
        injector = dep.pid("faults")
        os.kill(injector, signal.SIGKILL)
        wait_for("the injector back", lambda: restarted(dep, "faults", injector), 30)

        def rules() -> list[dict[str, Any]] | None:
            try:
                got: list[dict[str, Any]] = httpx.get(
                    f"{dep.faults}/api/v1/faults", timeout=5
                ).json()["rules"]
            except (httpx.HTTPError, ValueError):
                return None
            return got

        kept = wait_for("the injector's rules", rules, 30)
        assert [(r["type"], r["rate"]) for r in kept] == [("drop", 0.2)]
        done = completed(dep, mission_id)
    finally:
        httpx.post(f"{dep.faults}/api/v1/reset", headers=dep.auth, timeout=10)
    assert done["achieved"] == len(done["tasks"]) >= achieved_before
    assert done["dropped"] > 0
    trace = valid_trace(dep, mission_id)
    assert not any(e["ev"] == "kill" for e in trace)  # nobody was taken for dead


def test_a_paused_leader_comes_back_as_a_fresh_member(dep: Deployment) -> None:
    mission_id = upload(dep)

    def a_leader() -> str | None:
        rows = dep.try_get("/api/v1/robots") or []
        return next((r["id"] for r in rows if r.get("role") == "leader"), None)

    wait_for("a task achieved", lambda: achieved_at_least(dep, mission_id, 1), 120)
    victim: str = wait_for("a coalition leader", a_leader, 60, every=0.2)
    pid = dep.pid(victim)
    os.kill(pid, signal.SIGSTOP)
    try:

        def seen_dead() -> bool:
            rows = dep.try_get("/api/v1/robots") or []
            return any(r["id"] == victim and not r["alive"] for r in rows)

        wait_for(f"{victim} to be taken for dead", seen_dead, 20)
        world = dep.own_trace("world", mission_id)
        wait_for(
            "the world's kill event",
            lambda: f'"robot": "{victim}"' in world.read_text() and "kill" in world.read_text(),
            10,
        )
    finally:
        os.kill(pid, signal.SIGCONT)

    def back() -> bool:
        rows = dep.try_get("/api/v1/robots") or []
        return any(r["id"] == victim and r["alive"] for r in rows) and any(
            json.loads(line).get("ev") == "revive" for line in world.read_text().splitlines()
        )

    wait_for(f"{victim} back and revived", back, 30)
    done = completed(dep, mission_id)
    assert done["dropped"] == 0, "this mission ran without a drop rule"
    trace = valid_trace(dep, mission_id)
    kills = [e for e in trace if e["ev"] == "kill"]
    revives = [e for e in trace if e["ev"] == "revive"]
    assert [e["robot"] for e in kills] == [victim] and [e["robot"] for e in revives] == [victim]
    assert kills[0]["step"] <= revives[0]["step"]
    assert running(pid), "the paused agent is the same process, back"


def test_the_router_killed_mid_mission_loses_nobody(dep: Deployment) -> None:
    mission_id = upload(dep)
    wait_for("three tasks achieved", lambda: achieved_at_least(dep, mission_id, 3), 120)
    before = dep.pid("router")
    os.kill(before, signal.SIGKILL)
    wait_for("the launcher to restart the router", lambda: restarted(dep, "router", before), 30)
    done = completed(dep, mission_id)
    assert done["achieved"] == len(done["tasks"])
    trace = valid_trace(dep, mission_id)
    assert not any(e["ev"] == "kill" for e in trace), "a router restart killed a robot"
    robots = dep.get("/api/v1/robots")
    assert len(robots) == 9 and all(r["alive"] for r in robots)


def test_nothing_left_behind(dep: Deployment) -> None:
    """The deployment's processes are all still the ones the launcher runs (no agent
    exited along the way): nine robots alive."""
    plan = dep.plan()["services"]
    for rid in (f"r{i}" for i in range(1, 10)):
        assert running(int(plan[rid]["pid"])), f"{rid} exited: {Path(plan[rid]['log'])}"
