"""Golden-transcript scenarios: every tests/scenarios/*.txt must replay exactly.

Regenerate after an intended behaviour change with
`MRCF_UPDATE_GOLDEN=1 .venv/bin/pytest tests/test_scenarios.py` and review the diff.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.scenario import run_script

SCRIPTS = sorted((Path(__file__).parent / "scenarios").glob("*.txt"))


def test_there_are_scenarios() -> None:
    assert len(SCRIPTS) >= 4


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_scenario(script: Path) -> None:
    expected, actual = run_script(script)
    assert actual == expected
