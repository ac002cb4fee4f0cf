"""The experiment grid: failure schedules, statistics, output files, and one real tiny grid.

Everything but `test_tiny_real_grid` runs without the simulator: records are made by hand,
or `run_sim`, the mission loader and the validator are replaced by fakes.
"""

from __future__ import annotations

import csv
import json
import sys
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from robot_agent.core.model import MissionSpec, RobotSpec, Task
from robot_agent.core.strategy import strategy_of
from robot_agent.sim.runner import SimConfig, SimResult
from services.lab import experiment
from services.lab.experiment import (
    GridResult,
    RunRecord,
    failure_schedule,
    print_summary,
    run_grid,
    run_seed,
    summarize,
    write_results,
)

REPO = Path(__file__).resolve().parents[1]
MISSION_9 = REPO / "missions" / "construction-9.json"


def _spec(n_robots: int = 9) -> MissionSpec:
    team = tuple(
        RobotSpec(id=f"r{i}", capabilities=frozenset({"push"}), speed=1.0, start=(0.0, float(i)))
        for i in range(1, n_robots + 1)
    )
    task = Task(
        id="t1", kind="push", reqcap=frozenset({"push"}), reqno=2, location=(5.0, 5.0), work=3
    )
    return MissionSpec(name="toy", tasks=(task,), team=team)


def _rec(
    loss: float,
    failures: int,
    seed: int,
    steps: int,
    completed: bool = True,
    violations: int = 0,
) -> RunRecord:
    return RunRecord(
        loss=loss,
        failures=failures,
        seed=seed,
        completed=completed,
        steps=steps,
        active_time=3 * steps,
        messages=10 * steps,
        warnings=steps // 10,
        violations=violations,
    )


# --- failure_schedule ------------------------------------------------------------------


def test_failure_schedule_is_deterministic_per_seed() -> None:
    spec = _spec()
    assert failure_schedule(spec, 7, 3, 200) == failure_schedule(spec, 7, 3, 200)


def test_failure_schedule_differs_across_seeds() -> None:
    spec = _spec()
    schedules = {failure_schedule(spec, seed, 2, 200) for seed in range(20)}
    assert len(schedules) > 15


def test_failure_schedule_ranges_and_distinct_robots() -> None:
    spec = _spec()
    ids = {r.id for r in spec.team}
    for seed in range(50):
        for failures in range(1, 10):
            kills = failure_schedule(spec, seed, failures, 101)
            assert len(kills) == failures
            robots = [robot for robot, _ in kills]
            assert len(set(robots)) == failures
            assert set(robots) <= ids
            assert all(1 <= step <= 50 for _, step in kills)
            assert list(kills) == sorted(kills, key=lambda k: (k[1], k[0]))


def test_failure_schedule_short_lossless_run_kills_at_step_one() -> None:
    for steps in (0, 1, 2, 3):
        assert {s for _, s in failure_schedule(_spec(), 3, 4, steps)} == {1}


def test_failure_schedule_zero_failures_is_empty() -> None:
    assert failure_schedule(_spec(), 1, 0, 300) == ()


def test_failure_schedule_rejects_more_failures_than_robots() -> None:
    with pytest.raises(ValueError, match="team size"):
        failure_schedule(_spec(3), 1, 4, 300)
    with pytest.raises(ValueError):
        failure_schedule(_spec(3), 1, -1, 300)


# --- summarize -------------------------------------------------------------------------


def test_summarize_statistics_over_completed_runs() -> None:
    records = [_rec(0.1, 0, s, steps) for s, steps in enumerate([40, 10, 100, 30, 20])] + [
        _rec(0.1, 0, 5, 5000, completed=False, violations=2)
    ]
    (setting,) = summarize(records)
    assert (setting["loss"], setting["failures"]) == (0.1, 0)
    assert (setting["runs"], setting["completed"], setting["violations"]) == (6, 5, 2)
    # sorted completed steps: 10 20 30 40 100 (linear percentiles between order statistics)
    steps = setting["steps"]
    assert steps["median"] == pytest.approx(30.0)
    assert steps["mean"] == pytest.approx(40.0)
    assert steps["p90"] == pytest.approx(40 + 0.6 * 60)
    assert steps["p10"] == pytest.approx(10 + 0.4 * 10)
    assert setting["active_time"]["mean"] == pytest.approx(120.0)
    assert setting["messages"]["median"] == pytest.approx(300.0)
    assert setting["warnings"]["median"] == pytest.approx(3.0)


def test_summarize_sorts_by_failures_then_loss_and_handles_no_completion() -> None:
    records = [
        _rec(0.5, 1, 0, 90),
        _rec(0.0, 1, 0, 60),
        _rec(0.5, 0, 0, 70),
        _rec(0.0, 0, 0, 50),
        _rec(0.2, 0, 0, 5000, completed=False),
    ]
    settings = summarize(records)
    assert [(s["failures"], s["loss"]) for s in settings] == [
        (0, 0.0),
        (0, 0.2),
        (0, 0.5),
        (1, 0.0),
        (1, 0.5),
    ]
    empty = settings[1]
    assert empty["completed"] == 0
    assert all(v is None for v in empty["steps"].values())


# --- write_results / print_summary -----------------------------------------------------


def _grid() -> GridResult:
    records = [
        _rec(loss, failures, seed, 100 + int(200 * loss) + 30 * failures + seed)
        for seed in range(4)
        for failures in (0, 1, 2)
        for loss in (0.0, 0.25, 0.5)
    ]
    records.append(_rec(0.75, 2, 0, 5000, completed=False))
    return GridResult(
        mission_path="missions/toy.json",
        mission="toy",
        seeds=(0, 1, 2, 3),
        losses=(0.0, 0.25, 0.5, 0.75),
        failures_list=(0, 1, 2),
        records=tuple(records),
        wall_s=2.0,
    )


def test_write_results_files_and_exact_json_shape(tmp_path: Path) -> None:
    grid = _grid()
    out = tmp_path / "out" / "toy"
    write_results(grid, out)

    doc = json.loads((out / "results.json").read_text())
    assert set(doc) == {"wall_s", "mission", "strategy", "seeds", "runs_per_s", "settings"}
    assert doc["strategy"] == "plan"
    assert doc["mission"] == "toy"
    assert doc["seeds"] == 4
    assert doc["wall_s"] == pytest.approx(2.0)
    assert doc["runs_per_s"] == pytest.approx(len(grid.records) / 2.0)
    assert len(doc["settings"]) == 10
    stat_keys = {"median", "mean", "p90"}
    for s in doc["settings"]:
        assert set(s) == {
            "loss",
            "failures",
            "runs",
            "completed",
            "violations",
            "deadline_misses",
            "lateness",
            "steps",
            "active_time",
            "messages",
            "warnings",
        }
        for measure in ("steps", "active_time", "messages", "warnings"):
            assert set(s[measure]) == stat_keys
    keys = [(s["failures"], s["loss"]) for s in doc["settings"]]
    assert keys == sorted(keys)
    assert doc["settings"][-1]["steps"]["median"] is None  # (0.75, 2): no completed run

    with (out / "results.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == [
        "seed",
        "loss",
        "failures",
        "completed",
        "steps",
        "active_time",
        "messages",
        "warnings",
        "violations",
        "deadline_misses",
        "lateness",
    ]
    assert len(rows) == len(grid.records)
    assert rows[0]["steps"] == str(grid.records[0].steps)

    for name in ("steps.png", "active_time.png"):
        png = (out / name).read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n")
        assert len(png) > 1000


def test_print_summary(capsys: pytest.CaptureFixture[str]) -> None:
    print_summary(_grid())
    out = capsys.readouterr().out
    assert "steps med" in out
    assert "runs/s" in out
    assert len(out.splitlines()) >= 13  # title, header, rule, 10 settings, totals


# --- run_seed / run_grid with a fake simulator -----------------------------------------


@dataclass(frozen=True)
class _Violation:
    step: int
    rule: str
    task: str | None
    robot: str | None
    message: str

    def __str__(self) -> str:
        return f"[{self.rule}] {self.message}"


class _FakeSim:
    """Deterministic stand-in for run_sim, remembering its calls and results."""

    def __init__(self) -> None:
        self.calls: list[SimConfig] = []
        self.planners: list[object] = []
        self.results: list[SimResult] = []

    def __call__(
        self, mission: MissionSpec, config: SimConfig, planner: object = None
    ) -> SimResult:
        self.calls.append(config)
        self.planners.append(planner)
        steps = 100 + int(100 * config.loss) + 7 * len(config.kills) + config.seed
        trace: list[dict[str, Any]] = [
            {"ev": "start", "step": 0, "loss": config.loss},
            {"ev": "end", "step": steps},
        ]
        result = SimResult(True, steps, 3 * steps, 11 * steps, len(config.kills), trace)
        self.results.append(result)
        return result


@pytest.fixture
def fake_sim(monkeypatch: pytest.MonkeyPatch) -> _FakeSim:
    spec = _spec()
    mission_mod = types.ModuleType("services.protocol.mission")
    mission_mod.load_mission = lambda path: types.SimpleNamespace(to_spec=lambda: spec)  # type: ignore[attr-defined]
    validator_mod = types.ModuleType("services.lab.validator")

    def validate(mission: MissionSpec, trace: list[dict[str, Any]]) -> list[_Violation]:
        assert trace, "validate must see the trace before it is dropped"
        lossy = trace[0]["loss"] > 0
        return [_Violation(0, "fake-rule", "t1", "r1", "step 0: lossy")] if lossy else []

    validator_mod.validate = validate  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "services.protocol.mission", mission_mod)
    monkeypatch.setitem(sys.modules, "services.lab.validator", validator_mod)
    sim = _FakeSim()
    monkeypatch.setattr(experiment, "run_sim", sim)
    return sim


def test_run_seed_reuses_lossless_run_and_shares_schedule(fake_sim: _FakeSim) -> None:
    records = run_seed("toy.json", 4, [0.0, 0.3], [0, 2])
    assert [(r.failures, r.loss) for r in records] == [(0, 0.0), (0, 0.3), (2, 0.0), (2, 0.3)]
    assert len(fake_sim.calls) == 4  # lossless first, then the 3 other cells
    assert fake_sim.calls[0] == SimConfig(seed=4, loss=0.0, kills=(), record_trace=True)
    assert all(c.seed == 4 and c.record_trace for c in fake_sim.calls)
    lossless_steps = records[0].steps
    expected = failure_schedule(_spec(), 4, 2, lossless_steps)
    assert records[2].kills == records[3].kills == expected
    assert [c.kills for c in fake_sim.calls[1:]] == [(), expected, expected]
    assert all(not r.trace for r in fake_sim.results)  # dropped after validation
    for r in records:
        assert r.violations == (1 if r.loss > 0 else 0)
        assert len(r.violation_messages) == r.violations
    assert records[1].violation_messages == ("[fake-rule] step 0: lossy",)


def test_run_grid_serial_order_and_count(fake_sim: _FakeSim) -> None:
    grid = run_grid("toy.json", [0.5, 0.0], [1, 0], [3, 1], workers=1, progress=False)
    assert grid.mission == "toy"
    assert grid.seeds == (3, 1)
    assert [(r.seed, r.failures, r.loss) for r in grid.records] == [
        (seed, f, loss) for seed in (3, 1) for f in (1, 0) for loss in (0.5, 0.0)
    ]
    assert grid.wall_s > 0
    assert grid.runs_per_s > 0


def test_the_strategy_asked_else_the_missions_else_plan() -> None:
    spec = _spec()
    assert strategy_of(spec.strategy) == "plan"
    assert strategy_of(spec.strategy, "paper") == "paper"
    paper = MissionSpec(spec.name, spec.tasks, spec.team, strategy="paper")
    assert strategy_of(paper.strategy) == "paper" and strategy_of(paper.strategy, "plan") == "plan"
    with pytest.raises(ValueError, match="use one of plan, paper"):
        strategy_of(spec.strategy, "greedy")


def test_every_run_gets_the_strategys_planners(fake_sim: _FakeSim) -> None:
    grid = run_grid("toy.json", [0.0, 0.3], [0, 1], [0], workers=1, progress=False)
    assert grid.strategy == "plan" and len(fake_sim.planners) == 4
    assert all(callable(p) for p in fake_sim.planners)
    fake_sim.planners.clear()
    grid = run_grid(
        "toy.json", [0.0, 0.3], [0, 1], [0], workers=1, progress=False, strategy="paper"
    )
    assert grid.strategy == "paper" and fake_sim.planners == [None] * 4


@pytest.mark.parametrize(
    ("losses", "failures", "seeds"),
    [([], [0], 2), ([0.0], [], 2), ([0.0], [0], 0), ([0.1, 0.1], [0], 2), ([1.5], [0], 2)],
)
def test_run_grid_rejects_bad_grids(losses: list[float], failures: list[int], seeds: int) -> None:
    with pytest.raises(ValueError):
        run_grid("toy.json", losses, failures, seeds, workers=1, progress=False)


# --- the real thing --------------------------------------------------------------------


def test_tiny_real_grid(tmp_path: Path) -> None:
    """2 seeds x loss {0, 0.3} x failures {0, 1} on construction-9, in 2 processes."""
    grid = run_grid(str(MISSION_9), [0.0, 0.3], [0, 1], 2, workers=2, progress=False)
    assert [(r.seed, r.failures, r.loss) for r in grid.records] == [
        (seed, f, loss) for seed in (0, 1) for f in (0, 1) for loss in (0.0, 0.3)
    ]
    assert all(r.violations == 0 for r in grid.records), [
        m for r in grid.records for m in r.violation_messages
    ]
    assert all(r.completed for r in grid.records if r.loss == 0.0 and r.failures == 0)
    for r in grid.records:
        lossless = next(b for b in grid.records if (b.seed, b.loss, b.failures) == (r.seed, 0.0, 0))
        assert len(r.kills) == r.failures
        assert all(1 <= step <= max(1, lossless.steps // 2) for _, step in r.kills)

    # Parallel and in-process runs give the same records, in the same order.
    serial = run_grid(str(MISSION_9), [0.0, 0.3], [0, 1], 2, workers=1, progress=False)
    assert serial.records == grid.records

    write_results(grid, tmp_path)
    doc = json.loads((tmp_path / "results.json").read_text())
    assert [s["runs"] for s in doc["settings"]] == [2, 2, 2, 2]
    assert (tmp_path / "steps.png").stat().st_size > 0
    assert (tmp_path / "active_time.png").stat().st_size > 0
