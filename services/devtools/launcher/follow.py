"""`mrcf up` follows each mission in its terminal: a progress line while it runs, then its
outcome.

Rules:
- Every FOLLOW_S the launcher asks the commander for its missions (GET /api/v1/missions,
  newest first) and follows the current one: the active one, else the next queued one,
  else the newest.
- A progress line (`MissionFollower.line`) says the state, tasks achieved of those the
  mission needs (cancelled ones left out), the arrivals (tasks released after step 0:
  how many arrived, how many are still to come), the version when it was revised,
  deadline misses when any, and warnings. It is printed when the state or the achieved count
  changes, and otherwise at most every PROGRESS_S while something else changed.
- Once a followed mission ends, one outcome line says how (completed, failed, aborted),
  with its steps, elapsed seconds and reason. Missions that had ended before the
  launcher saw them active are not reported.
- The commander not answering is not an error here (it may be restarting): nothing is
  printed, and the next poll tries again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import httpx

from services.protocol.states import ACTIVE_MISSION_STATES, ENDED_MISSION_STATES

FOLLOW_S = 1.0
PROGRESS_S = 5.0


def current(missions: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The active mission (distributing or running), else the next queued one, else the
    newest (the list is newest first)."""
    active = [m for m in missions if str(m.get("state")) in ACTIVE_MISSION_STATES]
    queued = [m for m in missions if m.get("state") == "queued"]
    pick = active or queued[-1:] or list(missions)
    return pick[0] if pick else None


def progress_line(m: Mapping[str, Any]) -> str:
    tasks = [t for t in m.get("tasks", []) if isinstance(t, dict)]
    needed = [t for t in tasks if t.get("state") != "cancelled"]
    state = f"{m.get('state')}"
    if m.get("queue_position"):
        state += f" (position {m.get('queue_position')} in the queue)"
    parts = [state, f"{m.get('achieved', 0)} of {len(needed)} tasks achieved"]
    arrivals = [t for t in needed if int(t.get("release") or 0) > 0]
    if arrivals:
        step = int(m.get("steps") or 0)
        due = sum(1 for t in arrivals if int(t.get("release") or 0) < step)
        parts.append(
            f"{due} arrived" + (f", {len(arrivals) - due} to come" if due < len(arrivals) else "")
        )
    cancelled = len(tasks) - len(needed)
    if cancelled:
        parts.append(f"{cancelled} cancelled")
    if m.get("version"):
        parts.append(f"version {m.get('version')}")
    if m.get("deadline_misses"):
        parts.append(f"{m.get('deadline_misses')} deadline misses ({m.get('lateness')} steps late)")
    parts.append(f"{m.get('warnings', 0)} warnings")
    return f"{m.get('id')}: " + ", ".join(parts)


def outcome_line(m: Mapping[str, Any]) -> str:
    state = m.get("state")
    line = (
        f"{m.get('id')}: {state} after {m.get('steps', 0)} steps"
        f" ({m.get('elapsed_s', 0):.1f} s), {m.get('achieved', 0)} tasks achieved"
    )
    if m.get("deadline_misses"):
        line += f", {m.get('deadline_misses')} deadline misses"
    reason = m.get("reason")
    return line + (f": {reason}" if reason and state != "completed" else "")


class MissionFollower:
    def __init__(self, api_url: str, say: Callable[[str, str], None]) -> None:
        self.api_url = api_url.rstrip("/")
        self.say = say
        self.next_poll = 0.0
        self.active: set[str] = set()  # missions seen not ended
        self.reported: set[str] = set()  # missions whose outcome is out
        self.last: tuple[str, Any, Any] | None = None  # (id, state, achieved) printed
        self.last_line = ""
        self.last_at = 0.0

    def poll(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now < self.next_poll:
            return
        self.next_poll = now + FOLLOW_S
        try:
            r = httpx.get(f"{self.api_url}/api/v1/missions", timeout=2.0)
            missions = r.json() if r.is_success else None
        except (httpx.HTTPError, ValueError):
            return
        if isinstance(missions, list):
            self.show([m for m in missions if isinstance(m, dict)], now)

    def show(self, missions: Sequence[Mapping[str, Any]], now: float) -> None:
        """Print what the module rules say for this list of missions (newest first)."""
        for m in missions:
            mid = str(m.get("id"))
            if m.get("state") in ENDED_MISSION_STATES:
                if mid in self.active and mid not in self.reported:
                    self.reported.add(mid)
                    self.say("mission", outcome_line(m))
            else:
                self.active.add(mid)
        cur = current(missions)
        if cur is None or cur.get("state") in ENDED_MISSION_STATES:
            return
        line = progress_line(cur)
        sig = (str(cur.get("id")), cur.get("state"), cur.get("achieved"))
        due = line != self.last_line and now - self.last_at >= PROGRESS_S
        if sig != self.last or due:
            self.last, self.last_line, self.last_at = sig, line, now
            self.say("mission", line)
