"""The `mrcf` command line.

Rules:
- Every subcommand exits 0 on success, 1 when the work ran but found problems (invalid
  mission, invariant violations, incomplete mission, a service that refused or could not
  be reached), 2 on bad usage.
- Bad input files print a readable error, never a traceback.
- `mrcf up` runs the local deployment (services/devtools/launcher/). The client commands
  (`mission`, `status`, `faults`) talk to its REST APIs; their rules (which URL, which
  token, how a failure reads) are in services/devtools/cli_client.py.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from robot_agent.core.model import DEFAULT_STRATEGY, STRATEGIES, RobotSpec
from services.devtools import launcher
from services.devtools.argtypes import floats, ints, names, positive_seconds
from services.devtools.cli_client import CliError, add_client_parsers, default_data_dir
from services.protocol.mission import MissionError, load_mission
from services.protocol.ports import API_PORT, FAULTS_PORT, REPLAY_PORT, ZENOH_PORT

ROOT = Path(__file__).resolve().parents[2]


def _schedule(items: Sequence[str], what: str) -> tuple[tuple[str, int], ...]:
    out: list[tuple[str, int]] = []
    for item in items:
        robot, sep, step = item.partition("@")
        if not sep or not robot or not step.isdigit():
            raise argparse.ArgumentTypeError(f"--{what} expects ID@STEP (e.g. r7@40), got {item!r}")
        out.append((robot, int(step)))
    return tuple(out)


def _join(item: str) -> tuple[RobotSpec, int]:
    """`--join ID:CAPS:SPEED:X,Y@STEP` (capabilities comma-separated)."""
    spec, sep, step = item.rpartition("@")
    parts = spec.split(":")
    usage = (
        f"--join expects ID:CAPS:SPEED:X,Y@STEP (e.g. r10:push,heavy:1.2:50,50@30), got {item!r}"
    )
    if not sep or not step.isdigit() or len(parts) != 4 or not parts[0]:
        raise argparse.ArgumentTypeError(usage)
    robot, caps, speed, start = parts
    try:
        x, y = (float(v) for v in start.split(","))
        value = float(speed)
    except ValueError:
        raise argparse.ArgumentTypeError(usage) from None
    if not value > 0 or not all(map(math.isfinite, (x, y, value))):
        raise argparse.ArgumentTypeError(f"--join {item!r}: speed > 0 and a finite start")
    names = [c for c in caps.split(",") if c]
    return RobotSpec.of(robot, names, value, (x, y)), int(step)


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
    from robot_agent.core.strategy import planner_factory, strategy_of
    from robot_agent.sim.runner import SimConfig, run_sim
    from services.lab.validator import validate
    from services.protocol.trace import dumps

    try:
        spec = load_mission(args.mission).to_spec()
        strategy = strategy_of(spec.strategy, args.strategy)
        kills = _schedule(args.kill, "kill")
        malfunctions = _schedule(args.malfunction, "malfunction")
        joins = tuple(_join(item) for item in args.join)
        retires = _schedule(args.retire, "retire")
        config = SimConfig(
            joins=joins,
            retires=retires,
            seed=args.seed,
            loss=args.loss,
            delay=args.delay,
            kills=kills,
            malfunctions=malfunctions,
            max_steps=args.max_steps,
            record_poses=bool(args.trace),
        )
        result = run_sim(spec, config, planner=planner_factory(strategy, spec.team, spec.tasks))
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
        "strategy": strategy,
        "seed": args.seed,
        "loss": args.loss,
        "kills": [f"{r}@{s}" for r, s in kills],
        "malfunctions": [f"{r}@{s}" for r, s in malfunctions],
        "joins": [f"{r.id}@{s}" for r, s in joins],
        "retires": [f"{r}@{s}" for r, s in retires],
        "completed": result.completed,
        "steps": result.steps,
        "active_time": result.active_time,
        "messages": result.messages,
        "dropped": result.dropped,
        "warnings": result.warnings,
        "warnings_by_precaution": result.warnings_by_precaution,
        "deadline_misses": result.deadline_misses,
        "lateness": result.lateness,
        "violations": [str(v) for v in violations],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"mission      {spec.name} (seed {args.seed}, loss {args.loss:.0%})")
        print(f"strategy     {strategy}")
        if kills or malfunctions:
            print(f"failures     kills {summary['kills']} malfunctions {summary['malfunctions']}")
        if joins or retires:
            print(f"team         joins {summary['joins']} retires {summary['retires']}")
        print(f"completed    {result.completed}")
        print(f"steps        {result.steps}")
        print(f"active time  {result.active_time} robot-steps")
        print(f"messages     {result.messages} sent, {result.dropped} deliveries dropped")
        by = ", ".join(f"{k} {v}" for k, v in result.warnings_by_precaution.items())
        print(f"warnings     {result.warnings}" + (f" ({by})" if by else ""))
        deadlines = sum(1 for t in spec.tasks if t.deadline is not None)
        if deadlines:
            print(
                f"deadlines    {result.deadline_misses} of {deadlines} missed,"
                f" {result.lateness} steps late in all"
            )
        arrivals = sum(1 for t in spec.tasks if t.release > 0)
        if arrivals:
            print(f"arrivals     {arrivals} tasks released after the start")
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
            strategy=args.strategy,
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


def cmd_up(args: argparse.Namespace) -> int:
    try:
        options = launcher.Options(
            zenoh_port=args.zenoh_port,
            api_port=args.api_port,
            faults_port=args.faults_port,
            data_dir=Path(args.data_dir),
            tick=args.tick,
            token=args.token,
            profiles=tuple(args.profile),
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


def _add_up(sub: Any) -> None:
    u = sub.add_parser("up", help="run the local deployment (compose.yaml as local processes)")
    u.add_argument("--mission", help=f"mission to upload (default {MISSION_FILE})")
    u.add_argument("--no-mission", action="store_true", help="upload no mission")
    u.add_argument("--zenoh-port", type=int, default=ZENOH_PORT)
    u.add_argument("--api-port", type=int, default=API_PORT)
    u.add_argument("--faults-port", type=int, default=FAULTS_PORT)
    u.add_argument("--data-dir", default=default_data_dir(), help="default ./data")
    u.add_argument("--tick", type=float, help="coordination tick in seconds (MRCF_TICK_S)")
    u.add_argument("--token", help="API token (default: MRCF_API_TOKEN, else a generated one)")
    u.add_argument(
        "--profile",
        action="append",
        default=[],
        metavar="NAME",
        help="also run compose.yaml's services of this profile (join: the joiner r10)",
    )
    u.add_argument("--compose", help=argparse.SUPPRESS)
    u.add_argument("--health-timeout", type=positive_seconds, default=60.0, help=argparse.SUPPRESS)
    u.add_argument("--robots-timeout", type=positive_seconds, default=60.0, help=argparse.SUPPRESS)
    u.add_argument("--grace", type=positive_seconds, default=10.0, help=argparse.SUPPRESS)
    u.set_defaults(func=cmd_up)


STRATEGY_HELP = (
    f"how the team coordinates: {' | '.join(STRATEGIES)} (default: the mission's"
    f" params.strategy, else {DEFAULT_STRATEGY})"
)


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
    s.add_argument(
        "--join",
        action="append",
        default=[],
        metavar="ID:CAPS:SPEED:X,Y@STEP",
        help="a robot joins at STEP, e.g. r10:push,heavy:1.2:50,50@30",
    )
    s.add_argument(
        "--retire", action="append", default=[], metavar="ID@STEP", help="a robot retires"
    )
    s.add_argument("--max-steps", type=int, default=5000)
    s.add_argument("--trace", help="write the run's trace (JSON lines) to this file")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument("--strategy", choices=STRATEGIES, help=STRATEGY_HELP)
    s.set_defaults(func=cmd_sim)

    e = sub.add_parser("experiment", help="run the paper's loss x failures grid")
    e.add_argument("--mission", required=True)
    e.add_argument("--loss", type=floats, default=[0, 0.1, 0.2, 0.3, 0.4, 0.5])
    e.add_argument("--failures", type=ints, default=[0, 1, 2])
    e.add_argument("--seeds", type=int, default=100)
    e.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    e.add_argument("--out", required=True)
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.add_argument("--strategy", choices=STRATEGIES, help=STRATEGY_HELP)
    e.set_defaults(func=cmd_experiment)

    b = sub.add_parser("bench", help="benchmarks that print their numbers")
    bsub = b.add_subparsers(dest="bench", required=True)
    # `mrcf bench deploy ...` is handed whole to services.lab.bench_deploy (see main).
    bsub.add_parser(
        "deploy", help="deployment benchmarks: speed, latency, ticks, cost, auth", add_help=False
    )
    from services.lab.bench.commands import add_parsers as add_quality_parsers

    add_quality_parsers(bsub)

    r = sub.add_parser("replay", help="serve the dashboard over a recorded trace")
    r.add_argument(
        "trace",
        help="a `mrcf sim --trace` file or a recorded trace directory"
        " (the commander's DATA_DIR/recorded/<mission id>/)",
    )
    r.add_argument("--mission", help="the mission file (default: found by the trace's name)")
    r.add_argument(
        "--port", type=int, default=REPLAY_PORT, help=f"HTTP port (default {REPLAY_PORT})"
    )
    r.add_argument("--speed", type=float, default=1.0, help="x real time (default 1)")
    r.add_argument("--tick", type=float, help="seconds per step (default: recorded, else 0.1)")
    r.add_argument("--paused", action="store_true", help="start paused at step 0")
    r.set_defaults(func=cmd_replay)

    t = sub.add_parser("trace", help="deployment traces")
    tsub = t.add_subparsers(dest="trace_command", required=True)
    tc = tsub.add_parser(
        "check",
        help="merge and validate a recorded trace"
        " (the commander's DATA_DIR/recorded/<mission id>/)",
    )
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
        "--timeout-s",
        type=positive_seconds,
        default=120.0,
        help="deadline after the mission's start",
    )
    c.add_argument("--kinds", type=names, help="fault kinds to draw from (default all)")
    c.add_argument("--count", default="2-4", help="faults per run: N or MIN-MAX (default 2-4)")
    c.add_argument("--no-baseline", action="store_true", help="no fault-free run per seed")
    c.set_defaults(func=cmd_chaos)

    _add_up(sub)
    add_client_parsers(sub)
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
