"""The local launcher: its plan is compose.yaml exactly (but for the documented remappings),
and its process mechanics (start order, health, restart policies, clean stop) are real.

The real-process tests run `python -m services.devtools.cli up --no-mission --compose FILE` against
small compose files of dummy `python -c` services, so they need none of the deployment's
own services. They poll against deadlines and never assert on timing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shlex
import signal
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psutil
import pytest
import yaml

from services.devtools.launcher import (
    PROBE_FIELD,
    ComposeError,
    Dependency,
    HttpProbe,
    Launcher,
    Options,
    ProcessProbe,
    RestartPolicy,
    ServicePlan,
    TcpProbe,
    UpConfig,
    alive_robots,
    interpolate,
    plan,
)

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "compose.yaml"
MISSION = ROOT / "missions" / "construction-9.json"
ENVIRON = {"PATH": "/usr/bin:/bin", "HOME": "/tmp", "MRCF_API_TOKEN": "from-the-env"}
DEADLINE_S = 60.0
PROBE = PROBE_FIELD


def _compose() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load(COMPOSE.read_text())
    return doc


def _by_name(plans: list[ServicePlan]) -> dict[str, ServicePlan]:
    return {p.name: p for p in plans}


# --------------------------------------------------------------------------- the plan


@pytest.mark.parametrize(
    ("zenoh", "api", "faults"), [(7447, 8000, 8001), (17447, 18000, 18001), (8001, 7447, 8000)]
)
def test_plan_is_compose_but_for_the_documented_remappings(
    tmp_path: Path, zenoh: int, api: int, faults: int
) -> None:
    data = tmp_path / "data"
    opts = Options(
        zenoh_port=zenoh, api_port=api, faults_port=faults, data_dir=data, environ=ENVIRON
    )
    plans = plan(COMPOSE, opts)
    services = _compose()["services"]
    # One process per compose service that `docker compose up` starts: a service with
    # `profiles` (the joiner r10) only when its profile is asked for, as compose does.
    default = sorted(n for n, svc in services.items() if not svc.get("profiles"))
    assert sorted(p.name for p in plans) == default, "one process per compose service"
    joined = plan(COMPOSE, dataclasses.replace(opts, profiles=("join",)))
    assert sorted(p.name for p in joined) == sorted(services)
    assert [p.name for p in joined][-1] == "r10"
    plans = joined  # every service, r10 too, is compose but for the remappings
    local = {"7447": str(zenoh), "8000": str(api), "8001": str(faults)}

    def expected(key: str, value: str, service: str) -> str:
        if key == "MRCF_DATA_DIR":  # each service's own directory: nothing shared
            assert value == "/data"
            return str(data / "services" / service)
        if key == "MRCF_BIND":
            assert value == "0.0.0.0"
            return "127.0.0.1"
        if key == "MRCF_API_TOKEN":
            assert value == "${MRCF_API_TOKEN:-}"
            return "from-the-env"
        if key == "MRCF_ZENOH_ENDPOINT":
            assert value in ("tls/router:7447", "tls/0.0.0.0:7447")
            return f"tls/127.0.0.1:{zenoh}"
        if key in ("MRCF_API_PORT", "MRCF_FAULTS_PORT"):
            return local[value]
        if key == "MRCF_FAULTS_URL":
            assert value == "http://faults:8001"
            return f"http://127.0.0.1:{faults}"
        return mounted(value)

    def mounted(value: str) -> str:
        # A path under a ./data bind mount: the same path under the local data directory.
        for target, source in mounts.items():
            if value == target or value.startswith(target + "/"):
                return str(data / source.removeprefix("./data").strip("/")) + value[len(target) :]
        return value

    for p in plans:
        svc = services[p.name]
        mounts = {
            str(v).split(":")[1]: str(v).split(":")[0]
            for v in svc.get("volumes", [])
            if str(v).startswith("./data")
        }
        want_argv = shlex.split(svc["command"])
        assert want_argv[0] == "python"
        assert p.argv == (sys.executable, *map(mounted, want_argv[1:])), p.name
        compose_env = {k: str(v) for k, v in svc["environment"].items()}
        want_env = {k: expected(k, v, p.name) for k, v in compose_env.items()}
        assert dict(p.environment) == want_env, p.name
        assert dict(p.env) == {**ENVIRON, **want_env}, p.name
        assert p.log == data / "logs" / f"{p.name}.log"
        assert p.cwd == ROOT
        want_restart = svc.get("restart", "no")
        assert str(p.restart) == want_restart, p.name
        deps = svc.get("depends_on", {})
        assert p.depends_on == tuple(Dependency(d, c["condition"]) for d, c in deps.items())

    by = _by_name(plans)
    assert by["router"].probe == TcpProbe("127.0.0.1", zenoh)
    assert by["commander"].probe == HttpProbe(f"http://127.0.0.1:{api}/api/v1/health")
    assert by["faults"].probe == HttpProbe(f"http://127.0.0.1:{faults}/api/v1/health")
    for name in set(by) - {"router", "commander", "faults"}:
        assert by[name].probe == ProcessProbe(), name
    local_of = {7447: zenoh, 8000: api, 8001: faults}
    for name in ("router", "commander", "faults"):
        published = [int(str(x).rsplit(":", 1)[-1]) for x in services[name].get("ports", [])]
        assert by[name].ports == tuple((local_of[c], c) for c in published), name
    # Every service gets only its own credentials (docs/design.md § Who may talk on the
    # fabric), generated in the data directory by the one-shot credentials service.
    creds = data / "credentials"
    assert by["router"].environment["MRCF_ZENOH_AUTH_DIR"] == str(creds / "router")
    for name in set(by) - {"router", "credentials"}:
        want = str(creds / name / "zenoh.json")
        assert by[name].environment["MRCF_ZENOH_CREDENTIALS"] == want, name
        assert Dependency("credentials", "service_completed_successfully") in by[name].depends_on
    assert by["credentials"].argv[3] == str(creds)
    # Start order: every service after its dependencies; the credentials, then the router.
    order = [p.name for p in plans]
    assert order[:2] == ["credentials", "router"]
    for p in plans:
        for d in p.depends_on:
            assert order.index(d.service) < order.index(p.name)


def test_each_probe_names_what_its_healthcheck_tests() -> None:
    """compose.yaml's x-mrcf-probe (what `mrcf up` probes) and healthcheck (what Docker
    runs) say the same thing, so the two cannot drift apart."""
    services = _compose()["services"]
    for name, svc in services.items():
        if name == "credentials":  # a one-shot: depended on to complete, no healthcheck
            assert "healthcheck" not in svc and PROBE not in svc
            continue
        test = " ".join(svc["healthcheck"]["test"][3:])
        probe = svc[PROBE]
        assert len(probe) == 1, name
        if "tcp" in probe:
            host, _, port = probe["tcp"].rpartition(":")
            assert f"socket.create_connection(('{host}', {port})" in test, name
        elif "http" in probe:
            assert f"urllib.request.urlopen('{probe['http']}'" in test, name
        else:
            assert probe == {"process": True}, name
            assert "os.kill(1, 0)" in test, name
    by = _by_name(plan(COMPOSE, Options(environ=ENVIRON)))
    assert isinstance(by["router"].probe, TcpProbe)
    assert {n for n, p in by.items() if isinstance(p.probe, HttpProbe)} == {"commander", "faults"}


@pytest.mark.parametrize("faults_port", [8001, 18001])
def test_the_commander_gets_the_fault_injectors_local_url(faults_port: int) -> None:
    """The dashboard's fault controls reach the fault injector at MRCF_FAULTS_URL: under
    `mrcf up` that is the injector's local URL (--faults-port), whatever the host's
    environment says, and the one the launcher publishes in launcher.json."""
    environ = {**ENVIRON, "MRCF_FAULTS_URL": "http://elsewhere:9"}
    opts = Options(faults_port=faults_port, api_port=18000, zenoh_port=17447, environ=environ)
    by = _by_name(plan(COMPOSE, opts))
    url = f"http://127.0.0.1:{faults_port}"
    assert by["commander"].environment["MRCF_FAULTS_URL"] == url
    assert by["commander"].env["MRCF_FAULTS_URL"] == url
    assert by["faults"].environment["MRCF_FAULTS_PORT"] == str(faults_port)
    assert Launcher(list(by.values()), UpConfig(COMPOSE, opts)).faults_url == url


def test_compose_services_and_shared_settings() -> None:
    doc = _compose()
    shared = doc["x-mrcf-env"]
    assert shared["MRCF_TICK_S"] == "0.1"
    assert shared["MRCF_DATA_DIR"] == "/data"
    assert shared["MRCF_API_TOKEN"] == "${MRCF_API_TOKEN:-}"
    services = doc["services"]
    team = [r["id"] for r in json.loads(MISSION.read_text())["team"]]
    joiners = ["r10"]  # the `join` profile: a robot started mid-mission
    assert list(services) == [
        "credentials", "router", "world", "commander", "faults", *team, *joiners
    ]  # fmt: skip
    assert services["credentials"]["command"].split()[:3] == [
        "python",
        "-m",
        "services.credentials",
    ]
    # The joiner's credentials are made with everyone's: the router knows it from its start.
    assert services["credentials"]["command"].split()[4:] == [
        "router", "world", "commander", "faults", *team, *joiners
    ]  # fmt: skip
    assert [n for n, svc in services.items() if svc.get("profiles")] == joiners
    assert services["r10"]["profiles"] == ["join"]
    assert services["r10"]["restart"] == "no"
    assert "--profile join up -d r10" in COMPOSE.read_text()  # how to use it, documented
    assert services["credentials"]["restart"] == "no"
    for name, svc in services.items():
        if name == "credentials":
            continue
        assert svc["healthcheck"]["test"][:3] == ["CMD", "python", "-c"], name
        env = svc["environment"]
        for key in shared:
            assert key in env, (name, key)
        if name != "router":
            assert env["MRCF_ZENOH_ENDPOINT"] == "tls/router:7447", name
    router = services["router"]
    assert router["command"] == "python -m services.router"
    assert router["environment"]["MRCF_ZENOH_ENDPOINT"] == "tls/0.0.0.0:7447"
    assert services["world"]["command"] == "python -m services.world"
    commander = services["commander"]
    assert commander["command"] == "python -m mission_commander"
    assert [str(p).rsplit(":", 1)[-1] for p in commander["ports"]] == ["8000"]
    assert commander["environment"]["MRCF_BIND"] == "0.0.0.0"
    assert commander["restart"] == "unless-stopped"
    assert any(str(v).endswith(":/data") for v in commander["volumes"])
    faults = services["faults"]
    assert faults["command"] == "python -m netem"
    assert [str(p).rsplit(":", 1)[-1] for p in faults["ports"]] == ["8001"]
    for rid in team:
        assert services[rid]["restart"] == "no", rid
    # The image itself (base, user, entrypoint) is the container tests' to check.
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert 'CMD ["python", "-m", "mission_commander"]' in dockerfile
    assert "WORKDIR /app" in dockerfile


def _flags(argv: tuple[str, ...]) -> dict[str, str]:
    assert argv[1:3] == ("-m", "robot_agent")
    rest = argv[3:]
    assert len(rest) % 2 == 0 and all(f.startswith("--") for f in rest[::2])
    return dict(zip(rest[::2], rest[1::2], strict=True))


def test_robot_flags_are_the_mission_team() -> None:
    team = json.loads(MISSION.read_text())["team"]
    by = _by_name(plan(COMPOSE, Options(environ=ENVIRON)))
    robots = {n: p for n, p in by.items() if p.argv[1:3] == ("-m", "robot_agent")}
    assert sorted(robots) == sorted(r["id"] for r in team)
    for robot in team:
        p = robots[robot["id"]]
        flags = _flags(p.argv)
        assert set(flags) == {"--id", "--capabilities", "--speed", "--start"}
        assert flags["--id"] == robot["id"]
        assert flags["--capabilities"].split(",") == robot["capabilities"]
        assert float(flags["--speed"]) == robot["speed"]
        assert tuple(float(x) for x in flags["--start"].split(",")) == tuple(robot["start"])
        assert p.restart == RestartPolicy("no")
        assert {d.service for d in p.depends_on} == {"credentials", "router", "world"}


def test_interpolation() -> None:
    env = {"SET": "v", "EMPTY": ""}
    assert interpolate("${SET:-d}|${EMPTY:-d}|${UNSET:-d}", env) == "v|d|d"
    assert interpolate("${SET-d}|${EMPTY-d}|${UNSET-d}", env) == "v||d"
    assert interpolate("${SET:+a}|${EMPTY:+a}|${EMPTY+a}|${UNSET+a}", env) == "a||a|"
    assert interpolate("$SET ${SET} ${UNSET} $$SET $$$SET", env) == "v v  $SET $v"
    assert interpolate("${MRCF_API_TOKEN:-}", {}) == ""
    assert interpolate("no variables: 5$", env) == "no variables: 5$"
    assert interpolate("${EMPTY?x}", env) == ""
    with pytest.raises(ComposeError, match="UNSET is required: give it"):
        interpolate("${UNSET:?give it}", env)
    with pytest.raises(ComposeError, match="EMPTY"):
        interpolate("${EMPTY:?}", env)


def _write(tmp_path: Path, doc: Mapping[str, Any], name: str = "compose.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(dict(doc), sort_keys=False))
    return path


def test_env_expansion_in_the_plan_and_dotenv(tmp_path: Path) -> None:
    compose = _write(
        tmp_path,
        {
            "services": {
                "a": {
                    "command": ["python", "-c", "pass"],
                    "environment": {
                        "FROM_ENV": "${X:-default-x}",
                        "FROM_DOTENV": "${Y:-default-y}",
                        "DEFAULTED": "${Z:-default-z}",
                        "PASSED": None,
                        "NUMBER": 3,
                    },
                },
                "b": {"command": "python -c 'print(1)'", "environment": ["K=v=w", "PASSED"]},
            }
        },
    )
    (tmp_path / ".env").write_text("# comment\nY='dot'\nexport X=dot-x\n")
    by = _by_name(plan(compose, Options(environ={"X": "env-x", "PASSED": "p"})))
    assert dict(by["a"].environment) == {
        "FROM_ENV": "env-x",  # the process environment wins over .env
        "FROM_DOTENV": "dot",
        "DEFAULTED": "default-z",
        "PASSED": "p",
        "NUMBER": "3",
    }
    assert by["b"].argv == (sys.executable, "-c", "print(1)")
    assert dict(by["b"].environment) == {"K": "v=w", "PASSED": "p"}


def test_port_and_host_remapping(tmp_path: Path) -> None:
    compose = _write(
        tmp_path,
        {
            "services": {
                "router": {"command": "python -c pass", "ports": ["7447:7447"]},
                "api": {
                    "command": "python -c pass",
                    "ports": ["127.0.0.1:9000:8000/tcp", {"target": 8001, "published": 8001}],
                    "environment": {
                        "ZENOH": "tls/router:7447",
                        "CLEARTEXT": "tcp/router:7447",
                        "LISTEN": "tls/0.0.0.0:7447",
                        "URL": "http://api:8000/api/v1?x=router:8001",
                        "LOCAL": "localhost:8001",
                        "IPV6": "tcp/[::]:7447",
                        "OTHER_PORT_ON_A_SERVICE": "api:9999",
                        "EXTERNAL": "example.com:8000",
                        "NOT_A_HOST": "routers:7447",
                        "SOME_PORT": "8001",
                        "UNMAPPED_PORT": "9999",
                        "PORT_TEXT": "8000",
                        "MRCF_BIND": "0.0.0.0",
                        "MRCF_TICK_S": "0.1",
                        "MRCF_API_TOKEN": "compose-token",
                        # Two sites' routers, both the local router under `mrcf up`.
                        "MRCF_ZENOH_ENDPOINT": "tls/router:7447, tls/api:7447,tls/example.com:7447",
                    },
                    "healthcheck": {
                        "test": 'python -c "import urllib.request; '
                        "urllib.request.urlopen('http://api:8000/health')\""
                    },
                    "x-mrcf-probe": {"http": "http://api:8000/health"},
                },
            }
        },
    )
    opts = Options(
        zenoh_port=1111,
        api_port=2222,
        faults_port=3333,
        data_dir=tmp_path / "d",
        tick=0.05,
        token="cli-token",
        environ={},
    )
    by = _by_name(plan(compose, opts))
    assert dict(by["api"].environment) == {
        "ZENOH": "tls/127.0.0.1:1111",
        "CLEARTEXT": "tcp/127.0.0.1:1111",
        "LISTEN": "tls/127.0.0.1:1111",
        "URL": "http://127.0.0.1:2222/api/v1?x=127.0.0.1:3333",
        "LOCAL": "127.0.0.1:3333",
        "IPV6": "tcp/127.0.0.1:1111",
        "OTHER_PORT_ON_A_SERVICE": "127.0.0.1:9999",
        "EXTERNAL": "example.com:8000",
        "NOT_A_HOST": "routers:7447",
        "SOME_PORT": "3333",
        "UNMAPPED_PORT": "9999",
        "PORT_TEXT": "8000",  # only *_PORT variables are bare port numbers
        "MRCF_BIND": "127.0.0.1",
        "MRCF_TICK_S": "0.05",
        "MRCF_API_TOKEN": "cli-token",
        "MRCF_ZENOH_ENDPOINT": "tls/127.0.0.1:1111,tls/example.com:7447",
    }
    assert by["api"].probe == HttpProbe("http://127.0.0.1:2222/health")
    assert by["api"].ports == ((2222, 8000), (3333, 8001))
    assert by["router"].ports == ((1111, 7447),)
    assert by["router"].probe == ProcessProbe()


def test_plan_errors(tmp_path: Path) -> None:
    def bad(services: dict[str, Any], match: str) -> None:
        with pytest.raises(ComposeError, match=match):
            plan(_write(tmp_path, {"services": services}), Options(environ={}))

    bad({"a": {"command": "x", "healthcheck": {"test": ["CMD", "curl", "-f", "x"]}}}, PROBE)
    for probe in ({"tcp": "router"}, {"tcp": 7447}, {"http": "router:80"}, {"ftp": "x:1"}):
        bad({"a": {"command": "x", PROBE: probe}}, "x-mrcf-probe must be")
    bad({"a": {"command": "x", PROBE: {"process": True, "tcp": "a:1"}}}, "x-mrcf-probe must be")
    bad({"a": {"command": "x", "depends_on": ["b"]}}, "unknown service 'b'")
    bad(
        {"a": {"command": "x", "depends_on": ["b"]}, "b": {"command": "x", "depends_on": ["a"]}},
        "cycle",
    )
    bad({"a": {"image": "x"}}, "no command")
    bad({"a": {"command": "x", "restart": "sometimes"}}, "restart policy")
    bad({"a": {"command": "x", "depends_on": {"b": {"condition": "soon"}}}, "b": {}}, "soon")
    bad({"a": {"command": "x", "environment": {"K": "${NOPE:?must be set}"}}}, "must be set")
    with pytest.raises(ComposeError, match="not found"):
        plan(tmp_path / "missing.yaml", Options(environ={}))
    with pytest.raises(ValueError, match="must differ"):
        Options(zenoh_port=8000)
    with pytest.raises(ValueError, match="--api-port"):
        Options(api_port=0)


def test_restart_policies() -> None:
    assert not RestartPolicy("no").should_restart(1, 0)
    assert RestartPolicy("always").should_restart(0, 100)
    assert RestartPolicy("unless-stopped").should_restart(0, 100)
    assert not RestartPolicy("on-failure").should_restart(0, 0)
    assert RestartPolicy("on-failure").should_restart(-9, 100)
    assert RestartPolicy("on-failure", 2).should_restart(1, 1)
    assert not RestartPolicy("on-failure", 2).should_restart(1, 2)


# --------------------------------------------------------------------------- real processes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _wait(what: str, check: Callable[[], bool], run: Run | None = None) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not check():
        if run is not None and run.proc.poll() is not None:
            raise AssertionError(f"launcher exited while waiting for {what}:\n{run.output()}")
        if time.monotonic() >= deadline:
            extra = f"\n{run.output()}" if run is not None else ""
            raise AssertionError(f"timed out waiting for {what}{extra}")
        time.sleep(0.05)


@dataclass
class Run:
    proc: subprocess.Popen[bytes]
    data: Path
    log: Path

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def state(self) -> dict[str, Any]:
        try:
            state: dict[str, Any] = json.loads((self.data / "launcher.json").read_text())
        except (OSError, ValueError):
            return {}
        return state

    def service(self, name: str) -> dict[str, Any]:
        services: dict[str, dict[str, Any]] = self.state().get("services", {})
        return services.get(name, {})

    def pids(self) -> set[int]:
        """Every process below the launcher, its services and whatever they started."""
        try:
            return {c.pid for c in psutil.Process(self.proc.pid).children(recursive=True)}
        except psutil.NoSuchProcess:
            return set()


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., Run]]:
    runs: list[Run] = []

    def start(services: dict[str, Any], *args: str) -> Run:
        compose = _write(tmp_path, {"services": services})
        data = tmp_path / "data"
        log = tmp_path / f"launcher-{len(runs)}.out"
        with log.open("wb") as out:
            proc = subprocess.Popen(
                [
                    *(sys.executable, "-m", "services.devtools.cli", "up", "--no-mission"),
                    *("--compose", str(compose), "--data-dir", str(data)),
                    *args,
                ],
                cwd=ROOT,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env={k: v for k, v in os.environ.items() if k != "MRCF_API_TOKEN"},
            )
        run = Run(proc, data, log)
        runs.append(run)
        return run

    try:
        yield start
    finally:
        for run in runs:
            leftovers = run.pids()
            if run.proc.poll() is None:
                run.proc.kill()
                run.proc.wait(timeout=30)
            for pid in leftovers:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, signal.SIGKILL)


# A TCP listener on the port of its MRCF_ZENOH_ENDPOINT (a stand-in for the router).
LISTENER = (
    "import os, socket, time; s = socket.socket(); "
    "s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1); "
    "s.bind(('127.0.0.1', int(os.environ['MRCF_ZENOH_ENDPOINT'].rsplit(':', 1)[1]))); "
    "s.listen(); time.sleep(3600)"
)
TCP_HEALTH = {
    "healthcheck": {
        "test": [
            "CMD",
            "python",
            "-c",
            "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()",
        ]
    },
    PROBE: {"tcp": "127.0.0.1:7447"},
}
# Exits 1 unless the router already accepts connections: proves the health wait; it then
# ignores SIGTERM, so stopping it needs the SIGKILL escalation.
STUBBORN = (
    "import os, signal, socket, time; "
    "port = int(os.environ['MRCF_ZENOH_ENDPOINT'].rsplit(':', 1)[1]); "
    "socket.create_connection(('127.0.0.1', port), 2).close(); "
    "signal.signal(signal.SIGTERM, signal.SIG_IGN); "
    "open(os.path.join(os.environ['MRCF_DATA_DIR'], 'worker-ready'), 'w').close(); "
    "time.sleep(3600)"
)


def test_up_starts_in_order_and_sigterm_leaves_no_process_behind(
    launch: Callable[..., Run],
) -> None:
    port = _free_port()
    run = launch(
        {
            "router": {
                "command": ["python", "-c", LISTENER],
                "environment": {"MRCF_ZENOH_ENDPOINT": "tls/0.0.0.0:7447"},
                "ports": ["7447:7447"],
                "restart": "unless-stopped",
                **TCP_HEALTH,
            },
            "worker": {
                "command": ["python", "-c", STUBBORN],
                "environment": {
                    "MRCF_ZENOH_ENDPOINT": "tls/router:7447",
                    "MRCF_DATA_DIR": "/data",
                    "MRCF_API_TOKEN": "${MRCF_API_TOKEN:-}",
                },
                "restart": "no",
                "depends_on": {"router": {"condition": "service_healthy"}},
            },
        },
        "--zenoh-port",
        str(port),
        "--grace",
        "1",
    )
    own = run.data / "services" / "worker"  # its own data directory
    _wait("the worker", lambda: (own / "worker-ready").exists(), run)
    _wait("launcher.json", lambda: run.service("worker").get("state") == "running", run)
    socket.create_connection(("127.0.0.1", port), 2).close()
    state = run.state()
    assert state["running"] is True and state["launcher_pid"] == run.proc.pid
    pids = {state["services"][n]["pid"] for n in ("router", "worker")}
    assert pids <= run.pids()
    everything = run.pids()
    token_file = run.data / "api-token"
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    token = token_file.read_text().strip()
    assert len(token) >= 20
    assert str(token_file) in run.output()
    worker = psutil.Process(state["services"]["worker"]["pid"])
    assert worker.environ()["MRCF_API_TOKEN"] == token
    assert worker.environ()["MRCF_DATA_DIR"] == str(own)

    run.proc.send_signal(signal.SIGTERM)
    assert run.proc.wait(timeout=DEADLINE_S) == 0, run.output()
    _wait("every child to be gone", lambda: not any(_alive(p) for p in everything))
    final = run.state()
    assert final["running"] is False
    assert {s["state"] for s in final["services"].values()} == {"stopped"}
    assert "SIGKILL" in run.output()  # the worker ignored SIGTERM
    assert (run.data / "logs" / "router.log").exists()
    assert (run.data / "logs" / "worker.log").exists()


def _counter(name: str, exit_code: int) -> list[str]:
    """A service that appends a line to DATA_DIR/<name>.starts, then exits."""
    code = (
        "import os, sys; "
        f"open(os.path.join(os.environ['MRCF_DATA_DIR'], '{name}.starts'), 'a').write('x\\n'); "
        f"sys.exit({exit_code})"
    )
    return ["python", "-c", code]


def test_restart_policies_are_honoured(launch: Callable[..., Run]) -> None:
    env = {"MRCF_DATA_DIR": "/data"}
    run = launch(
        {
            "flaky": {
                "command": _counter("flaky", 3),
                "environment": env,
                "restart": "unless-stopped",
            },
            "once": {"command": _counter("once", 1), "environment": env, "restart": "no"},
            "twice": {
                "command": _counter("twice", 2),
                "environment": env,
                "restart": "on-failure:1",
            },
            "sleeper": {"command": ["python", "-c", "import time; time.sleep(3600)"]},
        },
    )

    def starts(name: str) -> int:
        try:
            return len((run.data / "services" / name / f"{name}.starts").read_text().splitlines())
        except OSError:
            return 0

    _wait("flaky to be restarted twice", lambda: starts("flaky") >= 3, run)
    _wait("once to be given up", lambda: run.service("once").get("state") == "exited", run)
    _wait("twice to be given up", lambda: run.service("twice").get("state") == "exited", run)
    assert run.service("flaky")["restarts"] >= 2
    assert starts("once") == 1 and run.service("once")["restarts"] == 0
    assert run.service("once")["returncode"] == 1
    assert starts("twice") == 2 and run.service("twice")["restarts"] == 1
    assert run.service("sleeper")["state"] == "running"
    log = (run.data / "logs" / "flaky.log").read_text()
    assert log.count("exited with code 3") >= 2
    run.proc.send_signal(signal.SIGINT)
    assert run.proc.wait(timeout=DEADLINE_S) == 0, run.output()


def test_unhealthy_dependency_stops_the_launch(launch: Callable[..., Run]) -> None:
    run = launch(
        {
            "router": {
                "command": ["python", "-c", "import sys; print('router broke'); sys.exit(4)"],
                **TCP_HEALTH,
            },
            "worker": {
                "command": ["python", "-c", "import time; time.sleep(3600)"],
                "depends_on": {"router": {"condition": "service_healthy"}},
            },
        },
        "--zenoh-port",
        str(_free_port()),
    )
    assert run.proc.wait(timeout=DEADLINE_S) == 1
    out = run.output()
    assert "router exited with code 4, so worker cannot start" in out
    assert "router broke" in out  # the tail of its log
    assert "Traceback" not in out
    assert run.service("worker").get("pid") is None


def test_port_in_use_is_refused(launch: Callable[..., Run]) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        run = launch(
            {"router": {"command": ["python", "-c", LISTENER], "ports": ["7447:7447"]}},
            "--zenoh-port",
            str(port),
        )
        assert run.proc.wait(timeout=DEADLINE_S) == 1
    assert f"port {port} of service router is already in use" in run.output()
    assert "--zenoh-port" in run.output()


def test_ready_robots_from_the_commanders_answer() -> None:
    rows = [
        {"id": "r1", "alive": True, "speed": 1.5},
        {"id": "r2", "alive": True, "speed": None},  # live, spec not announced yet
        {"id": "r3", "alive": False, "speed": 0.8},
        {"id": "r4"},
    ]
    assert alive_robots(rows) == {"r1", "r4"}
    assert alive_robots({"robots": rows}) == {"r1", "r4"}
    assert alive_robots({"r5": {"alive": True}, "r6": {"alive": False}}) == {"r5"}
    assert alive_robots("garbage") == set()
