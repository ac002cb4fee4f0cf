"""compose.yaml in containers: `docker compose up` of the 13 services, as a user runs it.

The test starts the Docker engine if it is not running (and stops it afterwards only then),
builds the image (from MRCF_BASE_IMAGE, else mrcf-base:bookworm when it exists, else
python:3.11-slim; offline from docker/wheels/, filled by scripts/build-wheels.sh when
empty), and brings the deployment up under a project name of its own, on free host
ports, with a token and its own copy of the bind-mounted data directory (an override
file remaps ./data/...), auth on (compose's credentials service). The router's port is
published (compose.router-port.yaml) only so that the test reads the agents' RobotState
counters with the read-only observer's credentials.

1. A baseline run of construction-9 (seed 1, no faults): its steps are compared with the
   simulator's for the same seed.
2. Under faults: 20% drop on every robot, one heavy robot's container SIGKILLed through
   the injector (method docker), one robot's container cut off the network for 15 s
   (partition) and healed, then the router's, the world's and the commander's processes
   SIGKILLed in turn; compose's restart policy brings each back. The mission completes
   and its merged trace passes the validator. (`docker kill` is not used on the
   infrastructure: Docker 20.10 records it as a manual stop, and no restart policy
   restarts a container after it; a SIGKILL of the container's process, as a crash or
   the kernel's OOM killer deals it, is restarted.)
3. The dashboard answers; `docker compose down -v` leaves no container, network or volume
   of the project.

Figures (build time, time to healthy, steps, tick overrun rate) are printed (`-s`).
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
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
import zenoh

from services.devtools.testbed import ROOT, free_port, poll, wait_for
from services.lab.validator import format_violations, validate
from services.protocol import keys
from services.protocol.deploy_trace import merge
from services.protocol.fabric import session_config
from services.protocol.mission import load_mission
from services.protocol.wire import RobotState, decode

MISSION = ROOT / "missions" / "construction-9.json"
TOKEN = "compose-secret-token"
SEED = 1
HEAVY = ("r6", "r7", "r8", "r9")
ROBOTS = [f"r{i}" for i in range(1, 10)]
LOCAL_BASE = "mrcf-base:bookworm"


def _run(*cmd: str, env: dict[str, str] | None = None, timeout: float = 900) -> str:
    proc = subprocess.run(
        list(cmd), capture_output=True, text=True, env=env, timeout=timeout, cwd=ROOT
    )
    assert proc.returncode == 0, f"{' '.join(cmd)}: {proc.stdout[-3000:]}{proc.stderr[-3000:]}"
    return proc.stdout


def _engine_up() -> bool:
    return subprocess.run(["docker", "info"], capture_output=True, timeout=60).returncode == 0


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """A running Docker engine; started here (and stopped afterwards) if it was not."""
    if shutil.which("docker") is None:
        pytest.fail("no docker CLI: `make compose-test` installs docker.io and the compose plugin")
    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode:
        _run(str(ROOT / "scripts" / "docker-ready.sh"), "plugin")  # the dev extra's plugin
    started: subprocess.Popen[bytes] | None = None
    if not _engine_up():
        log = tmp_path_factory.mktemp("dockerd") / "dockerd.log"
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
        return _run(
            "docker", "compose", "-p", self.project, *files, *args, env=self.env, timeout=timeout
        )

    def container(self, service: str) -> dict[str, Any]:
        cid = self("ps", "-a", "-q", service).split()
        assert len(cid) == 1, (service, cid)
        info: dict[str, Any] = json.loads(_run("docker", "inspect", cid[0]))[0]
        return info

    def get(self, path: str) -> Any:
        r = httpx.get(f"{self.api}{path}", timeout=10)
        r.raise_for_status()
        return r.json()

    def try_get(self, path: str) -> Any:
        try:
            return self.get(path)
        except httpx.HTTPError:
            return None

    def fault(self, body: dict[str, Any]) -> dict[str, Any]:
        r = httpx.post(f"{self.faults}/api/v1/faults", json=body, headers=self.auth, timeout=30)
        assert r.status_code == 201, r.text
        made: dict[str, Any] = r.json()
        return made


def _base_image() -> str:
    """MRCF_BASE_IMAGE; else mrcf-base:bookworm if it exists; else python:3.11-slim if it
    can be pulled; else mrcf-base:bookworm built from Debian's packages."""
    if os.environ.get("MRCF_BASE_IMAGE"):
        return os.environ["MRCF_BASE_IMAGE"]
    if subprocess.run(["docker", "image", "inspect", LOCAL_BASE], capture_output=True).returncode:
        public = "python:3.11-slim"
        if not subprocess.run(["docker", "pull", public], capture_output=True).returncode:
            return public
        _run(str(ROOT / "scripts" / "build-base-image.sh"))
    return LOCAL_BASE


def _data_override(tmp: Path, data: Path) -> Path:
    """An override giving every ./data/... bind mount a source under `data` (compose
    merges a service's volumes by their target)."""
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())
    services: dict[str, Any] = {}
    for name, svc in compose["services"].items():
        mounts = []
        for vol in svc.get("volumes", []):
            source, target, *mode = str(vol).split(":")
            if source.startswith("./data/"):
                mounts.append(
                    {
                        "type": "bind",
                        "source": str(data / source.removeprefix("./data/")),
                        "target": target,
                        "read_only": mode == ["ro"],
                        "bind": {"create_host_path": True},
                    }
                )
        if mounts:
            services[name] = {"volumes": mounts}
    path = tmp / "compose.test-data.yaml"
    path.write_text(yaml.safe_dump({"services": services}))
    return path


@pytest.fixture(scope="module")
def deployment(engine: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Compose]:
    tmp = tmp_path_factory.mktemp("compose")
    project = f"mrcftest{uuid.uuid4().hex[:8]}"
    api, faults, zport = free_port(), free_port(), free_port()
    env = {
        **os.environ,
        "MRCF_BASE_IMAGE": _base_image(),
        "MRCF_IMAGE": f"mrcf:{project}",
        "MRCF_API_TOKEN": TOKEN,
        "MRCF_API_PORT": str(api),
        "MRCF_FAULTS_PORT": str(faults),
        "MRCF_ZENOH_PORT": str(zport),
    }
    data = tmp / "data"
    dep = Compose(
        project=project,
        files=[
            ROOT / "compose.yaml",
            ROOT / "compose.router-port.yaml",
            _data_override(tmp, data),
        ],
        env=env,
        api=f"http://127.0.0.1:{api}",
        faults=f"http://127.0.0.1:{faults}",
        zenoh=f"tls/127.0.0.1:{zport}",
        data=data,
    )
    if not list((ROOT / "docker" / "wheels").glob("*.whl")):
        _run(str(ROOT / "scripts" / "build-wheels.sh"), sys.executable.replace("python", "pip"))
    try:
        t0 = time.monotonic()
        dep("build")
        dep.figures["build_s"] = round(time.monotonic() - t0, 1)
        t0 = time.monotonic()
        dep("up", "-d", "--wait", "--wait-timeout", "300")
        dep.figures["healthy_s"] = round(time.monotonic() - t0, 1)
        wait_for(
            "9 robots alive at the commander",
            lambda: (rb := dep.try_get("/api/v1/robots")) and sum(r["alive"] for r in rb) == 9,
            120,
            every=0.5,
        )
        yield dep
    finally:
        with contextlib.suppress(AssertionError):  # for a failure's report (pytest -rA)
            (tmp / "compose.log").write_text(dep("logs", "--no-color", timeout=120))
            print(f"compose logs: {tmp / 'compose.log'}")
        dep("down", "-v", "--remove-orphans", "--timeout", "20")
        subprocess.run(["docker", "rmi", "-f", f"mrcf:{project}"], capture_output=True)
        print(f"\ncompose figures: {json.dumps(dep.figures)}")
        left = _run(
            "docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={project}"
        )
        nets = _run("docker", "network", "ls", "-q", "--filter", f"name={project}")
        vols = _run("docker", "volume", "ls", "-q", "--filter", f"name={project}")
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


def _upload(dep: Compose) -> str:
    body = json.loads(MISSION.read_text())
    r = httpx.post(
        f"{dep.api}/api/v1/missions?seed={SEED}", json=body, headers=dep.auth, timeout=30
    )
    assert r.status_code == 202, r.text
    mission_id: str = r.json()["id"]
    return mission_id


def _completed(dep: Compose, mission_id: str, timeout: float = 300) -> dict[str, Any]:
    def done() -> dict[str, Any] | None:
        m: dict[str, Any] | None = dep.try_get(f"/api/v1/missions/{mission_id}")
        return m if m is not None and m["state"] == "completed" else None

    m = wait_for("the mission to complete", done, timeout, every=0.5)
    assert m["achieved"] == len(m["tasks"])
    return m


def _achieved(dep: Compose, mission_id: str, n: int) -> bool:
    m = dep.try_get(f"/api/v1/missions/{mission_id}")
    return m is not None and m["state"] == "running" and m["achieved"] >= n


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _valid_trace(dep: Compose, mission_id: str, tmp: Path) -> list[dict[str, Any]]:
    """The recorder's copy of the mission's trace (the commander's volume), merged and
    validated, after checking it against what each robot and the world kept on their own
    volumes (read first: the robots go on writing): event by event the same, nothing
    doubled, and all of it for every source that was not killed."""
    out = tmp / mission_id
    own = out / "own"
    own.mkdir(parents=True, exist_ok=True)
    for source in [*ROBOTS, "world"]:
        name = f"{source}.jsonl" if source != "world" else "world.jsonl"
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
    for path in sorted(own.glob("*.jsonl")):
        mine, rec = _lines(path), _lines(out / "recorded" / path.name)
        n = min(len(mine), len(rec))
        assert rec[:n] == mine[:n], f"{path.stem}: the recorder's copy differs from its own"
        if path.stem not in killed:
            assert len(rec) >= len(mine), (path.stem, len(rec), len(mine))
    spec = load_mission(MISSION).to_spec()
    trace = merge(spec, out / "recorded")
    violations = validate(spec, trace)
    assert not violations, format_violations(violations)
    assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
    return trace


def test_no_volume_is_mounted_by_two_services(engine: None) -> None:
    """Nothing shared but the fabric: each service's data volume is its own, as compose
    itself resolves the file."""
    config = json.loads(
        _run("docker", "compose", "-f", str(ROOT / "compose.yaml"), "config", "--format", "json")
    )
    users: dict[str, list[str]] = {}
    for name, svc in config["services"].items():
        for vol in svc.get("volumes", []):
            if vol.get("type") in ("volume", "bind") and vol.get("source"):
                users.setdefault(str(vol["source"]), []).append(name)
    shared = {source: names for source, names in users.items() if len(names) > 1}
    assert shared == {}, shared
    data = [
        n
        for n, svc in config["services"].items()
        if any(v.get("target") == "/data" for v in svc.get("volumes", []))
    ]
    assert {"world", "commander", *ROBOTS} <= set(data), data


def _sim_steps() -> int:
    out = _run(
        sys.executable, "-m", "services.devtools.cli", "sim", "--mission", str(MISSION),
        "--seed", str(SEED), "--json",
    )  # fmt: skip
    steps: int = json.loads(out)["steps"]
    return steps


def _moved(dep: Compose, mission_id: str, past: int) -> bool:
    """The mission's steps (the world's, as the commander reports them) are beyond `past`,
    or it has completed (a mission may end while a service is down)."""
    m = dep.try_get(f"/api/v1/missions/{mission_id}")
    return m is not None and (m["state"] == "completed" or int(m["steps"]) > past)


def _kill_process(dep: Compose, service: str, mission_id: str) -> float:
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
        lambda: _moved(dep, mission_id, at_kill + 2),
        120,
        every=0.1,
    )
    stall = time.monotonic() - t0
    wait_for(
        f"the engine to restart {service}",
        lambda: (
            (c := dep.container(service))["RestartCount"] > before["RestartCount"]
            and c["State"].get("Health", {}).get("Status") == "healthy"
        ),
        120,
        every=0.5,
    )
    return round(stall, 2)


def test_compose_deployment_in_containers(deployment: Compose, tmp_path: Path) -> None:
    dep = deployment
    # The dashboard and the health endpoint answer on the published port.
    page = httpx.get(f"{dep.api}/", timeout=10)
    assert page.status_code == 200 and "<html" in page.text.lower()
    assert dep.get("/api/v1/health")["status"] == "ok"
    backends = httpx.get(f"{dep.faults}/api/v1/backends", timeout=10).json()
    assert (backends["kill"], backends["partition"]) == ("docker", "docker"), backends
    # Each robot in a container of its own, with its own address on the compose network.
    addresses = {
        r: next(iter(dep.container(r)["NetworkSettings"]["Networks"].values()))["IPAddress"]
        for r in (f"r{i}" for i in range(1, 10))
    }
    assert len(set(addresses.values())) == 9, addresses
    assert len({rb["host"] for rb in dep.get("/api/v1/robots")}) == 9

    counters = Counters(dep)
    try:
        # 1. The baseline: construction-9, seed 1, no faults.
        baseline = _upload(dep)
        done = _completed(dep, baseline)
        dep.figures["steps_containers"] = done["steps"]
        dep.figures["steps_sim"] = _sim_steps()
        _valid_trace(dep, baseline, tmp_path)

        # 2. The same mission under faults.
        dep.fault({"type": "drop", "rate": 0.2, "targets": ["*"]})
        mission_id = _upload(dep)
        wait_for("four tasks achieved", lambda: _achieved(dep, mission_id, 4), 120, every=0.5)
        robots = {rb["id"]: rb for rb in dep.get("/api/v1/robots")}
        victim = next((h for h in HEAVY if robots[h].get("task")), "r7")
        killed = dep.fault({"type": "kill", "targets": [victim]})
        assert killed["kills"][0]["method"] == "docker", killed
        wait_for(
            f"{victim}'s container to be dead",
            lambda: not dep.container(victim)["State"]["Running"],
            15,
        )
        wait_for(
            f"{victim} to be seen dead",
            lambda: any(rb["id"] == victim and not rb["alive"] for rb in dep.get("/api/v1/robots")),
            15,
        )
        island = "r2"
        cut = dep.fault({"type": "partition", "targets": [island], "duration_s": 15})
        assert cut["cuts"] and all(c["ok"] for c in cut["cuts"]), cut
        assert dep.container(island)["NetworkSettings"]["Networks"] == {}
        # Its lease runs out at the router (3 s) unless its link outlives the cut.
        dep.figures["partitioned_seen_dead"] = bool(
            poll(
                lambda: any(
                    rb["id"] == island and not rb["alive"] for rb in dep.get("/api/v1/robots")
                ),
                14,
            )
        )
        wait_for(
            f"{island}'s container back on the network",
            lambda: dep.container(island)["NetworkSettings"]["Networks"],
            40,
        )
        wait_for(
            f"{island} alive again",
            lambda: any(rb["id"] == island and rb["alive"] for rb in dep.get("/api/v1/robots")),
            60,
        )
        # 3. Infrastructure faults: each process SIGKILLed, restarted by the engine.
        for service in ("router", "world", "commander"):
            m = dep.try_get(f"/api/v1/missions/{mission_id}")
            if m is not None and m["state"] == "completed":
                break
            dep.figures[f"{service}_stall_s"] = _kill_process(dep, service, mission_id)
        done = _completed(dep, mission_id)
        dep.figures["steps_containers_faults"] = done["steps"]
        trace = _valid_trace(dep, mission_id, tmp_path)
        assert any(e["ev"] == "kill" and e["robot"] == victim for e in trace)
        # Store-and-forward over a real cut: what the island wrote reached the recorder.
        recorder = dep.get(f"/api/v1/missions/{mission_id}/trace")["sources"][island]
        dep.figures["island_trace"] = recorder
        assert not dep.container(victim)["State"]["Running"]  # a killed robot stays dead
        overruns, ticks = counters.rate()
        dep.figures["tick_overruns"] = overruns
        dep.figures["ticks"] = ticks
        dep.figures["tick_overrun_rate"] = round(overruns / max(ticks, 1), 4)
        assert len(counters.last) >= 8, sorted(counters.last)
    finally:
        counters.close()
    assert poll(lambda: dep.get("/api/v1/health")["status"] == "ok", 30)
