"""The `mrcf` command as a user runs it: real processes, readable errors, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "construction-9.json"


def mrcf(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.devtools.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_validate_ok() -> None:
    proc = mrcf("validate", str(MISSION))
    assert proc.returncode == 0
    assert proc.stdout.strip() == "ok"


def test_validate_reports_errors_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "cycle.json"
    bad.write_text(
        json.dumps(
            {
                "name": "bad",
                "tasks": [
                    {
                        "id": "a",
                        "kind": "k",
                        "reqcap": [],
                        "reqno": 1,
                        "location": [0, 0],
                        "work": 1,
                        "hard_deps": ["b"],
                    },
                    {
                        "id": "b",
                        "kind": "k",
                        "reqcap": [],
                        "reqno": 0,
                        "location": [0, 0],
                        "work": 1,
                        "hard_deps": ["a"],
                    },
                ],
            }
        )
    )
    proc = mrcf("validate", str(bad))
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert "cycle" in proc.stderr and "'b'" in proc.stderr
    assert "reqno" in proc.stderr


def test_validate_missing_and_not_json(tmp_path: Path) -> None:
    proc = mrcf("validate", str(tmp_path / "nope.json"))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "nope.json" in proc.stderr
    garbage = tmp_path / "garbage.json"
    garbage.write_text("{ not json")
    proc = mrcf("validate", str(garbage))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "line 1" in proc.stderr


def test_sim_prints_summary_and_validates() -> None:
    proc = mrcf(
        "sim",
        "--mission",
        str(MISSION),
        "--seed",
        "3",
        "--loss",
        "0.3",
        "--kill",
        "r7@40",
        "--malfunction",
        "r4@30",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["completed"] is True
    assert out["violations"] == []
    assert out["steps"] > 0 and out["messages"] > 0 and out["active_time"] > 0
    assert out["kills"] == ["r7@40"] and out["malfunctions"] == ["r4@30"]


def test_sim_human_output_and_trace(tmp_path: Path) -> None:
    trace = tmp_path / "t.jsonl"
    proc = mrcf("sim", "--mission", str(MISSION), "--seed", "1", "--trace", str(trace))
    assert proc.returncode == 0, proc.stderr
    for word in ("steps", "active time", "messages", "warnings", "violations   0"):
        assert word in proc.stdout
    first = json.loads(trace.read_text().splitlines()[0])
    assert first["ev"] == "start" and first["mission"] == "construction-9"


def test_sim_bad_kill_spec_is_a_usage_error() -> None:
    proc = mrcf("sim", "--mission", str(MISSION), "--kill", "r7")
    assert proc.returncode == 2
    assert "ID@STEP" in proc.stderr and "Traceback" not in proc.stderr
    proc = mrcf("sim", "--mission", str(MISSION), "--kill", "zz@3")
    assert proc.returncode == 2
    assert "unknown robot 'zz'" in proc.stderr


# ---------------------------------------------------------------- the strategy switch


def test_sim_strategy_paper_is_run_sim_with_no_planner_byte_for_byte(tmp_path: Path) -> None:
    from robot_agent.sim.runner import SimConfig, run_sim
    from services.protocol.mission import load_mission
    from services.protocol.trace import dumps

    trace = tmp_path / "paper.jsonl"
    args = ("--seed", "4", "--loss", "0.3", "--kill", "r6@30", "--trace", str(trace))
    proc = mrcf("sim", "--mission", str(MISSION), "--strategy", "paper", *args, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["strategy"] == "paper"
    spec = load_mission(MISSION).to_spec()
    config = SimConfig(seed=4, loss=0.3, kills=(("r6", 30),), record_poses=True)
    assert trace.read_text() == dumps(run_sim(spec, config).trace)


def test_sim_runs_plan_by_default_and_names_it() -> None:
    proc = mrcf("sim", "--mission", str(MISSION), "--seed", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["strategy"] == "plan" and out["completed"] and out["violations"] == []
    proc = mrcf(
        "sim", "--mission", str(MISSION), "--seed", "2", "--loss", "0.3", "--strategy", "plan"
    )
    assert proc.returncode == 0, proc.stderr
    assert "strategy     plan" in proc.stdout and "violations   0" in proc.stdout


def test_an_unknown_strategy_is_a_usage_error_naming_the_valid_ones() -> None:
    for command in ("sim", "experiment"):
        proc = mrcf(command, "--mission", str(MISSION), "--out", "x", "--strategy", "greedy")
        assert proc.returncode == 2
        assert "'plan', 'paper'" in proc.stderr and "Traceback" not in proc.stderr


def _with_params(tmp_path: Path, params: dict[str, object]) -> Path:
    doc = json.loads(MISSION.read_text()) | {"params": params}
    path = tmp_path / "m.json"
    path.write_text(json.dumps(doc))
    return path


def test_the_missions_strategy_applies_unless_the_flag_says_otherwise(tmp_path: Path) -> None:
    paper = _with_params(tmp_path, {"strategy": "paper"})
    proc = mrcf("sim", "--mission", str(paper), "--seed", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    by_mission = json.loads(proc.stdout)
    assert by_mission["strategy"] == "paper"
    plain = mrcf("sim", "--mission", str(MISSION), "--seed", "1", "--strategy", "paper", "--json")
    assert json.loads(plain.stdout) == by_mission
    flag = mrcf("sim", "--mission", str(paper), "--seed", "1", "--strategy", "plan", "--json")
    assert json.loads(flag.stdout)["strategy"] == "plan"


def test_a_bad_params_strategy_is_an_invalid_mission(tmp_path: Path) -> None:
    bad = _with_params(tmp_path, {"strategy": "greedy"})
    for proc in (mrcf("validate", str(bad)), mrcf("sim", "--mission", str(bad))):
        assert proc.returncode == 1
        assert "params.strategy: Input should be 'plan' or 'paper'" in proc.stderr


def test_experiment_records_its_strategy(tmp_path: Path) -> None:
    out = tmp_path / "grid"
    proc = mrcf(
        "experiment", "--mission", str(MISSION), "--loss", "0,0.3", "--failures", "0,1",
        "--seeds", "2", "--workers", "1", "--quiet", "--out", str(out), "--strategy", "paper",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "results.json").read_text())["strategy"] == "paper"
    assert "strategy paper" in proc.stdout


def test_status_shows_the_newest_mission() -> None:
    """GET /missions lists the newest first: `mrcf status` shows the one that runs, else the
    newest (it once showed the oldest ended mission after a second upload)."""
    from services.devtools.cli_client import _current

    older = {"id": "a", "state": "completed"}
    newer = {"id": "b", "state": "completed"}
    running = {"id": "c", "state": "running"}
    assert _current([newer, older]) == newer
    assert _current([running, newer, older]) == running
    assert _current([newer, running]) == running
    assert _current([]) is None
