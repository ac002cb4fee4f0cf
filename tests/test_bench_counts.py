"""`mrcf bench counts`: counted runs under cachegrind, differenced per robot-step."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from services.lab.bench.counts import CountsError, parse_cachegrind, per_robot_step, run

SAMPLE = """desc: I1 cache: 65536 B, 64 B, 16-way associative
cmd: python -c ...
events: Ir I1mr ILmr Dr D1mr DLmr Dw D1mw DLmw
fl=(1) x.c
fn=(1) f
3 10 1 1 4 2 1 2 1 0
summary: 1255205827 7221177 137820 378356824 9904823 2267786 188148073 1609070 512585
"""


def test_a_cachegrind_file_gives_its_totals_by_event() -> None:
    totals = parse_cachegrind(SAMPLE)
    assert totals["Ir"] == 1255205827 and totals["D1mw"] == 1609070 and len(totals) == 9
    with pytest.raises(CountsError):
        parse_cachegrind("events: Ir\n")  # no summary


def test_the_longer_run_minus_the_shorter_is_counted_per_robot_step() -> None:
    names = ("Ir", "D1mr", "D1mw", "DLmr", "DLmw")
    short = {"robots": 10, "tasks": 50, "steps": 2, "totals": dict.fromkeys(names, 1000)}
    long = {"robots": 10, "tasks": 50, "steps": 6, "totals": dict.fromkeys(names, 9000)}
    row = per_robot_step(short, long)
    assert row["steps_counted"] == 4
    assert row["instructions"] == 200.0  # 8000 / (10 robots x 4 steps)
    assert row["d1_misses"] == 400.0 and row["ll_misses"] == 400.0  # reads + writes
    with pytest.raises(CountsError):
        per_robot_step(long, short)


def test_run_counts_both_series_under_valgrind(tmp_path: Path) -> None:
    if shutil.which("valgrind") is None:
        pytest.fail("valgrind is not installed (.ci/run installs it)")
    report = run(tmp_path, steps=3, warmup=1, sizes=[(6, 20)])
    team, control = report["team_series"], report["control_side_by_side"]
    assert team[0]["robots"] == 6 and team[0]["steps_counted"] == 2
    assert control[0]["robots"] == 10  # the control runs whole 10-robot missions
    for row in (*team, *control):
        assert row["instructions"] > 10_000 and row["d1_misses"] > 0
    assert report["fit"] == {}  # one size: no slope
    saved = json.loads((tmp_path / "counts.json").read_text())
    assert saved["team_series"] == team
    assert (tmp_path / "counts.png").stat().st_size > 0


def test_the_counts_bench_refuses_bad_arguments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.devtools.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["bench", "counts", "--steps", "0"])
    assert exc.value.code == 2
    # the shorter run must be shorter: refused before any run starts
    assert main(["bench", "counts", "--out", str(tmp_path), "--steps", "5", "--warmup", "5"]) == 2
    assert "need 0 < warmup < steps" in capsys.readouterr().err


def test_without_valgrind_the_counts_bench_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from services.lab.bench import counts

    monkeypatch.setattr("services.lab.bench.counts.shutil.which", lambda _: None)
    with pytest.raises(CountsError, match="needs valgrind"):
        counts.run(tmp_path, steps=3, warmup=1, sizes=[(6, 20)])
    assert not (tmp_path / "counts.json").exists()
