"""`mrcf bench online` (services/lab/bench/online/): the stream generator's contract, the
central planner's and the dispatcher's executions checked by the mission semantics, and
the command run as a program on a tiny stream."""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from services.lab.bench.online.central import run_central
from services.lab.bench.online.check import check_log
from services.lab.bench.online.dispatcher import run_dispatcher
from services.lab.bench.online.run import KEYS, run_stream
from services.lab.bench.online.streams import DEADLINE_SHARE, Stream, generate_stream
from services.protocol.trace import Event

ROOT = Path(__file__).resolve().parents[1]


def test_the_same_seed_gives_the_same_stream_and_another_seed_another() -> None:
    a, b = generate_stream(3, 8), generate_stream(3, 8)
    assert a == b
    assert generate_stream(4, 8).mission.tasks != a.mission.tasks


def test_arrivals_are_poisson_at_the_rate_asked() -> None:
    duration, rate = 300, 8.0
    counts = [len(generate_stream(s, rate, duration).mission.tasks) for s in range(40)]
    expected = 1 + rate * duration / 100  # the task at step 0, then the process
    # the mean of 40 Poisson counts: its standard error is sqrt(24 / 40) ~ 0.8
    assert abs(statistics.mean(counts) - expected) < 3.0
    assert statistics.pvariance(counts) == pytest.approx(expected, rel=0.5)


def _streams() -> list[Stream]:
    return [generate_stream(s, r) for s in range(10) for r in (4.0, 12.0)]


def test_releases_are_ordered_and_dependencies_point_to_earlier_releases() -> None:
    for st in _streams():
        tasks = st.mission.tasks
        releases = [t.release for t in tasks]
        assert releases == sorted(releases) and releases[0] == 0
        assert max(releases) < st.duration
        by_id = {t.id: t for t in tasks}
        for t in tasks:
            for d in t.hard_deps:
                assert by_id[d].release < t.release
                assert tasks.index(by_id[d]) < tasks.index(t)


def test_deadline_share_and_slack() -> None:
    tasks = [t for st in _streams() for t in st.mission.tasks]
    dated = [t for t in tasks if t.deadline is not None]
    assert abs(len(dated) / len(tasks) - DEADLINE_SHARE) < 0.08
    assert all(t.deadline is not None and t.deadline > t.release for t in dated)
    assert any(t.hard_deps for t in tasks) and any(t.reqno > 1 for t in tasks)


def test_every_task_stays_staffable_and_the_team_changes_at_release_steps() -> None:
    for st in _streams():
        (joiner, join_at), (retiree, retire_at) = st.joins[0], st.retires[0]
        releases = {t.release for t in st.mission.tasks}
        assert join_at in releases and retire_at in releases and join_at <= retire_at
        staying = [r for r in st.mission.team if r.id != retiree]
        assert joiner.id not in {r.id for r in st.mission.team}
        for t in st.mission.tasks:
            assert sum(r.can_do(t) for r in staying) >= t.reqno


def _flows_ok(st: Stream, achieved_at: dict[str, int], log: list[Event]) -> None:
    assert check_log(st.mission.tasks, st.robots, log) == []
    assert sorted(achieved_at) == sorted(t.id for t in st.mission.tasks)
    for t in st.mission.tasks:
        assert achieved_at[t.id] >= t.release + t.work - 1


@pytest.mark.parametrize("seed", [0, 1])
def test_central_executes_a_valid_schedule(seed: int) -> None:
    st = generate_stream(seed, 10.0, 120)
    run = run_central(st, 3000)
    _flows_ok(st, run.achieved_at, run.log)
    assert run.messages == 0


@pytest.mark.parametrize(("seed", "loss"), [(0, 0.0), (1, 0.3)])
def test_dispatcher_executes_a_valid_schedule_under_loss(seed: int, loss: float) -> None:
    st = generate_stream(seed, 10.0, 120)
    run = run_dispatcher(st, loss, seed, 3000)
    _flows_ok(st, run.achieved_at, run.log)
    # at least a bid request, a bid, an award, an ack and a report per robot needed
    assert run.messages >= 5 * sum(t.reqno for t in st.mission.tasks)
    again = run_dispatcher(st, loss, seed, 3000)
    assert again.achieved_at == run.achieved_at and again.messages == run.messages


def test_the_check_catches_broken_logs() -> None:
    st = generate_stream(0, 10.0, 120)
    run = run_central(st, 3000)
    first = next(e for e in run.log if e["ev"] == "work" and e["progress"] == 1)
    early = dict(first) | {"step": -1}
    assert any("before its release" in p for p in check_log(st.mission.tasks, st.robots, [early]))
    task = next(t for t in st.mission.tasks if t.id == first["task"])
    alone = dict(first) | {"counted": []}
    assert any(f"needs {task.reqno}" in p for p in check_log(st.mission.tasks, st.robots, [alone]))
    dep = next(t for t in st.mission.tasks if t.hard_deps)
    work = {"ev": "work", "step": dep.release + 1, "task": dep.id, "progress": 1}
    work |= {"robots": [], "counted": []}
    assert any("hard dependency" in p for p in check_log(st.mission.tasks, st.robots, [work]))
    twice = [
        {"ev": "start", "step": 0, "robots": ["r1"]},
        {"ev": "work", "step": 5, "task": "t0", "robots": ["r1"], "counted": [], "progress": 0},
        {"ev": "work", "step": 5, "task": "t1", "robots": ["r1"], "counted": [], "progress": 0},
    ]
    assert any("both" in p for p in check_log(st.mission.tasks, st.robots, twice))


def test_every_system_runs_a_small_stream_to_completion() -> None:
    records = run_stream(2, 8.0, 80, (0.0,))
    assert sorted(r["system"] for r in records) == ["central", "dispatcher", "paper", "plan"]
    for r in records:
        assert r["problems"] == [] and r["completed"] == r["tasks"], r
        assert all(f >= 1 for f in r["flows"])


def test_the_same_seed_gives_the_same_numbers() -> None:
    assert run_stream(1, 10.0, 60, (0.3,)) == run_stream(1, 10.0, 60, (0.3,))


def test_bench_online_writes_its_files(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "services.devtools.cli", "bench", "online", "--out"]
    args = ["--seeds", "1", "--rates", "6", "--loss", "0.3", "--duration", "60"]
    out = subprocess.run(
        [*cmd, str(tmp_path), *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    rows = json.loads((tmp_path / "online.json").read_text())["rows"]
    assert [r["system"] for r in rows] == ["plan", "paper", "central", "dispatcher"]
    for r in rows:
        assert tuple(r) == KEYS
        assert r["valid"] is True and r["rate"] == 6 and r["loss"] == 0.3
        assert r["completed"] == r["tasks"] > 0
        assert r["mean_flow"] <= r["p95_flow"] or math.isclose(r["mean_flow"], r["p95_flow"])
    central = next(r for r in rows if r["system"] == "central")
    assert central["messages_per_task"] == 0
    assert all(r["messages_per_task"] > 0 for r in rows if r["system"] != "central")
    table = (tmp_path / "online.md").read_text()
    assert table.count("\n| ") == 1 + len(rows) and table in out.stdout
    assert (tmp_path / "online.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("flag", "value"), [("--rates", "0"), ("--loss", "1"), ("--seeds", "x"), ("--rates", "a,")]
)
def test_a_bad_flag_is_a_one_line_error(tmp_path: Path, flag: str, value: str) -> None:
    cmd = [sys.executable, "-m", "services.devtools.cli", "bench", "online"]
    out = subprocess.run(
        [*cmd, "--out", str(tmp_path), flag, value],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("mrcf bench online: error: ")
