"""The whole deployment for tests: `mrcf up --no-mission` on free ports, as a user runs it.

`deployed(tmp_path)` starts the launcher (router, world, commander, fault injector and the
9 agents of construction-9), waits until the commander sees the 9 robots announced, and
on the way out stops the launcher and fails if any process it started is left behind.
`upload`, `mission`, `achieved_at_least`, `completed` and `valid_trace` are what the
end-to-end tests do with construction-9 on it, over REST.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import psutil

from services.devtools.testbed import ROOT, free_port, wait_for
from services.lab.validator import format_violations, validate
from services.protocol.deploy_trace import merge
from services.protocol.mission import load_mission

TOKEN = "e2e-secret-token"
MISSION = ROOT / "missions" / "construction-9.json"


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


def children(pid: int) -> set[int]:
    try:
        return {p.pid for p in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


def running(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def stop_process(proc: subprocess.Popen[bytes], known: set[int]) -> list[int]:
    """SIGTERM the launcher, SIGKILL what is left; returns the leftovers it had to kill."""
    known |= children(proc.pid)
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=40)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    leftovers = [pid for pid in known if running(pid)]
    for pid in leftovers:
        os.kill(pid, signal.SIGKILL)
    return leftovers


@contextmanager
def deployed(tmp_path: Path, tick: float = 0.1) -> Iterator[Deployment]:
    data = tmp_path / "data"
    api_port, faults_port, zenoh_port = free_port(), free_port(), free_port()
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "services.devtools.cli", "up", "--no-mission",
            "--zenoh-port", str(zenoh_port), "--api-port", str(api_port),
            "--faults-port", str(faults_port), "--data-dir", str(data),
            "--tick", str(tick), "--token", TOKEN,
        ],
        cwd=ROOT,
        stdout=(tmp_path / "launcher.log").open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    dep = Deployment(proc, data, f"http://127.0.0.1:{api_port}", f"http://127.0.0.1:{faults_port}")
    known: set[int] = set()
    try:
        wait_for("the launcher's plan file", lambda: (data / "launcher.json").exists(), 60)

        def robots_up() -> bool:
            robots = dep.try_get("/api/v1/robots")
            return bool(robots) and sum(1 for r in robots if r["alive"] and r.get("speed")) >= 9

        wait_for("the commander and 9 announced robots", robots_up, 120)
        known = children(proc.pid)
        yield dep
    finally:
        leftovers = stop_process(proc, known)
        assert not leftovers, f"processes left behind after the launcher stopped: {leftovers}"


def upload(dep: Deployment) -> str:
    """POST construction-9; its mission id (202 asserted)."""
    body = json.loads(MISSION.read_text())
    r = httpx.post(f"{dep.api}/api/v1/missions", json=body, headers=dep.auth, timeout=10)
    assert r.status_code == 202, r.text
    mission_id: str = r.json()["id"]
    return mission_id


def mission(dep: Deployment, mission_id: str) -> dict[str, Any] | None:
    m: dict[str, Any] | None = dep.try_get(f"/api/v1/missions/{mission_id}")
    return m


def achieved_at_least(dep: Deployment, mission_id: str, n: int) -> bool:
    m = mission(dep, mission_id)
    return m is not None and m["state"] == "running" and m["achieved"] >= n


def completed(dep: Deployment, mission_id: str) -> dict[str, Any]:
    """Wait for the mission to complete; it must never leave running meanwhile."""

    def done() -> dict[str, Any] | None:
        m = mission(dep, mission_id)
        assert m is None or m["state"] in ("running", "completed"), m
        return m if m is not None and m["state"] == "completed" else None

    m: dict[str, Any] = wait_for("the mission to complete", done, 300, every=0.5)
    return m


def valid_trace(dep: Deployment, mission_id: str) -> list[dict[str, Any]]:
    """The mission's merged trace, asserted complete with no violation."""
    spec = load_mission(MISSION).to_spec()
    trace = merge(spec, dep.data / "traces" / mission_id)
    violations = validate(spec, trace)
    assert not violations, format_violations(violations)
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    return trace
