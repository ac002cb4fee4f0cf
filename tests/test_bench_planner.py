"""`mrcf bench planner`: the solver's timing table names every budget, and more search
never plans a longer mission."""

from __future__ import annotations

from pathlib import Path

from services.lab.bench.planner import BUDGETS, markdown, run

ROOT = Path(__file__).resolve().parent.parent


def test_the_table_and_more_search_is_never_worse() -> None:
    rows = run(ROOT, sizes=[(10, 50)], rounds=1)
    assert [r["mission"] for r in rows] == ["generated-10x50", "construction-9", "warehouse-5"]
    for r in rows:
        spans = [r[f"makespan@{b}"] for b in BUDGETS]
        assert spans == sorted(spans, reverse=True), r
        assert all(r[f"cpu_s@{b}"] >= 0 for b in BUDGETS)
    table = markdown(rows)
    assert table.count("\n") == len(rows) + 1 and "budget 400,000" in table
