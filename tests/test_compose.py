"""compose.yaml in containers: `docker compose up` of the 13 services, as a user runs it.

The helpers are tests/containers.py's (shared with tests/test_sites.py). The test starts
the Docker engine if it is not running (and stops it afterwards only then), builds the
image (from MRCF_BASE_IMAGE, else mrcf-base:bookworm when it exists, else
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

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from services.devtools.testbed import ROOT, poll, wait_for
from tests.containers import (
    MISSION,
    ROBOTS,
    SEED,
    Compose,
    Counters,
    achieved,
    completed,
    deploy,
    kill_process,
    run,
    upload,
    valid_trace,
)

HEAVY = ("r6", "r7", "r8", "r9")


@pytest.fixture(scope="module")
def deployment(engine: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Compose]:
    files = [ROOT / "compose.yaml", ROOT / "compose.router-port.yaml"]
    with deploy(tmp_path_factory.mktemp("compose"), files) as dep:
        yield dep


def test_no_volume_is_mounted_by_two_services(engine: None) -> None:
    """Nothing shared but the fabric: each service's data volume is its own, as compose
    itself resolves the file."""
    config = json.loads(
        run("docker", "compose", "-f", str(ROOT / "compose.yaml"), "config", "--format", "json")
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
    out = run(
        sys.executable, "-m", "services.devtools.cli", "sim", "--mission", str(MISSION),
        "--seed", str(SEED), "--json",
    )  # fmt: skip
    steps: int = json.loads(out)["steps"]
    return steps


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
        baseline = upload(dep)
        done = completed(dep, baseline)
        dep.figures["steps_containers"] = done["steps"]
        dep.figures["steps_sim"] = _sim_steps()
        valid_trace(dep, baseline, tmp_path)

        # 2. The same mission under faults.
        dep.fault({"type": "drop", "rate": 0.2, "targets": ["*"]})
        mission_id = upload(dep)
        wait_for("four tasks achieved", lambda: achieved(dep, mission_id, 4), 120, every=0.5)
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
            dep.figures[f"{service}_stall_s"] = kill_process(dep, service, mission_id)
        done = completed(dep, mission_id)
        dep.figures["steps_containers_faults"] = done["steps"]
        trace = valid_trace(dep, mission_id, tmp_path)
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
