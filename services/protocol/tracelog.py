"""One source's half of a mission's trace, on its own disk, numbered for store-and-forward.

A robot agent and the world each write the events of a mission to their own data
directory (DATA_DIR/traces/{mission}/{source}.jsonl) and stream them to the recorder (the
commander: mission_commander/recorder.py) over the fabric (docs/design.md § Traces over
the fabric).

Rules:
- The file is append-only JSON lines, one event each (`json.dumps(sort_keys=True)`), and
  a line's index in it is its sequence number: the first event of a mission is 0. So the
  numbering survives a restart of the source: a log opened on an existing file goes on
  after its last complete line (a line cut short by a SIGKILL is cut off the file first,
  so what follows starts on a line of its own).
- `append` writes and flushes a batch and returns the first one's number; what a source
  publishes carries it (AgentEvents.seq, WorldEvents.seq), and its states carry `count`
  (RobotState.trace_count, WorldState.trace_count), so the recorder sees a loss at the
  end of the stream too.
- `read(first, limit)` answers the recorder's pulls (wire.TracePull -> wire.TraceLines)
  from the file itself: the log keeps only the byte offset of each line in memory.
- `TraceLogs` holds a source's logs of its latest missions, open for pulls that come after
  a mission ended, and answers a pull (`reply`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from services.protocol.wire import TraceLines, TracePull, decode

PULL_LIMIT = 256  # events in one TraceLines reply (wire.TraceLines holds at most 1024)
KEPT = 2  # missions whose logs a source keeps open


def complete_lines(path: Path) -> bytes:
    """The complete lines of a JSON-lines file (b"" when absent); a last line cut short (a
    kill mid-write) is cut off the file too, so what is appended next starts a line."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return b""
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        with path.open("r+b") as f:
            f.truncate(len(data))
    return data


class TraceLog:
    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        data = complete_lines(path)
        self._offsets: list[int] = []
        at = 0
        for line in data.splitlines(keepends=True):
            self._offsets.append(at)
            at += len(line)
        self._end = at
        self._file = path.open("ab")

    @property
    def count(self) -> int:
        """Events written so far (the next one's sequence number)."""
        return len(self._offsets)

    def append(self, events: Sequence[Mapping[str, Any]]) -> int:
        """Write `events` (flushed before it returns); the first one's sequence number."""
        first = len(self._offsets)
        chunks = []
        for e in events:
            line = (json.dumps(e, sort_keys=True) + "\n").encode()
            self._offsets.append(self._end)
            self._end += len(line)
            chunks.append(line)
        self._file.write(b"".join(chunks))
        self._file.flush()
        return first

    def read(self, first: int, limit: int = PULL_LIMIT) -> list[dict[str, Any]]:
        """Events `first` .. `first + limit - 1` (fewer at the end of the log)."""
        if first < 0 or first >= len(self._offsets) or limit <= 0:
            return []
        last = min(len(self._offsets), first + limit)
        start = self._offsets[first]
        stop = self._offsets[last] if last < len(self._offsets) else self._end
        with self.path.open("rb") as f:
            f.seek(start)
            data = f.read(stop - start)
        return [json.loads(line) for line in data.splitlines()]

    def close(self) -> None:
        self._file.close()


class TraceLogs:
    """A source's trace logs by mission: the latest KEPT stay open."""

    def __init__(self, source: str) -> None:
        self.source = source
        self._logs: dict[str, TraceLog] = {}

    def open(self, mission: str, path: Path) -> TraceLog:
        """The log of `mission` at `path` (opened again if it was open)."""
        old = self._logs.pop(mission, None)
        if old is not None:
            old.close()
        log = self._logs[mission] = TraceLog(path)
        for gone in list(self._logs)[:-KEPT]:
            self._logs.pop(gone).close()
        return log

    def get(self, mission: str) -> TraceLog | None:
        return self._logs.get(mission)

    def reply(self, payload: bytes) -> TraceLines | None:
        """The answer to a TracePull (None for a mission it has no log of); a malformed
        pull raises wire.WireError."""
        pull = decode(TracePull, payload)
        log = self._logs.get(pull.mission)
        if log is None:
            return None
        events = log.read(pull.first)
        return TraceLines(
            source=self.source,
            mission=pull.mission,
            first=pull.first,
            events=events,
            count=log.count,
        )

    def close(self) -> None:
        for log in self._logs.values():
            log.close()
        self._logs.clear()
