"""The `mrcf` command line.

Rules:
- Every subcommand exits 0 on success, 1 when the work ran but found problems (invalid
  mission, invariant violations, incomplete mission), 2 on bad usage.
- Bad input files print a readable error, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from services.mission import MissionError, load_mission


def _schedule(items: Sequence[str], what: str) -> tuple[tuple[str, int], ...]:
    out: list[tuple[str, int]] = []
    for item in items:
        robot, sep, step = item.partition("@")
        if not sep or not robot or not step.isdigit():
            raise argparse.ArgumentTypeError(f"--{what} expects ID@STEP (e.g. r7@40), got {item!r}")
        out.append((robot, int(step)))
    return tuple(out)


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def _ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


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
    from services.trace import dumps
    from services.validator import validate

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
    from services.experiment import print_summary, run_grid, write_results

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
    e.add_argument("--loss", type=_floats, default=[0, 0.1, 0.2, 0.3, 0.4, 0.5])
    e.add_argument("--failures", type=_ints, default=[0, 1, 2])
    e.add_argument("--seeds", type=int, default=100)
    e.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    e.add_argument("--out", required=True)
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_experiment)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
