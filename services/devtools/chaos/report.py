"""The campaign's figures: `summarize` of the runs, the summary lines printed at the end,
and chaos.md (`render_markdown`)."""

from __future__ import annotations

import statistics
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

from services.devtools.chaos.schedule import KINDS


def _median(values: Sequence[float]) -> float | None:
    return round(statistics.median(values), 2) if values else None


def summarize(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Completed, zero-violation runs, recovery per kind, steps with vs without faults."""
    kinds: dict[str, list[float | None]] = {}
    in_runs: dict[str, list[Mapping[str, Any]]] = {}
    for r in runs:
        for f in r["faults"]:
            if f.get("applied_at_s") is not None:
                kinds.setdefault(str(f["kind"]), []).append(f.get("recovery_s"))
                in_runs.setdefault(str(f["kind"]), []).append(r)
    recovery_by_kind = {}
    for kind in [k for k in KINDS if k in kinds]:
        values = [v for v in kinds[kind] if v is not None]
        recovery_by_kind[kind] = {
            "faults": len(kinds[kind]),
            "recovered": len(values),
            "median_s": _median(values),
            "worst_s": max(values) if values else None,
            # The runs this kind was applied in: completed, and clean (completed, no
            # violation, nothing lost). A run has several kinds: attribution is shared.
            "runs_completed": sum(1 for r in in_runs[kind] if r["completed"]),
            "runs_clean": sum(
                1 for r in in_runs[kind] if r["completed"] and not r["violations"] and not r["lost"]
            ),
        }
    # Paused robots (robot_stop) resumed: back (alive at the commander and stepping again,
    # not held dead by the world), and those resumed only after the mission's end.
    paused = [f for r in runs for f in r["faults"] if "came_back" in f]
    back_s = [float(f["back_after_resume_s"]) for f in paused if f["came_back"]]
    after = [f for f in paused if f.get("resumed_after_mission")]
    with_faults = [int(r["steps"]) for r in runs if r["completed"] and r["steps"] is not None]
    baseline = [
        int(r["baseline_steps"])
        for r in runs
        if r.get("baseline_completed") and r.get("baseline_steps") is not None
    ]
    return {
        "runs": len(runs),
        "completed": sum(1 for r in runs if r["completed"]),
        "zero_violations": sum(1 for r in runs if r["trace_checked"] and not r["violations"]),
        "trace_checked": sum(1 for r in runs if r["trace_checked"]),
        "lost": sum(len(r["lost"]) for r in runs),
        "runs_with_losses": sum(1 for r in runs if r["lost"]),
        "recovery_s": recovery_by_kind,
        "paused": {
            "robots": len(paused),
            "came_back": len(back_s),
            "resumed_after_mission": len(after),
            "came_back_after_mission": sum(1 for f in after if f["came_back"]),
            "back_after_resume_median_s": _median(back_s),
            "back_after_resume_worst_s": max(back_s) if back_s else None,
        },
        "steps_with_faults_median": _median(with_faults),
        "steps_baseline_median": _median(baseline),
        "baseline_completed": sum(1 for r in runs if r.get("baseline_completed")),
        "baselines": sum(1 for r in runs if "baseline_completed" in r),
    }


def _cell(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value).replace("|", "\\|")


def _rules(violations: Sequence[Mapping[str, Any]]) -> str:
    counts = Counter(str(v.get("rule")) for v in violations)
    return ", ".join(f"{k} {n}" for k, n in sorted(counts.items())) or "0"


def summary_lines(summary: Mapping[str, Any]) -> list[str]:
    n = summary["runs"]
    lines = [
        f"completed        {summary['completed']} of {n}",
        f"zero violations  {summary['zero_violations']} of {n}"
        f" (trace checked in {summary['trace_checked']})",
        f"lost             {summary['lost']} items in {summary['runs_with_losses']} runs",
    ]
    if summary["baselines"]:
        lines.append(
            f"steps            median {_cell(summary['steps_with_faults_median'])} with faults"
            f" (completed runs), {_cell(summary['steps_baseline_median'])} without"
            f" ({summary['baseline_completed']} of {summary['baselines']} baselines completed)"
        )
    paused = summary.get("paused") or {}
    if paused.get("robots"):
        lines.append(_paused_line(paused))
    for kind, rec in summary["recovery_s"].items():
        lines.append(
            f"recovery {kind:<15} median {_cell(rec['median_s'])} s, worst"
            f" {_cell(rec['worst_s'])} s ({rec['recovered']} of {rec['faults']} recovered;"
            f" runs with it: {rec['runs_completed']} completed, {rec['runs_clean']} clean)"
        )
    return lines


def _paused_line(paused: Mapping[str, Any]) -> str:
    return (
        f"paused robots    {paused['came_back']} of {paused['robots']} back after their"
        f" SIGCONT (median {_cell(paused['back_after_resume_median_s'])} s, worst"
        f" {_cell(paused['back_after_resume_worst_s'])} s); resumed after the mission's end:"
        f" {paused['came_back_after_mission']} of {paused['resumed_after_mission']} back"
    )


def _back(f: Mapping[str, Any]) -> str | None:
    """A fault's `back` cell: only paused robots have one."""
    if "came_back" not in f:
        return None
    if f["came_back"]:
        return f"yes, {f['back_after_resume_s']:g} s" + (
            " (resumed after the mission)" if f.get("resumed_after_mission") else ""
        )
    return str(f.get("back") or "NOT back")  # "NOT back ... s after its SIGCONT ...: why"


def render_markdown(runs: Sequence[Mapping[str, Any]], summary: Mapping[str, Any]) -> str:
    out = ["# Fault campaign", ""]
    for r in runs:
        state = r["state"] or "-"
        out.append(f"## Seed {r['seed']}: {'completed' if r['completed'] else 'NOT completed'}")
        out.append("")
        out.append(
            f"mission {_cell(r['mission_id'])}, state {state}"
            + (f" ({r['reason']})" if r["reason"] else "")
            + f"; steps {_cell(r['steps'])}, baseline {_cell(r.get('baseline_steps'))}"
            + f"; violations {_rules(r['violations'])}; lost {len(r['lost'])}"
        )
        out.append("")
        out.append(
            "| at_s | kind | target | parameters | applied | method | recovery_s | how | back |"
        )
        out.append("|---|---|---|---|---|---|---|---|---|")
        for f in r["faults"]:
            params = ", ".join(
                f"{k} {f[k]}" for k in ("duration_s", "rate", "ms") if f.get(k) is not None
            )
            applied = f["applied_at_s"] if f["applied_at_s"] is not None else f["error"]
            out.append(
                "| "
                + " | ".join(
                    _cell(x)
                    for x in (
                        f["at_s"],
                        f["kind"],
                        f["target"],
                        params or None,
                        applied,
                        f["method"] or None,
                        f["recovery_s"],
                        f["recovery"] or None,
                        _back(f),
                    )
                )
                + " |"
            )
        if r["violations"]:
            out.append("")
            out.append("Violations:")
            out.extend(f"- [{v['rule']}] {v['message']}" for v in r["violations"][:20])
            if len(r["violations"]) > 20:
                out.append(f"- ... {len(r['violations']) - 20} more")
        if r["lost"]:
            out.append("")
            out.append("Lost:")
            out.extend(f"- {item['kind']}: {item.get('detail', '')}" for item in r["lost"][:20])
            if len(r["lost"]) > 20:
                out.append(f"- ... {len(r['lost']) - 20} more")
        out.append("")
    out.append("## Summary")
    out.append("")
    out.append("| | |")
    out.append("|---|---|")
    n = summary["runs"]
    out.append(f"| completed | {summary['completed']} of {n} |")
    out.append(f"| zero-violation runs | {summary['zero_violations']} of {n} |")
    out.append(f"| lost items | {summary['lost']} in {summary['runs_with_losses']} runs |")
    out.append(
        f"| steps, median of completed runs | {_cell(summary['steps_with_faults_median'])}"
        f" with faults, {_cell(summary['steps_baseline_median'])} without |"
    )
    paused = summary.get("paused") or {}
    if paused.get("robots"):
        out.append(
            f"| paused robots back after their SIGCONT | {paused['came_back']} of"
            f" {paused['robots']}, median {_cell(paused['back_after_resume_median_s'])} s,"
            f" worst {_cell(paused['back_after_resume_worst_s'])} s; resumed after the"
            f" mission's end: {paused['came_back_after_mission']} of"
            f" {paused['resumed_after_mission']} back |"
        )
    out.append("")
    out.append(
        "| fault kind | faults | recovered | median recovery_s | worst recovery_s"
        " | its runs completed | its runs clean |"
    )
    out.append("|---|---|---|---|---|---|---|")
    for kind, rec in summary["recovery_s"].items():
        out.append(
            f"| {kind} | {rec['faults']} | {rec['recovered']} | {_cell(rec['median_s'])}"
            f" | {_cell(rec['worst_s'])} | {rec['runs_completed']} | {rec['runs_clean']} |"
        )
    out.append("")
    out.append(
        "Clean: completed, no violation, nothing lost. A run applies several kinds, so a"
        " failure counts against each of them."
    )
    out.append("")
    out.append(
        "recovery_s: seconds from the fault's end (the kill, the SIGCONT, the rule's expiry)"
        " until the service is back (infrastructure) and the mission visibly progresses (the"
        " world step advances; for robot faults and rules, a task is achieved); see"
        " services/devtools/chaos/__init__.py."
    )
    out.append("")
    out.append(
        "back (paused robots): seconds from its SIGCONT (at its scheduled end, or after the"
        " mission's end when the pause outlasted it) until the commander lists it alive with"
        " a state of that step or later, and the world does not hold it dead; a robot not"
        " back within the run's wait is NOT back and counts as lost."
    )
    return "\n".join(out) + "\n"
