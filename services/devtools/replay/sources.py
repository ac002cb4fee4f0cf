"""`mrcf replay TRACE`: the operator dashboard over a recorded trace, with play/pause/seek.

A simulated run (`mrcf sim --trace FILE`) or a deployment's trace directory
(DATA_DIR/traces/<mission id>/, merged by services.protocol.deploy_trace.merge) is served with the
mission commander's own dashboard (mission_commander/static/) and an event stream in the
live commander's shapes, so a recorded experiment is watched like a live mission.

Rules:
- Sources. A file is a `mrcf sim --trace` JSON-lines trace; its mission is --mission, else
  the mission file under ./missions/ or the project's missions/ whose "name" is the
  trace's start event's. A directory is a deployment trace: its mission and roster come
  from --mission, else the commander's store beside it (DATA_DIR/commander.sqlite, which
  also gives tick and seed), else the missions/ file named like the directory without its
  8-hex-digit suffix. The tick is --tick, else the store's, else 0.1 s.
- The replay state at step n is the fold of every trace event with step <= n (the
  `ReplayState` rules below): roles, kills, malfunctions, warnings, poses, work and
  achievements. Task states, coalitions and robot rows follow the commander's rules
  (mission_commander/fleet.py): roles of live robots only; achieved > executing (a leader
  or member) > auctioned (an auctioneer) > free; a coalition is a live leader with the
  live members of its task; costs are the construction cost at the replayed position.
- Message counters: a trace records none, so for a simulator trace the run is simulated
  again from its start event (seed, loss) and its kills and malfunctions; when that
  reproduces the trace exactly (the simulator is deterministic), per-step sent and
  received counts per robot and the dropped total come from that run. Otherwise (another
  --delay, a deployment) counters are null and the page shows "-".
- Without pose events (traces recorded before they existed) a robot is placed at its
  start, then at the site of each task a work event lists it at.
- The stream (GET /api/v1/events) is the commander's: "snapshot" first (robots,
  coalitions, mission, plus `replay`, `history` (chart samples so far) and `log` (recent
  events)), then "robot", "coalition", "mission", "event", "warning" as the replay
  advances, and "replay" (step, steps, playing, speed, elapsed_s) on every clock tick
  that changes it. Pose and work events are folded into robot and mission messages, not
  streamed one by one. A seek sends a fresh "snapshot" to every client.
- The clock advances speed / tick steps per second of wall time, in ticks of at most
  CLOCK_S; it pauses at the last step. POST /api/v1/replay takes {"action": "play" |
  "pause" | "seek" | "speed", "step": n, "speed": x} and answers the replay status, as
  GET /api/v1/replay does. Nothing here needs a token: a replay changes no robot.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import sys
import time
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import uvicorn
from fastapi import APIRouter, FastAPI, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field
from sse_starlette import EventSourceResponse

from mission_commander.hub import Hub
from mission_commander.routes.dashboard import static_router
from robot_agent.core import model as core
from robot_agent.core.cost import construction_cost
from services.protocol.deploy_trace import merge
from services.protocol.mission import Mission, MissionError, load_mission, parse_mission
from services.protocol.trace import Event, loads

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_TICK_S = 0.1
DEFAULT_PORT = 8002
CLOCK_S = 0.05  # the replay clock's tick: at most 20 batches of updates per second
SAMPLE_S = 0.5  # chart samples every half second of mission time
LOG_KEEP = 500  # recent events a snapshot carries
QUIET = frozenset({"pose", "work", "start", "end"})  # folded into views, not streamed
WORLD_EVENTS = frozenset({"kill", "malfunction", "achieved"})
_SUFFIX = re.compile(r"-[0-9a-f]{8}$")


class ReplayError(Exception):
    """A trace or mission that cannot be replayed; the message says why."""


# --------------------------------------------------------------------------- sources


@dataclass
class Counters:
    """Cumulative per-step message counters of a re-simulated run (see the module rules)."""

    robots: list[str]
    sent: list[list[int]]  # [step][robot index], after the step
    received: list[list[int]]
    dropped: list[int]  # [step], every robot together

    def at(self, step: int) -> int:
        return max(0, min(step, len(self.dropped) - 1))


@dataclass
class ReplaySource:
    mission_id: str
    mission: Mission
    spec: core.MissionSpec
    trace: list[Event]
    tick_s: float = DEFAULT_TICK_S
    seed: int = 0
    origin: str = ""
    counters: Counters | None = None

    def definition(self) -> dict[str, Any]:
        """The mission as GET /api/v1/dashboard/missions/{id} shows it."""
        out = self.mission.model_dump(mode="json", exclude_none=True)
        out["team"] = [
            {
                "id": r.id,
                "capabilities": sorted(r.capabilities),
                "speed": r.speed,
                "start": list(r.start),
            }
            for r in self.spec.team
        ]
        return out


def _find_mission(name: str) -> Path | None:
    for folder in (Path.cwd() / "missions", ROOT / "missions"):
        if not folder.is_dir():
            continue
        exact = folder / f"{name}.json"
        if exact.is_file():
            return exact
        for path in sorted(folder.glob("*.json")):
            try:
                if json.loads(path.read_text(encoding="utf-8")).get("name") == name:
                    return path
            except (OSError, ValueError, AttributeError):
                continue
    return None


def _load_file(path: Path, mission_file: Path | None) -> tuple[Mission, list[Event]]:
    try:
        trace = loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror}") from None
    except ValueError as exc:
        raise ReplayError(f"{path}: not a JSON-lines trace: {exc}") from None
    if not trace or trace[0].get("ev") != "start":
        raise ReplayError(f"{path}: a trace starts with a 'start' event (mrcf sim --trace)")
    name = str(trace[0].get("mission", ""))
    found = mission_file or _find_mission(name)
    if found is None:
        raise ReplayError(
            f"{path}: no mission file named {name!r} under missions/; give it with --mission"
        )
    return load_mission(found), trace


def _load_dir(
    path: Path, mission_file: Path | None
) -> tuple[Mission, list[core.RobotSpec] | None, float | None, int]:
    """The mission, roster, tick and seed of a deployment's trace directory."""
    store_file = path.parent.parent / "commander.sqlite"
    if mission_file is None and store_file.is_file():
        from mission_commander.store import Store, StoreError

        try:
            store = Store(store_file)
        except (StoreError, OSError) as exc:
            raise ReplayError(f"{store_file}: {exc}") from None
        try:
            row = store.get_mission(path.name)
        finally:
            store.close()
        if row is not None:
            mission = parse_mission(row.body, f"{store_file}:{path.name}")
            roster = [
                core.RobotSpec(
                    id=str(r["id"]),
                    capabilities=frozenset(r["capabilities"]),
                    speed=float(r["speed"]),
                    start=(float(r["start"][0]), float(r["start"][1])),
                )
                for r in row.package.get("roster", [])
            ]
            tick = row.package.get("tick_s")
            return (
                mission,
                roster or None,
                float(tick) if tick else None,
                int(row.package.get("seed", 0)),
            )
    name = _SUFFIX.sub("", path.name)
    found = mission_file or _find_mission(name)
    if found is None:
        raise ReplayError(
            f"{path}: no commander store beside it and no mission file named {name!r} under"
            " missions/; give it with --mission"
        )
    return load_mission(found), None, None, 0


def load_source(
    path: str | Path, mission_file: str | Path | None = None, tick_s: float | None = None
) -> ReplaySource:
    """A trace file or deployment trace directory, ready to replay (see the module rules)."""
    path = Path(path)
    given = Path(mission_file) if mission_file else None
    try:
        if path.is_dir():
            if not (path / "world.jsonl").exists():
                raise ReplayError(f"{path}: no world.jsonl, not a deployment trace directory")
            mission, roster, stored_tick, seed = _load_dir(path, given)
            spec = mission.to_spec(team=roster)
            trace = merge(spec, path, seed=seed)
            source = ReplaySource(
                path.name, mission, spec, trace, tick_s or stored_tick or DEFAULT_TICK_S, seed
            )
            source.origin = f"deployment trace {path}"
            return source
        if not path.exists():
            raise ReplayError(f"{path}: no such trace file or directory")
        mission, trace = _load_file(path, given)
        spec = mission.to_spec()
        start = trace[0]
        named = sorted(str(r) for r in start.get("robots", []))
        team = sorted(r.id for r in spec.team)
        if named and named != team:
            raise ReplayError(
                f"{path}: the trace's robots {named} are not the mission's team {team}"
            )
        seed = int(start.get("seed", 0))
        source = ReplaySource(
            f"{mission.name}-replay", mission, spec, trace, tick_s or DEFAULT_TICK_S, seed
        )
        source.origin = f"simulator trace {path}"
        source.counters = resimulate(spec, trace)
        return source
    except MissionError as exc:
        raise ReplayError(str(exc)) from None


def resimulate(spec: core.MissionSpec, trace: Sequence[Event]) -> Counters | None:
    """Per-step message counters from running the simulator again, if it reproduces `trace`."""
    from robot_agent.sim.runner import SimConfig, Simulation

    start, end = trace[0], trace[-1]
    if start.get("ev") != "start" or end.get("ev") != "end" or "seed" not in start:
        return None
    try:
        config = SimConfig(
            seed=int(start["seed"]),
            loss=float(start.get("loss", 0.0)),
            kills=tuple((str(e["robot"]), int(e["step"])) for e in trace if e["ev"] == "kill"),
            malfunctions=tuple(
                (str(e["robot"]), int(e["step"])) for e in trace if e["ev"] == "malfunction"
            ),
            max_steps=int(end["step"]),
            record_poses=any(e["ev"] == "pose" for e in trace),
        )
        sim = Simulation(spec, config)
    except (ValueError, KeyError, TypeError):
        return None
    robots = sim.order
    received = dict.fromkeys(robots, 0)
    take = sim.network.take

    def counting_take(step: int, robot: str) -> list[Any]:
        got = take(step, robot)
        received[robot] += len(got)
        return got

    sim.network.take = counting_take  # type: ignore[method-assign]
    counters = Counters(robots, [], [], [])
    while not sim.done and sim.now < config.max_steps:
        sim.step()
        counters.sent.append([sim.network.sent_by[r] for r in robots])
        counters.received.append([received[r] for r in robots])
        counters.dropped.append(sim.network.dropped)
    sim.result()
    again = json.loads(json.dumps(sim.trace))
    if again != json.loads(json.dumps(list(trace))):
        return None
    if not counters.dropped:
        counters.sent.append([0] * len(robots))
        counters.received.append([0] * len(robots))
        counters.dropped.append(0)
    return counters


# --------------------------------------------------------------------------- state


@dataclass
class RobotTrack:
    spec: core.RobotSpec
    position: tuple[float, float]
    alive: bool = True
    healthy: bool = True
    died: int | None = None
    role: str | None = None
    task: str | None = None
    warnings: int = 0


@dataclass
class ReplayState:
    """The fold of the trace up to `step` (see the module rules)."""

    source: ReplaySource
    step: int = -1
    robots: dict[str, RobotTrack] = field(default_factory=dict)
    roles: dict[str, dict[str, set[str]]] = field(default_factory=dict)  # task -> role -> ids
    progress: dict[str, int] = field(default_factory=dict)
    achieved: list[str] = field(default_factory=list)
    active_time: int = 0
    warnings: int = 0
    ended: bool = False
    completed: bool = False
    steps_total: int | None = None

    def __post_init__(self) -> None:
        for r in sorted(self.source.spec.team, key=lambda r: r.id):
            self.robots[r.id] = RobotTrack(r, r.start)
        self.tasks = {t.id: t for t in self.source.spec.tasks}
        self.progress = dict.fromkeys(self.tasks, 0)
        self.poses = any(e.get("ev") == "pose" for e in self.source.trace)

    def apply(self, e: Event) -> None:
        kind = e.get("ev")
        robot = self.robots.get(str(e.get("robot", "")))
        if kind == "role" and robot is not None:
            task, role = str(e.get("task")), str(e.get("role"))
            holders = self.roles.setdefault(task, {}).setdefault(role, set())
            if e.get("op") == "begin":
                holders.add(robot.spec.id)
                robot.role, robot.task = role, task
            else:
                holders.discard(robot.spec.id)
                if robot.role == role and robot.task == task:
                    robot.role = robot.task = None
        elif kind == "warning":
            self.warnings += 1
            if robot is not None:
                robot.warnings += 1
        elif kind == "kill" and robot is not None:
            robot.alive = False
            robot.died = int(e.get("step", 0))
        elif kind == "revive" and robot is not None:
            # back as a fresh member (services/protocol/trace.py): alive, holding no role
            for by_role in self.roles.values():
                for ids in by_role.values():
                    ids.discard(robot.spec.id)
            robot.alive, robot.died = True, None
            robot.role = robot.task = None
        elif kind == "malfunction" and robot is not None:
            robot.healthy = False
        elif kind == "pose" and robot is not None:
            robot.position = (float(e["x"]), float(e["y"]))
        elif kind == "work":
            tid = str(e.get("task"))
            listed = [str(r) for r in e.get("robots", [])]
            self.active_time += len(listed)
            if tid in self.progress:
                self.progress[tid] = int(e.get("progress", 0))
                if not self.poses:
                    for rid in listed:
                        if rid in self.robots:
                            self.robots[rid].position = self.tasks[tid].location
        elif kind == "achieved":
            tid = str(e.get("task"))
            if tid in self.tasks and tid not in self.achieved:
                self.achieved.append(tid)
                self.progress[tid] = self.tasks[tid].work
        elif kind == "end":
            self.ended = True
            self.completed = bool(e.get("completed"))
            self.steps_total = int(e.get("steps", e.get("step")) or 0)

    # ------------------------------------------------------------------ views

    def holders(self, task: str, role: str) -> list[str]:
        ids = self.roles.get(task, {}).get(role, set())
        return sorted(r for r in ids if self.robots[r].alive)

    def cost(self, rid: str, task: str | None) -> float:
        if task is None or task not in self.tasks:
            return 0.0
        r = self.robots[rid]
        return round(
            construction_cost(r.spec, r.position, self.tasks[task], self.progress[task]), 3
        )

    def task_rows(self) -> list[dict[str, Any]]:
        rows = []
        for t in self.source.spec.tasks:
            leaders = self.holders(t.id, "leader")
            members = self.holders(t.id, "member")
            done = t.id in self.achieved
            if done:
                state = "achieved"
            elif leaders or members:
                state = "executing"
            elif self.holders(t.id, "auctioneer"):
                state = "auctioned"
            else:
                state = "free"
            rows.append(
                {
                    "id": t.id,
                    "kind": t.kind,
                    "reqno": t.reqno,
                    "state": state,
                    "leader": None if done or not leaders else leaders[0],
                    "members": [] if done else sorted(set(leaders) | set(members)),
                    "progress": max(0, min(t.work, self.progress[t.id])),
                    "work": t.work,
                }
            )
        return rows

    def coalitions(self) -> list[dict[str, Any]]:
        out = []
        for t in self.source.spec.tasks:
            if t.id in self.achieved:
                continue
            members = self.holders(t.id, "member")
            for leader in self.holders(t.id, "leader"):
                team = sorted({leader, *members})
                out.append(
                    {
                        "task": t.id,
                        "leader": leader,
                        "members": team,
                        "max_cost": max(self.cost(r, t.id) for r in team),
                        "mission": self.source.mission_id,
                        "step": max(self.step, 0),
                    }
                )
        return sorted(out, key=lambda c: (c["task"], c["leader"]))

    def robot_row(self, rid: str) -> dict[str, Any]:
        r = self.robots[rid]
        step = max(self.step, 0)
        counters = self.source.counters
        sent = received = None
        if counters is not None and rid in counters.robots:
            i, at = counters.robots.index(rid), counters.at(step)
            sent, received = counters.sent[at][i], counters.received[at][i]
        role = r.role if r.alive else None
        task = r.task if r.alive else None
        leader = None
        if role == "leader":
            leader = rid
        elif role == "member" and task is not None:
            leaders = self.holders(task, "leader")
            leader = leaders[0] if leaders else None
        tick = self.source.tick_s
        return {
            "id": rid,
            "capabilities": sorted(r.spec.capabilities),
            "alive": r.alive,
            "mission": self.source.mission_id,
            "step": step,
            "role": role,
            "task": task,
            "leader": leader,
            "position": [round(r.position[0], 3), round(r.position[1], 3)],
            "last_seen": round((step - r.died) * tick, 3) if r.died is not None else 0.0,
            "healthy": r.healthy,
            "sent": sent,
            "received": received,
            "dropped": None,
            "malformed": 0,
            "warnings": r.warnings,
            "cost": self.cost(rid, task),
            "speed": r.spec.speed,
            "host": None,
            "pid": None,
            "died_step": r.died,
        }

    def totals(self) -> tuple[int | None, int | None]:
        """Messages sent and deliveries dropped so far (None without counters)."""
        counters = self.source.counters
        if counters is None:
            return None, None
        at = counters.at(max(self.step, 0))
        return sum(counters.sent[at]), counters.dropped[at]

    def mission(self) -> dict[str, Any]:
        src = self.source
        tasks = self.task_rows()
        step = max(self.step, 0)
        sent, dropped = self.totals()
        state = ("completed" if self.completed else "failed") if self.ended else "running"
        elapsed = round(step * src.tick_s, 3)
        return {
            "id": src.mission_id,
            "name": src.spec.name,
            "state": state,
            "reason": "" if state != "failed" else "the recorded run ended incomplete",
            "stalled": "",
            "created_at": 0.0,
            "start_at": 0.0,
            "finished_at": elapsed if self.ended else None,
            "seed": src.seed,
            "tick_s": src.tick_s,
            "team": [r.id for r in src.spec.team],
            "tasks": tasks,
            "achieved": sum(1 for t in tasks if t["state"] == "achieved"),
            "steps": self.steps_total if self.steps_total is not None else step + 1,
            "active_time": self.active_time,
            "elapsed_s": elapsed,
            "warnings": self.warnings,
            "messages": sent,
            "dropped": dropped,
        }

    def sample(self) -> dict[str, Any]:
        """One chart sample: the page keeps the same ones from live updates."""
        sent, dropped = self.totals()
        alive = [r for r in self.robots.values() if r.alive]
        return {
            "t": round(max(self.step, 0) * self.source.tick_s, 3),
            "achieved": len(self.achieved),
            "sent": sent,
            "dropped": dropped,
            "alive": len(alive),
            "busy": sum(1 for r in alive if r.role in ("leader", "member")),
        }


def streamed(source: ReplaySource, e: Event) -> tuple[str, dict[str, Any]] | None:
    """A trace event as the live commander streams it ("event" or "warning"), if at all."""
    kind = str(e.get("ev"))
    if kind in QUIET:
        return None
    who = "world" if kind in WORLD_EVENTS else str(e.get("robot", "world"))
    data = {"source": who, "mission": source.mission_id} | e
    return ("warning" if kind == "warning" else "event"), data


# --------------------------------------------------------------------------- player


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
        self._sent_robots: dict[str, dict[str, Any]] = {}
        self._sent_coalitions: list[dict[str, Any]] = []
        self._sent_mission: dict[str, Any] | None = None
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

    def snapshot(self) -> dict[str, Any]:
        state = self.state
        t = state.step * self.source.tick_s
        return {
            "robots": [state.robot_row(rid) for rid in state.robots],
            "coalitions": state.coalitions(),
            "mission": state.mission(),
            "zenoh": True,
            "replay": self.status(),
            "history": [h for h in self.timeline.history if h["t"] <= t + 1e-9],
            "log": [{"event": ev, "data": d} for ev, d in self.log[-LOG_KEEP:]],
        }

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
            self.hub.publish("coalition", {"coalitions": rows})
        mission = s.mission()
        if _mission_sig(mission) != _mission_sig(self._sent_mission):
            self._sent_mission = mission
            self.hub.publish("mission", mission)

    def _publish_status(self) -> None:
        st = self.status()
        if st != self._sent_status:
            self._sent_status = st
            self.hub.publish("replay", st)


def _mission_sig(m: dict[str, Any] | None) -> tuple[Any, ...]:
    if m is None:
        return ()
    return (
        m["state"],
        m["achieved"],
        m["warnings"],
        m["messages"],
        tuple((t["state"], t["progress"], t["leader"], tuple(t["members"])) for t in m["tasks"]),
    )


# --------------------------------------------------------------------------- app


class ReplayControl(BaseModel):
    """Body of POST /api/v1/replay."""

    model_config = ConfigDict(extra="forbid")

    action: Literal["play", "pause", "seek", "speed"]
    step: int | None = Field(default=None, ge=0, description="seek: the step to show")
    speed: float | None = Field(
        default=None, gt=0, le=1000, description="play, speed: x real time at the trace's tick"
    )


def create_app(player: Player) -> FastAPI:
    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        async def clock() -> None:
            while True:
                player.tick()
                await asyncio.sleep(CLOCK_S)

        task = asyncio.get_running_loop().create_task(clock(), name="replay clock")
        try:
            yield
        finally:
            task.cancel()
            player.hub.close()

    app = FastAPI(
        title="mrcf replay",
        summary="The operator dashboard over a recorded trace.",
        version="1.0.0",
        lifespan=lifespan,
        openapi_url="/api/v1/openapi.json",
    )
    api = APIRouter(prefix="/api/v1")

    @api.get("/health")
    async def health() -> dict[str, Any]:
        return {"status": "ok", "replay": player.status()}

    @api.get("/dashboard/config")
    async def config() -> dict[str, Any]:
        return {
            "mode": "replay",
            "auth": False,
            "faults": False,
            "tick_s": player.source.tick_s,
            "replay": player.status(),
        }

    @api.get("/dashboard/missions/{mission_id}")
    async def definition(mission_id: str) -> dict[str, Any]:
        if mission_id != player.source.mission_id:
            raise HTTPException(
                status.HTTP_404_NOT_FOUND,
                f"this replay shows mission {player.source.mission_id!r}, not {mission_id!r}",
            )
        return {"id": mission_id, "mission": player.source.definition()}

    @api.get("/replay")
    async def replay_status() -> dict[str, Any]:
        return player.status()

    @api.post("/replay")
    async def replay_control(body: ReplayControl) -> dict[str, Any]:
        if body.action == "play":
            player.play(body.speed)
        elif body.action == "pause":
            player.pause()
        elif body.action == "seek":
            if body.step is None:
                raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "seek needs 'step'")
            player.seek(body.step)
        else:
            if body.speed is None:
                raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "speed needs 'speed'")
            player.set_speed(body.speed)
        return player.status()

    @api.get("/events")
    async def events() -> EventSourceResponse:
        return EventSourceResponse(player.hub.stream(player.snapshot), ping=15)

    app.include_router(api)
    app.include_router(static_router)
    return app


def run(
    trace: str,
    mission: str | None = None,
    port: int = DEFAULT_PORT,
    speed: float = 1.0,
    tick_s: float | None = None,
    paused: bool = False,
    bind: str = "127.0.0.1",
) -> int:
    """`mrcf replay`: load, print where to look, serve until Ctrl-C."""
    if tick_s is not None and not 0.005 < tick_s <= 5.0:
        print(f"mrcf replay: --tick must be in (0.005, 5] seconds, got {tick_s}", file=sys.stderr)
        return 2
    try:
        source = load_source(trace, mission, tick_s)
        player = Player(source, speed, playing=not paused)
    except ReplayError as exc:
        print(f"mrcf replay: {exc}", file=sys.stderr)
        return 1
    counters = "re-simulated" if source.counters is not None else "not recorded"
    print(f"replay     {source.origin}: mission {source.spec.name}, {player.last} steps")
    print(f"counters   messages {counters}; tick {source.tick_s:g} s, speed x{speed:g}")
    print(f"dashboard  http://{bind}:{port}/", flush=True)
    uvicorn.run(create_app(player), host=bind, port=port, log_level="warning")
    return 0
