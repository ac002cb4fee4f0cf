"""`mrcf robot add` (issue 21): a robot agent added to a running `mrcf up` deployment.

Unit tests of the request (its flags and file, validated), of the new robot's plan (a
copy of compose.yaml's robot service, or compose's profiled joiner r10 as is), and of the
launcher's handling (credentials made, the router restarted only for a principal it did
not know at its start, the agent started as one of its services); then end to end on a
real `mrcf up`: while a mission without a team runs, `mrcf robot add r10` (compose's
joiner, known to the router) and `mrcf robot add r11 ...` (a new principal: the router
restarts) from another process, as a user does; both are `active`, in the roster, take
task roles and work, the mission completes, and the merged trace passes the validator.
"""

from __future__ import annotations

import dataclasses
import io
import json
import stat
import subprocess
import sys
import threading
import time
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from services import credentials
from services.devtools.cli import main as cli_main
from services.devtools.launcher import Launcher, Options, UpConfig, joiners, plan
from services.devtools.launcher.compose import plan_with_profiled, profiled
from services.devtools.launcher.processes import Child
from services.devtools.testbed import ROOT, wait_for
from services.devtools.trace_check import check_dir
from tests.deployment import MISSION, TOKEN, Deployment, deployed, recorded, trace_check_cli

COMPOSE = ROOT / "compose.yaml"
ENVIRON = {"PATH": "/usr/bin:/bin", "HOME": "/tmp"}
ROBOT_ADD = (sys.executable, "-m", "services.devtools.cli", "robot", "add")


# --------------------------------------------------------------------------- the request


def test_flags_are_validated_one_line_each() -> None:
    assert joiners.robot_id("r11") == "r11"
    assert joiners.capabilities("push, lift,push") == ("push", "lift")
    assert joiners.speed("1.2") == 1.2
    assert joiners.start("50,-5.5") == (50.0, -5.5)
    bad = [
        (joiners.robot_id, "r 1"),
        (joiners.robot_id, "-r1"),
        (joiners.robot_id, "r1/x"),
        (joiners.robot_id, "world"),
        (joiners.robot_id, "router"),
        (joiners.capabilities, ""),
        (joiners.capabilities, "push,li*ft"),
        (joiners.speed, "0"),
        (joiners.speed, "-1"),
        (joiners.speed, "inf"),
        (joiners.speed, "nan"),
        (joiners.speed, "fast"),
        (joiners.start, "1"),
        (joiners.start, "1,2,3"),
        (joiners.start, "a,b"),
        (joiners.start, "1,inf"),
    ]
    for parse, text in bad:
        with pytest.raises(ValueError) as exc:
            parse(text)
        assert "\n" not in str(exc.value) and str(exc.value), (parse, text)


@pytest.mark.parametrize(
    "argv",
    [
        ["robot", "add", "r 1"],
        ["robot", "add", "world"],
        ["robot", "add", "r11", "--speed", "0"],
        ["robot", "add", "r11", "--speed", "x"],
        ["robot", "add", "r11", "--start", "1"],
        ["robot", "add", "r11", "--capabilities", ","],
    ],
)
def test_the_cli_refuses_bad_flags_in_one_line(
    argv: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert cli_main([*argv, "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mrcf robot add: "), err
    assert not (tmp_path / joiners.REQUESTS_DIR).exists()  # nothing asked


def test_the_cli_without_a_launcher_says_so(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert cli_main(["robot", "add", "r11", "--data-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no `mrcf up` running" in err and "--profile join" in err


def test_request_files_round_trip_and_bad_ones_are_answered(tmp_path: Path) -> None:
    req = joiners.JoinRequest("r11", ("push", "lift"), 1.2, (50.0, 50.0), at=12.5)
    assert joiners.JoinRequest.from_json(json.loads(json.dumps(req.to_json()))) == req
    bare = joiners.JoinRequest("r10")
    assert joiners.JoinRequest.from_json(bare.to_json()) == bare
    bad: object
    for bad in (
        [],
        {"id": 3},
        {"id": "r1", "capabilities": "push"},
        {"id": "r1", "start": [1]},
        {"id": "r1", "start": [True, 1]},
        {"id": "r1", "speed": True},
        {"id": "r1", "speed": -1},
        {"id": "commander"},
    ):
        with pytest.raises(ValueError):
            joiners.JoinRequest.from_json(bad)

    joiners.write_result(tmp_path, "r11", {"ok": True})  # an old answer
    path = joiners.submit(tmp_path, req)
    assert path == tmp_path / "launcher" / "requests" / "r11.json"
    assert joiners.read_result(tmp_path, "r11") is None  # removed with the new request
    assert [p.name for p in path.parent.iterdir()] == ["r11.json"]  # no temporary left
    (path.parent / "r12.json").write_text("{not json")
    (path.parent / "r13.json").write_text(json.dumps({"id": "r14"}))
    (path.parent / ".r15.json.tmp").write_text("{}")  # a write in progress: not a request
    taken = dict(joiners.take_requests(tmp_path))
    assert taken["r11"] == req
    assert isinstance(taken["r12"], str) and taken["r12"].startswith("bad request")
    assert taken["r13"] == "bad request: its id is 'r14'"
    assert set(taken) == {"r11", "r12", "r13"}
    assert joiners.take_requests(tmp_path) == []  # each is handled once
    joiners.submit(tmp_path, req)
    assert joiners.withdraw(tmp_path, "r11") and not joiners.withdraw(tmp_path, "r11")


# --------------------------------------------------------------------------- the plan


def _options(tmp_path: Path, **kw: Any) -> Options:
    return Options(data_dir=tmp_path / "data", environ=ENVIRON, **kw)


def test_profiled_services_are_left_out_unless_their_profile_is_active(tmp_path: Path) -> None:
    opts = _options(tmp_path)
    names = [p.name for p in plan(COMPOSE, opts)]
    assert "r10" not in names and names[-1] == "r9"
    assert list(profiled(COMPOSE, opts)) == ["r10"]
    joined = plan(COMPOSE, dataclasses.replace(opts, profiles=("join",)))
    assert [p.name for p in joined] == [*names, "r10"]
    assert profiled(COMPOSE, dataclasses.replace(opts, profiles=("join",))) == {}


def test_a_bad_profile_or_a_dependency_on_a_profiled_service_is_a_plan_error(
    tmp_path: Path,
) -> None:
    from services.devtools.launcher import ComposeError

    path = tmp_path / "compose.yaml"
    a = {"command": "python -c pass"}
    path.write_text(json.dumps({"services": {"a": a | {"profiles": "x"}}}))
    with pytest.raises(ComposeError, match="profiles must be a list"):
        plan(path, _options(tmp_path))
    services = {"a": a | {"profiles": ["x"]}, "b": a | {"depends_on": ["a"]}}
    path.write_text(json.dumps({"services": services}))
    with pytest.raises(ComposeError, match="whose profiles are not active"):
        plan(path, _options(tmp_path))
    assert [p.name for p in plan(path, _options(tmp_path, profiles=("x",)))] == ["a", "b"]


def test_a_new_robot_copies_a_compose_robot_service(tmp_path: Path) -> None:
    plans, extra = plan_with_profiled(COMPOSE, _options(tmp_path))
    data = tmp_path / "data"
    req = joiners.JoinRequest("r11", ("push", "lift"), 1.2, (50.0, 50.0))
    template = joiners.template_for("r11", plans, extra)
    assert template is not None and template.name == "r1"
    new = joiners.robot_plan(req, template)
    assert new.name == "r11"
    assert new.argv == (
        sys.executable, "-m", "robot_agent", "--id", "r11", "--capabilities", "push,lift",
        "--speed", "1.2", "--start", "50,50",
    )  # fmt: skip
    own = str(data / "credentials" / "r11" / "zenoh.json")
    assert new.environment["MRCF_ZENOH_CREDENTIALS"] == own
    assert new.env["MRCF_ZENOH_CREDENTIALS"] == own
    assert joiners.credentials_root(new) == data / "credentials"
    own_dirs = ("MRCF_ZENOH_CREDENTIALS", "MRCF_DATA_DIR")
    assert {k: v for k, v in new.environment.items() if k not in own_dirs} == {
        k: v for k, v in template.environment.items() if k not in own_dirs
    }
    assert new.environment["MRCF_DATA_DIR"] == str(data / "services" / "r11")  # its own
    assert new.log == data / "logs" / "r11.log"
    assert (new.restart, new.depends_on, new.probe, new.cwd) == (
        template.restart, template.depends_on, template.probe, template.cwd
    )  # fmt: skip
    assert str(new.restart) == "no"
    with pytest.raises(ValueError, match="give --capabilities, --speed, --start"):
        joiners.robot_plan(joiners.JoinRequest("r12"), template)
    with pytest.raises(ValueError, match="give --start"):
        joiners.robot_plan(joiners.JoinRequest("r12", ("push",), 1.0), template)


def test_compose_joiner_r10_is_started_as_compose_says_or_with_flags_over_it(
    tmp_path: Path,
) -> None:
    plans, extra = plan_with_profiled(COMPOSE, _options(tmp_path))
    template = joiners.template_for("r10", plans, extra)
    assert template is extra["r10"]
    as_is = joiners.robot_plan(joiners.JoinRequest("r10"), template)
    assert as_is == template  # the very plan `docker compose --profile join` would run
    joined = {p.name: p for p in plan(COMPOSE, _options(tmp_path, profiles=("join",)))}
    assert as_is == joined["r10"]
    faster = joiners.robot_plan(joiners.JoinRequest("r10", speed=2.0), template)
    flags = joiners.robot_flags(faster)
    assert flags["--speed"] == "2" and flags["--capabilities"] == "sense,push,heavy"
    assert faster.environment == template.environment


# --------------------------------------------------------------------------- the launcher


class FakeLauncher:
    """A Launcher over compose.yaml's plan whose processes are not started."""

    def __init__(self, tmp_path: Path) -> None:
        opts = _options(tmp_path, token="")
        plans, extra = plan_with_profiled(COMPOSE, opts)
        self.data = opts.data_path()
        self.launcher = Launcher(plans, UpConfig(COMPOSE, opts), profiled=extra, out=io.StringIO())
        self.started: list[str] = []
        self.router_restarts: list[str] = []
        self.launcher.start = self._start  # type: ignore[method-assign]
        self.launcher.restart_router = self._restart_router  # type: ignore[method-assign]
        # As at `mrcf up`: the credentials service made compose's principals, then the
        # router started (and read its users).
        compose_principals = [p.name for p in plans if p.name != "credentials"]
        credentials.ensure(self.data / "credentials", [*compose_principals, "r10"])
        for p in plans:
            self._start(self.launcher.children[p.name])
        self.launcher.children["credentials"].state = "exited"  # a one-shot, done
        self.started.clear()

    def _start(self, c: Child) -> None:
        ll = self.launcher
        if c.plan.name == ll.router_name and ll.auth_dir is not None:
            ll.router_users = joiners.known_principals(ll.auth_dir)
        c.proc = types.SimpleNamespace(pid=10_000 + len(self.started))  # type: ignore[assignment]
        c.state = "running"
        c.starts += 1
        self.started.append(c.plan.name)
        self.data.mkdir(parents=True, exist_ok=True)
        ll.write_state()

    def _restart_router(self, c: Child, rid: str) -> bool:
        self.router_restarts.append(rid)
        self._start(c)
        return True


def test_the_launcher_adds_a_robot_and_restarts_the_router_only_for_a_new_principal(
    tmp_path: Path,
) -> None:
    fake = FakeLauncher(tmp_path)
    ll = fake.launcher
    creds = fake.data / "credentials"
    assert ll.router_name == "router" and ll.auth_dir == creds / "router"
    assert "r10" in ll.router_users and "r11" not in ll.router_users

    # compose's joiner: provisioned from the start, so the router knows it
    r10 = ll.add_robot(joiners.JoinRequest("r10"))
    assert r10["ok"] and r10["router_restarted"] is False, r10
    assert fake.router_restarts == [] and fake.started == ["r10"]
    assert ll.children["r10"].plan.argv[3:5] == ("--id", "r10")

    # a new principal: credentials made (0600), the router restarted, then the agent
    req = joiners.JoinRequest("r11", ("push", "lift"), 1.2, (50.0, 50.0), at=1.0)
    r11 = ll.add_robot(req)
    assert r11["ok"] and r11["router_restarted"] is True, r11
    assert fake.router_restarts == ["r11"] and fake.started == ["r10", "router", "r11"]
    own = creds / "r11" / "zenoh.json"
    assert stat.S_IMODE(own.stat().st_mode) == 0o600
    assert stat.S_IMODE((creds / "r11").stat().st_mode) == 0o700
    assert json.loads(own.read_text())["user"] == "r11"
    assert "r11" in joiners.known_principals(creds / "router")
    acl = json.loads((creds / "router" / "acl.json").read_text())
    assert "r11" in [s["id"] for s in acl["subjects"]]
    assert "r11" in ll.router_users  # read again at the router's restart
    assert (r11["pid"], r11["log"]) == (10_002, str(fake.data / "logs" / "r11.log"))
    assert r11["requested_at"] == 1.0
    child = ll.children["r11"]
    assert child.plan.environment["MRCF_ZENOH_CREDENTIALS"] == str(own)
    assert child in ll.children.values() and "r11" in [p.name for p in ll.plans]
    assert "r11" in json.loads((fake.data / "launcher.json").read_text())["services"]

    # refused: running ids, services' ids, robots whose spec nobody gives
    for rid, why in (
        ("r11", "r11 is already running"),
        ("r3", "r3 is already running"),
        ("credentials", "is a service of this deployment"),
    ):
        caps = joiners.JoinRequest(rid, ("push",), 1.0, (0.0, 0.0))
        answer = ll.add_robot(caps)
        assert not answer["ok"] and why in answer["error"], answer
    ll.children["r3"].state = "exited"
    answer = ll.add_robot(joiners.JoinRequest("r3", ("push",), 1.0, (0.0, 0.0)))
    assert not answer["ok"] and "a new robot needs a new id" in answer["error"]
    answer = ll.add_robot(joiners.JoinRequest("r12"))
    assert not answer["ok"] and "give --capabilities" in answer["error"]
    assert not (creds / "r12").exists()  # nothing made for a refused request
    assert fake.router_restarts == ["r11"] and fake.started == ["r10", "router", "r11"]


def test_requests_in_the_data_directory_get_answers(tmp_path: Path) -> None:
    fake = FakeLauncher(tmp_path)
    ll = fake.launcher
    joiners.submit(fake.data, joiners.JoinRequest("r12", ("push",), 1.0, (1.0, 2.0)))
    joiners.submit(fake.data, joiners.JoinRequest("r4", ("push",), 1.0, (1.0, 2.0)))
    ll.serve_requests()
    ok = joiners.read_result(fake.data, "r12")
    assert ok is not None and ok["ok"] and ok["router_restarted"] is True, ok
    assert ok["command"][3:] == [
        "--id", "r12", "--capabilities", "push", "--speed", "1", "--start", "1,2"
    ]  # fmt: skip
    refused = joiners.read_result(fake.data, "r4")
    assert refused is not None and not refused["ok"] and "already running" in refused["error"]
    assert joiners.take_requests(fake.data) == []
    # A second robot for the same restarted router: it knows r12 now, not r13.
    joiners.submit(fake.data, joiners.JoinRequest("r13", ("push",), 1.0, (1.0, 2.0)))
    ll._next_requests = 0.0
    ll.serve_requests()
    assert fake.router_restarts == ["r12", "r13"]


def test_no_router_restart_without_authentication() -> None:
    assert joiners.router_must_restart(None, frozenset(), "r11") is False
    assert joiners.router_must_restart(Path("/x"), frozenset({"r11"}), "r11") is False
    assert joiners.router_must_restart(Path("/x"), frozenset({"r10"}), "r11") is True


# --------------------------------------------------------------------------- end to end


@pytest.fixture
def dep(tmp_path: Path) -> Iterator[Deployment]:
    with deployed(tmp_path) as d:
        yield d


def _cli(dep: Deployment, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ROBOT_ADD, *args, "--data-dir", str(dep.data), "--token", TOKEN],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=90,
    )


class Watch(threading.Thread):
    """Polls GET /api/v1/robots every 50 ms: each robot's longest `last_seen` (seconds
    since its last sample at the commander), and when each first had a state."""

    def __init__(self, dep: Deployment, mission_id: str) -> None:
        super().__init__(daemon=True)
        self.dep = dep
        self.mission_id = mission_id
        self.stop = threading.Event()
        self.longest: dict[str, float] = {}
        self.first_state: dict[str, float] = {}
        self.in_roster: dict[str, float] = {}

    def run(self) -> None:
        while not self.stop.wait(0.05):
            rows = self.dep.try_get("/api/v1/robots", timeout=2.0)
            mission = self.dep.try_get(f"/api/v1/missions/{self.mission_id}", timeout=2.0)
            now = time.time()
            for rid in mission.get("team", []) if isinstance(mission, dict) else []:
                self.in_roster.setdefault(rid, now)
            for r in rows if isinstance(rows, list) else []:
                if r.get("alive") and r.get("step") is not None:
                    self.first_state.setdefault(r["id"], now)
                if r["id"] in self.first_state:
                    seen = float(r.get("last_seen") or 0.0)
                    self.longest[r["id"]] = max(self.longest.get(r["id"], 0.0), seen)


def _robots(dep: Deployment) -> dict[str, dict[str, Any]]:
    return {r["id"]: r for r in dep.get("/api/v1/robots")}


def _add_task(dep: Deployment, mission_id: str, task: dict[str, Any]) -> None:
    r = httpx.post(
        f"{dep.api}/api/v1/missions/{mission_id}/tasks",
        json={"tasks": [task]},
        headers=dep.auth,
        timeout=10,
    )
    assert r.status_code == 202, r.text


def _in_roster(dep: Deployment, mission_id: str, rid: str) -> bool:
    return rid in dep.get(f"/api/v1/missions/{mission_id}")["team"]


# Work only a newcomer can do, added once it is in the roster (so the mission cannot end
# before it has worked): a survey needing sense and heavy (r10 alone has both) and a lift
# (r11 alone lifts).
SURVEY = {"id": "survey_j", "kind": "find", "reqcap": ["sense", "heavy"], "reqno": 1}
SURVEY |= {"location": [60, 40], "work": 30}
LIFT = {"id": "lift_j", "kind": "push", "reqcap": ["lift"], "reqno": 1}
LIFT |= {"location": [40, 60], "work": 30}


def test_robot_add_joins_a_running_mission(dep: Deployment) -> None:
    body = json.loads(MISSION.read_text())
    body.pop("team")  # the live robots are its team: newcomers join it
    for task in body["tasks"]:
        task["work"] *= 6  # long enough for r10 to arrive while it runs
    r = httpx.post(f"{dep.api}/api/v1/missions", json=body, headers=dep.auth, timeout=10)
    assert r.status_code == 202, r.text
    mission_id = r.json()["id"]
    wait_for(
        "the mission to run",
        lambda: (m := dep.try_get(f"/api/v1/missions/{mission_id}")) and m["state"] == "running",
        60,
    )
    watch = Watch(dep, mission_id)
    watch.start()
    try:
        t10 = time.time()
        added = _cli(dep, "r10")  # compose's joiner: the router knows it
        assert added.returncode == 0, added.stdout + added.stderr
        assert added.stdout.startswith("r10  added (pid ") and "the router knew it" in added.stdout
        wait_for("r10 in the roster", lambda: _in_roster(dep, mission_id, "r10"), 30)
        _add_task(dep, mission_id, SURVEY)
        time.sleep(2.0)  # the fleet's pauses before the router restart
        before = dict(watch.longest)
        t11 = time.time()
        added = _cli(
            dep, "r11", "--capabilities", "push,lift", "--speed", "1.2", "--start", "50,50"
        )
        assert added.returncode == 0, added.stdout + added.stderr
        assert "router restarted to admit it" in added.stdout, added.stdout
        wait_for("r11 in the roster", lambda: _in_roster(dep, mission_id, "r11"), 30)
        _add_task(dep, mission_id, LIFT)
        wait_for("r11's first state", lambda: "r11" in watch.first_state, 30)
        time.sleep(3.0)
    finally:
        watch.stop.set()
        watch.join(5)
    others = {rid: watch.longest[rid] for rid in before if rid not in ("r10", "r11")}
    r11 = joiners.read_result(dep.data, "r11")
    assert r11 is not None and r11["router_restarted"] is True
    figures = {
        "r10_request_to_first_state_s": round(watch.first_state["r10"] - t10, 2),
        "r10_request_to_roster_s": round(watch.in_roster["r10"] - t10, 2),
        "r11_request_to_agent_started_s": round(r11["at"] - t11, 2),
        "r11_request_file_to_agent_started_s": round(r11["at"] - r11["requested_at"], 2),
        "r11_router_restart_s": r11["router_restart_s"],
        "r11_request_to_roster_s": round(watch.in_roster["r11"] - t11, 2),
        "r11_request_to_first_state_s": round(watch.first_state["r11"] - t11, 2),
        "longest_state_gap_before_s": round(max(before[r] for r in others), 2),
        "longest_state_gap_with_router_restart_s": round(max(others.values()), 2),
    }
    print(f"\nrobot add figures: {json.dumps(figures)}")
    (dep.data / "robot-add-figures.json").write_text(json.dumps(figures) + "\n")

    refused = _cli(dep, "r3", "--capabilities", "push", "--speed", "1", "--start", "1,1")
    assert refused.returncode == 1 and "r3 is already running" in refused.stderr, refused
    again = _cli(dep, "r11", "--capabilities", "push", "--speed", "1", "--start", "1,1")
    assert again.returncode == 1 and "r11 is already running" in again.stderr, again
    bad = _cli(dep, "r12", "--speed", "-2")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad
    robots = _robots(dep)
    for rid in ("r10", "r11"):
        assert robots[rid]["alive"] and robots[rid]["state"] == "active", robots[rid]
        assert robots[rid]["mission"] == mission_id, robots[rid]
    assert robots["r11"]["capabilities"] == ["lift", "push"]
    state = json.loads((dep.data / "launcher.json").read_text())["services"]
    assert state["r11"]["state"] == "running" and state["r11"]["restart"] == "no"
    assert state["router"]["restarts"] == 1
    assert (dep.data / "logs" / "r11.log").exists()

    def done() -> dict[str, Any] | None:
        m = dep.get(f"/api/v1/missions/{mission_id}")
        assert m["state"] in ("running", "completed"), m
        return m if m["state"] == "completed" else None

    final: dict[str, Any] = wait_for("the mission to complete", done, 300, every=0.5)
    assert {t["state"] for t in final["tasks"]} == {"achieved"}
    assert {"survey_j", "lift_j"} <= {t["id"] for t in final["tasks"]}

    trace_dir = recorded(dep, mission_id)
    check = check_dir(trace_dir)
    assert check.ok and check.completed, check.violations
    trace_check_cli(dep, mission_id)
    events = [
        json.loads(line)
        for path in sorted(trace_dir.glob("*.jsonl"))
        for line in path.read_text().splitlines()
        if line.strip()
    ]
    for rid, task in (("r10", "survey_j"), ("r11", "lift_j")):
        roles = [e for e in events if e["ev"] == "role" and e["robot"] == rid]
        assert any(e["op"] == "begin" for e in roles), rid  # it took task roles
        worked = [e for e in events if e["ev"] == "work" and rid in e["counted"]]
        assert any(e["task"] == task for e in worked), (rid, task)  # and did its task
