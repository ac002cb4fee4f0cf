"""`mrcf robot add`: a robot agent added to a running `mrcf up` deployment (docs/design.md
§ 5.2, "Robots that join and retire").

The CLI and the launcher talk through the data directory, as the CLI already reads
launcher.json: `mrcf robot add` writes a request, DATA_DIR/launcher/requests/ID.json
(atomically: a reader sees all of it or nothing), and waits for the launcher's answer,
DATA_DIR/launcher/results/ID.json. The launcher's loop takes each request (it removes
the file first, so a request is handled once) and:

1. refuses an id that is a service of the deployment (running or not: a dead robot's id
   stays its own), a service principal (`router`, `world`, ...), or that cannot be a
   robot id (`services/protocol/acl.py` ROBOT_ID, what the agent accepts);
2. plans the agent as compose.yaml's robot services are planned: the compose service of
   that id if compose.yaml has one the launcher did not start (a profiled joiner, `r10`
   of the `join` profile; the request's flags override its command's), else a copy of the
   first robot service with the id, capabilities, speed and start of the request and its
   credentials path retargeted (DATA_DIR/credentials/<template> -> .../<id>). Restart
   policy, environment and dependencies are the template's: restart "no", like every robot;
3. makes the robot's credentials (`services.credentials.ensure(root, [id])`: its own
   0600 zenoh.json, its TLS certificate (common name: its id) and key signed by the
   project CA with the CA's certificate beside them, and the router's users.txt and
   acl.json rewritten with it);
4. if the router runs with authentication and did not know the principal when it started
   (the users of its users.txt at its last start), restarts it (the certificate alone
   would need no restart, the CA being the same, but the password and the access
   control's subject do): the router reads its users and access control only at start
   (Zenoh 1.x refuses runtime config changes but for plugins), and every client
   reconnects within about a second (services/protocol/fabric.py's retry), riding
   through as through a router crash;
5. starts the agent as one of its own services (supervised, in launcher.json, its log in
   DATA_DIR/logs/ID.log, stopped with the others) and answers ok with its pid and log.

The CLI then waits, against its deadline, for the robot in GET /api/v1/robots.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.devtools.launcher.plans import ServicePlan
from services.protocol.acl import ROBOT_ID, SERVICES
from services.protocol.fabric import USERS_FILE

REQUESTS_DIR = Path("launcher") / "requests"
RESULTS_DIR = Path("launcher") / "results"
AGENT = ("-m", "robot_agent")
FLAGS = ("--id", "--capabilities", "--speed", "--start")
CREDENTIALS_ENV = "MRCF_ZENOH_CREDENTIALS"
AUTH_DIR_ENV = "MRCF_ZENOH_AUTH_DIR"
DATA_ENV = "MRCF_DATA_DIR"


# --------------------------------------------------------------------------- the request


def robot_id(text: str) -> str:
    """A new robot's id, or ValueError saying why not."""
    if not ROBOT_ID.fullmatch(text):
        raise ValueError(
            f"robot id {text!r}: letters, digits, '_', '.', '-', starting with a letter or digit"
        )
    if text in SERVICES:
        raise ValueError(f"robot id {text!r} is a service's principal; choose another")
    return text


def capabilities(text: str) -> tuple[str, ...]:
    """`A,B` as capability names (at least one), or ValueError."""
    caps = tuple(dict.fromkeys(c.strip() for c in text.split(",") if c.strip()))
    if not caps:
        raise ValueError(f"--capabilities expects comma-separated names, got {text!r}")
    bad = [c for c in caps if not ROBOT_ID.fullmatch(c)]
    if bad:
        raise ValueError(f"--capabilities: not capability names: {', '.join(map(repr, bad))}")
    return caps


def speed(text: str | float) -> float:
    """A speed in world units per step: a finite number > 0, or ValueError."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"--speed expects a number > 0, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"--speed expects a number > 0, got {text!r}")
    return value


def start(text: str) -> tuple[float, float]:
    """`X,Y` as a finite start position, or ValueError."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--start expects X,Y (two numbers), got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"--start expects X,Y (two finite numbers), got {text!r}")
    return (x, y)


def _number(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True, slots=True)
class JoinRequest:
    """What `mrcf robot add` asks for; None: from the compose service of that id."""

    id: str
    capabilities: tuple[str, ...] | None = None
    speed: float | None = None
    start: tuple[float, float] | None = None
    at: float = 0.0  # epoch seconds the request was made

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "capabilities": list(self.capabilities) if self.capabilities is not None else None,
            "speed": self.speed,
            "start": list(self.start) if self.start is not None else None,
            "at": self.at,
        }

    @classmethod
    def from_json(cls, data: object) -> JoinRequest:
        """A request file's content, validated as the CLI validates its flags."""
        if not isinstance(data, dict) or not isinstance(data.get("id"), str):
            raise ValueError("a request is an object with a string id")
        caps = data.get("capabilities")
        if caps is not None and not (
            isinstance(caps, list) and all(isinstance(c, str) for c in caps)
        ):
            raise ValueError("capabilities must be a list of names")
        where = data.get("start")
        if where is not None and not (
            isinstance(where, list)
            and len(where) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in where)
        ):
            raise ValueError("start must be [x, y]")
        fast = data.get("speed")
        if isinstance(fast, bool):
            raise ValueError("speed must be a number")
        at = data.get("at", 0.0)
        return cls(
            id=robot_id(data["id"]),
            capabilities=capabilities(",".join(caps)) if caps is not None else None,
            speed=speed(fast) if fast is not None else None,
            start=start(",".join(map(str, where))) if where is not None else None,
            at=float(at) if isinstance(at, int | float) else 0.0,
        )


def _write_atomic(path: Path, data: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(data) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def request_path(data_dir: Path, rid: str) -> Path:
    return data_dir / REQUESTS_DIR / f"{rid}.json"


def result_path(data_dir: Path, rid: str) -> Path:
    return data_dir / RESULTS_DIR / f"{rid}.json"


def submit(data_dir: Path, request: JoinRequest) -> Path:
    """Drop the request for the launcher (an old answer for the id is removed first)."""
    result_path(data_dir, request.id).unlink(missing_ok=True)
    path = request_path(data_dir, request.id)
    _write_atomic(path, request.to_json())
    return path


def withdraw(data_dir: Path, rid: str) -> bool:
    """Take back a request the launcher has not taken; whether it was still there."""
    path = request_path(data_dir, rid)
    try:
        path.unlink()
    except FileNotFoundError:
        return False
    return True


def read_result(data_dir: Path, rid: str) -> dict[str, Any] | None:
    try:
        result = json.loads(result_path(data_dir, rid).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return result if isinstance(result, dict) else None


def write_result(data_dir: Path, rid: str, result: Mapping[str, Any]) -> None:
    _write_atomic(result_path(data_dir, rid), result)


def take_requests(data_dir: Path) -> list[tuple[str, JoinRequest | str]]:
    """Every pending request, removed from the directory: (id, request or why it is bad)."""
    folder = data_dir / REQUESTS_DIR
    try:
        paths = sorted(p for p in folder.iterdir() if p.suffix == ".json" and p.name[0] != ".")
    except OSError:
        return []
    out: list[tuple[str, JoinRequest | str]] = []
    for path in paths:
        try:
            text = path.read_text(encoding="utf-8")
            path.unlink()
        except OSError:
            continue
        rid = path.stem
        try:
            req = JoinRequest.from_json(json.loads(text))
        except ValueError as exc:
            out.append((rid, f"bad request: {exc}"))
            continue
        out.append((rid, req if req.id == rid else f"bad request: its id is {req.id!r}"))
    return out


# --------------------------------------------------------------------------- the plan


def is_robot(p: ServicePlan) -> bool:
    """Whether the service is a robot agent (`python -m robot_agent ...`)."""
    return p.argv[1:3] == AGENT


def robot_flags(p: ServicePlan) -> dict[str, str]:
    """The `--flag value` pairs of a robot service's command (`--flag=value` too)."""
    out: dict[str, str] = {}
    rest = list(p.argv[3:])
    while rest:
        flag = rest.pop(0)
        name, sep, value = flag.partition("=")
        if sep:
            out[name] = value
        elif rest:
            out[flag] = rest.pop(0)
    return out


def template_for(
    rid: str, plans: Sequence[ServicePlan], profiled: Mapping[str, ServicePlan]
) -> ServicePlan | None:
    """The plan a new robot copies: compose's service of that id that was not started (a
    profiled joiner), else the first robot service."""
    own = profiled.get(rid)
    if own is not None and is_robot(own):
        return own
    return next((p for p in plans if is_robot(p)), None)


def credentials_root(p: ServicePlan) -> Path | None:
    """The credentials directory a robot plan's own file is in (DATA_DIR/credentials for
    DATA_DIR/credentials/<robot>/zenoh.json), None when it has none."""
    given = p.environment.get(CREDENTIALS_ENV)
    if not given:
        return None
    own = Path(given).parent
    return own.parent if own.name == p.name else None


def robot_plan(request: JoinRequest, template: ServicePlan) -> ServicePlan:
    """The new robot's plan: the template's, with the request's id, capabilities, speed and
    start (the template's own when it is compose's service of that id and the request
    leaves them out), its credentials path and its log its own. ValueError if something
    is missing."""
    own = template.name == request.id
    flags = robot_flags(template) if own else {}
    caps = request.capabilities
    if caps is None and "--capabilities" in flags:
        caps = capabilities(flags["--capabilities"])
    fast = request.speed
    if fast is None and "--speed" in flags:
        fast = speed(flags["--speed"])
    where = request.start
    if where is None and "--start" in flags:
        where = start(flags["--start"])
    missing = [
        flag
        for flag, value in (("--capabilities", caps), ("--speed", fast), ("--start", where))
        if value is None
    ]
    if missing or caps is None or fast is None or where is None:
        raise ValueError(
            f"give {', '.join(missing)}: compose.yaml has no service {request.id!r} to take "
            "them from"
        )
    argv = (
        *template.argv[:3],
        "--id", request.id,
        "--capabilities", ",".join(caps),
        "--speed", _number(fast),
        "--start", f"{_number(where[0])},{_number(where[1])}",
    )  # fmt: skip
    root = credentials_root(template)

    def retarget(value: str) -> str:
        if root is None or own:
            return value
        old, new = str(root / template.name), str(root / request.id)
        if value == old or value.startswith(old + os.sep):
            return new + value[len(old) :]
        return value

    environment = {k: retarget(v) for k, v in template.environment.items()}
    if DATA_ENV in environment:  # its own data directory, not its template's
        data = Path(environment[DATA_ENV])
        environment[DATA_ENV] = str(data.parent / request.id)
    return dataclasses.replace(
        template,
        name=request.id,
        argv=argv,
        environment=environment,
        env={**template.env, **environment},
        log=template.log.with_name(f"{request.id}.log"),
    )


# --------------------------------------------------------------------------- the router


def router_auth_dir(plans: Sequence[ServicePlan]) -> tuple[ServicePlan, Path] | None:
    """The router service (the one given MRCF_ZENOH_AUTH_DIR) and its auth directory."""
    for p in plans:
        given = p.environment.get(AUTH_DIR_ENV)
        if given:
            return p, Path(given)
    return None


def known_principals(auth_dir: Path) -> frozenset[str]:
    """The users of the router's users.txt (`user:password` lines); empty if unreadable."""
    try:
        text = (auth_dir / USERS_FILE).read_text(encoding="utf-8")
    except OSError:
        return frozenset()
    return frozenset(line.split(":", 1)[0] for line in text.splitlines() if ":" in line)


def router_must_restart(auth_dir: Path | None, known_at_start: frozenset[str], rid: str) -> bool:
    """Whether the router must restart to admit `rid`: it authenticates, and `rid` was not
    one of its users when it started."""
    return auth_dir is not None and rid not in known_at_start


def answer(request: JoinRequest | None, **fields: Any) -> dict[str, Any]:
    """A result file's content."""
    out: dict[str, Any] = {"at": time.time()}
    if request is not None:
        out |= {"id": request.id, "requested_at": request.at}
    return out | fields
