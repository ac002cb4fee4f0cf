"""The scaling benchmark's mechanics (its numbers come from `mrcf bench scale`, not here)."""

from __future__ import annotations

import math

from services.bench.scale import _slope, measure


def test_slope_of_a_power_law_is_its_exponent() -> None:
    assert math.isclose(_slope([(x, 3.0 * x) for x in (10, 20, 40, 80)]), 1.0)
    assert math.isclose(_slope([(x, 0.5 * x**2) for x in (10, 20, 40, 80)]), 2.0)


def test_measure_reports_every_figure_for_a_small_size() -> None:
    row = measure(robots=6, tasks=20, steps=15)
    assert row["robots"] == 6 and row["tasks"] == 20
    assert 0 < row["steps"] <= 15
    assert row["ms_per_step"] > 0 and row["messages_per_task"] > 0 and row["peak_rss_mib"] > 0
