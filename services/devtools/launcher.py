"""`mrcf up`: run the deployment that compose.yaml describes, as local processes.

No container engine runs on a developer's machine, so the launcher reads compose.yaml and
starts every service's own command with its own environment. `plan()` is pure (it only
reads files) and is what tests/test_launcher.py checks against compose.yaml; `Launcher`
runs a plan.

Remapping rules, the only differences between a compose service and its local process:

1. argv is the compose `command` (a string is split the way compose splits it, shlex); an
   argv[0] of `python` becomes this interpreter (sys.executable).
2. The environment is os.environ overlaid with the service's compose `environment`, after
   interpolation (`$$`, `$VAR`, `${VAR}`, `${VAR:-default}`, `${VAR-default}`,
   `${VAR:+alt}`, `${VAR+alt}`, `${VAR:?error}`, `${VAR?error}`; variables come from
   os.environ, then from a `.env` file beside compose.yaml). Then, per variable:
   a. MRCF_BIND becomes 127.0.0.1; MRCF_DATA_DIR the local data directory (absolute,
      default ./data); MRCF_API_TOKEN the launcher's token; MRCF_TICK_S --tick if given.
   b. A `*_PORT` variable whose value is a container port takes its local port.
   c. Any other value: an address `host:port` (bare, in a URL, or in a Zenoh endpoint such
      as `tcp/router:7447`) whose host is a compose service, 0.0.0.0, [::], localhost or
      127.0.0.1 becomes `127.0.0.1:<local port>`.
   Local ports: container port 7447 -> --zenoh-port, 8000 -> --api-port, 8001 ->
   --faults-port (by default the same numbers); any other port stays as it is (there is no
   NAT: a service listens on its port directly).
3. Health comes from the compose healthcheck one-liner: `socket.create_connection((host,
   port))` is a TCP connect, `urlopen(url)` an HTTP GET that must answer 2xx, and
   `os.kill(1, 0)` (or no healthcheck) means "the process has been running for 1 s" (so a
   process that crashes at start is not healthy); addresses are remapped as in 2c. Any
   other healthcheck is a plan error, so the two cannot drift apart.
4. `ports` are not published (each service listens on its local port itself), `volumes`
   are not mounted (every service shares the local data directory), and image, build and
   other container settings do not apply.

Lifecycle:
- Services start in depends_on order (compose file order among equals). A service starts
  once each dependency meets its condition: service_started (it was started),
  service_healthy (its health probe passes, polled against a deadline),
  service_completed_successfully (it exited 0).
- Each service runs in a session (and process group) of its own, stdin from /dev/null,
  stdout and stderr appended to DATA_DIR/logs/<service>.log. When a service's main
  process exits, whatever is left of its group is killed (a container ends with its PID 1).
- Restart policies: "no" never restarts (a killed robot stays dead); "always" and
  "unless-stopped" restart after any exit; "on-failure[:N]" after a non-zero exit, at most
  N times. The delay starts at 0.1 s and doubles up to 60 s, and resets once a process has
  run for 10 s (Docker's rule).
- The API token is --token, else MRCF_API_TOKEN, else a fresh secrets.token_urlsafe(); the
  one in force is written to DATA_DIR/api-token (mode 0600) for the CLI. `--token ''`
  runs without authentication (and removes the file).
- With a mission, once the commander is healthy and the mission team's robots are alive
  with their specs announced (GET /api/v1/robots: `alive` true, `speed` not null; polled
  against a deadline; on timeout the missing ones are named and the mission is uploaded
  anyway), the mission is uploaded (POST /api/v1/missions).
- On SIGTERM or SIGINT every process group gets SIGTERM (reverse start order), then
  SIGKILL after the grace period (at once on a second signal); the launcher exits 0 once
  all are gone. On Linux a child also gets SIGTERM if the launcher itself dies
  (PR_SET_PDEATHSIG), so not even `kill -9` of the launcher leaves orphans behind.
- DATA_DIR/launcher.json holds the running state (launcher pid, URLs, token file, and per
  service its pid, state, restarts, last exit code, command and log), rewritten atomically
  on every change; `mrcf status` and the tests read it. A second `mrcf up` on the same data
  directory refuses to start while the first is running.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import json
import os
import re
import secrets
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any, Literal

import httpx
import psutil
import yaml

from services.protocol.mission import MissionError, load_mission

__all__ = [
    "API_PORT",
    "FAULTS_PORT",
    "LOCALHOST",
    "ZENOH_PORT",
    "ComposeError",
    "Dependency",
    "HttpProbe",
    "Launcher",
    "Options",
    "ProcessProbe",
    "RestartPolicy",
    "ServicePlan",
    "TcpProbe",
    "UpConfig",
    "alive_robots",
    "http_error_lines",
    "interpolate",
    "load_compose",
    "plan",
    "read_state",
    "up",
]

# Container ports with a local counterpart chosen on the command line.
ZENOH_PORT = 7447
API_PORT = 8000
FAULTS_PORT = 8001
LOCALHOST = "127.0.0.1"
LOCAL_HOSTS = frozenset({"0.0.0.0", "[::]", "localhost", LOCALHOST})
COMMANDER = "commander"
FAULTS = "faults"
STATE_FILE = "launcher.json"
TOKEN_FILE = "api-token"

POLL_S = 0.1
RESTART_DELAY_S = 0.1
RESTART_DELAY_MAX_S = 60.0
RESTART_RESET_AFTER_S = 10.0
PROCESS_SETTLE_S = 1.0

Condition = Literal["service_started", "service_healthy", "service_completed_successfully"]
RestartMode = Literal["no", "always", "unless-stopped", "on-failure"]
ServiceState = Literal["pending", "running", "restarting", "exited", "stopped"]


class ComposeError(ValueError):
    """compose.yaml (or a .env) cannot be turned into a launch plan; the message says why."""


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True, slots=True)
class TcpProbe:
    host: str
    port: int


@dataclass(frozen=True, slots=True)
class HttpProbe:
    url: str


@dataclass(frozen=True, slots=True)
class ProcessProbe:
    pass


Probe = TcpProbe | HttpProbe | ProcessProbe


@dataclass(frozen=True, slots=True)
class Dependency:
    service: str
    condition: Condition = "service_started"


@dataclass(frozen=True, slots=True)
class RestartPolicy:
    mode: RestartMode = "no"
    max_retries: int | None = None  # on-failure:N

    def should_restart(self, returncode: int, restarts: int) -> bool:
        if self.mode in ("always", "unless-stopped"):
            return True
        if self.mode == "on-failure":
            return returncode != 0 and (self.max_retries is None or restarts < self.max_retries)
        return False

    def __str__(self) -> str:
        if self.mode == "on-failure" and self.max_retries is not None:
            return f"on-failure:{self.max_retries}"
        return self.mode


@dataclass(frozen=True, slots=True)
class ServicePlan:
    """One compose service as a local process."""

    name: str
    argv: tuple[str, ...]
    # The service's compose environment after interpolation and remapping.
    environment: Mapping[str, str]
    # What the process gets: Options.environ overlaid with `environment`.
    env: Mapping[str, str]
    depends_on: tuple[Dependency, ...]
    restart: RestartPolicy
    probe: Probe
    # (local port, container port) of each published port.
    ports: tuple[tuple[int, int], ...]
    cwd: Path
    log: Path


def _default_environ() -> dict[str, str]:
    return dict(os.environ)


@dataclass(frozen=True, slots=True)
class Options:
    """What `mrcf up` lets a user choose; everything else comes from compose.yaml."""

    zenoh_port: int = ZENOH_PORT
    api_port: int = API_PORT
    faults_port: int = FAULTS_PORT
    data_dir: Path = Path("data")
    tick: float | None = None
    # None: keep compose's MRCF_API_TOKEN; a string (even empty) replaces it.
    token: str | None = None
    environ: Mapping[str, str] = field(default_factory=_default_environ)
    python: str = sys.executable

    def __post_init__(self) -> None:
        ports = {"--zenoh-port": self.zenoh_port, "--api-port": self.api_port}
        ports["--faults-port"] = self.faults_port
        for flag, port in ports.items():
            if not 1 <= port <= 65535:
                raise ValueError(f"{flag} must be a port in 1..65535, got {port}")
        if len(set(ports.values())) != len(ports):
            raise ValueError(f"--zenoh-port, --api-port and --faults-port must differ: {ports}")
        if self.tick is not None and not 0.005 < self.tick <= 5.0:
            raise ValueError(f"--tick must be in (0.005, 5] seconds, got {self.tick}")

    def port_map(self) -> dict[int, int]:
        """Container port -> local port."""
        return {ZENOH_PORT: self.zenoh_port, API_PORT: self.api_port, FAULTS_PORT: self.faults_port}

    def data_path(self) -> Path:
        return Path(os.path.abspath(self.data_dir))


_VARIABLE = re.compile(
    r"\$(?:(?P<escaped>\$)"
    r"|\{(?P<braced>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-+?])(?P<arg>[^}]*))?\}"
    r"|(?P<named>[A-Za-z_][A-Za-z0-9_]*))"
)


def interpolate(text: str, variables: Mapping[str, str]) -> str:
    """Compose's variable interpolation of one string (no nesting inside defaults)."""

    def one(m: re.Match[str]) -> str:
        if m["escaped"]:
            return "$"
        if m["named"]:
            return variables.get(m["named"], "")
        name, op, arg = m["braced"], m["op"], m["arg"] or ""
        value = variables.get(name)
        is_set = value is not None
        non_empty = bool(value)
        if op is None:
            return value or ""
        if op == ":-":
            return value if non_empty and value is not None else arg
        if op == "-":
            return value if value is not None else arg
        if op == ":+":
            return arg if non_empty else ""
        if op == "+":
            return arg if is_set else ""
        if (op == ":?" and not non_empty) or (op == "?" and not is_set):
            raise ComposeError(f"variable {name} is required: {arg or 'not set'}")
        return value or ""

    return _VARIABLE.sub(one, text)


def _interpolate_tree(node: Any, variables: Mapping[str, str]) -> Any:
    if isinstance(node, str):
        return interpolate(node, variables)
    if isinstance(node, list):
        return [_interpolate_tree(x, variables) for x in node]
    if isinstance(node, dict):
        return {k: _interpolate_tree(v, variables) for k, v in node.items()}
    return node


def read_dotenv(path: Path) -> dict[str, str]:
    """KEY=VALUE lines of a compose `.env` file (comments, `export`, quotes); {} if absent."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise ComposeError(f"{path}: {exc.strerror}") from None
    out: dict[str, str] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        line = line.removeprefix("export ").strip()
        key, sep, value = line.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise ComposeError(f"{path}:{n}: expected KEY=VALUE, got {raw!r}")
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            value = value[1:-1]
        out[key] = value
    return out


def load_compose(path: str | os.PathLike[str], environ: Mapping[str, str]) -> dict[str, Any]:
    """compose.yaml as data, YAML anchors and merges resolved and variables interpolated."""
    source = Path(path)
    try:
        doc = yaml.safe_load(source.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ComposeError(f"compose file not found: {source}") from None
    except OSError as exc:
        raise ComposeError(f"{source}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ComposeError(f"{source}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ComposeError(f"{source}: expected a mapping at the top level")
    variables = {**read_dotenv(source.parent / ".env"), **environ}
    result: dict[str, Any] = _interpolate_tree(doc, variables)
    return result


_ADDRESS = re.compile(
    r"(?<![A-Za-z0-9_.\-\]])(?P<host>\[[0-9A-Fa-f:]*\]|[A-Za-z0-9_.\-]+):(?P<port>\d{1,5})(?!\d)"
)


def _remap_addresses(value: str, hosts: frozenset[str], ports: Mapping[int, int]) -> str:
    def one(m: re.Match[str]) -> str:
        if m["host"] not in hosts:
            return m[0]
        port = int(m["port"])
        return f"{LOCALHOST}:{ports.get(port, port)}"

    return _ADDRESS.sub(one, value)


def _remap_env(
    key: str, value: str, hosts: frozenset[str], ports: Mapping[int, int], options: Options
) -> str:
    if key == "MRCF_BIND":
        return LOCALHOST
    if key == "MRCF_DATA_DIR":
        return str(options.data_path())
    if key == "MRCF_API_TOKEN" and options.token is not None:
        return options.token
    if key == "MRCF_TICK_S" and options.tick is not None:
        return str(options.tick)
    if key.endswith("_PORT") and value.isdigit() and int(value) in ports:
        return str(ports[int(value)])
    return _remap_addresses(value, hosts, ports)


def _scalar(name: str, key: str, value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | int | float):
        return str(value)
    raise ComposeError(f"service {name}: environment {key} must be a scalar, got {value!r}")


def _environment(name: str, raw: object, variables: Mapping[str, str]) -> dict[str, str]:
    """A compose `environment` (mapping or KEY=VALUE list); a bare KEY passes the host's."""
    out: dict[str, str] = {}
    items: Iterable[tuple[str, object]]
    if raw is None:
        return out
    if isinstance(raw, dict):
        items = ((str(k), v) for k, v in raw.items())
    elif isinstance(raw, list):
        pairs: list[tuple[str, object]] = []
        for entry in raw:
            k, sep, v = str(entry).partition("=")
            pairs.append((k, v if sep else None))
        items = pairs
    else:
        raise ComposeError(f"service {name}: environment must be a mapping or a list")
    for key, value in items:
        if value is None:
            if key in variables:
                out[key] = variables[key]
        else:
            out[key] = _scalar(name, key, value)
    return out


def _argv(name: str, raw: object, python: str) -> tuple[str, ...]:
    if isinstance(raw, str):
        argv = shlex.split(raw)
    elif isinstance(raw, list) and all(isinstance(x, str | int | float) for x in raw):
        argv = [str(x) for x in raw]
    elif raw is None:
        raise ComposeError(
            f"service {name}: no command (the launcher cannot read an image's default)"
        )
    else:
        raise ComposeError(f"service {name}: command must be a string or a list of strings")
    if not argv:
        raise ComposeError(f"service {name}: empty command")
    if argv[0] == "python":
        argv[0] = python
    return tuple(argv)


def _restart(name: str, raw: object) -> RestartPolicy:
    text = "no" if raw is None or raw is False else str(raw)
    mode, _, retries = text.partition(":")
    simple: dict[str, RestartMode] = {"no": "no", "always": "always"}
    simple["unless-stopped"] = "unless-stopped"
    if mode in simple and not retries:
        return RestartPolicy(simple[mode])
    if mode == "on-failure" and (not retries or retries.isdigit()):
        return RestartPolicy("on-failure", int(retries) if retries else None)
    raise ComposeError(f"service {name}: unknown restart policy {text!r}")


_CONDITIONS: dict[str, Condition] = {
    "service_started": "service_started",
    "service_healthy": "service_healthy",
    "service_completed_successfully": "service_completed_successfully",
}


def _depends_on(name: str, raw: object, services: Sequence[str]) -> tuple[Dependency, ...]:
    deps: list[Dependency] = []
    if raw is None:
        return ()
    if isinstance(raw, list):
        deps = [Dependency(str(d)) for d in raw]
    elif isinstance(raw, dict):
        for dep, spec in raw.items():
            condition = spec.get("condition") if isinstance(spec, dict) else None
            condition = condition or "service_started"
            if condition not in _CONDITIONS:
                raise ComposeError(f"service {name}: unknown depends_on condition {condition!r}")
            deps.append(Dependency(str(dep), _CONDITIONS[condition]))
    else:
        raise ComposeError(f"service {name}: depends_on must be a list or a mapping")
    for d in deps:
        if d.service not in services:
            raise ComposeError(f"service {name} depends on unknown service {d.service!r}")
    return tuple(deps)


_TCP_CHECK = re.compile(r"create_connection\(\(\s*['\"](?P<host>[^'\"]+)['\"]\s*,\s*(?P<port>\d+)")
_HTTP_CHECK = re.compile(r"urlopen\(\s*['\"](?P<url>https?://[^'\"]+)['\"]")
_PROCESS_CHECK = re.compile(r"os\.kill\(\s*1\s*,\s*0\s*\)")


def _probe(name: str, raw: object, hosts: frozenset[str], ports: Mapping[int, int]) -> Probe:
    if raw is None:
        return ProcessProbe()
    if not isinstance(raw, dict):
        raise ComposeError(f"service {name}: healthcheck must be a mapping")
    test = raw.get("test")
    if raw.get("disable") or test is None or test == ["NONE"]:
        return ProcessProbe()
    # ["CMD", argv...] / ["CMD-SHELL", line] / a shell line: search the text either way.
    text = " ".join(str(x) for x in test[1:]) if isinstance(test, list) else str(test)
    if m := _TCP_CHECK.search(text):
        host = LOCALHOST if m["host"] in hosts else m["host"]
        port = int(m["port"])
        return TcpProbe(host, ports.get(port, port) if host == LOCALHOST else port)
    if m := _HTTP_CHECK.search(text):
        return HttpProbe(_remap_addresses(m["url"], hosts, ports))
    if _PROCESS_CHECK.search(text):
        return ProcessProbe()
    raise ComposeError(
        f"service {name}: the launcher cannot translate healthcheck {text!r}; use "
        "socket.create_connection((host, port)), urllib.request.urlopen(url) or os.kill(1, 0)"
    )


def _ports(name: str, raw: object, ports: Mapping[int, int]) -> tuple[tuple[int, int], ...]:
    out: list[tuple[int, int]] = []
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ComposeError(f"service {name}: ports must be a list")
    for entry in raw:
        if isinstance(entry, dict):
            target = entry.get("target")
        else:
            target = str(entry).split("/")[0].rsplit(":", 1)[-1]
        try:
            container = int(str(target))
        except ValueError:
            raise ComposeError(f"service {name}: cannot read port {entry!r}") from None
        out.append((ports.get(container, container), container))
    return tuple(out)


def _start_order(services: Mapping[str, ServicePlan]) -> list[str]:
    """Dependencies first; compose file order among services that are ready together."""
    order: list[str] = []
    placed: set[str] = set()
    pending = list(services)
    while pending:
        for name in pending:
            if all(d.service in placed for d in services[name].depends_on):
                order.append(name)
                placed.add(name)
                pending.remove(name)
                break
        else:
            raise ComposeError(f"depends_on has a cycle among {', '.join(pending)}")
    return order


def plan(compose_path: str | os.PathLike[str], options: Options) -> list[ServicePlan]:
    """The launch plan of compose.yaml, in start order. Pure: starts nothing, writes nothing."""
    path = Path(compose_path)
    variables = {**read_dotenv(path.parent / ".env"), **options.environ}
    doc = load_compose(path, options.environ)
    services = doc.get("services")
    if not isinstance(services, dict) or not services:
        raise ComposeError(f"{path}: no services")
    names = [str(n) for n in services]
    hosts = LOCAL_HOSTS | set(names)
    ports = options.port_map()
    data = options.data_path()
    cwd = Path(os.path.abspath(path.parent))
    plans: dict[str, ServicePlan] = {}
    for name, svc in services.items():
        name = str(name)
        if not isinstance(svc, dict):
            raise ComposeError(f"service {name}: expected a mapping")
        for unsupported in ("entrypoint", "env_file"):
            if unsupported in svc:
                raise ComposeError(f"service {name}: the launcher does not support {unsupported}")
        compose_env = _environment(name, svc.get("environment"), variables)
        environment = {k: _remap_env(k, v, hosts, ports, options) for k, v in compose_env.items()}
        plans[name] = ServicePlan(
            name=name,
            argv=_argv(name, svc.get("command"), options.python),
            environment=environment,
            env={**options.environ, **environment},
            depends_on=_depends_on(name, svc.get("depends_on"), names),
            restart=_restart(name, svc.get("restart")),
            probe=_probe(name, svc.get("healthcheck"), hosts, ports),
            ports=_ports(name, svc.get("ports"), ports),
            cwd=cwd,
            log=data / "logs" / f"{name}.log",
        )
    return [plans[n] for n in _start_order(plans)]


# --------------------------------------------------------------------------- REST helpers


def _names_its_place(reason: str, where: str) -> bool:
    """Whether a 422 message already starts with its location, as the commander's do
    (`tasks[1].reqno: ...`, `team[0] (id 'r9'): ...` for loc `tasks.1.reqno`, `team.0.id`)."""
    head, sep, _ = reason.partition(": ")
    if not sep or not where:
        return False
    head = re.sub(r"\[(\d+)\]", r".\1", re.sub(r" \(id [^)]*\)", "", head))
    return where == head or where.startswith(head + ".")


def http_error_lines(response: httpx.Response) -> list[str]:
    """A non-2xx answer as readable lines; a 422's `detail` becomes one `field: reason` each."""
    try:
        body: Any = response.json()
    except ValueError:
        body = response.text.strip()
    detail = body.get("detail", body) if isinstance(body, dict) else body
    if isinstance(detail, dict) and "errors" in detail:
        detail = detail["errors"]
    head = f"{response.status_code} {response.reason_phrase}"
    if isinstance(detail, list) and detail:
        lines = [head + ":"]
        for item in detail:
            if isinstance(item, dict):
                loc = [str(p) for p in item.get("loc", ())]
                if loc and loc[0] == "body":
                    loc = loc[1:]
                reason = str(item.get("msg", item)).removeprefix("Value error, ")
                where = ".".join(loc)
                if _names_its_place(reason, where):
                    lines.append(f"  {reason}")  # the commander's messages do
                else:
                    lines.append(f"  {where or '(body)'}: {reason}")
            else:
                lines.append(f"  {item}")
        return lines
    text = detail if isinstance(detail, str) else json.dumps(detail)
    return [f"{head}: {text}" if text else head]


def alive_robots(payload: object) -> set[str]:
    """Robot ids ready for a mission in a GET /api/v1/robots answer: a list (or
    {"robots": ...}) of objects with `id`, `alive` (missing counts as alive) and `speed`,
    which the commander shows once the robot's spec (RobotAnnounce) arrived: a robot that is
    alive but has a null `speed` is not ready yet (missing counts as ready)."""
    if isinstance(payload, dict):
        payload = payload.get("robots", payload)
    entries: list[tuple[str, Any]] = []
    if isinstance(payload, dict):
        entries = [(str(k), v) for k, v in payload.items()]
    elif isinstance(payload, list):
        entries = [(str(e.get("id")), e) for e in payload if isinstance(e, dict) and "id" in e]
    return {
        rid
        for rid, e in entries
        if not isinstance(e, dict)
        or (e.get("alive", True) is not False and ("speed" not in e or e["speed"] is not None))
    }


def auth_headers(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


# --------------------------------------------------------------------------- running


@dataclass(frozen=True, slots=True)
class UpConfig:
    compose: Path
    options: Options
    mission: Path | None = None
    health_timeout_s: float = 60.0
    robots_timeout_s: float = 60.0
    grace_s: float = 10.0


@dataclass(slots=True)
class _Child:
    plan: ServicePlan
    proc: subprocess.Popen[bytes] | None = None
    state: ServiceState = "pending"
    starts: int = 0
    restarts: int = 0
    returncode: int | None = None
    started_at: float = 0.0
    restart_at: float = 0.0
    delay_s: float = RESTART_DELAY_S
    group_gone: bool = True


def _pdeathsig_hook() -> Callable[[], None] | None:
    """On Linux, a preexec hook asking the kernel to SIGTERM the child if we die."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None
    parent = os.getpid()
    pr_set_pdeathsig = 1

    def hook() -> None:
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the launcher died before prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return hook


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _signal_group(pgid: int, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def _tail(path: Path, lines: int = 12) -> list[str]:
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return []
    return text.splitlines()[-lines:]


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOCALHOST, port))
        except OSError:
            return False
    return True


def read_state(data_dir: Path) -> dict[str, Any] | None:
    """DATA_DIR/launcher.json, or None when absent or unreadable."""
    try:
        state = json.loads((data_dir / STATE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) else None


def launcher_running(state: Mapping[str, Any] | None) -> bool:
    """Whether the launcher that wrote `state` is still running."""
    if not state or not state.get("running"):
        return False
    pid = state.get("launcher_pid")
    if not isinstance(pid, int) or pid == os.getpid():
        return False
    try:
        proc = psutil.Process(pid)
        return proc.status() != psutil.STATUS_ZOMBIE and "up" in proc.cmdline()
    except (psutil.Error, OSError):
        return False


def write_token(data_dir: Path, token: str) -> Path:
    """Write the token in force to DATA_DIR/api-token, mode 0600 (removed when empty)."""
    path = data_dir / TOKEN_FILE
    if not token:
        path.unlink(missing_ok=True)
        return path
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, (token + "\n").encode())
    finally:
        os.close(fd)
    return path


class Launcher:
    """Runs a launch plan until SIGTERM/SIGINT; see the module docstring for the rules."""

    def __init__(
        self,
        plans: Sequence[ServicePlan],
        config: UpConfig,
        token: str = "",
        token_generated: bool = False,
        out: IO[str] | None = None,
    ) -> None:
        self.plans = list(plans)
        self.config = config
        self.options = config.options
        self.data = config.options.data_path()
        self.out = out or sys.stdout
        self.children = {p.name: _Child(p) for p in self.plans}
        self.started: list[str] = []
        self.token = token
        self.token_generated = token_generated
        self.stop_event = threading.Event()
        self.signals = 0
        self.stopping = False
        self.width = max([len(p.name) for p in self.plans] + [8])
        self._preexec = _pdeathsig_hook()
        self.api_url = f"http://{LOCALHOST}:{self.options.api_port}"
        self.faults_url = f"http://{LOCALHOST}:{self.options.faults_port}"

    # -- output and state

    def say(self, who: str, message: str) -> None:
        print(f"{who:<{self.width}}  {message}", file=self.out, flush=True)

    def write_state(self) -> None:
        services: dict[str, Any] = {}
        for name, c in self.children.items():
            services[name] = {
                "pid": c.proc.pid if c.proc else None,
                "state": c.state,
                "restarts": c.restarts,
                "returncode": c.returncode,
                "restart": str(c.plan.restart),
                "command": list(c.plan.argv),
                "log": str(c.plan.log),
            }
        state = {
            "launcher_pid": os.getpid(),
            "running": not self.stopping,
            "compose": str(self.config.compose),
            "data_dir": str(self.data),
            "api_url": self.api_url if COMMANDER in self.children else None,
            "faults_url": self.faults_url if FAULTS in self.children else None,
            "token_file": str(self.data / TOKEN_FILE) if self.token else None,
            "services": services,
        }
        path = self.data / STATE_FILE
        tmp = path.with_name(STATE_FILE + ".tmp")
        tmp.write_text(json.dumps(state, indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, path)

    # -- processes

    def start(self, c: _Child) -> None:
        p = c.plan
        c.starts += 1
        c.returncode = None
        stamp = datetime.now(UTC).isoformat(timespec="seconds")
        with p.log.open("ab") as log:
            log.write(f"--- mrcf up {stamp}: starting {shlex.join(p.argv)}\n".encode())
            log.flush()
            try:
                c.proc = subprocess.Popen(
                    list(p.argv),
                    env=dict(p.env),
                    cwd=p.cwd,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                    # Safe here: the launcher is single-threaded.
                    preexec_fn=self._preexec,
                )
            except OSError as exc:
                log.write(f"--- mrcf up: cannot start: {exc}\n".encode())
                self.say(p.name, f"cannot start: {exc}")
                c.proc = None
                c.started_at = time.monotonic()
                self._exited(c, 127)
                self.write_state()
                return
        c.state = "running"
        c.group_gone = False
        c.started_at = time.monotonic()
        if p.name not in self.started:
            self.started.append(p.name)
        what = "restarted" if c.starts > 1 else "started"
        self.say(p.name, f"{what} (pid {c.proc.pid}, log {p.log})")
        self.write_state()

    def _exited(self, c: _Child, returncode: int) -> None:
        now = time.monotonic()
        c.returncode = returncode
        with contextlib.suppress(OSError), c.plan.log.open("ab") as log:
            log.write(f"--- mrcf up: exited with code {returncode}\n".encode())
        if not self.stopping and c.plan.restart.should_restart(returncode, c.restarts):
            if now - c.started_at >= RESTART_RESET_AFTER_S:
                c.delay_s = RESTART_DELAY_S
            c.restart_at = now + c.delay_s
            self.say(
                c.plan.name,
                f"exited with code {returncode}; restarting in {c.delay_s:.1f} s "
                f"(restart: {c.plan.restart})",
            )
            c.delay_s = min(c.delay_s * 2, RESTART_DELAY_MAX_S)
            c.state = "restarting"
        else:
            policy = "" if self.stopping else f" (restart: {c.plan.restart})"
            self.say(c.plan.name, f"exited with code {returncode}{policy}")
            c.state = "exited"

    def supervise(self) -> None:
        """Reap exited services and restart them as their policy says."""
        now = time.monotonic()
        for c in self.children.values():
            if c.state == "running" and c.proc is not None:
                rc = c.proc.poll()
                if rc is None:
                    continue
                # Like a container whose PID 1 ended: nothing of the service survives.
                _signal_group(c.proc.pid, signal.SIGKILL)
                c.group_gone = True
                self._exited(c, rc)
                self.write_state()
            elif c.state == "restarting" and now >= c.restart_at and not self.stopping:
                c.restarts += 1
                self.start(c)

    def healthy(self, c: _Child) -> bool:
        if c.state != "running" or c.proc is None or c.proc.poll() is not None:
            return False
        probe = c.plan.probe
        if isinstance(probe, TcpProbe):
            try:
                socket.create_connection((probe.host, probe.port), timeout=1.0).close()
            except OSError:
                return False
            return True
        if isinstance(probe, HttpProbe):
            try:
                return httpx.get(probe.url, timeout=1.0).is_success
            except httpx.HTTPError:
                return False
        return time.monotonic() - c.started_at >= PROCESS_SETTLE_S

    def condition(self, dep: Dependency) -> bool | None:
        """Whether `dep` is met now; None when it never will be."""
        c = self.children[dep.service]
        if dep.condition == "service_started":
            return c.starts > 0
        if dep.condition == "service_completed_successfully":
            if c.state == "exited":
                return c.returncode == 0 or None
            return False
        if c.state == "exited":
            return None
        return self.healthy(c)

    def wait(self, check: Callable[[], bool | None], timeout_s: float) -> bool:
        """Poll `check` (supervising meanwhile) until true, impossible, the deadline or stop."""
        deadline = time.monotonic() + timeout_s
        while not self.stop_event.is_set():
            self.supervise()
            ok = check()
            if ok:
                return True
            if ok is None or time.monotonic() >= deadline:
                return False
            self.stop_event.wait(POLL_S)
        return False

    # -- the run

    def _on_signal(self, signum: int, _frame: types.FrameType | None) -> None:
        self.signals += 1
        self.stop_event.set()

    def run(self) -> int:
        previous = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGTERM, signal.SIGINT)
        }
        try:
            return self._run()
        finally:
            self.shutdown()
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _preflight(self) -> str | None:
        if launcher_running(read_state(self.data)):
            return f"another `mrcf up` is running on {self.data}; stop it first"
        flags = {ZENOH_PORT: "--zenoh-port", API_PORT: "--api-port", FAULTS_PORT: "--faults-port"}
        for p in self.plans:
            for local, container in p.ports:
                if not _port_free(local):
                    hint = (
                        f" (choose another with {flags[container]})" if container in flags else ""
                    )
                    return f"port {local} of service {p.name} is already in use{hint}"
        return None

    def _write_token(self) -> None:
        path = write_token(self.data, self.token)
        if self.token:
            how = "generated" if self.token_generated else "given"
            self.say("token", f"{self.token} ({how}; also in {path}, mode 0600)")
        else:
            self.say("token", "none: the API runs without authentication")

    def _run(self) -> int:
        problem = self._preflight()
        if problem:
            print(f"mrcf up: {problem}", file=sys.stderr)
            return 1
        (self.data / "logs").mkdir(parents=True, exist_ok=True)
        self._write_token()
        self.write_state()
        for p in self.plans:
            for dep in p.depends_on:
                ok = self.wait(functools.partial(self.condition, dep), self.config.health_timeout_s)
                if self.stop_event.is_set():
                    return 0
                if not ok:
                    self._dependency_failed(p, dep)
                    return 1
            self.start(self.children[p.name])
        self.say("up", f"{len(self.plans)} services started; Ctrl-C stops them all")
        if COMMANDER in self.children:
            self.say("dashboard", f"{self.api_url}/")
            self.say("api", f"{self.api_url}/api/v1")
        if FAULTS in self.children:
            self.say("faults", f"{self.faults_url}/api/v1")
        if self.config.mission is not None:
            self._upload(self.config.mission)
        while not self.stop_event.is_set():
            self.supervise()
            self.stop_event.wait(POLL_S)
        return 0

    def _dependency_failed(self, p: ServicePlan, dep: Dependency) -> None:
        c = self.children[dep.service]
        need = {
            "service_started": "started",
            "service_healthy": "healthy",
            "service_completed_successfully": "completed successfully",
        }[dep.condition]
        why = (
            f"exited with code {c.returncode}"
            if c.state == "exited"
            else f"not {need} within {self.config.health_timeout_s:g} s"
        )
        print(
            f"mrcf up: {dep.service} {why}, so {p.name} cannot start; see {c.plan.log}",
            file=sys.stderr,
        )
        for line in _tail(c.plan.log):
            print(f"  | {line}", file=sys.stderr)

    def _upload(self, mission_path: Path) -> None:
        commander = self.children.get(COMMANDER)
        if commander is None:
            self.say("mission", "no commander service: mission not uploaded")
            return
        try:
            mission = load_mission(mission_path)
            data = json.loads(mission_path.read_text(encoding="utf-8"))
        except (MissionError, OSError, ValueError) as exc:
            self.say("mission", f"{mission_path}: not uploaded: {exc}")
            return
        healthy = Dependency(COMMANDER, "service_healthy")
        if not self.wait(lambda: self.condition(healthy), self.config.health_timeout_s):
            if not self.stop_event.is_set():
                self.say(
                    "mission",
                    f"commander not healthy: mission not uploaded; see {commander.plan.log}",
                )
            return
        team = [r.id for r in mission.team or ()]
        missing: list[str] = list(team)

        def all_alive() -> bool:
            try:
                r = httpx.get(
                    f"{self.api_url}/api/v1/robots", headers=auth_headers(self.token), timeout=2.0
                )
                alive = alive_robots(r.json()) if r.is_success else set()
            except (httpx.HTTPError, ValueError):
                alive = set()
            missing[:] = [rid for rid in team if rid not in alive]
            return not missing

        if team:
            self.say("mission", f"waiting for robots {', '.join(team)}")
        if not self.wait(all_alive, self.config.robots_timeout_s):
            if self.stop_event.is_set():
                return
            self.say(
                "mission",
                f"robots not alive after {self.config.robots_timeout_s:g} s: "
                f"{', '.join(missing)}; uploading anyway",
            )
        try:
            r = httpx.post(
                f"{self.api_url}/api/v1/missions",
                json=data,
                headers=auth_headers(self.token),
                timeout=30.0,
            )
        except httpx.HTTPError as exc:
            self.say("mission", f"upload failed: {exc}")
            return
        if r.is_success:
            body = r.json() if r.content else {}
            self.say(
                "mission",
                f"{mission.name} uploaded: id {body.get('id')}, state {body.get('state')}",
            )
        else:
            self.say("mission", f"{mission.name} rejected")
            for line in http_error_lines(r):
                self.say("mission", line)

    def shutdown(self) -> None:
        """SIGTERM every process group, SIGKILL what is left after the grace period."""
        first = not self.stopping
        self.stopping = True
        live = [
            self.children[n]
            for n in reversed(self.started)
            if self.children[n].proc is not None and not self.children[n].group_gone
        ]
        if live and first:
            self.say("down", f"stopping {len(live)} services")
        for c in live:
            assert c.proc is not None
            _signal_group(c.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.config.grace_s
        signals_seen = self.signals
        while live and time.monotonic() < deadline and self.signals <= signals_seen:
            live = [c for c in live if not self._gone(c)]
            if live:
                time.sleep(0.02)
        for c in live:
            assert c.proc is not None
            self.say(c.plan.name, "did not stop in time: SIGKILL")
            _signal_group(c.proc.pid, signal.SIGKILL)
        for c in live:
            assert c.proc is not None
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=5.0)
            c.group_gone = True
        for c in self.children.values():
            if c.state in ("running", "restarting"):
                if c.proc is not None and c.proc.returncode is not None:
                    c.returncode = c.proc.returncode
                c.state = "stopped"
        with contextlib.suppress(OSError):
            self.write_state()

    def _gone(self, c: _Child) -> bool:
        assert c.proc is not None
        c.proc.poll()
        if c.proc.returncode is None:
            return False
        if _group_alive(c.proc.pid):
            return False
        c.group_gone = True
        return True


def resolve_token(options: Options) -> tuple[str, bool]:
    """The token in force (--token, else MRCF_API_TOKEN, else a fresh one) and whether it
    was generated."""
    if options.token is not None:
        return options.token, False
    if options.environ.get("MRCF_API_TOKEN"):
        return options.environ["MRCF_API_TOKEN"], False
    return secrets.token_urlsafe(24), True


def up(config: UpConfig) -> int:
    """`mrcf up`: plan compose.yaml and run it until SIGTERM/SIGINT. Returns the exit code."""
    token, generated = resolve_token(config.options)
    config = dataclasses.replace(config, options=dataclasses.replace(config.options, token=token))
    try:
        plans = plan(config.compose, config.options)
    except ComposeError as exc:
        print(f"mrcf up: {exc}", file=sys.stderr)
        return 1
    if config.mission is not None:
        try:
            load_mission(config.mission)
        except MissionError as exc:
            print(f"mrcf up: {config.mission}: invalid mission", file=sys.stderr)
            for err in exc.errors:
                print(f"  - {err}", file=sys.stderr)
            return 1
    config.options.data_path().mkdir(parents=True, exist_ok=True)
    return Launcher(plans, config, token=token, token_generated=generated).run()
