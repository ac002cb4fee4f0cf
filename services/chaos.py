"""`mrcf chaos`: a seeded fault campaign against the real local deployment.

Each run starts a fresh deployment (`mrcf up --no-mission` on free ports with a data
directory of its own: services/testbed.py `start_deployment`; killed robots stay dead by
design, so every run starts clean), uploads the mission over REST with the run's seed,
applies the run's fault schedule, waits for a terminal mission state against a deadline,
reads what the commander kept, stops the deployment, then merges and validates the trace
(services/trace_check.py) and measures recovery and losses. A baseline run of the same
seed without faults gives the steps to compare with.

Rules:
- Seeds: run i of `--runs N --seed S` has seed S + i; the seed picks its schedule
  (`make_schedule`, a pure function: the same seed, robots, window and kinds give the
  same schedule) and is the mission's run seed (POST /api/v1/missions?seed=), for the
  faulted run and its baseline alike.
- Schedule: 2-4 faults (`--count`) of distinct kinds, at most one of each, so at most one
  robot is killed (construction-9 stays staffable), robot faults on distinct robots; times
  (`at_s`, seconds after the mission's step 0) are drawn in the window from 10% to 60% of
  the seed's simulated duration (the simulator's steps x tick, `expected_duration_s`), at
  least MIN_GAP_S apart when the window allows. Kinds:
  robot_kill (POST /faults {"type": "kill"}, else SIGKILL of the pid in launcher.json),
  robot_stop (SIGSTOP of the agent's process group, SIGCONT after a seeded 5-20 s),
  partition (one robot for 15 s), drop (every robot, rate 0.2-0.5, 10-20 s),
  delay (every robot, 50-300 ms, 10-20 s), and router_kill, world_kill, commander_kill,
  faults_kill (SIGKILL of the service's pid in launcher.json; the launcher restarts it).
- Nothing is retried and nothing is hidden: a fault that cannot be applied (no pid, the
  injector refused) keeps its `error`; a rule (partition, drop, delay) due while the
  injector is down (after a faults_kill) waits for it at most INJECTOR_WAIT_S and its
  `method` says how late it came, else it keeps the error; a robot_kill then SIGKILLs the
  pid and says so; a fault due after the mission ended is recorded as not applied. Every
  wait has a deadline; a run that hits one is recorded as not completed with the reason
  (which wait, the last state seen).
- A monitor samples every SAMPLE_S: GET /api/v1/missions/{id} (state, steps, achieved),
  each infrastructure service's pid (launcher.json) and whether it is up (commander: it
  answers; faults: GET /health; router: its port accepts; world: its process runs).
- recovery_s, per fault (and per kind in a run): seconds from the fault's end until the
  mission visibly progresses again. The end of a kill is the kill, of robot_stop the
  SIGCONT, of a rule its expiry. Infrastructure: the service is back (a new pid, up) and
  then the world step in GET /missions/{id} exceeds the last one seen before the kill.
  Robot faults and rules: a task is achieved after the fault's end (the achieved count
  exceeds the one at its end). A mission that completes counts as progress. None when
  the mission never progressed again ("not recovered") or ended during the fault.
- lost, what a user would lose, measured before the deployment stops: world events of
  world.jsonl (achieved per task, kill per robot, end; work by count) and agents' role
  and warning events of <robot>.jsonl missing from the commander's event log (GET
  /missions/{id}/events, read until nothing is missing or SETTLE_S passed); robots the
  world marked dead, and robot processes that exited, without being killed by the
  schedule; fault rules still unexpired at a fault-injector kill that the restarted
  injector no longer lists; a mission the commander no longer knows (404).
- Output: OUT/chaos.json {"runs": [{"seed", "faults", "completed", "violations",
  "steps", "recovery_s", "lost", "baseline_steps", ...}], "summary": {...}}, OUT/chaos.md
  (a table per run and the summary), each run's data in OUT/runs/<seed>-faults/ and
  OUT/runs/<seed>-baseline/ (logs, traces, the commander's store). Exit 0 when every run
  completed with no violation and nothing lost, 1 otherwise, 2 on bad usage.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import statistics
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import httpx

from robot_agent.core.model import MissionSpec
from services.mission import MissionError, load_mission
from services.testbed import (
    LocalDeployment,
    deployment_ready,
    poll,
    port_open,
    process_running,
    start_deployment,
    stop_deployment,
)
from services.trace_check import TraceCheckError, check_dir

__all__ = [
    "INFRA",
    "KINDS",
    "Config",
    "Fault",
    "Sample",
    "campaign",
    "expected_duration_s",
    "lost_items",
    "make_schedule",
    "parse_count",
    "recovery",
    "render_markdown",
    "summarize",
]

ROBOT_KINDS: Final = ("robot_kill", "robot_stop", "partition")
RULE_KINDS: Final = ("drop", "delay")
# Infrastructure faults and the launcher service each one SIGKILLs.
INFRA: Final = {
    "router_kill": "router",
    "world_kill": "world",
    "commander_kill": "commander",
    "faults_kill": "faults",
}
KINDS: Final = (*ROBOT_KINDS, *RULE_KINDS, *INFRA)
TERMINAL: Final = frozenset({"completed", "aborted", "failed", "rejected"})

MIN_GAP_S = 3.0
STOP_S = (5.0, 20.0)
PARTITION_S = 15.0
DROP_RATE = (0.2, 0.5)
DELAY_MS = (50, 300)
RULE_S = (10.0, 20.0)
WINDOW = (0.1, 0.6)  # of the expected duration
MIN_AT_S = 2.0
INJECTOR_WAIT_S = 20.0  # a rule due while the fault injector is down waits this long for it

SAMPLE_S = 0.25
READY_TIMEOUT_S = 120.0
START_TIMEOUT_S = 60.0
SETTLE_S = 5.0
HTTP_S = 2.0


# --------------------------------------------------------------------------- schedules


@dataclass(frozen=True, slots=True)
class Fault:
    """One scheduled fault; `at_s` is seconds after the mission's step 0."""

    kind: str
    target: str  # a robot id, "*" (every robot) or the infrastructure service
    at_s: float
    duration_s: float | None = None
    rate: float | None = None
    ms: int | None = None

    @property
    def end_s(self) -> float:
        return self.at_s + (self.duration_s or 0.0)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "target": self.target, "at_s": self.at_s}
        for key in ("duration_s", "rate", "ms"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        return out


def make_schedule(
    seed: int,
    robots: Sequence[str],
    window: tuple[float, float],
    kinds: Iterable[str] = KINDS,
    count: tuple[int, int] = (2, 4),
    min_gap_s: float = MIN_GAP_S,
) -> tuple[Fault, ...]:
    """The seed's fault schedule (see the module rules). Pure: no I/O, no global state."""
    wanted = set(kinds)
    unknown = wanted - set(KINDS)
    if unknown:
        raise ValueError(f"unknown fault kinds {sorted(unknown)}; known: {', '.join(KINDS)}")
    pool = [k for k in KINDS if k in wanted]
    low, high = count
    if not pool or not 1 <= low <= high:
        raise ValueError(f"need at least one kind and 1 <= min <= max faults, got {count}")
    start, stop = window
    if not 0 <= start <= stop:
        raise ValueError(f"window must be 0 <= start <= stop, got {window}")
    rng = random.Random(seed)
    n = min(rng.randint(low, high), len(pool))
    chosen = rng.sample(pool, n)
    on_robots = [k for k in chosen if k in ROBOT_KINDS]
    team = sorted(robots)
    if len(on_robots) > len(team):
        raise ValueError(f"{len(on_robots)} robot faults need as many robots, got {team}")
    targets = iter(rng.sample(team, len(on_robots)))
    gap = min(min_gap_s, (stop - start) / (n - 1)) if n > 1 else 0.0
    offsets = sorted(rng.uniform(start, stop - gap * (n - 1)) for _ in range(n))
    faults: list[Fault] = []
    for i, (kind, offset) in enumerate(zip(chosen, offsets, strict=True)):
        at = round(offset + gap * i, 1)
        if kind == "robot_kill":
            faults.append(Fault(kind, next(targets), at))
        elif kind == "robot_stop":
            faults.append(Fault(kind, next(targets), at, round(rng.uniform(*STOP_S), 1)))
        elif kind == "partition":
            faults.append(Fault(kind, next(targets), at, PARTITION_S))
        elif kind == "drop":
            rate = round(rng.uniform(*DROP_RATE), 2)
            faults.append(Fault(kind, "*", at, round(rng.uniform(*RULE_S), 1), rate=rate))
        elif kind == "delay":
            ms = rng.randint(*DELAY_MS)
            faults.append(Fault(kind, "*", at, round(rng.uniform(*RULE_S), 1), ms=ms))
        else:
            faults.append(Fault(kind, INFRA[kind], at))
    return tuple(faults)


def parse_count(text: str) -> tuple[int, int]:
    """`N` or `MIN-MAX` faults per run."""
    low, sep, high = text.partition("-")
    try:
        pair = (int(low), int(high)) if sep else (int(low), int(low))
    except ValueError:
        raise ValueError(f"--count expects N or MIN-MAX, got {text!r}") from None
    if not 1 <= pair[0] <= pair[1]:
        raise ValueError(f"--count expects 1 <= MIN <= MAX, got {text!r}")
    return pair


def expected_duration_s(spec: MissionSpec, seed: int, tick_s: float) -> float:
    """The seed's lossless simulated mission, in seconds at `tick_s` (the deployment
    takes 0.98x to 1.03x of it, docs/results.md)."""
    from robot_agent.sim.runner import SimConfig, run_sim

    result = run_sim(spec, SimConfig(seed=seed, record_trace=False))
    return result.steps * tick_s


def schedule_window(expected_s: float) -> tuple[float, float]:
    return (max(MIN_AT_S, WINDOW[0] * expected_s), max(MIN_AT_S, WINDOW[1] * expected_s))


# --------------------------------------------------------------------------- monitoring


@dataclass(frozen=True, slots=True)
class Sample:
    """What the monitor saw at `t` (seconds after the mission's step 0)."""

    t: float
    status: int | None  # HTTP status of GET /missions/{id}; None: the commander did not answer
    state: str | None
    steps: int | None
    achieved: int | None
    reason: str
    pids: Mapping[str, int | None]
    up: Mapping[str, bool]


class Monitor:
    """Samples the deployment every SAMPLE_S on a daemon thread until `stop()`."""

    def __init__(self, dep: LocalDeployment, mission_id: str, clock: Callable[[], float]) -> None:
        self.dep = dep
        self.mission_id = mission_id
        self.clock = clock
        self.samples: list[Sample] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="chaos monitor", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10)

    @property
    def latest(self) -> Sample | None:
        with self._lock:
            return self.samples[-1] if self.samples else None

    def history(self) -> list[Sample]:
        with self._lock:
            return list(self.samples)

    def _loop(self) -> None:
        while not self._stop.is_set():
            sample = self.sample()
            with self._lock:
                self.samples.append(sample)
            self._stop.wait(SAMPLE_S)

    def sample(self) -> Sample:
        dep = self.dep
        t = self.clock()
        services = dep.plan().get("services")
        services = services if isinstance(services, dict) else {}
        pids: dict[str, int | None] = {}
        for name in INFRA.values():
            entry = services.get(name)
            pid = entry.get("pid") if isinstance(entry, dict) else None
            pids[name] = pid if isinstance(pid, int) and pid > 0 else None
        status: int | None = None
        body: dict[str, Any] = {}
        try:
            r = httpx.get(f"{dep.api}/api/v1/missions/{self.mission_id}", timeout=HTTP_S)
            status = r.status_code
            if r.is_success:
                body = r.json()
        except (httpx.HTTPError, ValueError):
            pass
        try:
            faults_up = httpx.get(f"{dep.faults}/api/v1/health", timeout=HTTP_S).is_success
        except httpx.HTTPError:
            faults_up = False
        world = services.get("world")
        up = {
            "commander": status is not None,
            "faults": faults_up,
            "router": port_open(dep.zenoh_port),
            "world": isinstance(world, dict)
            and world.get("state") == "running"
            and process_running(pids["world"]),
        }
        return Sample(
            t=round(t, 3),
            status=status,
            state=str(body["state"]) if "state" in body else None,
            steps=int(body["steps"]) if isinstance(body.get("steps"), int) else None,
            achieved=int(body["achieved"]) if isinstance(body.get("achieved"), int) else None,
            reason=str(body.get("reason") or ""),
            pids=pids,
            up=up,
        )


def recovery(fault: Mapping[str, Any], samples: Sequence[Sample]) -> tuple[float | None, str]:
    """(seconds, how) of one applied fault record (see the module rules)."""
    applied = fault.get("applied_at_s")
    end = fault.get("ended_at_s")
    if applied is None or end is None:
        return None, "not applied"
    kind = str(fault["kind"])
    before = [s for s in samples if s.t <= end]
    after = [s for s in samples if s.t > end]
    if any(s.state in TERMINAL for s in before) or fault.get("ended_by_mission"):
        return None, "mission ended during the fault"
    if kind in INFRA:
        service = INFRA[kind]
        old = fault.get("old_pid")
        seen = [s.steps for s in before if s.steps is not None]
        last = seen[-1] if seen else -1
        back = next(
            (s for s in after if s.pids.get(service) not in (None, old) and s.up.get(service)),
            None,
        )
        if back is None:
            return None, f"not recovered: {service} not back"
        moved = next(
            (
                s
                for s in after
                if s.t >= back.t
                and (s.state == "completed" or (s.steps is not None and s.steps > last))
            ),
            None,
        )
        if moved is None:
            return None, f"not recovered: {service} back after {back.t - end:.1f} s, no progress"
        return round(moved.t - end, 2), f"{service} back after {back.t - end:.1f} s"
    counts = [s.achieved for s in before if s.achieved is not None]
    base = counts[-1] if counts else 0
    moved = next(
        (
            s
            for s in after
            if s.state == "completed" or (s.achieved is not None and s.achieved > base)
        ),
        None,
    )
    if moved is None:
        return None, "not recovered: no task achieved after the fault"
    return round(moved.t - end, 2), "a task achieved" if moved.state != "completed" else "completed"


# --------------------------------------------------------------------------- losses


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out: list[dict[str, Any]] = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue  # empty, or cut short by a SIGKILL
        if isinstance(e, dict):
            out.append(e)
    return out


def lost_items(
    trace_dir: Path,
    events: Sequence[Mapping[str, Any]] | None,
    robots: Sequence[str],
    killed: Iterable[str],
    processes: Mapping[str, Mapping[str, Any]],
) -> list[dict[str, Any]]:
    """What a user would lose (see the module rules): `events` is the commander's event
    log (None: unreadable), `processes` the robots' entries of launcher.json."""
    killed = set(killed)
    out: list[dict[str, Any]] = []
    world = _read_jsonl(trace_dir / "world.jsonl")
    if events is None:
        out.append({"kind": "event_log", "detail": "the commander's event log could not be read"})
    else:
        logged: Counter[tuple[str, str]] = Counter()
        achieved_logged: set[str] = set()
        kills_logged: set[str] = set()
        for e in events:
            raw = e.get("data")
            data: Mapping[str, Any] = raw if isinstance(raw, dict) else {}
            source, kind = str(data.get("source", "")), str(e.get("kind", ""))
            logged[(source, kind)] += 1
            if source == "world" and kind == "achieved":
                achieved_logged.add(str(data.get("task")))
            if source == "world" and kind == "kill":
                kills_logged.add(str(data.get("robot")))
        for e in world:
            if e.get("ev") == "achieved" and str(e.get("task")) not in achieved_logged:
                out.append(
                    {
                        "kind": "achieved_event",
                        "task": e.get("task"),
                        "detail": f"{e.get('task')}: achieved by the world at step"
                        f" {e.get('step')}, missing from the commander's event log",
                    }
                )
            if e.get("ev") == "kill" and str(e.get("robot")) not in kills_logged:
                out.append(
                    {
                        "kind": "kill_event",
                        "robot": e.get("robot"),
                        "detail": f"{e.get('robot')}: seen dead by the world at step"
                        f" {e.get('step')}, missing from the commander's event log",
                    }
                )
        if any(e.get("ev") == "end" for e in world) and not logged[("world", "end")]:
            out.append({"kind": "end_event", "detail": "the commander's event log lacks the end"})
        sources = [("world", "work", sum(1 for e in world if e.get("ev") == "work"))]
        for rid in robots:
            trace = _read_jsonl(trace_dir / f"{rid}.jsonl")
            for ev in ("role", "warning"):
                sources.append((rid, ev, sum(1 for e in trace if e.get("ev") == ev)))
        for source, ev, n in sources:
            missing = n - logged[(source, ev)]
            if missing > 0:
                out.append(
                    {
                        "kind": "events",
                        "source": source,
                        "ev": ev,
                        "missing": missing,
                        "of": n,
                        "detail": f"{missing} of {n} {ev} events of {source} missing"
                        " from the commander's event log",
                    }
                )
    # A robot taken for dead (paused past its lease) is lost only if it never came back:
    # a `revive` after its last `kill` is the world taking it back as a fresh member.
    last_kill: dict[str, Mapping[str, Any]] = {}
    for e in world:
        rid = str(e.get("robot"))
        if e.get("ev") == "kill":
            last_kill[rid] = e
        elif e.get("ev") == "revive":
            last_kill.pop(rid, None)
    for rid, e in sorted(last_kill.items()):
        if rid not in killed:
            out.append(
                {
                    "kind": "robot",
                    "robot": rid,
                    "detail": f"{rid}: marked dead by the world at step {e.get('step')},"
                    " never killed, never back",
                }
            )
    for rid in robots:
        proc = processes.get(rid, {})
        if rid not in killed and proc and proc.get("state") not in ("running", None):
            out.append(
                {
                    "kind": "robot_process",
                    "robot": rid,
                    "detail": f"{rid}: its process is {proc.get('state')} (exit code"
                    f" {proc.get('returncode')}), never killed",
                }
            )
    return out


# --------------------------------------------------------------------------- one run


@dataclass(frozen=True, slots=True)
class Config:
    mission: Path
    out: Path
    runs: int = 1
    seed: int = 0
    tick: float = 0.1
    timeout_s: float = 120.0
    kinds: tuple[str, ...] = KINDS
    count: tuple[int, int] = (2, 4)
    baseline: bool = True


@dataclass
class _Applied:
    """A fault of the schedule and what happened to it."""

    fault: Fault
    record: dict[str, Any] = field(default_factory=dict)
    cont_at: float | None = None  # robot_stop: when to SIGCONT (mission seconds)
    pgid: int | None = None

    def __post_init__(self) -> None:
        self.record = self.fault.to_json() | {
            "applied_at_s": None,
            "ended_at_s": None,
            "method": "",
            "error": None,
            "recovery_s": None,
            "recovery": "",
        }


def say(line: str) -> None:
    print(line, flush=True)


class _Run:
    """One deployment, one mission, one schedule (see the module rules)."""

    def __init__(
        self,
        config: Config,
        seed: int,
        schedule: Sequence[Fault],
        workdir: Path,
        mission_body: dict[str, Any],
        robots: Sequence[str],
    ) -> None:
        self.config = config
        self.seed = seed
        self.faults = [_Applied(f) for f in sorted(schedule, key=lambda f: f.at_s)]
        self.workdir = workdir
        self.body = mission_body
        self.robots = list(robots)
        self.result: dict[str, Any] = {
            "seed": seed,
            "faults": [],
            "completed": False,
            "state": None,
            "reason": "",
            "violations": [],
            "steps": None,
            "recovery_s": {},
            "lost": [],
            "mission_id": None,
            "trace_dir": None,
            "trace_checked": False,
            "trace_completed": None,
            "elapsed_s": None,
            "leftovers": [],
        }
        self.start_at: float | None = None
        self.mono0 = 0.0
        self.monitor: Monitor | None = None
        self.rules: list[tuple[str, str, float | None, float]] = []  # id, type, expires, made
        self.rule_checks: list[tuple[int | None, float]] = []  # faults kill: old pid, at
        # Seconds: until the deployment was ready, from step 0 to the mission's end, to stop.
        self.timings: dict[str, float] = {}

    # -- time

    def now_s(self) -> float:
        """Seconds since the mission's step 0."""
        return time.monotonic() - self.mono0

    # -- the run

    def execute(self) -> dict[str, Any]:
        began = time.monotonic()
        dep = start_deployment(self.workdir, self.config.tick)
        events: list[dict[str, Any]] | None = None
        processes: dict[str, Any] = {}
        try:
            events, processes = self._drive(dep)
        except Exception as exc:  # recorded, never hidden: the run failed in the harness
            self.result["reason"] = f"harness error: {type(exc).__name__}: {exc}"
        finally:
            self._continue_all("the run's end")
            if self.monitor is not None:
                self.monitor.stop()
            stopping = time.monotonic()
            self.result["leftovers"] = stop_deployment(dep)
            self.timings["stop"] = round(time.monotonic() - stopping, 1)
        self._finish(dep, events, processes)
        self.result["elapsed_s"] = round(time.monotonic() - began, 1)
        self.result["timings_s"] = self.timings
        return self.result

    def _drive(self, dep: LocalDeployment) -> tuple[list[dict[str, Any]] | None, dict[str, Any]]:
        res = self.result
        began = time.monotonic()
        ready = poll(lambda: deployment_ready(dep, len(self.robots)), READY_TIMEOUT_S, 0.5)
        self.timings["ready"] = round(time.monotonic() - began, 1)
        if ready is None:
            res["reason"] = (
                f"deployment not ready within {READY_TIMEOUT_S:g} s (the commander did not"
                f" see {len(self.robots)} robots announced); see {self.workdir}/launcher.log"
            )
            return None, {}
        try:
            r = httpx.post(
                f"{dep.api}/api/v1/missions",
                params={"seed": self.seed},
                json=self.body,
                headers=dep.auth,
                timeout=30.0,
            )
        except httpx.HTTPError as exc:
            res["reason"] = f"upload failed: {exc}"
            return None, {}
        if r.status_code != 202:
            res["reason"] = f"upload refused: {r.status_code} {r.text[:300]}"
            return None, {}
        mission_id = str(r.json()["id"])
        res["mission_id"] = mission_id

        def started() -> dict[str, Any] | None:
            m = dep.try_get(f"/api/v1/missions/{mission_id}", timeout=HTTP_S)
            if isinstance(m, dict) and (m.get("start_at") or m.get("state") in TERMINAL):
                return m
            return None

        m = poll(started, START_TIMEOUT_S, 0.1)
        if m is None or not m.get("start_at"):
            state = m.get("state") if m else None
            res["reason"] = f"mission not started within {START_TIMEOUT_S:g} s (state {state})"
            res["state"] = state
            return self._events(dep, mission_id), self._processes(dep)
        self.start_at = float(m["start_at"])
        self.mono0 = time.monotonic() - (time.time() - self.start_at)
        self.monitor = Monitor(dep, mission_id, self.now_s)
        self.monitor.start()
        self._loop(dep)
        self.timings["mission"] = round(self.now_s(), 1)
        final = poll(
            lambda: dep.try_get(f"/api/v1/missions/{mission_id}", timeout=HTTP_S),
            SETTLE_S,
            0.2,
        )
        if isinstance(final, dict):
            res["state"] = final.get("state")
            res["completed"] = final.get("state") == "completed"
            if final.get("reason") and not res["reason"]:
                res["reason"] = str(final["reason"])
        elif not res["reason"]:
            latest = self.monitor.latest
            res["reason"] = (
                "the commander no longer knows the mission (404)"
                if latest is not None and latest.status == 404
                else "the commander did not answer GET /missions/{id} at the end"
            )
        if self.rule_checks:
            self._check_rules(dep)  # the injector never came back during the run
        events = self._settled_events(dep, mission_id)
        return events, self._processes(dep)

    def _loop(self, dep: LocalDeployment) -> None:
        assert self.monitor is not None
        deadline = self.config.timeout_s
        pending = list(self.faults)
        while True:
            now = self.now_s()
            latest = self.monitor.latest
            if latest is not None and latest.state in TERMINAL:
                break
            if now >= deadline:
                seen = f"state {latest.state}, step {latest.steps}" if latest else "nothing"
                self.result["reason"] = (
                    f"no terminal state within {deadline:g} s of the mission's start"
                    f" (last seen: {seen})"
                )
                break
            while pending and pending[0].fault.at_s <= now:
                if not self._apply(dep, pending[0]):
                    break  # the injector is down: again on the next pass
                pending.pop(0)
            for a in self.faults:
                if a.cont_at is not None and a.cont_at <= now:
                    self._continue(a, None)
            if self.rule_checks:
                self._maybe_check_rules(dep)
            due = [a.fault.at_s for a in pending] + [
                a.cont_at for a in self.faults if a.cont_at is not None
            ]
            wait = min([0.1, *(d - now for d in due if d > now)])
            time.sleep(max(0.01, wait))
        ended = "the mission ended first" if self.result["reason"] == "" else "the deadline"
        for a in pending:
            a.record.pop("unreachable", None)
            a.record["error"] = f"not applied: {ended}"

    # -- faults

    def _apply(self, dep: LocalDeployment, a: _Applied) -> bool:
        """Apply `a` now; False to try again later (a rule while the injector is down)."""
        f, rec = a.fault, a.record
        at = round(self.now_s(), 2)
        if f.kind in ("partition", "drop", "delay"):
            body: dict[str, Any] = {"type": f.kind, "targets": [f.target]}
            body["duration_s"] = f.duration_s
            if f.rate is not None:
                body["rate"] = f.rate
            if f.ms is not None:
                body["ms"] = f.ms
            rec["error"] = None
            created = self._post_fault(dep, body, rec)
            if created is None and rec.get("unreachable") and at < f.at_s + INJECTOR_WAIT_S:
                return False
            rec.pop("unreachable", None)
            late = round(at - f.at_s, 2)
            say(
                f"    {at:6.1f} s  {f.kind} {f.target}"
                + (f": {rec['error']}" if rec["error"] else "")
            )
            if created is not None:
                rec.update(applied_at_s=at, ended_at_s=round(at + (f.duration_s or 0), 2))
                rec["method"] = f"fault injector rule {created.get('id')}"
                if late >= 1.0:
                    rec["method"] += f", {late:g} s late: the fault injector was down"
                expires = created.get("expires_at")
                self.rules.append(
                    (
                        str(created.get("id")),
                        f.kind,
                        float(expires) if isinstance(expires, int | float) else None,
                        time.time(),
                    )
                )
            return True
        say(f"    {at:6.1f} s  {f.kind} {f.target}")
        if f.kind == "robot_kill":
            created = self._post_fault(dep, {"type": "kill", "targets": [f.target]}, rec)
            rec.pop("unreachable", None)
            if created is not None:
                kills = created.get("kills") or [{}]
                rec["method"] = f"fault injector ({kills[0].get('method', '?')})"
            else:
                pid = dep.pid(f.target)
                if pid is None:
                    rec["error"] = f"{rec['error']}; no pid of {f.target} in launcher.json"
                    return True
                _signal(pid, signal.SIGKILL, group=False)
                rec["method"] = f"SIGKILL pid {pid} (the fault injector failed: {rec['error']})"
                rec["error"] = None
            rec.update(applied_at_s=at, ended_at_s=at)
            return True
        if f.kind == "robot_stop":
            pid = dep.pid(f.target)
            if pid is None or not process_running(pid):
                rec["error"] = f"no running process of {f.target} in launcher.json"
                return True
            _signal(pid, signal.SIGSTOP, group=True)
            a.pgid = pid
            a.cont_at = at + (f.duration_s or 0.0)
            rec.update(applied_at_s=at, method=f"SIGSTOP process group {pid}")
            return True
        service = INFRA[f.kind]
        pid = dep.pid(service)
        if pid is None or not process_running(pid):
            rec["error"] = f"no running {service} process in launcher.json"
            return True
        _signal(pid, signal.SIGKILL, group=False)
        rec.update(applied_at_s=at, ended_at_s=at, method=f"SIGKILL pid {pid}", old_pid=pid)
        if f.kind == "faults_kill":
            self.rule_checks.append((pid, time.time()))
        return True

    def _post_fault(
        self, dep: LocalDeployment, body: dict[str, Any], rec: dict[str, Any]
    ) -> dict[str, Any] | None:
        try:
            r = httpx.post(
                f"{dep.faults}/api/v1/faults", json=body, headers=dep.auth, timeout=HTTP_S
            )
        except httpx.HTTPError as exc:
            rec["error"] = f"fault injector unreachable: {type(exc).__name__}"
            rec["unreachable"] = True
            return None
        if r.status_code != 201:
            rec["error"] = f"fault injector answered {r.status_code}: {r.text[:200]}"
            return None
        created: dict[str, Any] = r.json()
        return created

    def _continue(self, a: _Applied, why: str | None) -> None:
        if a.pgid is None:
            return
        _signal(a.pgid, signal.SIGCONT, group=True)
        at = round(self.now_s(), 2)
        a.record["ended_at_s"] = at
        if why is not None:
            a.record["ended_by_mission"] = True
            a.record["method"] += f"; SIGCONT at {why}"
        else:
            say(f"    {at:6.1f} s  SIGCONT {a.fault.target}")
        a.pgid = None
        a.cont_at = None

    def _continue_all(self, why: str) -> None:
        for a in self.faults:
            if a.pgid is not None:
                self._continue(a, why)

    def _maybe_check_rules(self, dep: LocalDeployment) -> None:
        assert self.monitor is not None
        latest = self.monitor.latest
        if latest is None or not latest.up.get("faults"):
            return
        if all(latest.pids.get("faults") not in (None, old) for old, _ in self.rule_checks):
            self._check_rules(dep)

    def _check_rules(self, dep: LocalDeployment) -> None:
        """Rules unexpired at a fault-injector kill that its successor no longer lists."""
        checks, self.rule_checks = self.rule_checks, []
        try:
            view = httpx.get(f"{dep.faults}/api/v1/faults", timeout=HTTP_S).json()
            active = {str(r.get("id")) for r in view.get("rules", []) if isinstance(r, dict)}
        except (httpx.HTTPError, ValueError, AttributeError):
            self.result["lost"].append(
                {"kind": "fault_rule", "detail": "the fault injector's rules could not be read"}
            )
            return
        now = time.time()
        killed_at = min(at for _, at in checks)
        for rid, kind, expires, made in self.rules:
            if made < killed_at and (expires is None or expires > now) and rid not in active:
                self.result["lost"].append(
                    {
                        "kind": "fault_rule",
                        "id": rid,
                        "detail": f"{kind} rule {rid}, unexpired, is gone after the fault"
                        " injector restarted",
                    }
                )

    # -- what the commander kept

    def _events(self, dep: LocalDeployment, mission_id: str) -> list[dict[str, Any]] | None:
        out: list[dict[str, Any]] = []
        after = 0
        while True:
            try:
                r = httpx.get(
                    f"{dep.api}/api/v1/missions/{mission_id}/events",
                    params={"after": after, "limit": 10_000},
                    timeout=10.0,
                )
                r.raise_for_status()
                page = r.json()
            except (httpx.HTTPError, ValueError):
                return None
            if not isinstance(page, list):
                return None
            out.extend(e for e in page if isinstance(e, dict))
            if len(page) < 10_000:
                return out
            after = int(page[-1]["seq"])

    def _settled_events(self, dep: LocalDeployment, mission_id: str) -> list[dict[str, Any]] | None:
        """The event log, read again until it lacks nothing of the traces or SETTLE_S."""
        trace_dir = dep.data / "traces" / mission_id
        deadline = time.monotonic() + SETTLE_S
        while True:
            events = self._events(dep, mission_id)
            gaps = lost_items(trace_dir, events, self.robots, self._killed(), {})
            if not any(g["kind"] != "robot" for g in gaps) or time.monotonic() > deadline:
                return events
            time.sleep(0.25)

    def _processes(self, dep: LocalDeployment) -> dict[str, Any]:
        services = dep.plan().get("services")
        if not isinstance(services, dict):
            return {}
        return {rid: services.get(rid, {}) for rid in self.robots}

    def _killed(self) -> set[str]:
        return {
            a.fault.target
            for a in self.faults
            if a.fault.kind == "robot_kill" and a.record["applied_at_s"] is not None
        }

    # -- after the deployment stopped

    def _finish(
        self,
        dep: LocalDeployment,
        events: list[dict[str, Any]] | None,
        processes: Mapping[str, Any],
    ) -> None:
        res = self.result
        samples = self.monitor.history() if self.monitor is not None else []
        by_kind: dict[str, float | None] = {}
        for a in self.faults:
            if a.record["applied_at_s"] is not None:
                seconds, how = recovery(a.record, samples)
                a.record["recovery_s"], a.record["recovery"] = seconds, how
                by_kind[a.fault.kind] = seconds
                if a.fault.kind in INFRA:
                    back = next(
                        (
                            s.pids.get(INFRA[a.fault.kind])
                            for s in samples
                            if s.t > a.record["applied_at_s"]
                            and s.pids.get(INFRA[a.fault.kind])
                            not in (None, a.record.get("old_pid"))
                        ),
                        None,
                    )
                    a.record["new_pid"] = back
            a.record.pop("ended_by_mission", None)
        res["faults"] = [a.record for a in self.faults]
        res["recovery_s"] = by_kind
        if any(s.status == 404 for s in samples):
            res["lost"].append(
                {"kind": "mission", "detail": "the commander answered 404 for the mission"}
            )
        mission_id = res["mission_id"]
        if mission_id is None:
            return
        trace_dir = dep.data / "traces" / mission_id
        res["trace_dir"] = str(trace_dir)
        if self.start_at is not None:
            res["lost"].extend(
                lost_items(trace_dir, events, self.robots, self._killed(), processes)
            )
        try:
            check = check_dir(trace_dir)
        except TraceCheckError as exc:
            res["reason"] = (res["reason"] + "; " if res["reason"] else "") + f"trace: {exc}"
            return
        res["trace_checked"] = True
        res["violations"] = check.to_json()["violations"]
        res["steps"] = check.steps
        res["trace_completed"] = check.completed


def _signal(pid: int, sig: signal.Signals, group: bool) -> None:
    try:
        if group:
            os.killpg(pid, sig)
        else:
            os.kill(pid, sig)
    except ProcessLookupError:
        pass


# --------------------------------------------------------------------------- campaign


def _median(values: Sequence[float]) -> float | None:
    return round(statistics.median(values), 2) if values else None


def summarize(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Completed, zero-violation runs, recovery per kind, steps with vs without faults."""
    kinds: dict[str, list[float | None]] = {}
    in_runs: dict[str, list[Mapping[str, Any]]] = {}
    for r in runs:
        for f in r["faults"]:
            if f.get("applied_at_s") is not None:
                kinds.setdefault(str(f["kind"]), []).append(f.get("recovery_s"))
                in_runs.setdefault(str(f["kind"]), []).append(r)
    recovery_by_kind = {}
    for kind in [k for k in KINDS if k in kinds]:
        values = [v for v in kinds[kind] if v is not None]
        recovery_by_kind[kind] = {
            "faults": len(kinds[kind]),
            "recovered": len(values),
            "median_s": _median(values),
            "worst_s": max(values) if values else None,
            # The runs this kind was applied in: completed, and clean (completed, no
            # violation, nothing lost). A run has several kinds: attribution is shared.
            "runs_completed": sum(1 for r in in_runs[kind] if r["completed"]),
            "runs_clean": sum(
                1 for r in in_runs[kind] if r["completed"] and not r["violations"] and not r["lost"]
            ),
        }
    with_faults = [int(r["steps"]) for r in runs if r["completed"] and r["steps"] is not None]
    baseline = [
        int(r["baseline_steps"])
        for r in runs
        if r.get("baseline_completed") and r.get("baseline_steps") is not None
    ]
    return {
        "runs": len(runs),
        "completed": sum(1 for r in runs if r["completed"]),
        "zero_violations": sum(1 for r in runs if r["trace_checked"] and not r["violations"]),
        "trace_checked": sum(1 for r in runs if r["trace_checked"]),
        "lost": sum(len(r["lost"]) for r in runs),
        "runs_with_losses": sum(1 for r in runs if r["lost"]),
        "recovery_s": recovery_by_kind,
        "steps_with_faults_median": _median(with_faults),
        "steps_baseline_median": _median(baseline),
        "baseline_completed": sum(1 for r in runs if r.get("baseline_completed")),
        "baselines": sum(1 for r in runs if "baseline_completed" in r),
    }


def _cell(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value).replace("|", "\\|")


def _rules(violations: Sequence[Mapping[str, Any]]) -> str:
    counts = Counter(str(v.get("rule")) for v in violations)
    return ", ".join(f"{k} {n}" for k, n in sorted(counts.items())) or "0"


def summary_lines(summary: Mapping[str, Any]) -> list[str]:
    n = summary["runs"]
    lines = [
        f"completed        {summary['completed']} of {n}",
        f"zero violations  {summary['zero_violations']} of {n}"
        f" (trace checked in {summary['trace_checked']})",
        f"lost             {summary['lost']} items in {summary['runs_with_losses']} runs",
    ]
    if summary["baselines"]:
        lines.append(
            f"steps            median {_cell(summary['steps_with_faults_median'])} with faults"
            f" (completed runs), {_cell(summary['steps_baseline_median'])} without"
            f" ({summary['baseline_completed']} of {summary['baselines']} baselines completed)"
        )
    for kind, rec in summary["recovery_s"].items():
        lines.append(
            f"recovery {kind:<15} median {_cell(rec['median_s'])} s, worst"
            f" {_cell(rec['worst_s'])} s ({rec['recovered']} of {rec['faults']} recovered;"
            f" runs with it: {rec['runs_completed']} completed, {rec['runs_clean']} clean)"
        )
    return lines


def render_markdown(runs: Sequence[Mapping[str, Any]], summary: Mapping[str, Any]) -> str:
    out = ["# Fault campaign", ""]
    for r in runs:
        state = r["state"] or "-"
        out.append(f"## Seed {r['seed']}: {'completed' if r['completed'] else 'NOT completed'}")
        out.append("")
        out.append(
            f"mission {_cell(r['mission_id'])}, state {state}"
            + (f" ({r['reason']})" if r["reason"] else "")
            + f"; steps {_cell(r['steps'])}, baseline {_cell(r.get('baseline_steps'))}"
            + f"; violations {_rules(r['violations'])}; lost {len(r['lost'])}"
        )
        out.append("")
        out.append("| at_s | kind | target | parameters | applied | method | recovery_s | how |")
        out.append("|---|---|---|---|---|---|---|---|")
        for f in r["faults"]:
            params = ", ".join(
                f"{k} {f[k]}" for k in ("duration_s", "rate", "ms") if f.get(k) is not None
            )
            applied = f["applied_at_s"] if f["applied_at_s"] is not None else f["error"]
            out.append(
                "| "
                + " | ".join(
                    _cell(x)
                    for x in (
                        f["at_s"],
                        f["kind"],
                        f["target"],
                        params or None,
                        applied,
                        f["method"] or None,
                        f["recovery_s"],
                        f["recovery"] or None,
                    )
                )
                + " |"
            )
        if r["violations"]:
            out.append("")
            out.append("Violations:")
            out.extend(f"- [{v['rule']}] {v['message']}" for v in r["violations"][:20])
            if len(r["violations"]) > 20:
                out.append(f"- ... {len(r['violations']) - 20} more")
        if r["lost"]:
            out.append("")
            out.append("Lost:")
            out.extend(f"- {item['kind']}: {item.get('detail', '')}" for item in r["lost"][:20])
            if len(r["lost"]) > 20:
                out.append(f"- ... {len(r['lost']) - 20} more")
        out.append("")
    out.append("## Summary")
    out.append("")
    out.append("| | |")
    out.append("|---|---|")
    n = summary["runs"]
    out.append(f"| completed | {summary['completed']} of {n} |")
    out.append(f"| zero-violation runs | {summary['zero_violations']} of {n} |")
    out.append(f"| lost items | {summary['lost']} in {summary['runs_with_losses']} runs |")
    out.append(
        f"| steps, median of completed runs | {_cell(summary['steps_with_faults_median'])}"
        f" with faults, {_cell(summary['steps_baseline_median'])} without |"
    )
    out.append("")
    out.append(
        "| fault kind | faults | recovered | median recovery_s | worst recovery_s"
        " | its runs completed | its runs clean |"
    )
    out.append("|---|---|---|---|---|---|---|")
    for kind, rec in summary["recovery_s"].items():
        out.append(
            f"| {kind} | {rec['faults']} | {rec['recovered']} | {_cell(rec['median_s'])}"
            f" | {_cell(rec['worst_s'])} | {rec['runs_completed']} | {rec['runs_clean']} |"
        )
    out.append("")
    out.append(
        "Clean: completed, no violation, nothing lost. A run applies several kinds, so a"
        " failure counts against each of them."
    )
    out.append("")
    out.append(
        "recovery_s: seconds from the fault's end (the kill, the SIGCONT, the rule's expiry)"
        " until the service is back (infrastructure) and the mission visibly progresses (the"
        " world step advances; for robot faults and rules, a task is achieved); see"
        " services/chaos.py."
    )
    return "\n".join(out) + "\n"


def _fresh(path: Path) -> Path:
    if path.exists():
        shutil.rmtree(path)
    return path


def campaign(config: Config) -> int:
    """Run the campaign, write OUT/chaos.json and OUT/chaos.md, print the summary."""
    if config.runs < 1:
        print("mrcf chaos: --runs must be at least 1", file=sys.stderr)
        return 2
    if not 0.005 < config.tick <= 5.0:
        print(
            f"mrcf chaos: --tick must be in (0.005, 5] seconds, got {config.tick}", file=sys.stderr
        )
        return 2
    try:
        mission = load_mission(config.mission)
        body = json.loads(config.mission.read_text(encoding="utf-8"))
        spec = mission.to_spec()
    except MissionError as exc:
        print(f"{config.mission}: invalid mission", file=sys.stderr)
        for err in exc.errors:
            print(f"  - {err}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"mrcf chaos: {config.mission}: {exc}", file=sys.stderr)
        return 2
    robots = [r.id for r in spec.team]
    try:
        schedules: dict[int, tuple[Fault, ...]] = {}
        for i in range(config.runs):
            seed = config.seed + i
            expected = expected_duration_s(spec, seed, config.tick)
            window = schedule_window(expected)
            schedules[seed] = make_schedule(seed, robots, window, config.kinds, config.count)
    except ValueError as exc:
        print(f"mrcf chaos: {exc}", file=sys.stderr)
        return 2
    config.out.mkdir(parents=True, exist_ok=True)
    runs: list[dict[str, Any]] = []
    for i, (seed, schedule) in enumerate(schedules.items()):
        say(f"run {i + 1}/{config.runs}  seed {seed}: {len(schedule)} faults")
        for f in schedule:
            say(f"    {f.at_s:6.1f} s  {f.kind} {f.target} (scheduled)")
        workdir = _fresh(config.out / "runs" / f"{seed}-faults")
        result = _Run(config, seed, schedule, workdir, body, robots).execute()
        say(
            f"  faults    {'completed' if result['completed'] else 'NOT completed'}"
            f" ({result['state']}{'; ' + result['reason'] if result['reason'] else ''}),"
            f" steps {result['steps']}, violations {_rules(result['violations'])},"
            f" lost {len(result['lost'])}, {result['elapsed_s']} s"
        )
        if config.baseline:
            base_dir = _fresh(config.out / "runs" / f"{seed}-baseline")
            base = _Run(config, seed, (), base_dir, body, robots).execute()
            result["baseline_steps"] = base["steps"]
            result["baseline_completed"] = base["completed"]
            result["baseline"] = {
                k: base[k]
                for k in (
                    "completed", "state", "reason", "steps", "violations", "lost",
                    "mission_id", "trace_dir", "trace_checked", "elapsed_s", "leftovers",
                )
            }  # fmt: skip
            say(
                f"  baseline  {'completed' if base['completed'] else 'NOT completed'},"
                f" steps {base['steps']}, violations {_rules(base['violations'])},"
                f" {base['elapsed_s']} s"
            )
        runs.append(result)
        _write(config.out, runs)
    summary = _write(config.out, runs)
    for line in summary_lines(summary):
        say(line)
    say(f"results in {config.out / 'chaos.json'} and {config.out / 'chaos.md'}")
    clean = all(r["completed"] and not r["violations"] and not r["lost"] for r in runs)
    return 0 if clean else 1


def _write(out: Path, runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    summary = summarize(runs)
    (out / "chaos.json").write_text(
        json.dumps({"runs": list(runs), "summary": summary}, indent=2) + "\n"
    )
    (out / "chaos.md").write_text(render_markdown(runs, summary))
    return summary
