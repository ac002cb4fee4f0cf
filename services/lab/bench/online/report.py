"""`mrcf bench online`'s outputs: DIR/online.json (the rows), DIR/online.md (a markdown
table between the header and footer given, also printed) and DIR/online.png (mean flow
against the arrival rate, one line per system, one panel per loss rate).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

COLUMNS = (
    ("system", "system"),
    ("rate", "rate /100 steps"),
    ("loss", "loss"),
    ("tasks", "tasks"),
    ("completed", "completed"),
    ("throughput", "throughput /100 steps"),
    ("mean_flow", "mean flow"),
    ("p95_flow", "p95 flow"),
    ("deadline_miss_rate", "deadline misses"),
    ("messages_per_task", "messages / task"),
    ("valid", "valid"),
)


def _cell(v: object) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def markdown(rows: Sequence[dict[str, Any]], header: str = "", footer: str = "") -> str:
    lines = [header, ""] if header else []
    lines.append("| " + " | ".join(name for _, name in COLUMNS) + " |")
    lines.append("|" + "---|" * len(COLUMNS))
    for r in rows:
        lines.append("| " + " | ".join(_cell(r[k]) for k, _ in COLUMNS) + " |")
    if footer:
        lines += ["", footer]
    return "\n".join(lines) + "\n"


def write(out: Path, rows: Sequence[dict[str, Any]], header: str, footer: str = "") -> str:
    """Write the three files; the markdown table."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "online.json").write_text(json.dumps({"rows": list(rows)}, indent=1) + "\n")
    table = markdown(rows, header, footer)
    (out / "online.md").write_text(table)
    plot(rows, out / "online.png")
    return table


def plot(rows: Sequence[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    losses = sorted({r["loss"] for r in rows})
    systems = list(dict.fromkeys(r["system"] for r in rows))
    fig, axes = plt.subplots(1, len(losses), figsize=(5.5 * len(losses), 4.2), squeeze=False)
    for ax, loss in zip(axes[0], losses, strict=True):
        for system in systems:
            sel = sorted(
                (r for r in rows if r["system"] == system and r["loss"] == loss),
                key=lambda r: r["rate"],
            )
            pts = [(r["rate"], r["mean_flow"]) for r in sel if r["mean_flow"] is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker="o", label=system)
        ax.set_title(f"loss {loss:g}")
        ax.set_xlabel("arrival rate (tasks / 100 steps)")
        ax.set_ylabel("mean flow time (steps)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
