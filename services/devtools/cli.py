"""The `mrcf` command line.

Rules:
- Every subcommand exits 0 on success, 1 when the work ran but found problems (invalid
  mission, invariant violations, incomplete mission, a service that refused or could not
  be reached), 2 on bad usage.
- Bad input files print a readable error, never a traceback.
- `mrcf up` runs the local deployment (services/devtools/launcher.py). The client commands
  (`mission`, `status`, `faults`) talk to its REST APIs with httpx:
  - the commander at --api, else MRCF_API_URL, else the api_url of a running launcher's
    DATA_DIR/launcher.json, else http://127.0.0.1:8000; the fault injector likewise with
    --faults, MRCF_FAULTS_URL, faults_url, http://127.0.0.1:8001;
  - the bearer token from --token, else MRCF_API_TOKEN, else DATA_DIR/api-token (DATA_DIR:
    --data-dir, else MRCF_DATA_DIR, else ./data); it is sent with every request;
  - a service that cannot be reached is one line ("mission commander not reachable at
    URL, is `mrcf up` running?") and exit 1; a 422 prints one `field: reason` per error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import httpx

from services.devtools import launcher
from services.devtools.argtypes import floats, ints
from services.protocol.mission import MissionError, load_mission

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_API = "http://127.0.0.1:8000"
DEFAULT_FAULTS = "http://127.0.0.1:8001"
TERMINAL_STATES = frozenset({"completed", "aborted", "failed", "rejected"})


def _schedule(items: Sequence[str], what: str) -> tuple[tuple[str, int], ...]:
    out: list[tuple[str, int]] = []
    for item in items:
        robot, sep, step = item.partition("@")
        if not sep or not robot or not step.isdigit():
            raise argparse.ArgumentTypeError(f"--{what} expects ID@STEP (e.g. r7@40), got {item!r}")
        out.append((robot, int(step)))
    return tuple(out)


def cmd_validate(args: argparse.Namespace) -> int:
    try:
        load_mission(args.file)
    except MissionError as exc:
        print(f"{args.file}: invalid mission", file=sys.stderr)
        for err in exc.errors:
            print(f"  - {err}", file=sys.stderr)
        return 1
    print("ok")
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from robot_agent.sim.runner import SimConfig, run_sim
    from services.lab.validator import validate
    from services.protocol.trace import dumps

    try:
        spec = load_mission(args.mission).to_spec()
        kills = _schedule(args.kill, "kill")
        malfunctions = _schedule(args.malfunction, "malfunction")
        config = SimConfig(
            seed=args.seed,
            loss=args.loss,
            delay=args.delay,
            kills=kills,
            malfunctions=malfunctions,
            max_steps=args.max_steps,
            record_poses=bool(args.trace),
        )
        result = run_sim(spec, config)
    except MissionError as exc:
        print(f"{args.mission}: invalid mission", file=sys.stderr)
        for err in exc.errors:
            print(f"  - {err}", file=sys.stderr)
        return 1
    except (ValueError, argparse.ArgumentTypeError) as exc:
        print(f"mrcf sim: {exc}", file=sys.stderr)
        return 2
    violations = validate(spec, result.trace)
    if args.trace:
        Path(args.trace).write_text(dumps(result.trace))
    summary = {
        "mission": spec.name,
        "seed": args.seed,
        "loss": args.loss,
        "kills": [f"{r}@{s}" for r, s in kills],
        "malfunctions": [f"{r}@{s}" for r, s in malfunctions],
        "completed": result.completed,
        "steps": result.steps,
        "active_time": result.active_time,
        "messages": result.messages,
        "dropped": result.dropped,
        "warnings": result.warnings,
        "warnings_by_precaution": result.warnings_by_precaution,
        "violations": [str(v) for v in violations],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"mission      {spec.name} (seed {args.seed}, loss {args.loss:.0%})")
        if kills or malfunctions:
            print(f"failures     kills {summary['kills']} malfunctions {summary['malfunctions']}")
        print(f"completed    {result.completed}")
        print(f"steps        {result.steps}")
        print(f"active time  {result.active_time} robot-steps")
        print(f"messages     {result.messages} sent, {result.dropped} deliveries dropped")
        by = ", ".join(f"{k} {v}" for k, v in result.warnings_by_precaution.items())
        print(f"warnings     {result.warnings}" + (f" ({by})" if by else ""))
        print(f"violations   {len(violations)}")
        for v in violations[:20]:
            print(f"  - {v}")
        if args.trace:
            print(f"trace        {args.trace}")
    return 0 if result.completed and not violations else 1


def cmd_experiment(args: argparse.Namespace) -> int:
    from services.lab.experiment import print_summary, run_grid, write_results

    try:
        grid = run_grid(
            args.mission,
            args.loss,
            args.failures,
            args.seeds,
            workers=args.workers,
            progress=not args.quiet,
        )
    except MissionError as exc:
        print(f"{args.mission}: invalid mission", file=sys.stderr)
        for err in exc.errors:
            print(f"  - {err}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"mrcf experiment: {exc}", file=sys.stderr)
        return 2
    out = write_results(grid, args.out)
    print_summary(grid)
    print(f"results in {out}")
    bad = sum(r.violations for r in grid.records)
    incomplete = sum(not r.completed for r in grid.records)
    return 0 if bad == 0 and incomplete == 0 else 1


def _project_file(relative: str) -> Path:
    """A path relative to the working directory if it exists there, else to the project."""
    here = Path(relative)
    return here if here.exists() else ROOT / relative


def _default_data_dir() -> str:
    return os.environ.get("MRCF_DATA_DIR") or "data"


def cmd_up(args: argparse.Namespace) -> int:
    try:
        options = launcher.Options(
            zenoh_port=args.zenoh_port,
            api_port=args.api_port,
            faults_port=args.faults_port,
            data_dir=Path(args.data_dir),
            tick=args.tick,
            token=args.token,
        )
    except ValueError as exc:
        print(f"mrcf up: {exc}", file=sys.stderr)
        return 2
    mission = None if args.no_mission else Path(args.mission or _project_file(MISSION_FILE))
    config = launcher.UpConfig(
        compose=Path(args.compose or _project_file("compose.yaml")),
        options=options,
        mission=mission,
        health_timeout_s=args.health_timeout,
        robots_timeout_s=args.robots_timeout,
        grace_s=args.grace,
    )
    return launcher.up(config)


MISSION_FILE = "missions/construction-9.json"


def cmd_replay(args: argparse.Namespace) -> int:
    from services.devtools.replay import run

    return run(args.trace, args.mission, args.port, args.speed, args.tick, args.paused)


def cmd_trace_check(args: argparse.Namespace) -> int:
    from services.devtools.trace_check import run

    return run(args.dir, args.mission, args.json)


def cmd_chaos(args: argparse.Namespace) -> int:
    from services.devtools.chaos import KINDS, Config, campaign, parse_count

    try:
        count = parse_count(args.count)
    except ValueError as exc:
        print(f"mrcf chaos: {exc}", file=sys.stderr)
        return 2
    config = Config(
        mission=Path(args.mission or _project_file(MISSION_FILE)),
        out=Path(args.out),
        runs=args.runs,
        seed=args.seed,
        tick=args.tick,
        timeout_s=args.timeout_s,
        kinds=tuple(args.kinds) if args.kinds else KINDS,
        count=count,
        baseline=not args.no_baseline,
    )
    return campaign(config)


# --------------------------------------------------------------------------- REST client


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
                headers=launcher.auth_headers(self.token),
                timeout=10.0,
            )
        except httpx.ConnectError:
            _fail(f"{self.what} not reachable at {self.base}, is `mrcf up` running?")
        except httpx.TimeoutException:
            _fail(f"{self.what} at {self.base} did not answer within 10 s")
        except (httpx.HTTPError, httpx.InvalidURL) as exc:
            _fail(f"{self.what} at {self.base}: {exc}")
        if not r.is_success:
            lines = launcher.http_error_lines(r)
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
    state = launcher.read_state(Path(args.data_dir))
    return state if launcher.launcher_running(state) else None


def _token(args: argparse.Namespace) -> str:
    if args.token is not None:
        return str(args.token)
    if os.environ.get("MRCF_API_TOKEN"):
        return os.environ["MRCF_API_TOKEN"]
    try:
        return (Path(args.data_dir) / launcher.TOKEN_FILE).read_text(encoding="utf-8").strip()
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
    base = _base(args, "api", "MRCF_API_URL", "api_url", DEFAULT_API)
    return Client("mission commander", base, _token(args))


def _injector(args: argparse.Namespace) -> Client:
    base = _base(args, "faults", "MRCF_FAULTS_URL", "faults_url", DEFAULT_FAULTS)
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


MISSION_COLUMNS = ("id", "name", "state", "achieved", "steps", "elapsed_s", "reason")
TASK_COLUMNS = ("id", "kind", "state", "reqno", "leader", "members", "progress", "work")
ROBOT_COLUMNS = (
    "id", "alive", "healthy", "role", "task", "leader", "position", "capabilities", "speed",
    "warnings", "dropped", "pid",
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


def cmd_mission_upload(args: argparse.Namespace) -> int:
    path = Path(args.file)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        _fail(f"{path}: cannot read: {exc.strerror}")
    except ValueError as exc:
        _fail(f"{path}: not valid JSON: {exc}")
    body = _commander(args).call("POST", "/api/v1/missions", data)
    body = body if isinstance(body, dict) else {}
    print(f"mission {body.get('id')}: {body.get('state')}")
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


def _current(missions: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The last mission not yet finished, else the last one."""
    live = [m for m in missions if str(m.get("state")) not in TERMINAL_STATES]
    pick = live or list(missions)
    return pick[-1] if pick else None


def cmd_status(args: argparse.Namespace) -> int:
    state = launcher.read_state(Path(args.data_dir))
    if state is not None:
        running = launcher.launcher_running(state)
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
    robots = _rows(client.call("GET", "/api/v1/robots"), "robots")
    _print_rows("robots", robots, ROBOT_COLUMNS)
    return 0


def _rate(text: str) -> float:
    try:
        rate = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a rate in [0, 1], got {text!r}") from None
    if not 0.0 <= rate <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a rate in [0, 1], got {text!r}")
    return rate


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return value


def _names(text: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return names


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
    c.add_argument("--api", help=f"mission commander URL (MRCF_API_URL; default {DEFAULT_API})")
    c.add_argument(
        "--faults", help=f"fault injector URL (MRCF_FAULTS_URL; default {DEFAULT_FAULTS})"
    )
    c.add_argument("--token", help="API token (MRCF_API_TOKEN; default DATA_DIR/api-token)")
    c.add_argument(
        "--data-dir", default=_default_data_dir(), help="(MRCF_DATA_DIR; default ./data)"
    )
    return c


def _add_up(sub: Any) -> None:
    u = sub.add_parser("up", help="run the local deployment (compose.yaml as local processes)")
    u.add_argument("--mission", help=f"mission to upload (default {MISSION_FILE})")
    u.add_argument("--no-mission", action="store_true", help="upload no mission")
    u.add_argument("--zenoh-port", type=int, default=launcher.ZENOH_PORT)
    u.add_argument("--api-port", type=int, default=launcher.API_PORT)
    u.add_argument("--faults-port", type=int, default=launcher.FAULTS_PORT)
    u.add_argument("--data-dir", default=_default_data_dir(), help="default ./data")
    u.add_argument("--tick", type=float, help="coordination tick in seconds (MRCF_TICK_S)")
    u.add_argument("--token", help="API token (default: MRCF_API_TOKEN, else a generated one)")
    u.add_argument("--compose", help=argparse.SUPPRESS)
    u.add_argument("--health-timeout", type=_positive, default=60.0, help=argparse.SUPPRESS)
    u.add_argument("--robots-timeout", type=_positive, default=60.0, help=argparse.SUPPRESS)
    u.add_argument("--grace", type=_positive, default=10.0, help=argparse.SUPPRESS)
    u.set_defaults(func=cmd_up)


def _add_clients(sub: Any) -> None:
    client = _client_options()
    m = sub.add_parser("mission", help="upload, list and abort missions")
    msub = m.add_subparsers(dest="mission_command", required=True)
    mu = msub.add_parser("upload", parents=[client], help="upload a mission file")
    mu.add_argument("file")
    mu.set_defaults(func=cmd_mission_upload)
    ml = msub.add_parser("list", parents=[client], help="list missions")
    ml.set_defaults(func=cmd_mission_list)
    ma = msub.add_parser("abort", parents=[client], help="abort a mission")
    ma.add_argument("id")
    ma.set_defaults(func=cmd_mission_abort)

    st = sub.add_parser("status", parents=[client], help="services, mission, tasks and robots")
    st.set_defaults(func=cmd_status)

    f = sub.add_parser("faults", help="inject and clear faults")
    fsub = f.add_subparsers(dest="faults_command", required=True)
    scope = argparse.ArgumentParser(add_help=False)
    scope.add_argument(
        "--targets", type=_names, default=["*"], help="robots, e.g. r1,r2 (default all)"
    )
    scope.add_argument("--kinds", type=_names, help="message kinds, e.g. status,bid (default all)")
    timed = argparse.ArgumentParser(add_help=False)
    timed.add_argument("--duration", type=_positive, help="seconds until the fault expires")
    fd = fsub.add_parser("drop", parents=[client, scope, timed], help="drop messages at RATE")
    fd.add_argument("rate", type=_rate)
    fd.set_defaults(func=cmd_faults_drop)
    fl = fsub.add_parser("delay", parents=[client, scope, timed], help="delay sent messages by MS")
    fl.add_argument("ms", type=int)
    fl.set_defaults(func=cmd_faults_delay)
    fk = fsub.add_parser("kill", parents=[client], help="kill robot agents")
    fk.add_argument("robots", nargs="+")
    fk.set_defaults(func=cmd_faults_kill)
    fp = fsub.add_parser("partition", parents=[client, timed], help="cut robots off the rest")
    fp.add_argument("robots", nargs="+")
    fp.set_defaults(func=cmd_faults_partition)
    fls = fsub.add_parser("list", parents=[client], help="list active faults")
    fls.set_defaults(func=cmd_faults_list)
    fr = fsub.add_parser("remove", parents=[client], help="remove one fault")
    fr.add_argument("id")
    fr.set_defaults(func=cmd_faults_remove)
    fz = fsub.add_parser("reset", parents=[client], help="remove every fault")
    fz.set_defaults(func=cmd_faults_reset)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mrcf", description="multi-robot coordination framework")
    sub = p.add_subparsers(dest="command", required=True)

    v = sub.add_parser("validate", help="check a mission file")
    v.add_argument("file")
    v.set_defaults(func=cmd_validate)

    s = sub.add_parser("sim", help="run one simulated mission and print its summary")
    s.add_argument("--mission", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--loss", type=float, default=0.0, help="message loss rate in [0, 1]")
    s.add_argument("--delay", type=int, default=1, help="message delay in steps (>= 1)")
    s.add_argument("--kill", action="append", default=[], metavar="ID@STEP")
    s.add_argument("--malfunction", action="append", default=[], metavar="ID@STEP")
    s.add_argument("--max-steps", type=int, default=5000)
    s.add_argument("--trace", help="write the run's trace (JSON lines) to this file")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=cmd_sim)

    e = sub.add_parser("experiment", help="run the paper's loss x failures grid")
    e.add_argument("--mission", required=True)
    e.add_argument("--loss", type=floats, default=[0, 0.1, 0.2, 0.3, 0.4, 0.5])
    e.add_argument("--failures", type=ints, default=[0, 1, 2])
    e.add_argument("--seeds", type=int, default=100)
    e.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    e.add_argument("--out", required=True)
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_experiment)

    b = sub.add_parser("bench", help="benchmarks that print their numbers")
    bsub = b.add_subparsers(dest="bench", required=True)
    # `mrcf bench deploy ...` is handed whole to services.lab.bench_deploy (see main).
    bsub.add_parser("deploy", help="deployment benchmarks: speed | latency | ticks", add_help=False)
    from services.lab.bench.commands import add_parsers as add_quality_parsers

    add_quality_parsers(bsub)

    r = sub.add_parser("replay", help="serve the dashboard over a recorded trace")
    r.add_argument("trace", help="a `mrcf sim --trace` file or DATA_DIR/traces/<mission id>/")
    r.add_argument("--mission", help="the mission file (default: found by the trace's name)")
    r.add_argument("--port", type=int, default=8002, help="HTTP port (default 8002)")
    r.add_argument("--speed", type=float, default=1.0, help="x real time (default 1)")
    r.add_argument("--tick", type=float, help="seconds per step (default: recorded, else 0.1)")
    r.add_argument("--paused", action="store_true", help="start paused at step 0")
    r.set_defaults(func=cmd_replay)

    t = sub.add_parser("trace", help="deployment traces")
    tsub = t.add_subparsers(dest="trace_command", required=True)
    tc = tsub.add_parser("check", help="merge and validate DATA_DIR/traces/<mission id>/")
    tc.add_argument("dir", help="a deployment's trace directory")
    tc.add_argument("--mission", help="the mission file (default: the commander store beside)")
    tc.add_argument("--json", action="store_true", help="print the verdict as JSON")
    tc.set_defaults(func=cmd_trace_check)

    c = sub.add_parser("chaos", help="seeded fault campaign against the local deployment")
    c.add_argument("--runs", type=int, default=1, help="runs, seeds SEED..SEED+RUNS-1")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--mission", help=f"mission file (default {MISSION_FILE})")
    c.add_argument("--out", required=True, help="writes chaos.json, chaos.md and runs/")
    c.add_argument("--tick", type=float, default=0.1, help="coordination tick (default 0.1)")
    c.add_argument(
        "--timeout-s", type=_positive, default=120.0, help="deadline after the mission's start"
    )
    c.add_argument("--kinds", type=_names, help="fault kinds to draw from (default all)")
    c.add_argument("--count", default="2-4", help="faults per run: N or MIN-MAX (default 2-4)")
    c.add_argument("--no-baseline", action="store_true", help="no fault-free run per seed")
    c.set_defaults(func=cmd_chaos)

    _add_up(sub)
    _add_clients(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["bench", "deploy"]:
        from services.lab.bench_deploy import main as bench_deploy

        return bench_deploy(argv[2:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except CliError as exc:
        for line in exc.lines:
            print(line if line.startswith(" ") else f"mrcf: {line}", file=sys.stderr)
        return 1
    return code


if __name__ == "__main__":
    sys.exit(main())
