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
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

PULL_LIMIT = 256  # events in one TraceLines reply (wire.TraceLines holds at most 1024)


class TraceLog:
    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        data = path.read_bytes() if path.exists() else b""
        if data and not data.endswith(b"\n"):
            data = data[: data.rfind(b"\n") + 1]
            with path.open("r+b") as f:
                f.truncate(len(data))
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
