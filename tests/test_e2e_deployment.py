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
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest

from services.deploy_trace import merge
from services.mission import load_mission
from services.testbed import ROOT, free_port, wait_for
from services.validator import format_violations, validate

MISSION = ROOT / "missions" / "construction-9.json"
TOKEN = "e2e-secret-token"
HEAVY = ("r6", "r7", "r8", "r9")


@dataclass
class Deployment:
    proc: subprocess.Popen[bytes]
    data: Path
    api: str
    faults: str

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {TOKEN}"}

    def plan(self) -> dict[str, Any]:
        plan: dict[str, Any] = json.loads((self.data / "launcher.json").read_text())
        return plan

    def pid(self, service: str) -> int:
        pid = self.plan()["services"][service]["pid"]
        return int(pid) if pid else -1

    def get(self, path: str) -> Any:
        r = httpx.get(f"{self.api}{path}", timeout=5)
        r.raise_for_status()
        return r.json()

    def try_get(self, path: str) -> Any:
        try:
            return self.get(path)
        except (httpx.HTTPError, ValueError):
            return None


@pytest.fixture
def deployment(tmp_path: Path) -> Iterator[Deployment]:
    data = tmp_path / "data"
    api_port, faults_port, zenoh_port = free_port(), free_port(), free_port()
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "services.cli", "up", "--no-mission",
            "--zenoh-port", str(zenoh_port), "--api-port", str(api_port),
            "--faults-port", str(faults_port), "--data-dir", str(data),
            "--tick", "0.1", "--token", TOKEN,
        ],
        cwd=ROOT,
        stdout=(tmp_path / "launcher.log").open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    dep = Deployment(proc, data, f"http://127.0.0.1:{api_port}", f"http://127.0.0.1:{faults_port}")
    children: set[int] = set()
    try:
        wait_for("the launcher's plan file", lambda: (data / "launcher.json").exists(), 60)

        def robots_up() -> bool:
            robots = dep.try_get("/api/v1/robots")
            return bool(robots) and sum(1 for r in robots if r["alive"] and r.get("speed")) >= 9

        wait_for("the commander and 9 announced robots", robots_up, 120)
        children = {p.pid for p in psutil.Process(proc.pid).children(recursive=True)}
        yield dep
    finally:
        children |= _children(proc.pid)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=40)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
        leftovers = [pid for pid in children if _running(pid)]
        for pid in leftovers:
            os.kill(pid, signal.SIGKILL)
        assert not leftovers, f"processes left behind after the launcher stopped: {leftovers}"


def _children(pid: int) -> set[int]:
    try:
        return {p.pid for p in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


def _running(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def upload(dep: Deployment) -> str:
    r = httpx.post(
        f"{dep.api}/api/v1/missions", json=json.loads(MISSION.read_text()), headers=dep.auth
    )
    assert r.status_code == 202, r.text
    mission_id: str = r.json()["id"]
    return mission_id


def mission(dep: Deployment, mission_id: str) -> dict[str, Any] | None:
    m: dict[str, Any] | None = dep.try_get(f"/api/v1/missions/{mission_id}")
    return m


def achieved_at_least(dep: Deployment, mission_id: str, n: int) -> bool:
    m = mission(dep, mission_id)
    return m is not None and m["state"] == "running" and m["achieved"] >= n


def check_trace(dep: Deployment, mission_id: str) -> list[dict[str, Any]]:
    spec = load_mission(MISSION).to_spec()
    trace = merge(spec, dep.data / "traces" / mission_id)
    violations = validate(spec, trace)
    assert not violations, format_violations(violations)
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    return trace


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
    trace = check_trace(dep, mission_id)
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
        lambda: _running(dep.pid("commander")) and dep.pid("commander") != before,
        60,
    )
    done = wait_for(
        "the restarted commander to show the mission completed",
        lambda: (m := mission(dep, mission_id)) is not None and m["state"] == "completed" and m,
        300,
        every=0.5,
    )
    assert done["achieved"] == len(done["tasks"])
    check_trace(dep, mission_id)
