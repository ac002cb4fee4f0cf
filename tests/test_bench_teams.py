"""`mrcf bench teams`: every run validated, and clear errors for bad arguments."""

from __future__ import annotations

import pytest


def test_the_teams_bench_runs_and_validates_every_run() -> None:
    from services.lab.bench.teams import cell

    row = cell(robots=12, loss=0.3, seeds=2)
    assert row["runs"] == 2 and row["killed"] == 1 and len(row["steps"]) == 2
    assert row["completed"] == 2 and row["violations"] == 0
    assert row["median_steps"] == sum(row["steps"]) / 2


def test_the_teams_bench_refuses_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    from services.devtools.cli import main

    for bad in (["--robots", "30,x"], ["--robots", "5"], ["--loss", "1.5"], ["--seeds", "0"]):
        with pytest.raises(SystemExit) as exc:
            main(["bench", "teams", *bad])
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "comma-separated integers" in err and "at least 10" in err and "[0, 1)" in err
