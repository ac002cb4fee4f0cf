"""Fault schedules: faults applied at given seconds after the mission starts.

A schedule file (`python -m netem --schedule FILE`) is YAML or JSON (by extension: .json is
parsed as JSON, anything else as YAML): a list of entries

    - at_s: 12.5                 # seconds after the mission's start_at, >= 0
      fault: {type: drop, rate: 0.3, targets: ["*"], duration_s: 20}
    - at_s: 40
      fault: {type: kill, targets: [r7]}

where `fault` is exactly a `POST /api/v1/faults` body (netem/schemas.py).

Rules:
- The whole file is validated at start; any error stops the injector with a message that
  names the file, the entry and the field. Entries run in `at_s` order (stable).
- The schedule arms when `mrcf/mission/current` announces a mission in state "running";
  entry i applies at `start_at + at_s` (epoch seconds: the hosts' clocks are assumed
  synchronised, as the agents' tick base already requires). A rule's `expires_at` is
  `start_at + at_s + duration_s`, counted from when it was due, not from when it applied.
- An injector that joins a running mission late applies overdue entries at once, except
  those whose rule would already have expired (recorded as skipped).
- A new run (another mission id or start_at) re-arms the schedule from the top; a
  mission that is no longer running disarms it (pending entries are dropped, rules
  already applied stay until they expire). `POST /reset` clears rules, not the schedule.
- A scheduled kill whose robot the injector does not know is recorded as failed; the
  schedule goes on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from netem.schemas import FAULT_TYPES, FaultBody, FaultRequest


class ScheduleError(ValueError):
    """A schedule file that cannot be used; the message says where and why."""


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    at_s: Annotated[float, Field(ge=0.0, le=7 * 86_400.0, allow_inf_nan=False)]
    fault: FaultRequest


@dataclass(frozen=True, slots=True)
class ScheduleEntry:
    index: int  # position in the file, 0-based
    at_s: float
    fault: FaultBody


@dataclass(frozen=True, slots=True)
class Schedule:
    source: str
    entries: tuple[ScheduleEntry, ...]


def _where(loc: tuple[int | str, ...], kind: str) -> str:
    parts = [str(p) for p in loc if p not in FAULT_TYPES]
    if kind.startswith("union_tag"):
        parts.append("type")
    return ".".join(parts) or "entry"


def parse_schedule(data: Any, source: str = "<schedule>") -> Schedule:
    """Validate already-parsed schedule data (a list of {at_s, fault})."""
    if not isinstance(data, list):
        raise ScheduleError(
            f"{source}: expected a list of {{at_s, fault}} entries, got {type(data).__name__}"
        )
    entries: list[ScheduleEntry] = []
    problems: list[str] = []
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            problems.append(f"entry {i}: expected a mapping with at_s and fault")
            continue
        try:
            entry = _Entry.model_validate(item)
        except ValidationError as exc:
            for err in exc.errors():
                where = _where(err["loc"], err["type"])
                reason = err["msg"].removeprefix("Value error, ")
                problems.append(f"entry {i} ({where}): {reason}")
            continue
        entries.append(ScheduleEntry(i, entry.at_s, entry.fault))
    if problems:
        raise ScheduleError(f"{source}: invalid schedule\n  - " + "\n  - ".join(problems))
    entries.sort(key=lambda e: e.at_s)
    return Schedule(source, tuple(entries))


def load_schedule(path: str | Path) -> Schedule:
    """Read and validate a YAML or JSON schedule file, or raise ScheduleError."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScheduleError(f"{p}: cannot read schedule: {exc.strerror or exc}") from None
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except json.JSONDecodeError as exc:
        raise ScheduleError(f"{p}: not valid JSON: {exc}") from None
    except yaml.YAMLError as exc:
        raise ScheduleError(f"{p}: not valid YAML: {exc}") from None
    return parse_schedule(data, str(p))
