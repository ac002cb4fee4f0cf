"""The replay clock: the trace by step, the state it shows, the stream to the dashboards.

Rules:
- The stream (GET /api/v1/events) is the commander's, with its rows
  (mission_commander/schemas.py): "snapshot" first (robots, coalitions, mission, plus
  `replay`, `history` (chart samples so far) and `log` (recent events)), then "robot",
  "coalition", "mission", "event", "warning" as the replay advances, and "replay" (step,
  steps, playing, speed, elapsed_s) on every clock tick that changes it. A seek sends a
  fresh "snapshot" to every client.
- The clock advances speed / tick steps per second of wall time, in ticks of at most
  CLOCK_S (the app calls `tick`); it pauses at the last step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

from mission_commander.hub import Hub
from mission_commander.schemas import (
    CoalitionOut,
    Coalitions,
    LogItem,
    MissionOut,
    ReplayRobotOut,
    ReplaySnapshot,
)
from services.devtools.replay.sources import ReplayError, ReplaySource
from services.devtools.replay.state import ReplayState, streamed
from services.protocol.trace import Event

CLOCK_S = 0.05  # the replay clock's tick: at most 20 batches of updates per second
SAMPLE_S = 0.5  # chart samples every half second of mission time
LOG_KEEP = 500  # recent events a snapshot carries


class Timeline:
    """The trace indexed by step."""

    def __init__(self, source: ReplaySource) -> None:
        self.source = source
        last = max((int(e.get("step", 0)) for e in source.trace), default=0)
        self.by_step: list[list[Event]] = [[] for _ in range(last + 1)]
        for e in source.trace:
            self.by_step[max(0, int(e.get("step", 0)))].append(e)
        self.last = last
        every = max(1, round(SAMPLE_S / source.tick_s))
        self.history: list[dict[str, Any]] = []
        state = ReplayState(source)
        for s in range(last + 1):
            self.advance(state, s)
            if s % every == 0 or s == last:
                self.history.append(state.sample())

    def fold(self, step: int) -> ReplayState:
        state = ReplayState(self.source)
        self.advance(state, step)
        return state

    def advance(self, state: ReplayState, step: int) -> list[Event]:
        """Apply the events of steps (state.step, step]; returns them."""
        step = max(0, min(step, self.last))
        done: list[Event] = []
        for s in range(state.step + 1, step + 1):
            for e in self.by_step[s]:
                state.apply(e)
                done.append(e)
            state.step = s
        return done


class Player:
    """The replay clock, its state and the fan-out to event-stream clients."""

    def __init__(self, source: ReplaySource, speed: float = 1.0, playing: bool = True) -> None:
        if not 0 < speed <= 1000:
            raise ReplayError(f"--speed must be in (0, 1000], got {speed}")
        self.source = source
        self.timeline = Timeline(source)
        self.hub = Hub(max_backlog=5000)
        self.speed = speed
        self.playing = False
        self.state = self.timeline.fold(0)
        self.log: list[tuple[str, dict[str, Any]]] = []
        self._remember(self._all_until(0))
        self._sent_robots: dict[str, ReplayRobotOut] = {}
        self._sent_coalitions: list[CoalitionOut] = []
        self._sent_mission: MissionOut | None = None
        self._sent_status: dict[str, Any] | None = None
        self._origin = (0, time.monotonic())
        self._reset_sent()
        if playing:
            self.play()

    # ------------------------------------------------------------------ views

    @property
    def last(self) -> int:
        return self.timeline.last

    def status(self) -> dict[str, Any]:
        return {
            "mission": self.source.mission_id,
            "origin": self.source.origin,
            "step": self.state.step,
            "steps": self.last,
            "playing": self.playing,
            "speed": self.speed,
            "tick_s": self.source.tick_s,
            "elapsed_s": round(self.state.step * self.source.tick_s, 3),
            "counters": self.source.counters is not None,
        }

    def snapshot(self) -> ReplaySnapshot:
        state = self.state
        t = state.step * self.source.tick_s
        return ReplaySnapshot(
            robots=[state.robot_row(rid) for rid in state.robots],
            coalitions=state.coalitions(),
            mission=state.mission(),
            zenoh=True,
            replay=self.status(),
            history=[h for h in self.timeline.history if h["t"] <= t + 1e-9],
            log=[LogItem(event=ev, data=d) for ev, d in self.log[-LOG_KEEP:]],
        )

    def _all_until(self, step: int) -> list[Event]:
        return [e for s in range(0, step + 1) for e in self.timeline.by_step[s]]

    def _remember(self, events: Sequence[Event]) -> list[tuple[str, dict[str, Any]]]:
        out = []
        for e in events:
            item = streamed(self.source, e)
            if item is not None:
                out.append(item)
        self.log.extend(out)
        if len(self.log) > 4 * LOG_KEEP:
            del self.log[: len(self.log) - LOG_KEEP]
        return out

    def _reset_sent(self) -> None:
        s = self.state
        self._sent_robots = {rid: s.robot_row(rid) for rid in s.robots}
        self._sent_coalitions = s.coalitions()
        self._sent_mission = s.mission()
        self._sent_status = self.status()

    # ------------------------------------------------------------------ control

    def play(self, speed: float | None = None) -> None:
        if speed is not None:
            self.speed = speed
        if self.state.step >= self.last:
            self.seek(0)
        self.playing = True
        self._origin = (self.state.step, time.monotonic())
        self._publish_status()

    def pause(self) -> None:
        self.playing = False
        self._publish_status()

    def set_speed(self, speed: float) -> None:
        self.speed = speed
        self._origin = (self.state.step, time.monotonic())
        self._publish_status()

    def seek(self, step: int) -> None:
        step = max(0, min(step, self.last))
        self.state = self.timeline.fold(step)
        self.log = []
        self._remember(self._all_until(step))
        self._origin = (step, time.monotonic())
        self._reset_sent()
        self.hub.publish("snapshot", self.snapshot())

    def tick(self, now: float | None = None) -> None:
        """Advance to where the clock says (call every CLOCK_S while serving)."""
        if not self.playing:
            return
        now = time.monotonic() if now is None else now
        origin_step, origin_t = self._origin
        target = origin_step + math.floor((now - origin_t) * self.speed / self.source.tick_s)
        target = min(target, self.last)
        if target > self.state.step:
            self.advance_to(target)
        if self.state.step >= self.last:
            self.playing = False
        self._publish_status()

    def advance_to(self, step: int) -> None:
        """Move forward to `step`, streaming what changed."""
        events = self.timeline.advance(self.state, step)
        for ev, data in self._remember(events):
            self.hub.publish(ev, data)
        s = self.state
        for rid in s.robots:
            row = s.robot_row(rid)
            if row != self._sent_robots.get(rid):
                self._sent_robots[rid] = row
                self.hub.publish("robot", row)
        rows = s.coalitions()
        if rows != self._sent_coalitions:
            self._sent_coalitions = rows
            self.hub.publish("coalition", Coalitions(coalitions=rows))
        mission = s.mission()
        if _mission_sig(mission) != _mission_sig(self._sent_mission):
            self._sent_mission = mission
            self.hub.publish("mission", mission)

    def _publish_status(self) -> None:
        st = self.status()
        if st != self._sent_status:
            self._sent_status = st
            self.hub.publish("replay", st)


def _mission_sig(m: MissionOut | None) -> tuple[Any, ...]:
    if m is None:
        return ()
    return (
        m.state,
        m.achieved,
        m.warnings,
        m.messages,
        tuple((t.state, t.progress, t.leader, tuple(t.members)) for t in m.tasks),
    )
