"""The paper's experiment figures, drawn from `services.lab.experiment.summarize` settings.

Rules:
- Figure 3 (`plot_steps`) and Figure 4 (`plot_active_time`): x is the message loss rate
  (in %), y the measure over completed runs; one line per failure count ("0 failures",
  "1 failure", ...) at the median, with the p10-p90 spread shaded.
- A setting with no completed run has no point (the line breaks there); a setting where
  only some runs completed is marked with a hollow circle, so a median over survivors is
  not mistaken for a full one.
- matplotlib is imported inside the functions with the Agg backend: importing this module
  costs nothing and needs no display. Figures are PNG at 120 dpi, closed after saving.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

Setting = dict[str, Any]

DPI = 120


def _failure_label(failures: int) -> str:
    return f"{failures} failure" if failures == 1 else f"{failures} failures"


def _plot(
    settings: Sequence[Setting],
    measure: str,
    title: str,
    ylabel: str,
    path: str | os.PathLike[str],
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def value(s: Setting, stat: str) -> float:
        v = s[measure][stat]
        return float("nan") if v is None else float(v)

    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    any_partial = False
    for failures in sorted({int(s["failures"]) for s in settings}):
        rows = sorted((s for s in settings if s["failures"] == failures), key=lambda s: s["loss"])
        x = [100.0 * float(s["loss"]) for s in rows]
        median = [value(s, "median") for s in rows]
        (line,) = ax.plot(x, median, marker="o", label=_failure_label(failures))
        ax.fill_between(
            x,
            [value(s, "p10") for s in rows],
            [value(s, "p90") for s in rows],
            color=line.get_color(),
            alpha=0.2,
            linewidth=0,
        )
        partial = [
            (xi, m)
            for xi, m, s in zip(x, median, rows, strict=True)
            if 0 < s["completed"] < s["runs"]
        ]
        if partial:
            any_partial = True
            ax.scatter(
                [p[0] for p in partial],
                [p[1] for p in partial],
                s=90,
                facecolors="none",
                edgecolors=line.get_color(),
                zorder=3,
            )
    if any_partial:
        ax.scatter(
            [], [], s=90, facecolors="none", edgecolors="grey", label="not all runs completed"
        )
    ax.set_title(title)
    ax.set_xlabel("message loss rate (%)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.4)
    ax.legend(title="median, p10-p90 shaded")
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=DPI, format="png")
    plt.close(fig)


def plot_steps(settings: Sequence[Setting], path: str | os.PathLike[str]) -> None:
    """Paper Figure 3: steps to complete the mission against message loss, per failure count."""
    _plot(
        settings,
        "steps",
        "Number of steps to complete the mission",
        "steps to complete the mission (steps)",
        path,
    )


def plot_active_time(settings: Sequence[Setting], path: str | os.PathLike[str]) -> None:
    """Paper Figure 4: total active execution time against message loss, per failure count."""
    _plot(
        settings,
        "active_time",
        "Total active execution time",
        "total active execution time (steps, summed over robots)",
        path,
    )
