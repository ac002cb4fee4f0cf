"""The fault injector end to end: a real uvicorn server, real HTTP, a real Zenoh router.

The test process runs the router, the injector's app (in a uvicorn thread, as a Zenoh
client) and a second client session that watches `mrcf/faults/rules` and plays the
agents and the commander (RobotAnnounce, liveliness, MissionAnnounce). Kills hit real
processes. Every wait polls against a deadline.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest
import uvicorn
import zenoh
from fastapi import FastAPI

from netem.main import create_app
from netem.schedule import parse_schedule
from services.devtools.testbed import free_port
from services.protocol import keys
from services.protocol.config import DeploymentSettings
from services.protocol.fabric import Inbox, Publishers, session_config
from services.protocol.faults import FaultRules
from services.protocol.wire import KillOrder, MissionAnnounce, RobotAnnounce, decode, encode

ROOT = Path(__file__).resolve().parent.parent
TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
T = TypeVar("T")


def until(check: Callable[[], T | None], what: str, timeout: float = 10.0) -> T:
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value is not None and value is not False:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


@contextmanager
def serving(app: FastAPI) -> Iterator[str]:
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    try:
        until(lambda: server.started or not thread.is_alive(), "uvicorn to start")
        assert server.started, "uvicorn failed to start"
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=15)
        assert not thread.is_alive(), "uvicorn did not stop"


def settings(router_endpoint: str, data: Path, token: str = TOKEN) -> DeploymentSettings:
    """`data`: the injector's data directory (it keeps its rule set there), one per app."""
    return DeploymentSettings(
        zenoh_endpoint=router_endpoint, zenoh_mode="client", api_token=token, data_dir=data
    )


@contextmanager
def dummy_agent(robot: str, marker: str = "robot_agent") -> Iterator[subprocess.Popen[bytes]]:
    """A process whose command line looks like `... robot_agent --id {robot}`."""
    argv = [sys.executable, "-c", "import time; time.sleep(120)"]
    argv += [marker, "--id", robot] if marker else ["--id", robot]
    proc = subprocess.Popen(argv)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


# --------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def session(router_endpoint: str) -> Iterator[zenoh.Session]:
    s = zenoh.open(session_config("client", router_endpoint))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def pubs(session: zenoh.Session) -> Iterator[Publishers]:
    p = Publishers(session)
    try:
        yield p
    finally:
        p.close()


@pytest.fixture(scope="module")
def base_url(router_endpoint: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with serving(create_app(settings(router_endpoint, tmp_path_factory.mktemp("netem")))) as url:
        yield url


@pytest.fixture()
def http(base_url: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=f"{base_url}/api/v1", timeout=10) as client:
        assert client.post("/reset", headers=AUTH).status_code == 200
        yield client


class RulesWatcher:
    """Subscribes to the published rule sets and keeps the latest."""

    def __init__(self, session: zenoh.Session) -> None:
        self.inbox = Inbox(session)
        self.inbox.subscribe(keys.FAULT_RULES)
        self.received: list[FaultRules] = []

    def wait(
        self, pred: Callable[[FaultRules], bool], what: str, timeout: float = 10
    ) -> FaultRules:
        deadline = time.monotonic() + timeout
        while True:
            item = self.inbox.get(timeout=max(0.0, min(0.2, deadline - time.monotonic())))
            if item is not None:
                rules = decode(FaultRules, item.payload)
                self.received.append(rules)
                if pred(rules):
                    return rules
            if time.monotonic() > deadline:
                last = self.received[-1] if self.received else None
                raise AssertionError(f"timed out waiting for rules where {what}; last: {last}")


@pytest.fixture()
def watcher(session: zenoh.Session) -> Iterator[RulesWatcher]:
    w = RulesWatcher(session)
    try:
        # A first (periodic) publication proves the subscription reaches the injector, so
        # no change the test makes can be published before the watcher listens.
        w.wait(lambda r: True, "the first periodic publication", timeout=5)
        yield w
    finally:
        w.inbox.close()


def announce(
    pubs: Publishers, http: httpx.Client, robot: str, pid: int, host: str | None = None
) -> None:
    """Publish a RobotAnnounce until the injector lists the robot with that pid."""
    ann = RobotAnnounce(
        id=robot,
        capabilities=["push"],
        speed=1.0,
        start=(0.0, 0.0),
        pid=pid,
        host=host or socket.gethostname(),
    )

    def known() -> bool:
        pubs.put(keys.spec(robot), encode(ann))
        return any(a["id"] == robot and a["pid"] == pid for a in http.get("/agents").json())

    until(known, f"the injector to know {robot}")


def ids(rules: FaultRules) -> set[str]:
    return {r.id for r in rules.rules}


# --------------------------------------------------------------------- basics


def test_health_and_backends(http: httpx.Client) -> None:
    health = http.get("/health")
    assert health.status_code == 200 and health.json()["status"] == "ok"
    backends = http.get("/backends").json()
    assert backends["message"] is True
    assert backends["nftables"] is True  # CI installs nftables (and iproute2)
    assert isinstance(backends["tc_netem"], bool)
    # Not in a compose project's container: kills and partitions take the local paths.
    assert (backends["kill"], backends["partition"]) == ("local", "message")
    assert backends["docker"]


def test_rules_are_published_with_a_growing_version(
    http: httpx.Client, watcher: RulesWatcher
) -> None:
    made = http.post("/faults", json={"type": "drop", "rate": 0.3, "targets": ["*"]}, headers=AUTH)
    assert made.status_code == 201, made.text
    drop = made.json()
    assert drop["id"].startswith("drop-") and drop["rate"] == 0.3 and drop["expires_at"] is None
    assert drop["created_at"] == pytest.approx(time.time(), abs=5)
    first = watcher.wait(lambda r: drop["id"] in ids(r), "the drop rule is present")
    assert first.version == drop["version"]

    delay = http.post(
        "/faults",
        json={"type": "delay", "ms": 80, "targets": ["r1"], "kinds": ["bid"]},
        headers=AUTH,
    ).json()
    second = watcher.wait(lambda r: delay["id"] in ids(r), "the delay rule is present")
    assert second.version > first.version and ids(second) == {drop["id"], delay["id"]}

    assert http.delete(f"/faults/{drop['id']}", headers=AUTH).status_code == 200
    third = watcher.wait(lambda r: drop["id"] not in ids(r), "the drop rule is gone")
    assert third.version > second.version and ids(third) == {delay["id"]}
    listed = http.get("/faults").json()
    assert [r["id"] for r in listed["rules"]] == [delay["id"]]
    assert listed["version"] == third.version


def test_rule_set_is_republished_for_late_joiners(
    http: httpx.Client, session: zenoh.Session
) -> None:
    made = http.post("/faults", json={"type": "partition", "targets": ["r2"]}, headers=AUTH).json()
    late = RulesWatcher(session)  # subscribes after the change was published
    try:
        got = late.wait(lambda r: made["id"] in ids(r), "the periodic publication", timeout=5)
        again = late.wait(lambda r: True, "a second periodic publication", timeout=5)
        assert again.version == got.version  # re-publication, not a change
    finally:
        late.inbox.close()


def test_duration_expires_the_rule(http: httpx.Client, watcher: RulesWatcher) -> None:
    body = {"type": "drop", "rate": 0.5, "targets": ["r1"], "kinds": ["status"], "duration_s": 0.6}
    made = http.post("/faults", json=body, headers=AUTH).json()
    assert made["expires_at"] == pytest.approx(made["created_at"] + 0.6)
    watcher.wait(lambda r: made["id"] in ids(r), "the rule is present")
    gone = watcher.wait(lambda r: made["id"] not in ids(r), "the rule expired", timeout=5)
    assert gone.version > made["version"]
    assert time.time() >= made["expires_at"]
    assert http.get("/faults").json()["rules"] == []


def test_reset_clears_every_rule(http: httpx.Client, watcher: RulesWatcher) -> None:
    a = http.post("/faults", json={"type": "drop", "rate": 1, "targets": ["*"]}, headers=AUTH)
    b = http.post("/faults", json={"type": "partition", "targets": ["r1", "r2"]}, headers=AUTH)
    watcher.wait(lambda r: ids(r) == {a.json()["id"], b.json()["id"]}, "both rules present")
    done = http.post("/reset", headers=AUTH)
    assert done.status_code == 200 and done.json()["cleared"] == 2
    cleared = watcher.wait(lambda r: not r.rules, "the set is empty")
    assert cleared.version == done.json()["version"]
    assert http.get("/faults").json()["rules"] == []


# --------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"type": "drop", "rate": 1.5, "targets": ["*"]}, "rate"),
        ({"type": "drop", "rate": -0.1, "targets": ["*"]}, "rate"),
        ({"type": "drop", "targets": ["*"]}, "rate"),
        ({"type": "teleport", "targets": ["*"]}, "type"),
        ({"rate": 0.3, "targets": ["*"]}, "type"),
        ({"type": "drop", "rate": 0.3, "targets": []}, "targets"),
        ({"type": "drop", "rate": 0.3}, "targets"),
        ({"type": "drop", "rate": 0.3, "targets": ["r 1"]}, "targets.0"),
        ({"type": "drop", "rate": 0.3, "targets": ["*"], "kinds": ["gossip"]}, "kinds"),
        ({"type": "drop", "rate": 0.3, "targets": ["*"], "kinds": []}, "kinds"),
        ({"type": "drop", "rate": 0.3, "targets": ["*"], "duration_s": 0}, "duration_s"),
        ({"type": "drop", "rate": 0.3, "targets": ["*"], "probability": 1}, "probability"),
        ({"type": "delay", "ms": 0, "targets": ["*"]}, "ms"),
        ({"type": "delay", "ms": 100_000, "targets": ["*"]}, "ms"),
        ({"type": "partition", "targets": ["*"]}, "targets"),
        ({"type": "kill", "targets": ["*"]}, "targets"),
        ({"type": "kill", "targets": ["r1"], "duration_s": 5}, "duration_s"),
    ],
)
def test_bad_bodies_are_422_with_field_and_reason(
    http: httpx.Client, body: dict[str, Any], field: str
) -> None:
    resp = http.post("/faults", json=body, headers=AUTH)
    assert resp.status_code == 422, resp.text
    errors = resp.json()["detail"]
    assert field in [e["field"] for e in errors], errors
    for e in errors:  # FastAPI's shape too: loc and msg say the same
        assert e["reason"] and e["msg"] == e["reason"]
        assert e["loc"] == ["body", *e["field"].split(".")] or e["field"] == "body"


def test_not_json_is_422(http: httpx.Client) -> None:
    resp = http.post(
        "/faults", content=b"{nope", headers={**AUTH, "Content-Type": "application/json"}
    )
    assert resp.status_code == 422
    (error,) = resp.json()["detail"]
    assert error["field"] == "body" and "not valid JSON" in error["reason"]


def test_mutations_need_the_token_reads_do_not(http: httpx.Client) -> None:
    body = {"type": "drop", "rate": 0.3, "targets": ["*"]}
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
        resp = http.post("/faults", json=body, headers=headers)
        assert resp.status_code == 401, headers
        assert resp.headers["WWW-Authenticate"] == "Bearer"
        assert "MRCF_API_TOKEN" in resp.json()["detail"]
    assert http.post("/faults", json={"type": "drop"}).status_code == 401  # before validation
    assert http.delete("/faults/drop-x").status_code == 401
    assert http.post("/reset").status_code == 401
    assert http.get("/faults").json()["rules"] == []
    for path in ("/health", "/faults", "/agents", "/backends"):
        assert http.get(path).status_code == 200, path


def test_no_token_configured_means_no_authentication(router_endpoint: str, tmp_path: Path) -> None:
    with (
        serving(create_app(settings(router_endpoint, tmp_path, token=""))) as url,
        httpx.Client(base_url=f"{url}/api/v1") as client,
    ):
        made = client.post("/faults", json={"type": "drop", "rate": 0.1, "targets": ["*"]})
        assert made.status_code == 201
        assert client.delete(f"/faults/{made.json()['id']}").status_code == 200


def test_delete_unknown_rule_is_404(http: httpx.Client) -> None:
    resp = http.delete("/faults/drop-0000000000", headers=AUTH)
    assert resp.status_code == 404
    assert "drop-0000000000" in resp.json()["detail"]


# --------------------------------------------------------------------- kills


def test_kill_sigkills_a_local_agent(http: httpx.Client, pubs: Publishers) -> None:
    with dummy_agent("r9") as proc:
        announce(pubs, http, "r9", proc.pid)
        resp = http.post("/faults", json={"type": "kill", "targets": ["r9"]}, headers=AUTH)
        assert resp.status_code == 201, resp.text
        made = resp.json()
        assert made["type"] == "kill" and made["expires_at"] is None
        (kill,) = made["kills"]
        assert kill["method"] == "sigkill" and kill["pid"] == proc.pid, kill
        assert proc.wait(timeout=10) == -signal.SIGKILL
    listed = http.get("/faults").json()
    assert listed["rules"] == []  # a kill is recorded, not published as a rule
    assert listed["kills"][-1]["robot"] == "r9" and listed["kills"][-1]["rule_id"] == made["id"]


def test_kill_of_a_remote_agent_publishes_a_kill_order(
    http: httpx.Client, pubs: Publishers, session: zenoh.Session
) -> None:
    orders = Inbox(session)
    orders.subscribe(keys.kill("r8"))
    try:
        announce(pubs, http, "r8", 4242, host="robot-8.fleet.example")
        resp = http.post("/faults", json={"type": "kill", "targets": ["r8"]}, headers=AUTH)
        assert resp.status_code == 201
        (kill,) = resp.json()["kills"]
        assert kill["method"] == "kill_order" and "robot-8.fleet.example" in kill["detail"]
        item = orders.get(timeout=10)
        assert item is not None and decode(KillOrder, item.payload) == KillOrder(robot="r8")
    finally:
        orders.close()


def test_kill_never_sigkills_a_process_that_is_not_that_agent(
    http: httpx.Client, pubs: Publishers
) -> None:
    with dummy_agent("r7", marker="") as stranger, dummy_agent("r6") as other_agent:
        announce(pubs, http, "r7", stranger.pid)  # a pid that is not a robot_agent
        announce(pubs, http, "r5", other_agent.pid)  # r6's agent announced as r5
        resp = http.post("/faults", json={"type": "kill", "targets": ["r7", "r5"]}, headers=AUTH)
        assert resp.status_code == 201
        k7, k5 = resp.json()["kills"]
        assert k7["method"] == "kill_order" and "not a robot_agent process" in k7["detail"]
        assert k5["method"] == "kill_order" and "not r5's" in k5["detail"]
        assert stranger.poll() is None and other_agent.poll() is None


def test_kill_of_an_unknown_robot_is_404_and_kills_nobody(
    http: httpx.Client, pubs: Publishers
) -> None:
    with dummy_agent("r4") as proc:
        announce(pubs, http, "r4", proc.pid)
        resp = http.post("/faults", json={"type": "kill", "targets": ["r4", "ghost"]}, headers=AUTH)
        assert resp.status_code == 404
        assert "ghost" in resp.json()["detail"] and "nobody was killed" in resp.json()["detail"]
        assert proc.poll() is None


def test_liveliness_is_tracked(http: httpx.Client, session: zenoh.Session) -> None:
    token = session.liveliness().declare_token(keys.alive("r3"))

    def alive() -> bool | None:
        return {a["id"]: a["alive"] for a in http.get("/agents").json()}.get("r3")

    try:
        until(lambda: alive() is True, "r3 to be alive")
    finally:
        token.undeclare()
    until(lambda: alive() is False, "r3's token to vanish")


# --------------------------------------------------------------------- schedule


def test_schedule_applies_after_mission_start(
    router_endpoint: str, pubs: Publishers, tmp_path: Path
) -> None:
    schedule = parse_schedule(
        [
            {"at_s": 0.8, "fault": {"type": "kill", "targets": ["r2"]}},
            {
                "at_s": 0.3,
                "fault": {"type": "drop", "rate": 0.4, "targets": ["*"], "duration_s": 0.5},
            },
        ],
        "test-schedule",
    )
    with (
        dummy_agent("r2") as proc,
        serving(create_app(settings(router_endpoint, tmp_path), schedule)) as url,
        httpx.Client(base_url=f"{url}/api/v1") as client,
    ):
        announce(pubs, client, "r2", proc.pid)
        waiting = client.get("/faults").json()
        assert waiting["rules"] == [] and not waiting["schedule"]["armed"]
        start_at = time.time() + 0.5  # the commander announces a start slightly ahead
        ann = encode(MissionAnnounce(mission_id="m-test", state="running", start_at=start_at))

        def drop_applied() -> dict[str, Any] | None:
            pubs.put(keys.MISSION_CURRENT, ann)  # as the commander does every second
            rules = client.get("/faults").json()["rules"]
            return rules[0] if rules else None

        drop = until(drop_applied, "the scheduled drop")
        assert drop["type"] == "drop" and drop["rate"] == 0.4
        assert drop["created_at"] >= start_at + 0.3
        assert drop["expires_at"] == pytest.approx(start_at + 0.8)
        assert proc.wait(timeout=10) == -signal.SIGKILL
        assert proc.returncode == -signal.SIGKILL and time.time() >= start_at + 0.8

        def finished() -> dict[str, Any] | None:
            view = client.get("/faults").json()
            return view if not view["rules"] else None

        view = until(finished, "the drop to expire")
        sched = view["schedule"]
        assert sched["armed"] and sched["mission_id"] == "m-test"
        assert [(i["type"], i["state"]) for i in sched["items"]] == [
            ("drop", "applied"),
            ("kill", "applied"),
        ]
        assert view["kills"][-1]["robot"] == "r2" and view["kills"][-1]["method"] == "sigkill"


# --------------------------------------------------------------------- the command


def netem(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "netem", *args],
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_bad_schedule_file_stops_the_command(tmp_path: Path) -> None:
    path = tmp_path / "faults.json"
    path.write_text(json.dumps([{"at_s": 1, "fault": {"type": "drop", "rate": 3, "targets": []}}]))
    proc = netem("--schedule", str(path))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "entry 0 (fault.rate)" in err and "entry 0 (fault.targets)" in err
    assert "Traceback" not in err


def test_command_serves_and_exits_cleanly_on_sigterm(router_endpoint: str, tmp_path: Path) -> None:
    port = free_port()
    schedule = tmp_path / "faults.yaml"
    schedule.write_text("- at_s: 5\n  fault: {type: partition, targets: [r1]}\n")
    env = {
        "MRCF_ZENOH_ENDPOINT": router_endpoint,
        "MRCF_FAULTS_PORT": str(port),
        "MRCF_API_TOKEN": "",
    }
    env["MRCF_DATA_DIR"] = str(tmp_path / "data")
    proc = netem("--schedule", str(schedule), env=env)
    try:

        def healthy() -> bool:
            assert proc.poll() is None, proc.communicate()
            try:
                return httpx.get(f"http://127.0.0.1:{port}/api/v1/health").status_code == 200
            except httpx.TransportError:
                return False

        until(healthy, "python -m netem to serve", timeout=30)
        view = httpx.get(f"http://127.0.0.1:{port}/api/v1/faults").json()
        assert view["schedule"]["source"] == str(schedule)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=15)
        # uvicorn shuts down gracefully (the lifespan closes the Zenoh session), then
        # re-raises the signal it caught, so the exit status is "terminated by SIGTERM".
        assert "Application shutdown complete" in err, err
        assert proc.returncode in (0, -signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
