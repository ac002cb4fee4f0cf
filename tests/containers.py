"""Compose deployments in containers: the helpers tests/test_compose.py and
tests/test_sites.py share.

- `engine_running(tmp)`: a running Docker engine, started by hand (and stopped after) when
  it is not running; conftest.py's `engine` fixture wraps it for a module.
- `deploy(tmp, files, robots)`: build the image (from `base_image()`; offline from
  docker/wheels/, filled by scripts/build-wheels.sh when empty) and bring the compose
  files up under a project name of its own, on free host ports (MRCF_API_PORT,
  MRCF_FAULTS_PORT, MRCF_ZENOH_PORT), with a token and its own copy of the bind-mounted
  data directory (`data_override`); waits until `robots` are alive at the commander.
  Always, in `finally`: the logs saved, `docker compose down -v`, the image removed, and
  no container, network or volume of the project left.
- `Compose` runs `docker compose` on the project and talks to its REST APIs; `Counters`
  reads the agents' RobotStates on the fabric as the read-only observer; `upload`,
  `completed`, `achieved`, `valid_trace` (the merged trace, validated), `moved` and
  `kill_process` (a SIGKILL of a service's process, restarted by the engine) are the
  mission steps both tests take. Every wait polls against a deadline (`wait_for`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
import zenoh

from services.devtools.chaos.losses import unrecorded
from services.devtools.testbed import ROOT, free_port, wait_for
from services.lab.validator import format_violations, validate
from services.protocol import keys
from services.protocol.deploy_trace import merge
from services.protocol.fabric import session_config
from services.protocol.mission import load_mission
from services.protocol.wire import RobotState, decode

MISSION = ROOT / "missions" / "construction-9.json"
TOKEN = "compose-secret-token"
SEED = 1
ROBOTS = [f"r{i}" for i in range(1, 10)]
LOCAL_BASE = "mrcf-base:bookworm"


def run(*cmd: str, env: dict[str, str] | None = None, timeout: float = 900) -> str:
    proc = subprocess.run(
        list(cmd), capture_output=True, text=True, env=env, timeout=timeout, cwd=ROOT
    )
    assert proc.returncode == 0, f"{' '.join(cmd)}: {proc.stdout[-3000:]}{proc.stderr[-3000:]}"
    return proc.stdout


def _engine_up() -> bool:
    return subprocess.run(["docker", "info"], capture_output=True, timeout=60).returncode == 0


@contextlib.contextmanager
def engine_running(tmp: Path) -> Iterator[None]:
    """A running Docker engine; started here (and stopped afterwards) if it was not."""
    if shutil.which("docker") is None:
        pytest.fail("no docker CLI: `make compose-test` installs docker.io and the compose plugin")
    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode:
        run(str(ROOT / "scripts" / "docker-ready.sh"), "plugin")  # the dev extra's plugin
    started: subprocess.Popen[bytes] | None = None
    if not _engine_up():
        log = tmp / "dockerd.log"
        with log.open("wb") as out:
            started = subprocess.Popen(["dockerd"], stdout=out, stderr=subprocess.STDOUT)
        wait_for("the Docker engine", _engine_up, 120, every=0.5)
    try:
        yield
    finally:
        if started is not None:
            started.send_signal(signal.SIGTERM)
            started.wait(timeout=60)


@dataclass
class Compose:
    project: str
    files: list[Path]
    env: dict[str, str]
    api: str
    faults: str
    zenoh: str
    data: Path
    figures: dict[str, Any] = field(default_factory=dict)

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {TOKEN}"}

    def __call__(self, *args: str, timeout: float = 900) -> str:
        files = [a for f in self.files for a in ("-f", str(f))]
        return run(
            "docker", "compose", "-p", self.project, *files, *args, env=self.env, timeout=timeout
        )

    def container(self, service: str) -> dict[str, Any]:
        cid = self("ps", "-a", "-q", service).split()
        assert len(cid) == 1, (service, cid)
        info: dict[str, Any] = json.loads(run("docker", "inspect", cid[0]))[0]
        return info

    def network(self, name: str) -> str:
        """The engine's name of the compose file's network `name`."""
        return f"{self.project}_{name}"

    def get(self, path: str) -> Any:
        r = httpx.get(f"{self.api}{path}", timeout=10)
        r.raise_for_status()
        return r.json()

    def try_get(self, path: str) -> Any:
        try:
            return self.get(path)
        except httpx.HTTPError:
            return None

    def robots(self) -> dict[str, dict[str, Any]]:
        """GET /robots by id ({} while the commander does not answer)."""
        return {rb["id"]: rb for rb in self.try_get("/api/v1/robots") or []}

    def fault(self, body: dict[str, Any]) -> dict[str, Any]:
        r = httpx.post(f"{self.faults}/api/v1/faults", json=body, headers=self.auth, timeout=30)
        assert r.status_code == 201, r.text
        made: dict[str, Any] = r.json()
        return made


def base_image() -> str:
    """MRCF_BASE_IMAGE; else mrcf-base:bookworm if it exists; else python:3.11-slim if it
    can be pulled; else mrcf-base:bookworm built from Debian's packages."""
    if os.environ.get("MRCF_BASE_IMAGE"):
        return os.environ["MRCF_BASE_IMAGE"]
    if subprocess.run(["docker", "image", "inspect", LOCAL_BASE], capture_output=True).returncode:
        public = "python:3.11-slim"
        if not subprocess.run(["docker", "pull", public], capture_output=True).returncode:
            return public
        run(str(ROOT / "scripts" / "build-base-image.sh"))
    return LOCAL_BASE


class _TaggedLoader(yaml.SafeLoader):
    """A safe loader that reads compose's `!reset` and `!override` (compose.sites.yaml) as
    the plain values they tag."""


def _tagged(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> Any:
    if suffix == "reset":
        return None
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node) if isinstance(node, yaml.ScalarNode) else None


_TaggedLoader.add_multi_constructor("!", _tagged)


def data_override(tmp: Path, data: Path, files: Sequence[Path]) -> Path:
    """An override giving every ./data/... bind mount of `files` a source under `data`
    (compose merges a service's volumes by their target); a service a later file resets
    (`!reset null`) gets none."""
    services: dict[str, dict[str, dict[str, Any]]] = {}  # service -> target -> mount
    for path in files:
        compose = yaml.load(path.read_text(), Loader=_TaggedLoader)
        for name, svc in (compose.get("services") or {}).items():
            if svc is None:  # `!reset null`: the service is gone from the project
                services.pop(name, None)
                continue
            for vol in svc.get("volumes", []):
                source, target, *mode = str(vol).split(":")
                if source.startswith("./data/"):
                    services.setdefault(name, {})[target] = {
                        "type": "bind",
                        "source": str(data / source.removeprefix("./data/")),
                        "target": target,
                        "read_only": mode == ["ro"],
                        "bind": {"create_host_path": True},
                    }
    override = {
        "services": {name: {"volumes": list(m.values())} for name, m in services.items() if m}
    }
    out = tmp / "compose.test-data.yaml"
    out.write_text(yaml.safe_dump(override))
    return out


@contextlib.contextmanager
def deploy(
    tmp: Path,
    files: Sequence[Path],
    robots: int = 9,
    prefix: str = "mrcftest",
    services: Sequence[str] = (),
) -> Iterator[Compose]:
    """`files` (plus the data override) built and up under a project of its own (only
    `services`, when given), until `robots` are alive at the commander; taken down, with
    no trace left, afterwards."""
    project = f"{prefix}{uuid.uuid4().hex[:8]}"
    api, faults, zport = free_port(), free_port(), free_port()
    env = {
        **os.environ,
        "MRCF_BASE_IMAGE": base_image(),
        "MRCF_IMAGE": f"mrcf:{project}",
        "MRCF_API_TOKEN": TOKEN,
        "MRCF_API_PORT": str(api),
        "MRCF_FAULTS_PORT": str(faults),
        "MRCF_ZENOH_PORT": str(zport),
    }
    data = tmp / "data"
    dep = Compose(
        project=project,
        files=[*files, data_override(tmp, data, files)],
        env=env,
        api=f"http://127.0.0.1:{api}",
        faults=f"http://127.0.0.1:{faults}",
        zenoh=f"tls/127.0.0.1:{zport}",
        data=data,
    )
    if not list((ROOT / "docker" / "wheels").glob("*.whl")):
        run(str(ROOT / "scripts" / "build-wheels.sh"), sys.executable.replace("python", "pip"))
    try:
        t0 = time.monotonic()
        dep("build")
        dep.figures["build_s"] = round(time.monotonic() - t0, 1)
        t0 = time.monotonic()
        dep("up", "-d", "--wait", "--wait-timeout", "300", *services)
        dep.figures["healthy_s"] = round(time.monotonic() - t0, 1)
        wait_for(
            f"{robots} robots alive at the commander",
            lambda: sum(r["alive"] for r in dep.robots().values()) == robots,
            120,
            every=0.5,
        )
        yield dep
    finally:
        with contextlib.suppress(AssertionError):  # for a failure's report (pytest -rA)
            (tmp / "compose.log").write_text(dep("logs", "--no-color", "--timestamps", timeout=120))
            print(f"compose logs: {tmp / 'compose.log'}")
        dep("down", "-v", "--remove-orphans", "--timeout", "20")
        subprocess.run(["docker", "rmi", "-f", f"mrcf:{project}"], capture_output=True)
        print(f"\ncompose figures: {json.dumps(dep.figures)}")
        left = run("docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={project}")
        nets = run("docker", "network", "ls", "-q", "--filter", f"name={project}")
        vols = run("docker", "volume", "ls", "-q", "--filter", f"name={project}")
        assert not (left.split() or nets.split() or vols.split()), (left, nets, vols)


class Counters:
    """The agents' last RobotState each, read on the fabric as the observer."""

    def __init__(self, dep: Compose) -> None:
        conf = session_config(
            "client",
            dep.zenoh,
            3000,
            credentials=dep.data / "credentials" / "observer" / "zenoh.json",
        )
        self.session = zenoh.open(conf)
        self.last: dict[str, RobotState] = {}
        self.sub = self.session.declare_subscriber(keys.STATE_ALL, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            state = decode(RobotState, sample.payload.to_bytes())
        except ValueError:
            return
        prev = self.last.get(state.robot)
        if prev is None or state.ticks >= prev.ticks:
            self.last[state.robot] = state

    def rate(self) -> tuple[int, int]:
        states = list(self.last.values())
        return sum(s.tick_overruns for s in states), sum(s.ticks for s in states)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def upload(dep: Compose) -> str:
    body = json.loads(MISSION.read_text())
    r = httpx.post(
        f"{dep.api}/api/v1/missions?seed={SEED}", json=body, headers=dep.auth, timeout=30
    )
    assert r.status_code == 202, r.text
    mission_id: str = r.json()["id"]
    return mission_id


def completed(dep: Compose, mission_id: str, timeout: float = 300) -> dict[str, Any]:
    def done() -> dict[str, Any] | None:
        m: dict[str, Any] | None = dep.try_get(f"/api/v1/missions/{mission_id}")
        return m if m is not None and m["state"] == "completed" else None

    m = wait_for("the mission to complete", done, timeout, every=0.5)
    assert m["achieved"] == len(m["tasks"])
    return m


def achieved(dep: Compose, mission_id: str, n: int) -> bool:
    m = dep.try_get(f"/api/v1/missions/{mission_id}")
    return m is not None and m["state"] == "running" and m["achieved"] >= n


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def valid_trace(dep: Compose, mission_id: str, tmp: Path) -> list[dict[str, Any]]:
    """The recorder's copy of the mission's trace (the commander's volume), merged and
    validated, after checking it against what each robot and the world kept on their own
    volumes (read first: the robots go on writing): event by event the same, nothing
    doubled, and all of it for every source that was not killed."""
    out = tmp / mission_id
    own = out / "own"
    own.mkdir(parents=True, exist_ok=True)
    for source in [*ROBOTS, "world"]:
        name = f"{source}.jsonl"
        with contextlib.suppress(AssertionError):  # a robot that never had the mission
            dep("cp", f"{source}:/data/traces/{mission_id}/{name}", str(own / name))
    wait_for(
        "the recorder to hold the trace",
        lambda: (t := dep.try_get(f"/api/v1/missions/{mission_id}/trace")) and t["complete"],
        60,
        every=0.5,
    )
    dep("cp", f"commander:/data/recorded/{mission_id}", str(out / "recorded"))
    killed = {
        json.loads(line).get("robot")
        for line in _lines(out / "recorded" / "world.jsonl")
        if '"kill"' in line
    }
    faults = unrecorded(own, out / "recorded", {str(r) for r in killed})
    assert not faults, faults
    spec = load_mission(MISSION).to_spec()
    trace = merge(spec, out / "recorded")
    violations = validate(spec, trace)
    assert not violations, format_violations(violations)
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    return trace


def moved(dep: Compose, mission_id: str, past: int) -> bool:
    """The mission's steps (the world's, as the commander reports them) are beyond `past`,
    or it has completed (a mission may end while a service is down)."""
    m = dep.try_get(f"/api/v1/missions/{mission_id}")
    return m is not None and (m["state"] == "completed" or int(m["steps"]) > past)


def kill_process(dep: Compose, service: str, mission_id: str) -> float:
    """SIGKILL the service's process (what a crash looks like to the engine), wait until
    compose's restart policy has it running and healthy again; returns the stall: the
    seconds from the kill until the mission's steps are two past what they were at the
    kill (one world state may have been on its way; two steps are 0.2 s of a mission that
    never stopped), or it has completed."""
    before = dep.container(service)
    m = dep.try_get(f"/api/v1/missions/{mission_id}")
    at_kill = int(m["steps"]) if m is not None else 0
    t0 = time.monotonic()
    os.kill(before["State"]["Pid"], signal.SIGKILL)
    wait_for(
        f"the mission to move again after {service}'s kill",
        lambda: moved(dep, mission_id, at_kill + 2),
        120,
        every=0.1,
    )
    stall = time.monotonic() - t0
    restarted(dep, service, before)
    return round(stall, 2)


def restarted(dep: Compose, service: str, before: dict[str, Any]) -> None:
    """Wait until the engine has restarted `service` (since `before`, its inspection) and it
    is healthy again."""
    wait_for(
        f"the engine to restart {service}",
        lambda: (
            (c := dep.container(service))["RestartCount"] > before["RestartCount"]
            and c["State"].get("Health", {}).get("Status") == "healthy"
        ),
        120,
        every=0.5,
    )
