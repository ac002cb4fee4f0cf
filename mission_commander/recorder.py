"""The recorder: every source's trace of a mission, streamed over the fabric, kept here.

Each robot agent and the world keep their own trace on their own disk and number its
events (services/protocol/tracelog.py). The commander records them (docs/design.md §
Traces over the fabric).

Rules:
- The recorder's copy of a source's trace is DATA_DIR/recorded/{mission}/{source}.jsonl
  in the commander's own data directory (`recorded_dir`): the layout a source writes on
  its own disk under DATA_DIR/traces/, so the merge (services/protocol/deploy_trace.py),
  `mrcf trace check` and the commander's log recovery (stream.EventStream.sync_traces)
  read the copy as they read any trace, and a harness whose processes share a data
  directory keeps the copies apart from the sources' own files.
- Line i of a copy is the source's event i. An event is appended only when it is the next
  one (`held`): one held already is dropped (`duplicates`: nothing is doubled), one
  after a gap waits in memory (`ahead`) until a pull fills the gap (nothing out of order).
- What a source holds is known from its states (`trace_count`) and from the numbers of
  what arrives (`known`). While the copy holds less, `due_pulls` asks for the rest: a
  TracePull from `held`, at most one in flight per source; the next one at once if it
  brought something new, else PULL_RETRY_S after it was asked. Replies are taken like
  any arrival (`take`).
- `take` returns the events it had not seen before (in the order given), so the live
  event log gets each event once, whichever way it came.
- A restarted commander counts the lines of its copies (a line cut short by a kill is cut
  off) and asks for the rest once the sources say how much they hold.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.protocol.tracelog import complete_lines

RECORDED = "recorded"
PULL_RETRY_S = 1.0  # an unanswered pull is asked again after this long
MAX_AHEAD = 4096  # events held in memory past a gap, per source (more wait for the pull)


@dataclass
class _Copy:
    path: Path
    held: int  # events 0 .. held-1 are in the file
    known: int  # the source holds at least this many
    ahead: dict[int, dict[str, Any]] = field(default_factory=dict)
    asked_at: float | None = None  # (monotonic) the pull in flight
    pulled: int = 0  # events that came by a pull
    duplicates: int = 0  # events dropped as held already
    pulls: int = 0  # pulls asked


def recorded_dir(data_dir: Path, mission: str) -> Path:
    """The recorder's copy of `mission`'s trace, in the commander's data directory."""
    return data_dir / RECORDED / mission


class Recorder:
    def __init__(self, data_dir: Path) -> None:
        self.root = data_dir / RECORDED
        self._copies: dict[tuple[str, str], _Copy] = {}

    def _copy(self, mission: str, source: str) -> _Copy:
        c = self._copies.get((mission, source))
        if c is None:
            path = self.root / mission / f"{source}.jsonl"
            path.parent.mkdir(parents=True, exist_ok=True)
            held = complete_lines(path).count(b"\n")
            c = self._copies[(mission, source)] = _Copy(path, held, held)
        return c

    # ------------------------------------------------------------------ arrivals

    def take(
        self, mission: str, source: str, first: int, events: Iterable[Mapping[str, Any]]
    ) -> list[dict[str, Any]]:
        """Events `first`, `first + 1`, ... of `source`'s trace, live or pulled: the new
        ones are kept (appended, or held until a gap is filled) and returned."""
        c = self._copy(mission, source)
        new: list[dict[str, Any]] = []
        for i, e in enumerate(events, start=first):
            c.known = max(c.known, i + 1)
            if i < c.held or i in c.ahead:
                c.duplicates += 1
                continue
            if len(c.ahead) >= MAX_AHEAD and i > c.held:
                continue  # too far ahead to keep: the pull brings it again
            c.ahead[i] = dict(e)
            new.append(dict(e))
        self._append(c)
        return new

    def announce(self, mission: str, source: str, count: int) -> None:
        """The source holds `count` events (from its state)."""
        c = self._copy(mission, source)
        c.known = max(c.known, count)

    def answered(self, mission: str, source: str, progressed: bool) -> None:
        """The pull in flight is over: one that brought something new may be followed at
        once (a long gap takes several), one that did not waits out PULL_RETRY_S (a
        source cut off answers nothing, and its query ends at once)."""
        c = self._copies.get((mission, source))
        if c is not None and progressed:
            c.asked_at = None

    def _append(self, c: _Copy) -> None:
        lines = []
        while c.held in c.ahead:
            lines.append(json.dumps(c.ahead.pop(c.held), sort_keys=True) + "\n")
            c.held += 1
        if lines:
            with c.path.open("a") as f:
                f.write("".join(lines))

    # ------------------------------------------------------------------ pulls

    def due_pulls(self, mono: float, missions: Iterable[str]) -> list[tuple[str, str, int]]:
        """(mission, source, first) of each pull to ask now, marked as in flight."""
        wanted = set(missions)
        out = []
        for (mission, source), c in self._copies.items():
            if mission not in wanted or c.held >= c.known:
                continue
            if c.asked_at is not None and mono - c.asked_at < PULL_RETRY_S:
                continue
            c.asked_at = mono
            c.pulls += 1
            out.append((mission, source, c.held))
        return out

    def pulled(self, mission: str, source: str, n: int) -> None:
        c = self._copies.get((mission, source))
        if c is not None:
            c.pulled += n

    # ------------------------------------------------------------------ status

    def status(self, mission: str, gone: Collection[str] = ()) -> dict[str, Any]:
        """Per source: events recorded, known to exist, come by a pull, dropped as
        duplicates; `complete` when every known event is recorded but those of the
        sources `gone` (dead robots: what they had not sent is on their disk only), which
        `unreachable` lists with how many events the copy lacks."""
        folder = self.root / mission
        if folder.is_dir():
            for path in sorted(folder.glob("*.jsonl")):
                self._copy(mission, path.stem)
        sources = {
            source: {
                "recorded": c.held,
                "known": c.known,
                "pulled": c.pulled,
                "duplicates": c.duplicates,
                "pulls": c.pulls,
            }
            for (m, source), c in sorted(self._copies.items())
            if m == mission
        }
        short = {
            n: s["known"] - s["recorded"] for n, s in sources.items() if s["recorded"] < s["known"]
        }
        unreachable = {n: k for n, k in short.items() if n in gone}
        complete = len(short) == len(unreachable)
        return {
            "mission": mission,
            "sources": sources,
            "complete": complete,
            "unreachable": unreachable,
        }
