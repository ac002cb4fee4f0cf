"""The `mrcf` client commands (`mission`, `status`, `robot`, `faults`): they talk to the
deployment's REST APIs with httpx and print what they answer as aligned tables. `robot add`
also asks the running `mrcf up` to start an agent, through a request file in its data
directory (services/devtools/launcher/joiners.py).

Rules (services/devtools/cli.py has the exit codes):
- the commander at --api, else MRCF_API_URL, else the api_url of a running launcher's
  DATA_DIR/launcher.json, else DEFAULT_API_URL (services/protocol/ports.py); the fault
  injector likewise with --faults, MRCF_FAULTS_URL, faults_url, DEFAULT_FAULTS_URL;
- the bearer token from --token, else MRCF_API_TOKEN, else DATA_DIR/api-token (DATA_DIR:
  --data-dir, else MRCF_DATA_DIR, else ./data); it is sent with every request;
- a service that cannot be reached is one line ("mission commander not reachable at URL,
  is `mrcf up` running?") and exit 1; a 422 prints one `field: reason` per error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import httpx

from services.devtools.argtypes import names, positive_seconds, rate
from services.devtools.launcher import (
    TOKEN_FILE,
    auth_headers,
    http_error_lines,
    joiners,
    launcher_running,
    read_state,
)
from services.devtools.launcher.follow import current
from services.protocol.ports import DEFAULT_API_URL, DEFAULT_FAULTS_URL


def default_data_dir() -> str:
    return os.environ.get("MRCF_DATA_DIR") or "data"


class CliError(Exception):
    """A problem to show the user as is (one or more lines), exit code 1."""

    def __init__(self, *lines: str) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


def _fail(*lines: str) -> NoReturn:
    raise CliError(*lines)


class Client:
    """One REST service: base URL, bearer token, and error handling for the CLI."""

    def __init__(self, what: str, base: str, token: str) -> None:
        self.what = what
        self.base = base.rstrip("/")
        self.token = token

    def call(self, method: str, path: str, body: object = None) -> Any:
        """The JSON answer (None when empty); CliError when unreachable or not 2xx."""
        url = self.base + path
        try:
            r = httpx.request(
                method,
                url,
                json=body,
                headers=auth_headers(self.token),
                timeout=10.0,
            )
        except httpx.ConnectError:
            _fail(f"{self.what} not reachable at {self.base}, is `mrcf up` running?")
        except httpx.TimeoutException:
            _fail(f"{self.what} at {self.base} did not answer within 10 s")
        except (httpx.HTTPError, httpx.InvalidURL) as exc:
            _fail(f"{self.what} at {self.base}: {exc}")
        if not r.is_success:
            lines = http_error_lines(r)
            if r.status_code in (401, 403):
                lines.append(
                    "  give the API token with --token, MRCF_API_TOKEN or DATA_DIR/api-token"
                )
            _fail(f"{self.what} refused {method} {path}: {lines[0]}", *lines[1:])
        if not r.content:
            return None
        try:
            return r.json()
        except ValueError:
            _fail(f"{self.what} at {self.base} answered {method} {path} with non-JSON")


def _launcher_state(args: argparse.Namespace) -> Mapping[str, Any] | None:
    state = read_state(Path(args.data_dir))
    return state if launcher_running(state) else None


def _token(args: argparse.Namespace) -> str:
    if args.token is not None:
        return str(args.token)
    if os.environ.get("MRCF_API_TOKEN"):
        return os.environ["MRCF_API_TOKEN"]
    try:
        return (Path(args.data_dir) / TOKEN_FILE).read_text(encoding="utf-8").strip()
    except OSError:
        return ""


def _base(args: argparse.Namespace, option: str, env: str, key: str, default: str) -> str:
    given = getattr(args, option)
    if given:
        return str(given)
    if os.environ.get(env):
        return os.environ[env]
    state = _launcher_state(args)
    if state and isinstance(state.get(key), str):
        return str(state[key])
    return default


def _commander(args: argparse.Namespace) -> Client:
    base = _base(args, "api", "MRCF_API_URL", "api_url", DEFAULT_API_URL)
    return Client("mission commander", base, _token(args))


def _injector(args: argparse.Namespace) -> Client:
    base = _base(args, "faults", "MRCF_FAULTS_URL", "faults_url", DEFAULT_FAULTS_URL)
    return Client("fault injector", base, _token(args))


def _rows(payload: object, key: str) -> list[dict[str, Any]]:
    """A list of objects from `[...]`, `{key: [...]}`, `{key: {id: {...}}}` or `{id: {...}}`."""
    if isinstance(payload, dict) and key in payload:
        payload = payload[key]
    if isinstance(payload, list):
        return [dict(x) for x in payload if isinstance(x, dict)]
    if isinstance(payload, dict) and payload and all(isinstance(v, dict) for v in payload.values()):
        return [{"id": k, **v} for k, v in payload.items()]
    return []


def _cell(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return ",".join(_cell(v) for v in value) or "-"
    if isinstance(value, dict):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def _is_time(column: str) -> bool:
    return column == "at" or column.endswith("_at")


def _at(value: object) -> str:
    """An epoch-seconds field (`at`, `*_at`) as local wall-clock time."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return time.strftime("%H:%M:%S", time.localtime(value))
    return _cell(value)


def _table(rows: Sequence[Mapping[str, Any]], preferred: Sequence[str]) -> list[str]:
    """Aligned columns: the preferred ones that any row has, in that order; with none of
    them, every field that is not nested."""
    columns = [c for c in preferred if any(c in r for r in rows)]
    if not columns:
        for r in rows:
            columns += [k for k, v in r.items() if k not in columns and not _nested(v)]
    cells = [[(_at if _is_time(c) else _cell)(r.get(c)) for c in columns] for r in rows]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
    out = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)).rstrip()]
    out += [
        "  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip() for row in cells
    ]
    return out


def _nested(value: object) -> bool:
    return isinstance(value, dict) or (
        isinstance(value, list) and any(isinstance(v, dict | list) for v in value)
    )


def _print_rows(title: str, rows: Sequence[Mapping[str, Any]], preferred: Sequence[str]) -> None:
    print(f"{title} ({len(rows)})")
    for line in _table(rows, preferred) if rows else ["  none"]:
        print(f"  {line}")


MISSION_COLUMNS = (
    "id", "name", "state", "queue_position", "version", "achieved", "steps", "elapsed_s",
    "deadline_misses", "reason",
)  # fmt: skip
TASK_COLUMNS = ("id", "kind", "state", "reqno", "leader", "members", "progress", "work")
ROBOT_COLUMNS = (
    "id", "alive", "state", "healthy", "role", "task", "leader", "position", "capabilities",
    "speed", "warnings", "dropped", "pid",
)  # fmt: skip
FAULT_COLUMNS = ("id", "type", "targets", "rate", "kinds", "ms", "expires_at")
KILL_COLUMNS = ("robot", "rule_id", "method", "pid", "host", "at")
# What a fault's summary shows, per type.
FAULT_FIELDS = {
    "drop": ("targets", "rate", "kinds", "expires_at"),
    "delay": ("targets", "ms", "kinds", "expires_at"),
    "partition": ("targets", "expires_at"),
    "kill": ("targets",),
}


def _json_file(name: str) -> Any:
    path = Path(name)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        _fail(f"{path}: cannot read: {exc.strerror}")
    except ValueError as exc:
        _fail(f"{path}: not valid JSON: {exc}")


def cmd_mission_upload(args: argparse.Namespace) -> int:
    data = _json_file(args.file)
    client = _commander(args)
    body = client.call("POST", "/api/v1/missions", data)
    body = body if isinstance(body, dict) else {}
    state = body.get("state")
    if state == "queued":
        status = client.call("GET", f"/api/v1/missions/{body.get('id')}")
        where = status.get("queue_position") if isinstance(status, dict) else None
        state = f"queued (position {where}): it runs when the missions before it end"
    print(f"mission {body.get('id')}: {state}")
    return 0


def _revised(mission_id: str, body: object, what: str) -> int:
    version = body.get("version") if isinstance(body, dict) else None
    print(f"mission {mission_id}: {what}, version {version}")
    return 0


def cmd_mission_add_tasks(args: argparse.Namespace) -> int:
    """FILE holds {"tasks": [...]}, or a list of tasks, or a whole mission file (its tasks)."""
    data = _json_file(args.file)
    tasks = data.get("tasks") if isinstance(data, dict) else data
    body = _commander(args).call("POST", f"/api/v1/missions/{args.id}/tasks", {"tasks": tasks})
    n = len(tasks) if isinstance(tasks, list) else 0
    return _revised(args.id, body, f"{n} task{'s' if n != 1 else ''} added")


def cmd_mission_cancel(args: argparse.Namespace) -> int:
    body = _commander(args).call("DELETE", f"/api/v1/missions/{args.id}/tasks/{args.task}")
    return _revised(args.id, body, f"{args.task} cancelled")


def cmd_mission_change(args: argparse.Namespace) -> int:
    change: dict[str, Any] = {}
    if args.priority is not None:
        change["priority"] = args.priority
    if args.deadline is not None:
        change["deadline"] = None if args.deadline == "none" else _step(args.deadline)
    if not change:
        _fail("give --priority N and/or --deadline STEP (or none)")
    body = _commander(args).call("PATCH", f"/api/v1/missions/{args.id}/tasks/{args.task}", change)
    return _revised(args.id, body, f"{args.task} changed ({', '.join(sorted(change))})")


def _step(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        _fail(f"--deadline expects a step (an integer >= 0) or none, got {text!r}")
    if value < 0:
        _fail(f"--deadline expects a step >= 0, got {value}")
    return value


def cmd_robot_retire(args: argparse.Namespace) -> int:
    body = _commander(args).call("POST", f"/api/v1/robots/{args.id}/retire")
    mission = body.get("id") if isinstance(body, dict) else None
    return _revised(str(mission), body, f"{args.id} retires")


ADD_TIMEOUT_S = 30.0
JOIN_WAIT_S = 5.0  # after it is seen: how long to wait for it to hold the running mission


def _add_request(args: argparse.Namespace) -> joiners.JoinRequest:
    """The flags as a request (ValueError with one line when one is bad)."""
    return joiners.JoinRequest(
        id=joiners.robot_id(args.id),
        capabilities=None if args.capabilities is None else joiners.capabilities(args.capabilities),
        speed=None if args.speed is None else joiners.speed(args.speed),
        start=None if args.start is None else joiners.start(args.start),
        at=time.time(),
    )


def _robot_row(client: Client, rid: str) -> dict[str, Any] | None:
    rows = _rows(client.call("GET", "/api/v1/robots"), "robots")
    return next((r for r in rows if r.get("id") == rid), None)


def _running_mission(client: Client) -> str | None:
    missions = _rows(client.call("GET", "/api/v1/missions"), "missions")
    now = _current(missions)
    return str(now["id"]) if now is not None and now.get("state") == "running" else None


def cmd_robot_add(args: argparse.Namespace) -> int:
    """Ask the running `mrcf up` to start a robot agent (services/devtools/launcher/
    joiners.py), then wait for the commander to see it."""
    try:
        request = _add_request(args)
    except ValueError as exc:
        print(f"mrcf robot add: {exc}", file=sys.stderr)
        return 2
    rid = request.id
    data = Path(args.data_dir)
    state = _launcher_state(args)
    if state is None:
        _fail(
            f"no `mrcf up` running on {data}: `mrcf robot add` asks it to start the agent "
            "(under Docker: docker compose --profile join up -d r10)"
        )
    services = state.get("services")
    entry = services.get(rid) if isinstance(services, dict) else None
    if isinstance(entry, dict):
        if entry.get("state") in ("running", "restarting"):
            _fail(f"{rid} is already running (pid {entry.get('pid')})")
        _fail(f"{rid} is a service of this deployment ({entry.get('state')}); choose a new id")
    client = _commander(args)
    row = _robot_row(client, rid)
    if row is not None and row.get("alive"):
        _fail(f"{rid} is already on the fabric (alive at the commander)")
    deadline = time.monotonic() + args.timeout
    joiners.submit(data, request)
    result = None
    while time.monotonic() < deadline:
        result = joiners.read_result(data, rid)
        if result is not None:
            break
        time.sleep(0.1)
    if result is None:
        taken = not joiners.withdraw(data, rid)
        _fail(
            f"{rid}: the launcher "
            + ("took the request but did not answer" if taken else "did not take the request")
            + f" within {args.timeout:g} s; see its terminal"
        )
    if not result.get("ok"):
        _fail(f"{rid} not added: {result.get('error')}")
    pid, log = result.get("pid"), result.get("log")
    while True:
        row = _robot_row(client, rid)
        if row is not None and row.get("alive") and row.get("speed") is not None:
            break
        if time.monotonic() >= deadline:
            _fail(
                f"{rid} started (pid {pid}) but the commander did not see it within "
                f"{args.timeout:g} s; see {log}"
            )
        time.sleep(0.2)
    mission = _running_mission(client)
    joined = ""
    if mission is not None:
        until = min(deadline, time.monotonic() + JOIN_WAIT_S)
        while (row is None or row.get("mission") != mission) and time.monotonic() < until:
            time.sleep(0.2)
            row = _robot_row(client, rid)
        held = row is not None and row.get("mission") == mission
        joined = f"; joins mission {mission}" if held else f"; not in mission {mission} yet"
    router = (
        f"router restarted to admit it ({result.get('router_restart_s')} s)"
        if result.get("router_restarted")
        else "the router knew it"
    )
    print(f"{rid}  added (pid {pid}, log {log}); {router}{joined}")
    return 0


def cmd_mission_list(args: argparse.Namespace) -> int:
    rows = _rows(_commander(args).call("GET", "/api/v1/missions"), "missions")
    _print_rows("missions", rows, MISSION_COLUMNS)
    return 0


def cmd_mission_abort(args: argparse.Namespace) -> int:
    body = _commander(args).call("POST", f"/api/v1/missions/{args.id}/abort")
    state = body.get("state") if isinstance(body, dict) else None
    print(f"mission {args.id}: {state or 'abort requested'}")
    return 0


_current = current  # the newest mission not ended, else the newest (the launcher's rule)


def cmd_status(args: argparse.Namespace) -> int:
    state = read_state(Path(args.data_dir))
    if state is not None:
        running = launcher_running(state)
        pid = state.get("launcher_pid")
        how = "running" if running else "not running"
        print(f"launcher  pid {pid} ({how}), {state.get('data_dir')}")
        services = state.get("services")
        if isinstance(services, dict):
            rows = [{"service": k, **v} for k, v in services.items() if isinstance(v, dict)]
            rows = [
                {k: r.get(k) for k in ("service", "pid", "state", "restarts", "returncode")}
                for r in rows
            ]
            _print_rows("services", rows, ())
    client = _commander(args)
    missions = _rows(client.call("GET", "/api/v1/missions"), "missions")
    current = _current(missions)
    if current is None:
        print("mission   none (upload one with `mrcf mission upload FILE`)")
    else:
        detail = client.call("GET", f"/api/v1/missions/{current.get('id')}")
        detail = detail if isinstance(detail, dict) else dict(current)
        name = detail.get("name") or current.get("name") or ""
        print(
            f"mission   {detail.get('id', current.get('id'))} {name} {detail.get('state')}".rstrip()
        )
        reason = detail.get("reason")
        if reason:  # why it failed or was aborted; while it runs, why it is stalled
            print(f"reason    {reason}")
        tasks = _rows(detail.get("tasks"), "tasks")
        if tasks:
            _print_rows("tasks", tasks, TASK_COLUMNS)
    queue = [m for m in reversed(missions) if m.get("state") == "queued"]  # the next first
    if queue:
        print("queue     " + ", ".join(f"{i}. {m.get('id')}" for i, m in enumerate(queue, 1)))
    robots = _rows(client.call("GET", "/api/v1/robots"), "robots")
    _print_rows("robots", robots, ROBOT_COLUMNS)
    return 0


def _fault(args: argparse.Namespace, rule: dict[str, Any]) -> int:
    if getattr(args, "kinds", None):
        rule["kinds"] = args.kinds
    if getattr(args, "duration", None):
        rule["duration_s"] = args.duration
    body = _injector(args).call("POST", "/api/v1/faults", rule)
    shown = {**rule, **body} if isinstance(body, dict) else rule
    details = ", ".join(
        f"{k.removesuffix('_at')} {(_at if _is_time(k) else _cell)(shown[k])}"
        for k in FAULT_FIELDS.get(rule["type"], ())
        if shown.get(k) is not None
    )
    print(f"fault {shown.get('id', '?')}: {rule['type']} ({details})")
    kills = shown.get("kills")
    for kill in kills if isinstance(kills, list) else []:
        if isinstance(kill, dict):
            pid = f" pid {kill['pid']}" if kill.get("pid") else ""
            print(f"  {kill.get('robot')}: {kill.get('method')}{pid}")
    return 0


def cmd_faults_drop(args: argparse.Namespace) -> int:
    return _fault(args, {"type": "drop", "rate": args.rate, "targets": args.targets})


def cmd_faults_delay(args: argparse.Namespace) -> int:
    return _fault(args, {"type": "delay", "ms": args.ms, "targets": args.targets})


def cmd_faults_kill(args: argparse.Namespace) -> int:
    return _fault(args, {"type": "kill", "targets": args.robots})


def cmd_faults_partition(args: argparse.Namespace) -> int:
    return _fault(args, {"type": "partition", "targets": args.robots})


def cmd_faults_list(args: argparse.Namespace) -> int:
    view = _injector(args).call("GET", "/api/v1/faults")
    _print_rows("faults", _rows(view, "rules"), FAULT_COLUMNS)
    if isinstance(view, dict) and view.get("kills"):
        _print_rows("kills", _rows(view["kills"], "kills"), KILL_COLUMNS)
    return 0


def cmd_faults_remove(args: argparse.Namespace) -> int:
    _injector(args).call("DELETE", f"/api/v1/faults/{args.id}")
    print(f"fault {args.id}: removed")
    return 0


def cmd_faults_reset(args: argparse.Namespace) -> int:
    body = _injector(args).call("POST", "/api/v1/reset")
    cleared = body.get("cleared") if isinstance(body, dict) else None
    print("faults reset" + (f" ({cleared} cleared)" if cleared is not None else ""))
    return 0


def _client_options() -> argparse.ArgumentParser:
    c = argparse.ArgumentParser(add_help=False)
    c.add_argument("--api", help=f"mission commander URL (MRCF_API_URL; default {DEFAULT_API_URL})")
    c.add_argument(
        "--faults", help=f"fault injector URL (MRCF_FAULTS_URL; default {DEFAULT_FAULTS_URL})"
    )
    c.add_argument("--token", help="API token (MRCF_API_TOKEN; default DATA_DIR/api-token)")
    c.add_argument("--data-dir", default=default_data_dir(), help="(MRCF_DATA_DIR; default ./data)")
    return c


def _command(
    sub: Any,
    name: str,
    func: Callable[[argparse.Namespace], int],
    help: str,
    parents: Sequence[argparse.ArgumentParser],
    *positional: tuple[str, dict[str, Any]],
) -> None:
    p = sub.add_parser(name, parents=list(parents), help=help)
    for arg, options in positional:
        p.add_argument(arg, **options)
    p.set_defaults(func=func)


def add_client_parsers(sub: Any) -> None:
    """The `mission`, `status` and `faults` subcommands."""
    client = [_client_options()]
    m = sub.add_parser("mission", help="upload, change, list and abort missions")
    msub = m.add_subparsers(dest="mission_command", required=True)
    _command(msub, "upload", cmd_mission_upload, "upload a mission file", client, ("file", {}))
    _command(
        msub,
        "add-tasks",
        cmd_mission_add_tasks,
        'add the tasks of FILE ({"tasks": [...]}) to a running mission',
        client,
        ("id", {}),
        ("file", {}),
    )
    _command(
        msub, "cancel", cmd_mission_cancel, "cancel a task not started", client, ("id", {}),
        ("task", {}),
    )  # fmt: skip
    change = argparse.ArgumentParser(add_help=False)
    change.add_argument("--priority", type=int, help="the task's new priority")
    change.add_argument("--deadline", help="the task's new deadline (a step), or none")
    _command(
        msub,
        "change",
        cmd_mission_change,
        "change a task's priority or deadline",
        [*client, change],
        ("id", {}),
        ("task", {}),
    )
    _command(msub, "list", cmd_mission_list, "list missions", client)
    _command(msub, "abort", cmd_mission_abort, "abort a mission", client, ("id", {}))

    _command(sub, "status", cmd_status, "services, mission, tasks and robots", client)

    rb = sub.add_parser("robot", help="robots of a running mission")
    rsub = rb.add_subparsers(dest="robot_command", required=True)
    _command(
        rsub, "retire", cmd_robot_retire, "finish its role, take nothing new, leave", client,
        ("id", {}),
    )  # fmt: skip
    spec = argparse.ArgumentParser(add_help=False)
    spec.add_argument("--capabilities", metavar="A,B", help="its capabilities")
    spec.add_argument("--speed", metavar="S", help="world units per step, > 0")
    spec.add_argument("--start", metavar="X,Y", help="its start position")
    spec.add_argument(
        "--timeout", type=positive_seconds, default=ADD_TIMEOUT_S,
        help=f"seconds to wait for it at the commander (default {ADD_TIMEOUT_S:g})",
    )  # fmt: skip
    _command(
        rsub, "add",
        cmd_robot_add,
        "start a robot agent under the running `mrcf up` (compose's r10 if no flags)",
        [*client, spec],
        ("id", {}),
    )  # fmt: skip

    f = sub.add_parser("faults", help="inject and clear faults")
    fsub = f.add_subparsers(dest="faults_command", required=True)
    scope = argparse.ArgumentParser(add_help=False)
    scope.add_argument(
        "--targets", type=names, default=["*"], help="robots, e.g. r1,r2 (default all)"
    )
    scope.add_argument("--kinds", type=names, help="message kinds, e.g. status,bid (default all)")
    timed = argparse.ArgumentParser(add_help=False)
    timed.add_argument("--duration", type=positive_seconds, help="seconds until the fault expires")
    scoped = [*client, scope, timed]
    robots = ("robots", {"nargs": "+"})
    _command(
        fsub, "drop", cmd_faults_drop, "drop messages at RATE", scoped, ("rate", {"type": rate})
    )
    _command(
        fsub, "delay", cmd_faults_delay, "delay sent messages by MS", scoped, ("ms", {"type": int})
    )
    _command(fsub, "kill", cmd_faults_kill, "kill robot agents", client, robots)
    _command(
        fsub, "partition", cmd_faults_partition, "cut robots off the rest", [*client, timed], robots
    )
    _command(fsub, "list", cmd_faults_list, "list active faults", client)
    _command(fsub, "remove", cmd_faults_remove, "remove one fault", client, ("id", {}))
    _command(fsub, "reset", cmd_faults_reset, "remove every fault", client)
