"""The commander's outputs about missions: the buffered event log, the SSE fan-out, trace sync.

Rules:
- `log()` buffers an event of a mission's log; `flush()` writes the buffer to the store,
  one transaction per mission (the observer flushes once per cycle, and every state
  change flushes at once). `warn()` is a commander warning (schemas.Notice): on the
  stream as "warning" and, for a mission, in its log.
- `publish()` puts a row on the live stream (mission_commander/hub.py). A mission's
  status goes out at once on every state change (`mission_now`), and at most every
  MISSION_EVENT_PERIOD_S when only its progress changed (`mission_progress`).
- What the commander missed is taken from the recorder's copy of the trace
  (store.trace_log_events, deduplicated by content): `sync_traces` appends to the log what
  it lacks, behind a `recovered` marker. Live events that such a sync already inserted
  are not logged twice (`already_synced`): for SYNC_WINDOW_S, the sync's last
  SYNC_WINDOW_STEPS steps (what can still be in flight) are skipped once each.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from mission_commander.hub import Hub
from mission_commander.lifecycle import MissionRecord
from mission_commander.recorder import recorded_dir
from mission_commander.schemas import MissionOut, Notice
from mission_commander.store import Store, log_key, trace_log_entry, trace_log_events

log = logging.getLogger("mrcf.commander")

MISSION_EVENT_PERIOD_S = 0.5  # progress-only mission updates go out at most this often
SYNC_WINDOW_S = 10.0  # live events a trace sync inserted are skipped this long
SYNC_WINDOW_STEPS = 50  # ... for the sync's last steps only (what can still be in flight)

LogEntry = tuple[float, str, dict[str, Any]]


class EventStream:
    def __init__(self, store: Store, hub: Hub, data_dir: Path) -> None:
        self.store = store
        self.hub = hub
        self.data_dir = data_dir
        self._pending: list[tuple[str, float, str, dict[str, Any]]] = []
        self._synced: Counter[str] = Counter()
        self._synced_until = 0.0
        self._mission_sig: tuple[Any, ...] | None = None
        self._mission_sent_at = 0.0

    # ------------------------------------------------------------------ live stream

    def publish(self, event: str, data: Mapping[str, Any] | BaseModel) -> None:
        self.hub.publish(event, data)

    def mission_now(self, status: MissionOut) -> None:
        """A mission's state or start changed: its status goes out now."""
        self._mission_sig = _mission_sig(status)
        self._mission_sent_at = time.monotonic()
        self.hub.publish("mission", status)

    def mission_progress(self, status_of: Callable[[], MissionOut]) -> None:
        """A mission's status as it goes on, throttled (see the module rules)."""
        mono = time.monotonic()
        if mono - self._mission_sent_at < MISSION_EVENT_PERIOD_S:
            return
        status = status_of()
        sig = _mission_sig(status)
        if sig != self._mission_sig:
            self._mission_sig = sig
            self._mission_sent_at = mono
            self.hub.publish("mission", status)

    # ------------------------------------------------------------------ event log

    def log(self, mission_id: str, kind: str, data: dict[str, Any]) -> None:
        self._pending.append((mission_id, time.time(), kind, data))

    def warn(self, mission_id: str | None, kind: str, detail: str) -> None:
        data = Notice(mission=mission_id, kind=kind, detail=detail).data()
        self.hub.publish("warning", data)
        if mission_id is not None:
            self.log(mission_id, "warning", data)

    def flush(self) -> None:
        if not self._pending:
            return
        batch, self._pending = self._pending, []
        by_mission: dict[str, list[LogEntry]] = {}
        for mid, ts, kind, data in batch:
            by_mission.setdefault(mid, []).append((ts, kind, data))
        for mid, events in by_mission.items():
            self.store.append_events(mid, events)

    # ------------------------------------------------------------------ trace sync

    def expire_synced(self, mono: float) -> None:
        if self._synced and mono >= self._synced_until:
            self._synced.clear()

    def already_synced(self, kind: str, data: dict[str, Any]) -> bool:
        """Whether a live event is one a trace sync logged already (and consume it)."""
        if not self._synced:
            return False
        key = log_key(kind, data)
        if self._synced[key] <= 0:
            return False
        self._synced[key] -= 1
        return True

    def log_recovered(
        self, rec: MissionRecord, source: str, events: list[dict[str, Any]], why: str
    ) -> None:
        """Events of `source` that came late, by the recorder's pull (mission_commander/
        recorder.py): in the log behind a `recovered` marker, as a trace sync puts them."""
        if not events:
            return
        self.flush()
        entries = [trace_log_entry(source, rec.id, e, rec.start_at, rec.tick_s) for e in events]
        self._append_recovered(rec, entries, why)
        for _, kind, data in entries:
            self.publish("warning" if kind == "warning" else "event", data)

    def _append_recovered(self, rec: MissionRecord, entries: list[LogEntry], why: str) -> None:
        """`entries` in the log behind a `recovered` marker saying how many and why."""
        marker = {"source": "commander", "mission": rec.id, "events": len(entries), "why": why}
        self.store.append_events(rec.id, [(time.time(), "recovered", marker), *entries])

    def sync_traces(self, rec: MissionRecord, why: str) -> int:
        """Log the trace events of `rec` that its log lacks (see the module rules);
        returns how many."""
        trace_dir = recorded_dir(self.data_dir, rec.id)
        if not trace_dir.is_dir():
            return 0
        self.flush()
        try:
            events = trace_log_events(trace_dir, rec.id, rec.team, rec.start_at, rec.tick_s)
            missing = self.store.missing_events(rec.id, events)
        except OSError as exc:
            log.warning("cannot read the trace of %s: %s", rec.id, exc)
            return 0
        if not missing:
            return 0
        self._append_recovered(rec, missing, why)
        log.info("mission %s: %d events recovered from its trace (%s)", rec.id, len(missing), why)
        last = max(int(d.get("step", 0)) for _, _, d in missing)
        for _, kind, data in missing:
            if int(data.get("step", 0)) >= last - SYNC_WINDOW_STEPS:
                self._synced[log_key(kind, data)] += 1
        self._synced_until = time.monotonic() + SYNC_WINDOW_S
        return len(missing)


def _mission_sig(status: MissionOut) -> tuple[Any, ...]:
    return (
        status.state,
        status.start_at,
        tuple((t.id, t.state, t.progress, t.leader, tuple(t.members)) for t in status.tasks),
    )
