"""A local testbed of real processes: router, world and agents, no mission commander.

Integration tests and the deployment benchmarks use it to run the agents' side of the
protocol directly: `Testbed` starts a Zenoh router on a free port (TLS, with a project CA
of its own; `transport="tcp"` for a cleartext comparison), `start_team` the world
and one agent process per robot, `distribute_and_start` does what the commander does
(the mission package and the start by query/reply, retried until every ack), and `Watch`
follows WorldState and RobotState.

`start_deployment` runs the whole deployment instead (`mrcf up --no-mission` on free
ports, the launcher and its services, a data directory of its own with the fabric's
credentials: `LocalDeployment.fabric(principal)` joins as one) for harnesses such as
`mrcf chaos` (services/devtools/chaos/); `stop_deployment` stops it and reports leftovers.

Rules: wait by polling against a deadline (never a fixed sleep); every process started
here is killed, with its whole process group, in `ProcessSet.close()` (call it from a
`finally`); callbacks only enqueue.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import queue
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
import psutil
import zenoh

from mission_commander.distribution import (
    Backoff,
    Delivery,
    Distributor,
    Op,
    Target,
    zenoh_query,
)
from mission_commander.recorder import recorded_dir
from robot_agent.core.model import MissionSpec
from services import credentials
from services.devtools.launcher.options import service_data
from services.protocol import keys
from services.protocol.acl import OBSERVER
from services.protocol.fabric import CA_FILE, session_config
from services.protocol.wire import (
    Control,
    MissionPackage,
    RobotState,
    RosterEntry,
    WorldState,
    decode,
    encode,
)

ROOT = Path(__file__).resolve().parents[2]
T = TypeVar("T")
# From the last mission acknowledgement to step 0: time for every start to arrive (the
# commander's own default, mission_commander/config.py).
START_DELAY_S = 1.0


class DistributionFailed(RuntimeError):
    """A target never acknowledged a phase; the message names it, its attempts and why."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_for(what: str, check: Callable[[], T | None], timeout: float, every: float = 0.05) -> T:
    """Poll `check` until it returns something truthy, or fail naming `what`."""
    value = poll(check, timeout, every)
    if value is None:
        raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
    return value


ROOT_CA_ENV = "MRCF_ZENOH_ROOT_CA"


@contextlib.contextmanager
def zenoh_router(transport: str = "tls") -> Iterator[str]:
    """An open Zenoh router in this process on a free port; yields its endpoint.

    On TLS (the default) its certificate is signed by a CA of its own, made here, and
    while it runs MRCF_ZENOH_ROOT_CA names that CA's certificate in this process's
    environment, so that this process's clients without credentials (and the processes it
    starts) verify the router."""
    with tempfile.TemporaryDirectory(prefix="mrcf-router-") as tmp:
        ep = f"{transport}/127.0.0.1:{free_port()}"
        root = Path(tmp)
        credentials.ensure(root, [])
        router = zenoh.open(session_config("router", ep, tls_dir=root / "router"))
        before = os.environ.get(ROOT_CA_ENV)
        os.environ[ROOT_CA_ENV] = str(root / credentials.CA_DIR / CA_FILE)
        try:
            yield ep
        finally:
            if before is None:
                os.environ.pop(ROOT_CA_ENV, None)
            else:
                os.environ[ROOT_CA_ENV] = before
            router.close()


def port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


class ProcessSet:
    """Child processes of a test, each in its own session, logs in `log_dir`."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir = log_dir
        self.env = {**os.environ, **env, "PYTHONUNBUFFERED": "1"}
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(
        self, name: str, *args: str, env: dict[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        log = (self.log_dir / f"{name}.log").open("wb")
        proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=ROOT,
            env={**self.env, **(env or {})},
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log.close()
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 10
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)


class Testbed:
    """A router on a free port, a client session, and the processes started on it."""

    __test__ = False  # not a pytest test class

    def __init__(
        self,
        tmp: Path,
        extra_env: dict[str, str] | None = None,
        principals: Iterable[str] | None = None,
        transport: str = "tls",
    ) -> None:
        """With `principals` (robot ids, or names a benchmark speaks as), the router admits
        only them and the services (world, commander, faults, observer), with their access
        control and, on TLS, their certificates (docs/design.md, "Who may talk on the
        fabric"); this session is the commander's. Without, the fabric is open (on TLS,
        anyone who trusts the router's certificate). `transport` "tcp" is cleartext, for
        benchmarks that compare the two."""
        if transport not in ("tls", "tcp"):
            raise ValueError(f"transport {transport!r}: tls or tcp")
        self.port = free_port()
        self.endpoint = f"{transport}/127.0.0.1:{self.port}"
        self.data = tmp / "data"
        # The router's certificate and the project CA exist on an open fabric too.
        self.credentials_root = tmp / "credentials"
        self.root_ca = self.credentials_root / credentials.CA_DIR / CA_FILE
        env = {
            "MRCF_ZENOH_ENDPOINT": self.endpoint,
            "MRCF_DATA_DIR": str(self.data),
            ROOT_CA_ENV: str(self.root_ca),
        }
        self.procs = ProcessSet(tmp / "logs", env | (extra_env or {}))
        self.session: zenoh.Session | None = None
        self.auth_root: Path | None = None
        router_env: dict[str, str] = {"MRCF_ZENOH_TLS_DIR": str(self.credentials_root / "router")}
        if principals is not None:
            self.auth_root = self.credentials_root
            credentials.ensure(self.auth_root, ["world", "commander", "faults", *principals])
            router_env["MRCF_ZENOH_AUTH_DIR"] = str(self.auth_root / "router")
        else:
            credentials.ensure(self.credentials_root, [])
        try:
            self.procs.start("router", "-m", "services.router", env=router_env)
            wait_for("the router's port", lambda: port_open(self.port), 20)
            self.session = zenoh.open(self.config("commander"))
        except BaseException:
            self.procs.close()
            raise

    def close(self) -> None:
        try:
            if self.session is not None:
                self.session.close()
        finally:
            self.procs.close()

    def env_of(self, principal: str) -> dict[str, str]:
        """The environment a process speaking as `principal` needs (none on an open fabric)."""
        if self.auth_root is None:
            return {}
        path = self.auth_root / principal / credentials.CREDENTIALS_FILE
        return {"MRCF_ZENOH_CREDENTIALS": str(path)}

    def config(self, principal: str) -> zenoh.Config:
        """A client config on this router, as `principal` (anonymous on an open fabric)."""
        path = self.env_of(principal).get("MRCF_ZENOH_CREDENTIALS")
        return session_config(
            "client",
            self.endpoint,
            credentials=Path(path) if path else None,
            root_ca=self.root_ca,
        )

    @property
    def zsession(self) -> zenoh.Session:
        assert self.session is not None
        return self.session

    def alive(self) -> set[str]:
        replies = self.zsession.liveliness().get(keys.ALIVE_ALL, timeout=1.0)
        return {keys.robot_of(str(r.ok.key_expr)) for r in replies if r.ok is not None}

    def start_team(self, spec: MissionSpec, world: bool = True, timeout: float = 60) -> list[str]:
        if world:
            self.procs.start("world", "-m", "services.world", env=self.env_of("world"))
        for r in spec.team:
            self.procs.start(
                r.id,
                "-m",
                "robot_agent",
                "--id",
                r.id,
                "--capabilities",
                ",".join(sorted(r.capabilities)),
                "--speed",
                str(r.speed),
                "--start",
                f"{r.start[0]},{r.start[1]}",
                env=self.env_of(r.id),
            )
        ids = sorted(r.id for r in spec.team)
        wait_for("every agent's liveliness token", lambda: set(ids) <= self.alive(), timeout)
        return ids

    def distribute_and_start(
        self,
        mission: dict[str, Any],
        spec: MissionSpec,
        mission_id: str,
        tick_s: float,
        seed: int = 1,
        deadline_s: float = 60.0,
        progress: Callable[[str, int, int], None] | None = None,
    ) -> float:
        """The commander's job, minimally, with the commander's own Distributor (every
        target in parallel, bounded retries): the package to the world and every robot;
        once all have acknowledged, start_at = now + START_DELAY_S and the start to all.
        A target that never acknowledges within `deadline_s` is a DistributionFailed
        naming it. `progress(op, acknowledged, targets)` is called at each acknowledgement."""
        roster = [RosterEntry.of(r) for r in spec.team]
        package = encode(
            MissionPackage(
                mission_id=mission_id, mission=mission, roster=roster, tick_s=tick_s, seed=seed
            )
        )
        targets = [Target("world", keys.WORLD_MISSION)]
        targets += [Target(r.id, keys.mission_query(r.id)) for r in spec.team]
        self._phase(targets, package, mission_id, "mission", seed, deadline_s, progress)
        start_at = time.time() + START_DELAY_S
        payload = encode(Control(op="start", mission_id=mission_id, start_at=start_at))
        targets = [Target("world", keys.WORLD_CONTROL)]
        targets += [Target(r.id, keys.control_query(r.id)) for r in spec.team]
        self._phase(targets, payload, mission_id, "start", seed, deadline_s, progress)
        return start_at

    def _phase(
        self,
        targets: list[Target],
        payload: bytes,
        mission_id: str,
        op: Op,
        seed: int,
        deadline_s: float,
        progress: Callable[[str, int, int], None] | None,
    ) -> None:
        done: list[str] = []

        def acked(_mission: str, d: Delivery) -> None:
            if d.ok:
                done.append(d.target)
                if progress is not None:
                    progress(op, len(done), len(targets))

        with ThreadPoolExecutor(max_workers=32, thread_name_prefix="testbed-query") as pool:
            distributor = Distributor(
                zenoh_query(self.zsession), pool, Backoff(), query_timeout_s=1.0, on_result=acked
            )
            deadline = time.monotonic() + deadline_s
            result = asyncio.run(
                distributor.deliver_all(targets, payload, mission_id, op, seed, deadline)
            )
        if not result.ok:
            raise DistributionFailed(result.failure(f"{op} of {mission_id}", deadline_s))


class Watch:
    """Latest WorldState and RobotStates, fed by callbacks that only enqueue."""

    def __init__(self, session: zenoh.Session) -> None:
        self.q: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()

        def put(sample: zenoh.Sample) -> None:
            self.q.put((str(sample.key_expr), sample.payload.to_bytes()))

        self.subs = [
            session.declare_subscriber(keys.WORLD_STATE, put),
            session.declare_subscriber(keys.STATE_ALL, put),
        ]
        self.world: WorldState | None = None
        self.robots: dict[str, RobotState] = {}

    def pump(self) -> None:
        while True:
            try:
                key, data = self.q.get_nowait()
            except queue.Empty:
                return
            if key == keys.WORLD_STATE:
                self.world = decode(WorldState, data)
            else:
                st = decode(RobotState, data)
                self.robots[st.robot] = st

    def completed(self) -> bool:
        self.pump()
        return self.world is not None and self.world.completed

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


# --------------------------------------------------------------------------- the deployment


def poll(check: Callable[[], T | None], timeout: float, every: float = 0.1) -> T | None:
    """Like `wait_for`, but None at the deadline instead of raising (for harnesses that
    record a timeout rather than fail on it)."""
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            return None
        time.sleep(every)


def process_tree(pid: int) -> set[int]:
    """The pids of every descendant of `pid` (empty once it is gone)."""
    try:
        return {p.pid for p in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


def process_running(pid: int | None) -> bool:
    """Whether `pid` is a live process (not a zombie)."""
    if pid is None or pid <= 0:
        return False
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@dataclass
class LocalDeployment:
    """`mrcf up --no-mission` on free ports with a data directory of its own.

    `start_deployment` starts it (the launcher runs compose.yaml's services as local
    processes and restarts them per their policy), `deployment_ready` says when the
    commander sees the robots announced, `stop_deployment` stops it and returns the pids
    it had to SIGKILL because stopping the launcher left them behind.
    """

    proc: subprocess.Popen[bytes]
    data: Path
    api: str
    faults: str
    zenoh_port: int
    token: str
    # Every process the launcher had started by the time the deployment was ready.
    known: set[int] = field(default_factory=set)

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def plan(self) -> dict[str, Any]:
        """DATA_DIR/launcher.json ({} while absent or unreadable)."""
        try:
            plan: dict[str, Any] = json.loads((self.data / "launcher.json").read_text())
        except (OSError, ValueError):
            return {}
        return plan

    def service(self, name: str) -> dict[str, Any]:
        services = self.plan().get("services")
        entry = services.get(name) if isinstance(services, dict) else None
        return entry if isinstance(entry, dict) else {}

    def pid(self, name: str) -> int | None:
        pid = self.service(name).get("pid")
        return int(pid) if isinstance(pid, int) and pid > 0 else None

    def service_data(self, name: str) -> Path:
        """A service's (or robot's) own data directory (launcher: service_data)."""
        return service_data(self.data, name)

    @property
    def store(self) -> Path:
        """The commander's SQLite store."""
        return self.service_data("commander") / "commander.sqlite"

    def trace_dir(self, mission_id: str) -> Path:
        """The recorder's copy of the mission's trace (mission_commander/recorder.py): what
        `mrcf trace check` and the commander's recovery read."""
        return recorded_dir(self.service_data("commander"), mission_id)

    def own_trace(self, source: str, mission_id: str) -> Path:
        """A robot's (or the world's) own trace of the mission, on its own disk."""
        name = "world.jsonl" if source == "world" else f"{source}.jsonl"
        return self.service_data(source) / "traces" / mission_id / name

    def trace_recorded(self, mission_id: str) -> bool:
        """The recorder holds every event its sources said they hold."""
        status = self.try_get(f"/api/v1/missions/{mission_id}/trace")
        return isinstance(status, dict) and status.get("complete") is True

    def credentials(self, principal: str) -> Path:
        """The principal's `zenoh.json` (services/credentials.py) in the data directory."""
        return self.data / "credentials" / principal / "zenoh.json"

    @property
    def endpoint(self) -> str:
        return f"tls/127.0.0.1:{self.zenoh_port}"

    @property
    def root_ca(self) -> Path:
        """The deployment's project CA certificate (services/credentials.py)."""
        return self.data / "credentials" / credentials.CA_DIR / CA_FILE

    def fabric(self, principal: str | None = OBSERVER) -> zenoh.Session:
        """A client session on the deployment's router as `principal` (by default the
        read-only observer, with its password and certificate; None: anonymous, TLS with no
        client certificate and no password, which the router refuses). Close it."""
        creds = None if principal is None else self.credentials(principal)
        return zenoh.open(
            session_config("client", self.endpoint, credentials=creds, root_ca=self.root_ca)
        )

    def get(self, path: str, timeout: float = 5.0) -> Any:
        r = httpx.get(f"{self.api}{path}", timeout=timeout)
        r.raise_for_status()
        return r.json()

    def try_get(self, path: str, timeout: float = 5.0) -> Any:
        try:
            return self.get(path, timeout)
        except (httpx.HTTPError, ValueError):
            return None


def start_deployment(
    workdir: Path, tick: float | None = None, token: str | None = None
) -> LocalDeployment:
    """Start `mrcf up --no-mission` on free ports, data in workdir/data, its output in
    workdir/launcher.log. Returns at once; poll `deployment_ready` before using it."""
    workdir.mkdir(parents=True, exist_ok=True)
    data = workdir / "data"
    token = secrets.token_urlsafe(16) if token is None else token
    api_port, faults_port, zenoh_port = free_port(), free_port(), free_port()
    argv = [
        sys.executable, "-m", "services.devtools.cli", "up", "--no-mission",
        "--zenoh-port", str(zenoh_port), "--api-port", str(api_port),
        "--faults-port", str(faults_port), "--data-dir", str(data),
        f"--token={token}",  # one attached value: a token may start with "-"
    ]  # fmt: skip
    if tick is not None:
        argv += ["--tick", str(tick)]
    with (workdir / "launcher.log").open("wb") as log:
        proc = subprocess.Popen(
            argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    return LocalDeployment(
        proc,
        data,
        f"http://127.0.0.1:{api_port}",
        f"http://127.0.0.1:{faults_port}",
        zenoh_port,
        token,
    )


def deployment_ready(dep: LocalDeployment, robots: int = 9) -> bool:
    """The launcher's plan file exists and the commander sees `robots` robots alive with
    their specs announced; remembers the launcher's processes for `stop_deployment`."""
    if dep.proc.poll() is not None or not (dep.data / "launcher.json").exists():
        return False
    rows = dep.try_get("/api/v1/robots", timeout=2.0)
    ready = isinstance(rows, list) and (
        sum(1 for r in rows if isinstance(r, dict) and r.get("alive") and r.get("speed")) >= robots
    )
    if ready:
        dep.known |= process_tree(dep.proc.pid)
    return ready


def stop_deployment(dep: LocalDeployment, grace_s: float = 40.0) -> list[int]:
    """Stop the launcher and whatever it left behind (`stop_process`); the leftovers."""
    return stop_process(dep.proc, dep.known, grace_s)


def stop_process(
    proc: subprocess.Popen[bytes], known: Iterable[int] = (), grace_s: float = 40.0
) -> list[int]:
    """SIGTERM `proc` (a launcher stops its services), SIGKILL its group if it does not
    exit within `grace_s`; then SIGKILL every process below it or in `known` that is still
    running and return those leftovers (empty when the launcher cleaned up after itself)."""
    known = {*known, *process_tree(proc.pid)}
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    leftovers = sorted(pid for pid in known if process_running(pid))
    for pid in leftovers:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return leftovers
