"""What a run sees of the deployment: a `Sample` every SAMPLE_S taken by the `Monitor`,
`recovery` of a fault and `back_at` of a paused robot measured on the samples."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import httpx

from services.devtools.chaos.schedule import INFRA
from services.devtools.testbed import LocalDeployment, port_open, process_running

TERMINAL: Final = frozenset({"completed", "aborted", "failed", "rejected"})

SAMPLE_S = 0.25
HTTP_S = 2.0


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
    # GET /api/v1/robots, when the monitor reads it: robot -> (alive, the step of its last
    # RobotState), as answered at `robots_t` (a sample's reads take time; `t` is its
    # start); empty when not read or the commander did not answer
    robots: Mapping[str, tuple[bool, int | None]] = field(default_factory=dict)
    robots_t: float | None = None


class Monitor:
    """Samples the deployment every SAMPLE_S on a daemon thread until `stop()`; with
    `robots`, each sample also reads GET /api/v1/robots."""

    def __init__(
        self,
        dep: LocalDeployment,
        mission_id: str,
        clock: Callable[[], float],
        robots: bool = False,
    ) -> None:
        self.dep = dep
        self.mission_id = mission_id
        self.clock = clock
        self.robots = robots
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
        robots: dict[str, tuple[bool, int | None]] = {}
        robots_t: float | None = None
        if self.robots:
            try:
                rows = httpx.get(f"{dep.api}/api/v1/robots", timeout=HTTP_S).json()
            except (httpx.HTTPError, ValueError):
                rows = None
            robots_t = round(self.clock(), 3)
            for row in rows if isinstance(rows, list) else []:
                if isinstance(row, dict) and "id" in row:
                    step = row.get("step")
                    robots[str(row["id"])] = (
                        row.get("alive") is True,
                        step if isinstance(step, int) else None,
                    )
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
            robots=robots,
            robots_t=robots_t,
        )


def recovery(fault: Mapping[str, Any], samples: Sequence[Sample]) -> tuple[float | None, str]:
    """(seconds, how) of one applied fault record (see the rules in
    services/devtools/chaos/__init__.py)."""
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


def back_at(robot: str, resumed_at: float, tick: float, samples: Sequence[Sample]) -> float | None:
    """When a paused robot, SIGCONTed at `resumed_at` (seconds after step 0), was first
    seen back: the first sample after it in which the commander lists it alive (its
    liveliness token) with a RobotState of a step at or after the SIGCONT's. A resumed
    agent holds, publishing no state, until the world says whether it took it for dead,
    and then, if it did, until the world revives its next incarnation
    (robot_agent/agent.py): a state that new is the robot stepping again as a live team
    member. The time is the answer's (`robots_t`), of a sample begun after the SIGCONT;
    None when no sample shows that."""
    since = math.floor(resumed_at / tick)
    for s in samples:
        if s.t < resumed_at or s.robots_t is None:
            continue
        alive, step = s.robots.get(robot, (False, None))
        if alive and step is not None and step >= since:
            return s.robots_t
    return None
