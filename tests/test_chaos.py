"""`mrcf chaos`: the seeded fault campaign.

1. The schedule is a pure function of its seed: the same seed gives the same schedule,
   2-4 faults of distinct kinds (so at most one robot killed), robot faults on distinct
   robots of the team, times inside the window and MIN_GAP_S apart, parameters in their
   ranges; `--kinds` and `--count` narrow it; unknown kinds are refused.
2. recovery, back_at and lost_items measure what the module rules say, on hand-made
   samples and a hand-made trace directory; the report shows whether paused robots came
   back.
3. End to end (real processes): `mrcf chaos --runs 1` with a robot kill and a commander
   kill starts a fresh deployment, applies both faults, runs the fault-free baseline of
   the same seed, writes chaos.json (every field) and chaos.md, has checked each run's
   trace (the same verdict as `mrcf trace check` on that directory), and leaves no
   process behind.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import psutil
import pytest

from services.devtools.chaos import (
    DELAY_MS,
    DROP_RATE,
    INFRA,
    KINDS,
    MIN_GAP_S,
    PARTITION_S,
    RULE_S,
    STOP_S,
    Fault,
    Sample,
    back_at,
    lost_items,
    make_schedule,
    parse_count,
    recovery,
    render_markdown,
    summarize,
    summary_lines,
)
from services.devtools.chaos.losses import copy_faults
from services.devtools.testbed import ROOT

TEAM = [f"r{i}" for i in range(1, 10)]
WINDOW = (2.5, 15.0)


# --------------------------------------------------------------------------- schedules


def test_the_same_seed_gives_the_same_schedule() -> None:
    for seed in range(50):
        assert make_schedule(seed, TEAM, WINDOW) == make_schedule(seed, list(TEAM), WINDOW)
    schedules = {make_schedule(seed, TEAM, WINDOW) for seed in range(50)}
    assert len(schedules) == 50  # the seed matters


def test_schedules_keep_their_rules() -> None:
    seen: set[str] = set()
    for seed in range(200):
        faults = make_schedule(seed, TEAM, WINDOW)
        kinds = [f.kind for f in faults]
        seen |= set(kinds)
        assert 2 <= len(faults) <= 4
        assert len(set(kinds)) == len(kinds)  # distinct kinds: at most one robot killed
        robots = [f.target for f in faults if f.kind in ("robot_kill", "robot_stop", "partition")]
        assert len(set(robots)) == len(robots) and set(robots) <= set(TEAM)
        times = [f.at_s for f in faults]
        assert times == sorted(times)
        assert all(WINDOW[0] - 0.05 <= t <= WINDOW[1] + 0.05 for t in times), times
        assert all(b - a >= MIN_GAP_S - 0.1 for a, b in itertools.pairwise(times))
        for f in faults:
            if f.kind == "robot_stop":
                assert f.duration_s is not None and STOP_S[0] <= f.duration_s <= STOP_S[1]
            elif f.kind == "partition":
                assert f.duration_s == PARTITION_S
            elif f.kind == "drop":
                assert f.rate is not None and DROP_RATE[0] <= f.rate <= DROP_RATE[1]
                assert f.duration_s is not None and RULE_S[0] <= f.duration_s <= RULE_S[1]
                assert f.target == "*"
            elif f.kind == "delay":
                assert f.ms is not None and DELAY_MS[0] <= f.ms <= DELAY_MS[1]
            elif f.kind in INFRA:
                assert f.target == INFRA[f.kind] and f.duration_s is None
    assert seen == set(KINDS)


def test_kinds_and_count_narrow_the_schedule() -> None:
    for seed in range(30):
        faults = make_schedule(seed, TEAM, WINDOW, kinds=["robot_kill", "drop"], count=(2, 2))
        assert sorted(f.kind for f in faults) == ["drop", "robot_kill"]
        one = make_schedule(seed, TEAM, WINDOW, kinds=["world_kill"], count=(2, 4))
        assert [f.kind for f in one] == ["world_kill"]  # capped at the kinds available
    with pytest.raises(ValueError, match="unknown fault kinds"):
        make_schedule(1, TEAM, WINDOW, kinds=["meteor"])
    with pytest.raises(ValueError):
        make_schedule(1, TEAM, WINDOW, count=(3, 2))
    assert parse_count("3") == (3, 3) and parse_count("2-4") == (2, 4)
    with pytest.raises(ValueError):
        parse_count("four")


# --------------------------------------------------------------------------- measures


def sample(
    t: float,
    steps: int | None,
    achieved: int | None = 0,
    state: str | None = "running",
    commander: int | None = 100,
    up: bool = True,
) -> Sample:
    return Sample(
        t=t,
        status=200 if state else None,
        state=state,
        steps=steps,
        achieved=achieved,
        reason="",
        pids={"commander": commander, "router": 1, "world": 2, "faults": 3},
        up={"commander": up, "router": True, "world": True, "faults": True},
    )


def test_recovery_of_an_infrastructure_kill_needs_the_service_back_and_progress() -> None:
    kill = {"kind": "commander_kill", "applied_at_s": 5.0, "ended_at_s": 5.0, "old_pid": 100}
    samples = [
        sample(4.5, 45),
        sample(5.2, None, None, None, 100, False),
        sample(6.0, None, None, None, None, False),
        sample(8.0, None, None, None, 200, False),  # restarted, not answering yet
        sample(9.0, 45, 1, "running", 200),  # answering, the world step not beyond 45 yet
        sample(9.5, 95, 2, "running", 200),
    ]
    assert recovery(kill, samples) == (4.5, "commander back after 4.0 s")
    assert recovery(kill, samples[:4])[0] is None  # never back
    assert recovery(kill, samples[:5])[1].startswith("not recovered: commander back")


def test_recovery_of_a_robot_fault_is_a_task_achieved_after_its_end() -> None:
    stop = {"kind": "robot_stop", "applied_at_s": 3.0, "ended_at_s": 10.0}
    samples = [sample(2.0, 20, 1), sample(9.9, 99, 3), sample(11.0, 110, 3), sample(12.5, 125, 4)]
    assert recovery(stop, samples) == (2.5, "a task achieved")
    assert recovery(stop, samples[:3]) == (None, "not recovered: no task achieved after the fault")
    ended = [sample(2.0, 20, 1), sample(8.0, 80, 16, "completed")]
    assert recovery(stop, ended) == (None, "mission ended during the fault")
    assert recovery({"kind": "drop", "applied_at_s": None, "ended_at_s": None}, samples)[0] is None


def test_a_paused_robot_is_back_once_alive_and_stepping_after_its_sigcont() -> None:
    def seen(t: float, alive: bool, step: int | None, answered: float | None = None) -> Sample:
        at = t + 0.1 if answered is None else answered
        return replace(sample(t, int(t * 10)), robots={"r2": (alive, step)}, robots_t=at)

    samples = [
        seen(19.0, True, 44),  # before the SIGCONT: not counted
        seen(20.1, False, 44),  # resumed, its session not back yet
        seen(20.4, True, 44),  # its token back, its last state from before the pause
        seen(20.7, True, 206, answered=21.5),  # stepping again; the answer came at 21.5
        seen(21.6, True, 215),
    ]
    assert back_at("r2", 20.0, 0.1, samples) == 21.5
    assert back_at("r2", 20.0, 0.1, samples[:3]) is None  # holding, or rejoining: no state
    assert back_at("r3", 20.0, 0.1, samples) is None


def test_lost_items_compare_the_traces_with_the_commanders_log(tmp_path: Path) -> None:
    world = [
        {"ev": "work", "step": 3, "task": "a", "robots": ["r1"], "counted": ["r1"], "progress": 1},
        {"ev": "achieved", "step": 3, "task": "a"},
        {"ev": "achieved", "step": 9, "task": "b"},
        {"ev": "kill", "step": 10, "robot": "r2"},
        {"ev": "kill", "step": 11, "robot": "r3"},
    ]  # fmt: skip
    (tmp_path / "world.jsonl").write_text("".join(json.dumps(e) + "\n" for e in world))
    role = {"ev": "role", "op": "begin", "robot": "r1", "role": "leader", "step": 1, "task": "a"}
    (tmp_path / "r1.jsonl").write_text(json.dumps(role) + "\n" + '{"ev": "role", "st')

    def ev(kind: str, **data: Any) -> dict[str, Any]:
        return {"seq": 1, "ts": 0.0, "kind": kind, "data": data}

    log = [
        ev("work", source="world", task="a"),
        ev("achieved", source="world", task="a"),
        ev("kill", source="world", robot="r2"),
        ev("kill", source="world", robot="r3"),
        ev("role", source="r1"),
    ]
    processes: dict[str, dict[str, Any]] = {
        "r2": {"state": "exited", "returncode": -9},
        "r3": {"state": "running"},
    }
    lost = lost_items(tmp_path, log, ["r1", "r2", "r3"], {"r2"}, processes)
    assert [(x["kind"], x.get("task") or x.get("robot")) for x in lost] == [
        ("achieved_event", "b"),
        ("robot", "r3"),  # the world marked r3 dead, nobody killed it
    ]
    lost = lost_items(tmp_path, None, ["r1", "r2", "r3"], {"r2"}, {"r3": {"state": "exited"}})
    assert [x["kind"] for x in lost] == ["event_log", "robot", "robot_process"]
    # r3 paused past its lease and back as a fresh member: nothing lost
    back = [*world, {"ev": "revive", "step": 40, "robot": "r3", "incarnation": 1}]
    (tmp_path / "world.jsonl").write_text("".join(json.dumps(e) + "\n" for e in back))
    lost = lost_items(tmp_path, None, ["r1", "r2", "r3"], {"r2"}, processes)
    assert [x["kind"] for x in lost] == ["event_log"]


def test_a_recorders_copy_must_be_its_sources_trace_in_order_and_whole() -> None:
    a, b, c = ({"ev": "role", "step": i} for i in range(3))
    own = {"r1": [a, b, c], "r2": [a, b, c], "r3": [a, b], "r4": [a, b, c], "world": [a]}
    later: dict[str, Any] = {"ev": "later"}
    copies = {"r1": [a, b, c, later], "r2": [a, c], "r3": [a], "r4": [a, b]}
    faults = copy_faults(own, copies, killed={"r4"})
    assert [(f["robot"], f["detail"].split(": ")[1]) for f in faults] == [
        ("r2", "the recorder's copy is not what it wrote (order or doubles)"),
        ("r3", "the recorder holds 1 of its 2 events"),
        ("world", "the recorder holds 0 of its 1 events"),
    ]  # r1's copy went on past the read; r4 was killed before it could send its last


def test_summary_and_markdown_of_runs() -> None:
    fault = Fault("robot_kill", "r7", 5.0).to_json()
    run: dict[str, Any] = {
        "seed": 1,
        "faults": [fault | {"applied_at_s": 5.0, "recovery_s": 2.0, "recovery": "x",
                            "method": "m", "error": None}],
        "completed": True, "state": "completed", "reason": "", "violations": [],
        "steps": 250, "recovery_s": {"robot_kill": 2.0}, "lost": [], "mission_id": "m-1",
        "trace_checked": True, "baseline_steps": 220, "baseline_completed": True,
    }  # fmt: skip
    stuck = run | {
        "seed": 2, "completed": False, "state": "running", "reason": "no terminal state",
        "steps": 400, "lost": [{"kind": "robot", "detail": "r3: marked dead"}],
        "violations": [{"rule": "complete", "message": "step 400: mission not complete"}],
        "faults": [fault | {"applied_at_s": 5.0, "recovery_s": None, "recovery": "not",
                            "method": "m", "error": None}],
    }  # fmt: skip
    summary = summarize([run, stuck])
    assert summary["completed"] == 1 and summary["zero_violations"] == 1
    assert summary["recovery_s"]["robot_kill"] == {
        "faults": 2, "recovered": 1, "median_s": 2.0, "worst_s": 2.0,
        "runs_completed": 1, "runs_clean": 1,
    }  # fmt: skip
    assert summary["steps_with_faults_median"] == 250 and summary["steps_baseline_median"] == 220
    md = render_markdown([run, stuck], summary)
    assert "## Seed 2: NOT completed" in md and "r3: marked dead" in md
    assert "| robot_kill | 2 | 1 | 2.0 | 2.0 | 1 | 1 |" in md


def test_the_report_says_whether_paused_robots_came_back() -> None:
    stop = Fault("robot_stop", "r2", 4.4, 15.2).to_json() | {
        "applied_at_s": 4.4, "ended_at_s": 16.5, "recovery_s": None, "recovery": "x",
        "method": "m", "error": None,
    }  # fmt: skip
    back = stop | {"resumed_after_mission": True, "came_back": True, "back_after_resume_s": 1.2}
    gone = stop | {
        "resumed_after_mission": True, "came_back": False, "back_after_resume_s": None,
        "back": "NOT back 20.1 s after its SIGCONT at 16.5 s (after the mission's end)",
    }  # fmt: skip
    base: dict[str, Any] = {
        "completed": True, "state": "completed", "reason": "", "violations": [], "steps": 150,
        "recovery_s": {}, "lost": [], "mission_id": "m", "trace_checked": True,
    }  # fmt: skip
    not_back = {"kind": "robot", "robot": "r2", "detail": "r2: paused at 4.4 s, NOT back"}
    runs = [base | {"seed": 1, "faults": [back]}, base | {"seed": 2, "faults": [gone]}]
    runs[1]["lost"] = [not_back]
    summary = summarize(runs)
    assert summary["paused"] == {
        "robots": 2, "came_back": 1, "resumed_after_mission": 2, "came_back_after_mission": 1,
        "back_after_resume_median_s": 1.2, "back_after_resume_worst_s": 1.2,
    }  # fmt: skip
    assert summary["recovery_s"]["robot_stop"]["runs_clean"] == 1  # not back is lost
    md = render_markdown(runs, summary)
    assert "| yes, 1.2 s (resumed after the mission) |" in md
    assert "| NOT back 20.1 s after its SIGCONT at 16.5 s (after the mission's end) |" in md
    assert "r2: paused at 4.4 s, NOT back" in md
    assert any(line.startswith("paused robots    1 of 2 back") for line in summary_lines(summary))


# --------------------------------------------------------------------------- end to end


def leftovers(root: Path) -> list[int]:
    """Processes whose command line or MRCF_DATA_DIR points under `root`."""
    found = []
    for p in psutil.process_iter(["pid", "cmdline"]):
        try:
            cmdline = " ".join(p.info["cmdline"] or [])
            data = p.environ().get("MRCF_DATA_DIR", "")
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
        if str(root) in cmdline or data.startswith(str(root)):
            found.append(p.pid)
    return found


def test_a_campaign_run_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "chaos"
    argv = [
        sys.executable, "-m", "services.devtools.cli", "chaos", "--runs", "1", "--seed", "11",
        "--kinds", "robot_kill,commander_kill", "--count", "2", "--out", str(out),
        "--timeout-s", "90",
    ]  # fmt: skip
    try:
        done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=240)
    finally:
        left = leftovers(tmp_path)
        for pid in left:
            psutil.Process(pid).kill()
    assert not left, f"processes left behind: {left}"
    assert done.returncode in (0, 1), done.stdout + done.stderr
    assert "completed        1 of 1" in done.stdout, done.stdout + done.stderr

    report = json.loads((out / "chaos.json").read_text())
    (run,) = report["runs"]
    for key in ("seed", "faults", "completed", "violations", "steps", "recovery_s", "lost"):
        assert key in run, key
    assert run["seed"] == 11
    assert sorted(f["kind"] for f in run["faults"]) == ["commander_kill", "robot_kill"]
    for f in run["faults"]:
        assert {"kind", "target", "at_s"} <= set(f)
        assert f["error"] is None and f["applied_at_s"] is not None, f
    assert set(run["recovery_s"]) == {"commander_kill", "robot_kill"}
    assert run["completed"] is True, run["reason"]  # robots finish whatever the commander does
    assert run["leftovers"] == [] and run["baseline"]["leftovers"] == []
    assert isinstance(run["lost"], list)
    assert isinstance(run["baseline_steps"], int) and run["baseline"]["completed"] is True
    assert isinstance(run["steps"], int)

    # The campaign checked the trace; `mrcf trace check` on that directory agrees.
    assert run["trace_checked"] is True and run["baseline"]["trace_checked"] is True
    trace = Path(run["trace_dir"])
    assert (trace / "world.jsonl").exists()
    check = subprocess.run(
        [sys.executable, "-m", "services.devtools.cli", "trace", "check", str(trace), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert check.returncode == (1 if run["violations"] else 0), check.stdout + check.stderr
    verdict = json.loads(check.stdout)
    assert verdict["violations"] == run["violations"]
    assert verdict["steps"] == run["steps"] and verdict["mission"] == run["mission_id"]

    md = (out / "chaos.md").read_text()
    assert "## Seed 11" in md and "## Summary" in md and "commander_kill" in md
    assert report["summary"]["runs"] == 1
