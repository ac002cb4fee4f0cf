"""`mrcf bench mission` run as a program, and the suite's generated missions
(services/lab/bench/mission_suite.py): valid, robust to one failure, deterministic."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.lab.bench.mission_ref import check_mission_schedule, open_loop_steps
from services.lab.bench.mission_suite import (
    SIZES,
    _kill_choice,
    generate_mission,
    reference,
    run_once,
)
from services.protocol.mission import parse_mission, staffable_after_failures

ROOT = Path(__file__).resolve().parents[1]
KEYS = {"mission", "steps", "reference", "lower_bound", "ratio", "valid", "strategy"}


@pytest.mark.parametrize("strategy", ["plan", "paper"])
def test_bench_mission_json_prints_exactly_the_keys(strategy: str) -> None:
    cmd = [
        sys.executable,
        "-m",
        "services.devtools.cli",
        "bench",
        "mission",
        "--mission",
        "missions/construction-9.json",
        "--seeds",
        "1",
        "--time-limit",
        "2",
        "--strategy",
        strategy,
        "--json",
    ]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert set(res) == KEYS
    assert res["strategy"] == strategy and res["valid"] is True
    assert res["lower_bound"] <= res["reference"] <= res["steps"]
    assert res["ratio"] == round(res["steps"] / res["reference"], 4)


def test_bench_mission_rejects_a_missing_file() -> None:
    cmd = [sys.executable, "-m", "services.devtools.cli", "bench", "mission"]
    out = subprocess.run(
        [*cmd, "--mission", "missions/nope.json", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "not found" in out.stderr


@pytest.mark.parametrize(("seed", "size"), list(enumerate(SIZES, 1)))
def test_generated_missions_are_valid_robust_and_deterministic(
    seed: int, size: tuple[int, int]
) -> None:
    a = generate_mission(seed, *size)
    assert a == generate_mission(seed, *size)
    spec = parse_mission(a).to_spec()
    assert (len(spec.tasks), len(spec.team)) == size
    assert staffable_after_failures(spec, 1) == []
    assert all(1 <= t.reqno <= 4 for t in spec.tasks)


def test_generated_missions_differ_by_seed_and_mix_the_features() -> None:
    missions = [parse_mission(generate_mission(s, *SIZES[-1])).to_spec() for s in (1, 2)]
    assert missions[0].tasks != missions[1].tasks
    tasks = [t for m in missions for t in m.tasks]
    assert any(t.jointcap for t in tasks) and any(t.soft_deps for t in tasks)
    assert any(t.hard_deps for t in tasks) and {t.reqno for t in tasks} >= {1, 2, 3}
    assert len({r.speed for m in missions for r in m.team}) > 1
    # a random size from the seed alone, within the suite's bounds
    m = parse_mission(generate_mission(7)).to_spec()
    assert 5 <= len(m.tasks) <= 40 and 3 <= len(m.team) <= 12


def test_a_small_generated_mission_end_to_end() -> None:
    spec = parse_mission(generate_mission(1, *SIZES[0])).to_spec()
    ref = reference(spec, 2.0)
    assert check_mission_schedule(spec, ref) == []
    assert open_loop_steps(spec, ref) >= ref.makespan - 1e-9
    for strategy in ("plan", "paper"):
        row, trace = run_once(spec, strategy, 0)
        assert row["valid"], row
        assert row["steps"] >= ref.lower_bound
        robot, k = _kill_choice(spec, trace, row["steps"])
        assert k == max(1, row["steps"] // 3) and robot in {r.id for r in spec.team}
        assert _kill_choice(spec, trace, row["steps"]) == (robot, k)


def test_scale_measures_the_plan_strategy_beside_paper() -> None:
    from services.lab.bench.scale import measure

    rows = {s: measure(robots=6, tasks=20, steps=5, strategy=s) for s in ("plan", "paper")}
    for s, row in rows.items():
        assert row["strategy"] == s and row["steps"] == 5
        assert row["us_per_robot_step"] > 0 and row["setup_s"] >= 0
