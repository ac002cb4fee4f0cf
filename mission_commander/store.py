"""The commander's durable state: missions and their event log, in one SQLite file.

Rules:
- The database is `MRCF_DATA_DIR/commander.sqlite`. Every change is committed before the
  call returns (WAL journal, synchronous=NORMAL): a commander killed at any moment loses
  nothing it has answered for, and a restarted one shows the same missions again.
- `missions` holds one row per uploaded mission: the mission JSON as uploaded (`body`), its
  state, the wall-clock times (epoch seconds) it was created, started (step 0) and finished,
  the distributed package's parameters (`package`: roster, seed, tick_s), the reason of a
  failure or abort, and a JSON `summary` of its measures, updated while it runs and frozen
  when it ends.
- `events` is the mission's event log: (mission_id, seq) is unique and `seq` counts 1, 2,
  ... per mission, in the order the commander saw the events. `kind` names the event
  ("state", "ack", "warning", "role", "achieved", ...); `data` is its JSON object.
- The store is used from one thread (the commander's event loop); each call is a short
  transaction. It never imports Zenoh or asyncio.
- What a commander missed (it was down, or the fabric was) is recovered from the
  deployment's trace: `trace_log_events` reads DATA_DIR/traces/{mission}/world.jsonl and
  {robot}.jsonl (the files services/protocol/deploy_trace.py merges) as the log entries the live
  events would have made (`data` = {"source": "world" or the robot, "mission"} | the trace
  event, kind = its "ev", ts = the wall time of its step), in the merge's step order; and
  `missing_events` keeps those the log does not hold yet. Events are compared by content
  (kind and canonical data) as a multiset: an event the log holds k times matches its
  first k occurrences in the trace, so appending what it returns is done once, however
  often it is repeated.
"""

from __future__ import annotations

import json
import sqlite3
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS missions (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL,
    body        TEXT NOT NULL,
    state       TEXT NOT NULL,
    created_at  REAL NOT NULL,
    start_at    REAL,
    finished_at REAL,
    summary     TEXT NOT NULL DEFAULT '{}',
    package     TEXT NOT NULL DEFAULT '{}',
    reason      TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS events (
    mission_id TEXT NOT NULL,
    seq        INTEGER NOT NULL,
    ts         REAL NOT NULL,
    kind       TEXT NOT NULL,
    data       TEXT NOT NULL,
    PRIMARY KEY (mission_id, seq)
);
"""

_COLUMNS = "id, name, body, state, created_at, start_at, finished_at, summary, package, reason"
_UPDATABLE = frozenset({"body", "state", "start_at", "finished_at", "summary", "package", "reason"})
_JSON_COLUMNS = frozenset({"body", "summary", "package"})


class StoreError(RuntimeError):
    """The database cannot be used (wrong schema version, duplicate mission id, ...)."""


@dataclass(frozen=True, slots=True)
class MissionRow:
    id: str
    name: str
    body: dict[str, Any]
    state: str
    created_at: float
    start_at: float | None = None
    finished_at: float | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    package: dict[str, Any] = field(default_factory=dict)
    reason: str = ""


@dataclass(frozen=True, slots=True)
class EventRow:
    mission_id: str
    seq: int
    ts: float
    kind: str
    data: dict[str, Any]


def _dumps(obj: object) -> str:
    return json.dumps(obj, separators=(",", ":"), sort_keys=True)


def log_key(kind: str, data: dict[str, Any]) -> str:
    """An event's content, as the log compares events (see the module rules)."""
    return f"{kind}\n{_dumps(data)}"


class Store:
    """Missions and their event log in SQLite (see the module rules)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(path)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, SCHEMA_VERSION):
            self._db.close()
            raise StoreError(
                f"{path} has schema version {version}, this commander expects"
                f" {SCHEMA_VERSION}: move the file away or use another MRCF_DATA_DIR"
            )
        with self._db:
            self._db.executescript(_SCHEMA)
            self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        self._next_seq: dict[str, int] = {}

    def close(self) -> None:
        self._db.close()

    # ------------------------------------------------------------------ missions

    def insert_mission(self, row: MissionRow) -> None:
        try:
            with self._db:
                self._db.execute(
                    f"INSERT INTO missions ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        row.id,
                        row.name,
                        _dumps(row.body),
                        row.state,
                        row.created_at,
                        row.start_at,
                        row.finished_at,
                        _dumps(row.summary),
                        _dumps(row.package),
                        row.reason,
                    ),
                )
        except sqlite3.IntegrityError:
            raise StoreError(f"mission id {row.id!r} exists already") from None

    def update_mission(self, mission_id: str, **fields: Any) -> None:
        """Set some of body (a revised mission), state, start_at, finished_at, summary,
        package, reason."""
        unknown = set(fields) - _UPDATABLE
        if unknown:
            raise ValueError(f"not updatable mission fields: {sorted(unknown)}")
        if not fields:
            return
        names = sorted(fields)
        values = [_dumps(fields[n]) if n in _JSON_COLUMNS else fields[n] for n in names]
        assignments = ", ".join(f"{n} = ?" for n in names)
        with self._db:
            cur = self._db.execute(
                f"UPDATE missions SET {assignments} WHERE id = ?", (*values, mission_id)
            )
        if cur.rowcount != 1:
            raise StoreError(f"no mission {mission_id!r} to update")

    def get_mission(self, mission_id: str) -> MissionRow | None:
        cur = self._db.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?", (mission_id,))
        found = cur.fetchone()
        return _mission_row(found) if found else None

    def list_missions(self) -> list[MissionRow]:
        """Every mission, oldest first."""
        cur = self._db.execute(f"SELECT {_COLUMNS} FROM missions ORDER BY created_at, rowid")
        return [_mission_row(r) for r in cur.fetchall()]

    # ------------------------------------------------------------------ event log

    def append_events(
        self, mission_id: str, events: Iterable[tuple[float, str, dict[str, Any]]]
    ) -> list[int]:
        """Append (ts, kind, data) events in one transaction; returns their seq numbers."""
        batch = list(events)
        if not batch:
            return []
        seq = self._next_seq.get(mission_id)
        if seq is None:
            cur = self._db.execute(
                "SELECT COALESCE(MAX(seq), 0) FROM events WHERE mission_id = ?", (mission_id,)
            )
            seq = int(cur.fetchone()[0]) + 1
        seqs = list(range(seq, seq + len(batch)))
        with self._db:
            self._db.executemany(
                "INSERT INTO events (mission_id, seq, ts, kind, data) VALUES (?, ?, ?, ?, ?)",
                [
                    (mission_id, s, ts, kind, _dumps(data))
                    for s, (ts, kind, data) in zip(seqs, batch, strict=True)
                ],
            )
        self._next_seq[mission_id] = seq + len(batch)
        return seqs

    def events(self, mission_id: str, after: int = 0, limit: int = 1000) -> list[EventRow]:
        """The mission's events with seq > `after`, in order, at most `limit`."""
        cur = self._db.execute(
            "SELECT mission_id, seq, ts, kind, data FROM events"
            " WHERE mission_id = ? AND seq > ? ORDER BY seq LIMIT ?",
            (mission_id, after, limit),
        )
        return [EventRow(m, s, ts, k, json.loads(d)) for m, s, ts, k, d in cur.fetchall()]

    def missing_events(
        self, mission_id: str, events: Iterable[tuple[float, str, dict[str, Any]]]
    ) -> list[tuple[float, str, dict[str, Any]]]:
        """Those of `events` (in their order) that the mission's log does not hold yet,
        compared by content as a multiset (see the module rules)."""
        cur = self._db.execute("SELECT kind, data FROM events WHERE mission_id = ?", (mission_id,))
        held = Counter(f"{kind}\n{data}" for kind, data in cur.fetchall())
        out = []
        for ts, kind, data in events:
            key = log_key(kind, data)
            if held[key] > 0:
                held[key] -= 1
            else:
                out.append((ts, kind, data))
        return out

    def count_events(self, mission_id: str) -> int:
        cur = self._db.execute("SELECT COUNT(*) FROM events WHERE mission_id = ?", (mission_id,))
        return int(cur.fetchone()[0])


def _mission_row(r: Sequence[Any]) -> MissionRow:
    return MissionRow(
        id=r[0],
        name=r[1],
        body=json.loads(r[2]),
        state=r[3],
        created_at=r[4],
        start_at=r[5],
        finished_at=r[6],
        summary=json.loads(r[7]),
        package=json.loads(r[8]),
        reason=r[9],
    )


# A revive comes first in its step, then the agents' events, the world's work and poses,
# achievements, kills: services/protocol/deploy_trace.py's order.
_TRACE_ORDER = {"revive": -1, "pose": 1, "work": 1, "achieved": 2, "kill": 3}


def _trace_lines(path: Path) -> list[dict[str, Any]]:
    try:
        text = path.read_text()
    except (FileNotFoundError, UnicodeDecodeError):
        return []
    out = []
    for line in text.splitlines():
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by a SIGKILL
        if isinstance(e, dict) and isinstance(e.get("ev"), str):
            out.append(e)
    return out


def trace_log_events(
    trace_dir: Path,
    mission_id: str,
    robots: Sequence[str],
    start_at: float | None,
    tick_s: float,
) -> list[tuple[float, str, dict[str, Any]]]:
    """The mission's trace as event-log entries (ts, kind, data), in step order (see the
    module rules); empty when there is no trace."""
    keyed: list[tuple[int, int, int, int, str, dict[str, Any]]] = []
    sources = [*robots, "world"]
    for i, source in enumerate(sources):
        name = "world.jsonl" if source == "world" else f"{source}.jsonl"
        for j, e in enumerate(_trace_lines(trace_dir / name)):
            try:
                step = int(e.get("step", 0))
            except (TypeError, ValueError):
                continue
            order = _TRACE_ORDER.get(e["ev"], 1) if source == "world" else 0
            keyed.append((step, order, i, j, source, e))
    keyed.sort(key=lambda t: t[:4])
    return [trace_log_entry(source, mission_id, e, start_at, tick_s) for *_, source, e in keyed]


def trace_log_entry(
    source: str, mission_id: str, e: dict[str, Any], start_at: float | None, tick_s: float
) -> tuple[float, str, dict[str, Any]]:
    """A trace event of `source` as the log entry its live event would have made (ts = the
    wall time of its step; see the module rules)."""
    base = start_at if start_at is not None else 0.0
    ts = base + int(e.get("step", 0)) * tick_s
    return ts, str(e.get("ev", "event")), {"source": source, "mission": mission_id} | e
