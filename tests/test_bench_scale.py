"""The scaling benchmark's mechanics (its numbers come from `mrcf bench scale`, not here)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from services.lab.bench.scale import _slope, measure, measure_side_by_side


def test_slope_of_a_power_law_is_its_exponent() -> None:
    assert math.isclose(_slope([(x, 3.0 * x) for x in (10, 20, 40, 80)]), 1.0)
    assert math.isclose(_slope([(x, 0.5 * x**2) for x in (10, 20, 40, 80)]), 2.0)


def test_measure_reports_every_figure_for_a_small_size() -> None:
    row = measure(robots=6, tasks=20, steps=15)
    assert row["robots"] == 6 and row["tasks"] == 20
    assert 0 < row["steps"] <= 15
    assert row["ms_per_step"] > 0 and row["messages_per_task"] > 0 and row["peak_rss_mib"] > 0


def test_measure_reports_per_robot_step_figures_and_the_field() -> None:
    row = measure(robots=12, tasks=40, steps=10, side=200.0)
    assert row["side"] == 200.0 and row["steps"] == 10
    assert row["us_per_robot_step"] > 0
    # every robot sends at least its own Status each step, so it hears some
    assert row["deliveries_per_robot_step"] > 1
    assert row["deliveries_per_task"] > 0 and row["messages_per_task"] > 0


def test_dense_side_keeps_ten_robots_per_field() -> None:
    from services.lab.bench.scale import FIELD, dense_side

    assert dense_side(10) == FIELD
    assert math.isclose(dense_side(40), 2 * FIELD)


def test_the_control_steps_independent_ten_robot_missions_side_by_side() -> None:
    row = measure_side_by_side(robots=20, steps=5)
    assert row["teams"] == 2 and row["robots"] == 20 and row["tasks"] == 100
    assert row["steps"] == 5 and row["us_per_robot_step"] > 0


def test_run_times_every_size_once_per_round_and_keeps_the_fastest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from services.lab.bench import scale

    monkeypatch.setattr(scale, "TEAM_SERIES", [(10, 20), (20, 40)])
    monkeypatch.setattr(scale, "TASK_SERIES", [(10, 20), (10, 40)])
    monkeypatch.setattr(scale, "WHOLE_MAX_STEPS", 8)
    report = scale.run(tmp_path, steps=4, rounds=2)
    for name in (
        "team_series",
        "team_series_fixed_field",
        "task_series",
        "team_series_whole_mission",
        "control_side_by_side",
    ):
        rows = report[name]
        assert len(rows) == 2
        for row in rows:
            assert len(row["wall_s_rounds"]) == 2
            assert row["wall_s"] == min(row["wall_s_rounds"])
    assert report["team_series_whole_mission"][0]["steps"] == 8
    assert set(report["fit"]) == {
        "ms_per_step_vs_robots_loglog_slope",
        "ms_per_step_vs_robots_fixed_field_loglog_slope",
        "ms_per_step_vs_tasks_loglog_slope",
        "ms_per_step_vs_robots_whole_mission_loglog_slope",
        "ms_per_step_vs_robots_control_side_by_side_loglog_slope",
    }
    assert set(report["fit_rounds"]) == set(report["fit"])
    assert all(len(slopes) == 2 for slopes in report["fit_rounds"].values())
    assert (tmp_path / "scale.json").exists() and (tmp_path / "scale.png").stat().st_size > 0


def test_measure_counts_the_completions_each_robot_learnt() -> None:
    from robot_agent.sim.runner import SimConfig, Simulation
    from services.lab.bench_deploy import generated_mission
    from services.protocol.mission import parse_mission

    row = measure(robots=12, tasks=40, steps=80, side=100.0)
    # the same run again, to count what every robot knows at its end
    spec = parse_mission(generated_mission(12, 40, 1, side=100.0)).to_spec()
    sim = Simulation(spec, SimConfig(seed=1, loss=0.0, record_trace=False))
    while not sim.done and sim.now < 80:
        sim.step()
    known = sum(len(c.achieved) for c in sim.cores.values())
    assert known > 0 and row["steps"] == sim.now
    assert row["learnt_per_robot_step"] == round(known / (12 * sim.now), 2)


def test_larger_teams_run_only_the_constant_density_series(tmp_path: Path) -> None:
    from services.lab.bench import scale

    report = scale.run_larger(tmp_path, [10, 20], steps=4, rounds=2)
    rows = report["team_series"]
    assert [r["robots"] for r in rows] == [10, 20] and [r["tasks"] for r in rows] == [50, 100]
    assert [r["side"] for r in rows] == [scale.dense_side(10), scale.dense_side(20)]
    assert all(len(r["wall_s_rounds"]) == 2 and r["steps"] == 4 for r in rows)
    assert set(report) == {"steps_per_size", "rounds", "team_series", "fit", "fit_rounds"}
    assert len(report["fit_rounds"]["ms_per_step_vs_robots_loglog_slope"]) == 2
    assert (tmp_path / "scale_larger.png").stat().st_size > 0
    assert json.loads((tmp_path / "scale_larger.json").read_text()) == report


def test_the_cli_takes_larger_team_sizes_of_large_teams_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.devtools.cli import main

    for bad, why in (("5,200", "at least 10"), ("200", "at least two different")):
        with pytest.raises(SystemExit) as exc:
            main(["bench", "scale", "--robots", bad, "--out", str(tmp_path)])
        assert exc.value.code == 2
        assert why in capsys.readouterr().err
    args = ["--robots", "10,12", "--steps", "3", "--rounds", "1", "--out", str(tmp_path)]
    assert main(["bench", "scale", *args]) == 0
    assert "scale_larger.json" in capsys.readouterr().out
    assert (tmp_path / "scale_larger.json").exists() and not (tmp_path / "scale.json").exists()
