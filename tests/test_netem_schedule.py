"""Schedule files are validated at start with errors that name the file, entry and field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from netem.schedule import ScheduleError, load_schedule, parse_schedule
from netem.schemas import DropRequest, KillRequest

YAML = """
- at_s: 40
  fault: {type: kill, targets: [r7]}
- at_s: 12.5
  fault: {type: drop, rate: 0.3, targets: ["*"], kinds: [bid, award], duration_s: 20}
"""


def test_yaml_schedule_loads_sorted_by_time(tmp_path: Path) -> None:
    path = tmp_path / "faults.yaml"
    path.write_text(YAML)
    sched = load_schedule(path)
    assert sched.source == str(path)
    assert [(e.index, e.at_s) for e in sched.entries] == [(1, 12.5), (0, 40.0)]
    drop, kill = (e.fault for e in sched.entries)
    assert isinstance(drop, DropRequest) and drop.rate == 0.3 and drop.kinds == ["bid", "award"]
    assert isinstance(kill, KillRequest) and kill.targets == ["r7"]


def test_json_schedule_loads(tmp_path: Path) -> None:
    path = tmp_path / "faults.json"
    path.write_text(
        json.dumps([{"at_s": 0, "fault": {"type": "delay", "ms": 50, "targets": ["r1"]}}])
    )
    (entry,) = load_schedule(path).entries
    assert entry.fault.type == "delay"


def test_empty_list_is_a_valid_schedule() -> None:
    assert parse_schedule([]).entries == ()


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        ({"at_s": 1}, "expected a list"),
        ([3], "entry 0: expected a mapping"),
        ([{"fault": {"type": "kill", "targets": ["r1"]}}], "entry 0 (at_s): Field required"),
        ([{"at_s": -1, "fault": {"type": "kill", "targets": ["r1"]}}], "entry 0 (at_s)"),
        ([{"at_s": 1, "fault": {"type": "drop", "rate": 2, "targets": ["*"]}}], "(fault.rate)"),
        ([{"at_s": 1, "fault": {"type": "boom", "targets": ["*"]}}], "entry 0 (fault.type)"),
        ([{"at_s": 1, "fault": {"type": "kill", "targets": ["*"]}}], "explicit robot ids"),
        ([{"at_s": 1, "fault": {"type": "drop", "rate": 0.1, "targets": []}}], "fault.targets"),
        ([{"at_s": 1, "when": 2, "fault": {"type": "kill", "targets": ["r1"]}}], "(when)"),
    ],
)
def test_invalid_entries_are_named(data: object, expected: str) -> None:
    with pytest.raises(ScheduleError) as err:
        parse_schedule(data, "s.yaml")
    assert str(err.value).startswith("s.yaml: ")
    assert expected in str(err.value)


def test_every_problem_is_reported_at_once() -> None:
    data = [
        {"at_s": 1, "fault": {"type": "drop", "rate": 2, "targets": ["*"]}},
        {"at_s": 2, "fault": {"type": "delay", "ms": 0, "targets": ["*"]}},
    ]
    with pytest.raises(ScheduleError) as err:
        parse_schedule(data)
    assert "entry 0 (fault.rate)" in str(err.value)
    assert "entry 1 (fault.ms)" in str(err.value)


def test_unreadable_and_unparsable_files(tmp_path: Path) -> None:
    with pytest.raises(ScheduleError, match="cannot read schedule"):
        load_schedule(tmp_path / "missing.yaml")
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("- at_s: [1\n")
    with pytest.raises(ScheduleError, match="not valid YAML"):
        load_schedule(bad_yaml)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("[{]")
    with pytest.raises(ScheduleError, match="not valid JSON"):
        load_schedule(bad_json)
