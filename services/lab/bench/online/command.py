"""`mrcf bench online --out DIR [--seeds N] [--rates R,...] [--loss P,...] [--duration S]`:
its flags (checked by argparse: a bad one is a one-line error) and its handler.
Exit 0 when every run is valid, 1 otherwise."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from services.devtools.argtypes import floats


def _rates(text: str) -> list[float]:
    """`--rates`: comma-separated arrival rates, tasks per 100 steps, each > 0."""
    rates = floats(text)
    if not rates or any(not (r > 0 and math.isfinite(r)) for r in rates):
        raise argparse.ArgumentTypeError("rates must be positive (tasks per 100 steps)")
    return rates


def _losses(text: str) -> list[float]:
    """`--loss`: comma-separated message loss rates in [0, 1)."""
    rates = floats(text)
    if not rates or any(not 0.0 <= p < 1.0 for p in rates):
        raise argparse.ArgumentTypeError("loss rates must be in [0, 1)")
    return rates


def _at_least(low: int) -> Any:
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if n < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}")
        return n

    return parse


def add_parser(bsub: Any) -> None:
    bo = bsub.add_parser(
        "online", help="streams of arriving tasks: plan, paper, a central planner, a dispatcher"
    )
    bo.add_argument("--out", required=True)
    bo.add_argument("--seeds", type=_at_least(1), default=3)
    bo.add_argument("--rates", type=_rates, default=[4.0, 8.0, 12.0], help="tasks / 100 steps")
    bo.add_argument("--loss", type=_losses, default=[0.0, 0.3], help="e.g. 0,0.3")
    bo.add_argument("--duration", type=_at_least(3), default=300, help="steps of arrivals")
    bo.set_defaults(func=cmd_online)


def cmd_online(args: argparse.Namespace) -> int:
    from services.lab.bench.online.report import write
    from services.lab.bench.online.run import aggregate, fallback_note, run_all

    t0 = time.perf_counter()
    records = run_all(args.seeds, args.rates, args.loss, args.duration)
    rows = aggregate(records, args.rates, args.loss)
    header = (
        f"{args.seeds} seeds, arrivals over {args.duration} steps; flow in steps from release"
        " to achievement; central is lossless (the same at every loss rate)."
    )
    print(write(Path(args.out), rows, header, fallback_note(records)), end="")
    print(f"wrote {args.out}/online.json, online.md, online.png")
    print(f"wall time {time.perf_counter() - t0:.1f} s")
    return 0 if all(r["valid"] for r in rows) else 1
