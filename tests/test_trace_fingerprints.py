"""The simulator's traces are byte-identical to the recorded fingerprints
(tests/fingerprints.py says which runs and how to re-record them)."""

from __future__ import annotations

import json

import pytest

from tests.fingerprints import RECORDED, RUNS, fingerprint

_RECORDED: dict[str, str] = json.loads(RECORDED.read_text())


def test_every_run_is_recorded() -> None:
    assert sorted(_RECORDED) == sorted(RUNS)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_trace_unchanged(name: str) -> None:
    assert fingerprint(name) == _RECORDED[name]
