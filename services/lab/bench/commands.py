"""`mrcf bench mtsp | mrta | quality | mission | missions`: the numbers of docs/quality.md.

`--strategy plan|paper` (robot_agent.core.model.STRATEGIES): on `mrta`, "plan" runs the
MRTA planner and "paper" the plain construction cost (`run_mrta(planner="construction")`);
`mtsp` has only its planner ("paper" is refused: `run_mtsp` has no plain-cost mode);
`mission` and `missions` run `robot_agent.core.strategy.planner_factory`.

Every mrcf run here is checked by the trace validator (and MTSP tours by
`instances.tours_problems`); `valid` is false if either finds a problem. The MRTA
yardsticks (SSI auction, CP-SAT: `mrta_solvers`) carry their own `valid` from
`mrta_solvers.check_schedule`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from robot_agent.core.model import DEFAULT_STRATEGY, STRATEGIES
from services.devtools.argtypes import floats, ints
from services.lab.bench.instances import (
    BENCH_DIR,
    InstanceError,
    minmax_reference,
    minsum_reference,
    read_mrta,
    read_tsplib,
    tours_cost,
    tours_problems,
)
from services.lab.bench.mrta import run_mrta
from services.lab.bench.mrta_solvers import check_schedule, cpsat_mrta, ssi_mrta
from services.lab.bench.mtsp import run_mtsp
from services.lab.bench.solvers import SolverUnavailable, ortools_mtsp, ssi_auction


class BenchError(Exception):
    pass


def reference(name: str, m: int, objective: str) -> float | None:
    return minsum_reference(name, m) if objective == "minsum" else minmax_reference(name, m)


def bench_mtsp(
    path: str, m: int, objective: str, loss: float, seeds: int, strategy: str = DEFAULT_STRATEGY
) -> dict[str, Any]:
    if strategy != "plan":
        raise BenchError(
            "bench mtsp runs only the plan strategy (its MTSP planner): run_mtsp has no"
            " plain-cost mode"
        )
    try:
        inst = read_tsplib(path)
    except InstanceError as exc:
        raise BenchError(str(exc)) from None
    if not 1 <= m < inst.n:
        raise BenchError(f"--salesmen must be in 1..{inst.n - 1}")
    t0 = time.perf_counter()
    runs = [run_mtsp(inst, m, objective, seed=s, loss=loss) for s in range(max(1, seeds))]
    costs = [r.cost for r in runs]
    ref = reference(inst.name, m, objective)
    med = statistics.median(costs)
    out: dict[str, Any] = {
        "instance": inst.name,
        "m": m,
        "objective": objective,
        "loss": loss,
        "cost": round(med, 2),
        "valid": all(r.valid for r in runs),
        "tours": runs[0].tours,
        "wall_s": round(time.perf_counter() - t0, 3),
        "reference": ref,
        "ratio": _ratio(med, ref),
    }
    if seeds > 1:
        out["seeds"] = [r.as_dict() | {"tours": None} for r in runs]
    problems = [p for r in runs for p in r.problems]
    if problems:
        out["problems"] = problems[:10]
    return out


def bench_mrta(
    path: str,
    loss: float,
    seeds: int,
    cpsat_time_limit: float = 30.0,
    strategy: str = DEFAULT_STRATEGY,
) -> dict[str, Any]:
    try:
        inst = read_mrta(path)
    except InstanceError as exc:
        raise BenchError(str(exc)) from None
    planner = {"plan": "mrta", "paper": "construction"}[strategy]
    runs = [run_mrta(inst, seed=s, loss=loss, planner=planner) for s in range(max(1, seeds))]
    med = statistics.median(r["makespan"] for r in runs)
    ref = inst.optimum
    out: dict[str, Any] = {
        "instance": inst.name,
        "planner": runs[0]["planner"],
        "strategy": strategy,
        "loss": loss,
        "makespan": med,
        "valid": all(r["valid"] for r in runs),
        "reference": ref,
        "ratio": _ratio(med, ref),
    }
    # the centralised yardsticks (services/lab/bench/mrta_solvers.py)
    ssi = ssi_mrta(inst)
    out["ssi"] = {
        "makespan": round(ssi.makespan, 2),
        "ratio": _ratio(ssi.makespan, ref),
        "valid": not check_schedule(inst, ssi),
    }
    try:
        cp = cpsat_mrta(inst, cpsat_time_limit, hint=ssi)
        out["cpsat"] = {
            "makespan": round(cp.makespan, 2),
            "optimal": cp.optimal,
            "ratio": _ratio(cp.makespan, ref),
            "valid": not check_schedule(inst, cp),
        }
    except SolverUnavailable as exc:
        out["cpsat_error"] = str(exc)
    if seeds > 1:
        out["seeds"] = runs
    return out


def _ratio(value: float, ref: float | None) -> float | None:
    return round(value / ref, 4) if ref else None


def quality(out_dir: Path, seeds: int, time_limit: float, ms: list[int]) -> dict[str, Any]:
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for tsp in sorted((BENCH_DIR / "mtsplib").glob("*.tsp")):
        inst = read_tsplib(tsp)
        for objective in ("minsum", "minmax"):
            for m in ms:
                ref = reference(inst.name, m, objective)
                row: dict[str, Any] = {
                    "instance": inst.name,
                    "m": m,
                    "objective": objective,
                    "best_known": ref,
                }
                for loss in (0.0, 0.3):
                    r = bench_mtsp(str(tsp), m, objective, loss, seeds)
                    row[f"mrcf_loss{loss:g}"] = r["ratio"]
                    row[f"valid_loss{loss:g}"] = r["valid"]
                a = ssi_auction(inst, m, objective)
                assert not tours_problems(inst, a, m)
                row["ssi_auction"] = _ratio(tours_cost(inst, a, objective), ref)
                try:
                    o = ortools_mtsp(inst, m, objective, time_limit)
                    row["ortools"] = _ratio(tours_cost(inst, o, objective), ref)
                except SolverUnavailable as exc:
                    row["ortools"] = None
                    row["ortools_error"] = str(exc)
                rows.append(row)
                print(json.dumps(row), flush=True)
    mrta_rows = []
    for f in sorted((BENCH_DIR / "mrta-precedence").glob("*.json")):
        row = {"instance": f.stem}
        for loss in (0.0, 0.3):
            r = bench_mrta(str(f), loss, seeds, time_limit)
            row[f"mrcf_loss{loss:g}"] = r["ratio"]
            row[f"valid_loss{loss:g}"] = r["valid"]
            row["reference"] = r["reference"]
        row["ssi_auction"] = r["ssi"]["ratio"]
        row["cpsat"] = r["cpsat"]["ratio"] if "cpsat" in r else None
        row["cpsat_optimal"] = r["cpsat"]["optimal"] if "cpsat" in r else None
        if "cpsat_error" in r:
            row["cpsat_error"] = r["cpsat_error"]
        mrta_rows.append(row)
        print(json.dumps(row), flush=True)
    result = {"seeds": seeds, "ortools_time_limit_s": time_limit, "mtsp": rows, "mrta": mrta_rows}
    (out_dir / "quality.json").write_text(json.dumps(result, indent=2) + "\n")
    (out_dir / "quality.md").write_text(_markdown(result))
    _plot(rows, out_dir / "quality.png")
    return result


def _f(v: object) -> str:
    return "—" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)


def _markdown(res: dict[str, Any]) -> str:
    lines = [
        f"Cost / best known value (median of {res['seeds']} seeds for mrcf; "
        f"OR-Tools {res['ortools_time_limit_s']:g} s).",
        "",
        "| instance | m | objective | best known | mrcf 0% | mrcf 30% | SSI auction | OR-Tools |"
        " valid |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["mtsp"]:
        valid = r["valid_loss0"] and r["valid_loss0.3"]
        lines.append(
            f"| {r['instance']} | {r['m']} | {r['objective']} | {_f(r['best_known'])} | "
            f"{_f(r['mrcf_loss0'])} | {_f(r['mrcf_loss0.3'])} | {_f(r['ssi_auction'])} | "
            f"{_f(r['ortools'])} | {valid} |"
        )
    lines += [
        "",
        "| MRTA instance | optimum | mrcf 0% | mrcf 30% | SSI auction | CP-SAT | valid |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in res["mrta"]:
        lines.append(
            f"| {r['instance']} | {_f(r['reference'])} | {_f(r['mrcf_loss0'])} | "
            f"{_f(r['mrcf_loss0.3'])} | {_f(r.get('ssi_auction'))} | {_f(r.get('cpsat'))} | "
            f"{r['valid_loss0'] and r['valid_loss0.3']} |"
        )
    return "\n".join(lines) + "\n"


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, objective in zip(axes, ("minsum", "minmax"), strict=True):
        sel = [r for r in rows if r["objective"] == objective]
        labels = [f"{r['instance']}\nm={r['m']}" for r in sel]
        xs = range(len(sel))
        w = 0.2
        for k, (key, name) in enumerate(
            (
                ("mrcf_loss0", "mrcf 0%"),
                ("mrcf_loss0.3", "mrcf 30%"),
                ("ssi_auction", "SSI auction"),
                ("ortools", "OR-Tools"),
            )
        ):
            ax.bar([x + (k - 1.5) * w for x in xs], [r[key] or 0 for r in sel], w, label=name)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xticks(list(xs), labels, fontsize=6, rotation=90)
        ax.set_title(f"{objective}: cost / best known")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cmd_bench(args: argparse.Namespace) -> int:
    try:
        if args.bench == "mtsp":
            res = bench_mtsp(
                args.instance, args.salesmen, args.objective, args.loss, args.seeds, args.strategy
            )
        elif args.bench == "mrta":
            res = bench_mrta(args.instance, args.loss, args.seeds, strategy=args.strategy)
        elif args.bench == "mission":
            return cmd_mission(args)
        elif args.bench == "missions":
            from services.lab.bench.mission_suite import run_suite

            t0 = time.perf_counter()
            res = run_suite(Path(args.out), args.seeds, args.time_limit)
            print(f"wrote {args.out}/missions.md, missions.json, missions.png")
            print(f"wall time {time.perf_counter() - t0:.1f} s")
            return 0 if all(_suite_valid(r) for r in res["missions"]) else 1
        elif args.bench == "planner":
            from services.lab.bench.planner import markdown
            from services.lab.bench.planner import run as run_planner

            rows = run_planner(Path(args.root), rounds=args.rounds)
            print(json.dumps(rows) if args.json else markdown(rows))
            return 0
        elif args.bench == "teams":
            from services.lab.bench.teams import run as run_teams

            rows = run_teams(args.robots, args.loss, args.seeds)
            for row in rows:
                print(json.dumps(row))
            ok = all(r["completed"] == r["runs"] and r["violations"] == 0 for r in rows)
            return 0 if ok else 1
        elif args.bench == "scale":
            from services.lab.bench.scale import run as run_scale
            from services.lab.bench.scale import run_larger

            if args.strategy is not None:
                from services.lab.bench.scale import run_strategies

                res = run_strategies(Path(args.out), args.steps, args.rounds, args.strategy)
                written = "scale_strategies.json, scale_strategies.png"
            elif args.robots is not None:
                res = run_larger(Path(args.out), args.robots, args.steps, args.rounds)
                written = "scale_larger.json, scale_larger.png"
            else:
                res = run_scale(Path(args.out), args.steps, args.rounds)
                written = "scale.json, scale.png"
            print(json.dumps({"fit": res["fit"], "fit_rounds": res["fit_rounds"]}))
            print(f"wrote {args.out}/{written}")
            return 0
        elif args.bench == "counts":
            from services.lab.bench.counts import CountsError
            from services.lab.bench.counts import run as run_counts

            try:
                res = run_counts(Path(args.out), args.steps, args.warmup)
            except CountsError as e:
                print(f"mrcf: {e}", file=sys.stderr)
                return 2
            print(json.dumps({"fit": res["fit"]}))
            print(f"wrote {args.out}/counts.json, counts.png")
            return 0
        else:
            ms = [int(x) for x in args.m.split(",")]
            res = quality(Path(args.out), args.seeds, args.time_limit, ms)
            print(f"wrote {args.out}/quality.md, quality.json, quality.png")
            return 0
    except BenchError as exc:
        print(f"mrcf: {exc}")
        return 1
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0 if res.get("valid", True) else 1


def cmd_mission(args: argparse.Namespace) -> int:
    """`mrcf bench mission`: exactly the keys of `mission_suite.bench_mission` but
    `detail` with --json, else a readable table."""
    from services.lab.bench.mission_suite import bench_mission, mission_table
    from services.protocol.mission import MissionError

    try:
        res = bench_mission(args.mission, args.loss, args.seeds, args.strategy, args.time_limit)
    except (MissionError, SolverUnavailable) as exc:
        print(f"mrcf: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "detail"}))
    else:
        print(mission_table(res))
    return 0 if res["valid"] else 1


def _suite_valid(row: dict[str, Any]) -> bool:
    return all(v["valid"] for v in row.values() if isinstance(v, dict) and "valid" in v)


def _team_sizes(text: str) -> list[int]:
    """`--robots`: comma-separated team sizes, each more than 9 (a large team)."""
    sizes = ints(text)
    if any(n < 10 for n in sizes):
        raise argparse.ArgumentTypeError("team sizes must be at least 10 (a large team)")
    return sizes


def _fit_sizes(text: str) -> list[int]:
    """`bench scale --robots`: at least two different team sizes (a fit needs them)."""
    sizes = _team_sizes(text)
    if len(set(sizes)) < 2:
        raise argparse.ArgumentTypeError("give at least two different team sizes to fit")
    return sizes


def _losses(text: str) -> list[float]:
    """`--loss`: comma-separated message loss rates in [0, 1)."""
    rates = floats(text)
    if any(not 0.0 <= p < 1.0 for p in rates):
        raise argparse.ArgumentTypeError("loss rates must be in [0, 1)")
    return rates


def _count(text: str) -> int:
    """An integer of at least 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return n


def add_parsers(bsub: Any) -> None:
    bm = bsub.add_parser("mtsp", help="mrcf on an mTSPLib instance")
    bm.add_argument("--instance", required=True)
    bm.add_argument("--salesmen", type=int, required=True)
    bm.add_argument("--objective", choices=("minsum", "minmax"), default="minsum")
    bm.add_argument("--loss", type=float, default=0.0)
    bm.add_argument("--seeds", type=int, default=1)
    bm.add_argument("--strategy", choices=STRATEGIES, default=DEFAULT_STRATEGY)
    bm.add_argument("--json", action="store_true")
    bm.set_defaults(func=cmd_bench)
    br = bsub.add_parser("mrta", help="mrcf on an MRTA precedence instance")
    br.add_argument("--instance", required=True)
    br.add_argument("--loss", type=float, default=0.0)
    br.add_argument("--seeds", type=int, default=1)
    br.add_argument("--strategy", choices=STRATEGIES, default=DEFAULT_STRATEGY)
    br.add_argument("--json", action="store_true")
    br.set_defaults(func=cmd_bench)
    bn = bsub.add_parser("mission", help="a strategy on any mission against its CP-SAT optimum")
    bn.add_argument("--mission", required=True, help="a mission file (missions/*.json)")
    bn.add_argument("--loss", type=float, default=0.0)
    bn.add_argument("--seeds", type=_count, default=3)
    bn.add_argument("--strategy", choices=STRATEGIES, default=DEFAULT_STRATEGY)
    bn.add_argument("--time-limit", type=float, default=30.0, help="CP-SAT seconds")
    bn.add_argument("--json", action="store_true")
    bn.set_defaults(func=cmd_bench)
    bx = bsub.add_parser(
        "missions", help="generated and shipped missions, both strategies, table and plot"
    )
    bx.add_argument("--out", required=True)
    bx.add_argument("--seeds", type=_count, default=5)
    bx.add_argument("--time-limit", type=float, default=10.0, help="CP-SAT seconds per solve")
    bx.set_defaults(func=cmd_bench)
    bq = bsub.add_parser("quality", help="the whole quality suite, table and plot")
    bq.add_argument("--out", required=True)
    bq.add_argument("--seeds", type=int, default=5)
    bq.add_argument("--time-limit", type=float, default=10.0, help="OR-Tools seconds")
    bq.add_argument("--m", default="2,3,5,7")
    bq.set_defaults(func=cmd_bench)
    bp = bsub.add_parser("planner", help="the plan strategy's solver: CPU time and makespan")
    bp.add_argument("--rounds", type=_count, default=3, help="runs per size; fastest counts")
    bp.add_argument("--root", default=".", help="the repository (for missions/)")
    bp.add_argument("--json", action="store_true")
    bp.set_defaults(func=cmd_bench)
    bt = bsub.add_parser("teams", help="large teams under loss and a kill: completion, steps")
    bt.add_argument("--robots", type=_team_sizes, default=[30, 60, 120], help="e.g. 30,60,120")
    bt.add_argument("--loss", type=_losses, default=[0.0, 0.3, 0.5], help="e.g. 0,0.3,0.5")
    bt.add_argument("--seeds", type=_count, default=4)
    bt.set_defaults(func=cmd_bench)
    bs = bsub.add_parser("scale", help="simulator cost vs team and mission size, with a plot")
    bs.add_argument("--out", default="out/scale")
    bs.add_argument("--steps", type=int, default=150, help="simulated steps per size")
    bs.add_argument(
        "--rounds", type=int, default=3, help="timed runs per size, one per round; fastest counts"
    )
    bs.add_argument(
        "--robots",
        type=_fit_sizes,
        default=None,
        help="only the constant-density series, at these team sizes (e.g. 200,400,800)",
    )
    bs.add_argument(
        "--strategy",
        choices=("both", *STRATEGIES),
        default=None,
        help="the team and mission series with this strategy (both: plan beside paper)",
    )
    bs.set_defaults(func=cmd_bench)
    bc = bsub.add_parser(
        "counts", help="the scaling series' instructions and cache misses (valgrind), exactly"
    )
    bc.add_argument("--out", default="out/counts")
    bc.add_argument("--steps", type=_count, default=150, help="steps of the longer run")
    bc.add_argument(
        "--warmup", type=_count, default=30, help="steps of the shorter run, subtracted"
    )
    bc.set_defaults(func=cmd_bench)
    from services.lab.bench.online.command import add_parser as add_online_parser

    add_online_parser(bsub)  # `mrcf bench online` (services/lab/bench/online/command.py)
