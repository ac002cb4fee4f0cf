"""The whole deployment for tests: `mrcf up --no-mission` on free ports, as a user runs it.

`deployed(tmp_path)` starts the launcher (router, world, commander, fault injector and the
9 agents of construction-9) with services/devtools/testbed.py's `start_deployment`, waits
until the commander sees the 9 robots announced, and on the way out stops the launcher and
fails if any process it started is left behind. `upload`, `mission`, `achieved_at_least`,
`completed` and `valid_trace` are what the end-to-end tests do with construction-9 on it,
over REST.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from services.devtools.chaos.losses import copy_faults
from services.devtools.testbed import (
    ROOT,
    LocalDeployment,
    deployment_ready,
    process_running,
    start_deployment,
    stop_deployment,
    stop_process,
    wait_for,
)
from services.lab.validator import format_violations, validate
from services.protocol.deploy_trace import merge
from services.protocol.mission import load_mission

__all__ = [
    "MISSION",
    "TOKEN",
    "Deployment",
    "achieved_at_least",
    "completed",
    "deployed",
    "mission",
    "running",
    "stop_process",
    "upload",
    "valid_trace",
]

TOKEN = "e2e-secret-token"
MISSION = ROOT / "missions" / "construction-9.json"
ROBOTS = 9

running = process_running


@dataclass
class Deployment(LocalDeployment):
    """A running deployment whose services the tests address by pid."""

    def pid(self, name: str) -> int:
        """The pid of the service's current (or last) process, which every service has once
        the deployment is ready; fails naming the service when launcher.json has none."""
        pid = super().pid(name)
        assert pid is not None, f"no pid of {name} in {self.data / 'launcher.json'}"
        return pid


@contextmanager
def deployed(tmp_path: Path, tick: float = 0.1) -> Iterator[Deployment]:
    dep = Deployment(**vars(start_deployment(tmp_path, tick=tick, token=TOKEN)))
    try:
        wait_for("the launcher's plan file", lambda: (dep.data / "launcher.json").exists(), 60)
        wait_for(
            f"the commander and {ROBOTS} announced robots",
            lambda: deployment_ready(dep, ROBOTS),
            120,
        )
        yield dep
    finally:
        leftovers = stop_deployment(dep)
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


def recorded(dep: Deployment, mission_id: str) -> Path:
    """The recorder's copy of the mission's trace, once it holds all its sources said
    they hold; asserted to agree with what each source kept on its own disk (read first:
    the robots go on writing), event by event, and to hold all of it unless the source
    was killed before it could send the last of it."""
    sources = [p.name for p in (dep.data / "services").iterdir() if p.is_dir()]
    own = {s: _lines(dep.own_trace(s, mission_id)) for s in sources}
    wait_for("the recorder to hold the trace", lambda: dep.trace_recorded(mission_id), 60)
    trace_dir = dep.trace_dir(mission_id)
    killed = {e.get("robot") for e in _lines(trace_dir / "world.jsonl") if e.get("ev") == "kill"}
    copies = {s: _lines(trace_dir / dep.own_trace(s, mission_id).name) for s in own}
    faults = copy_faults(own, copies, {str(r) for r in killed})
    assert not faults, faults
    return trace_dir


def _lines(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def valid_trace(dep: Deployment, mission_id: str) -> list[dict[str, Any]]:
    """The mission's merged trace (the recorder's copy), asserted complete with no
    violation."""
    spec = load_mission(MISSION).to_spec()
    trace = merge(spec, recorded(dep, mission_id))
    violations = validate(spec, trace)
    assert not violations, format_violations(violations)
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    return trace


def trace_check_cli(dep: Deployment, mission_id: str) -> str:
    """`mrcf trace check` on the mission's trace directory, as a user runs it: asserted
    "ok" with exit 0; its output."""
    trace_dir = str(recorded(dep, mission_id))
    done = subprocess.run(
        [sys.executable, "-m", "services.devtools.cli", "trace", "check", trace_dir],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and done.stdout.startswith("ok"), done.stdout + done.stderr
    return done.stdout
