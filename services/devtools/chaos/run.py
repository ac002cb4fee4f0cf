"""One run: a fresh deployment, one mission, one schedule applied (`_Run`); `Config`."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import httpx

from services.devtools.chaos.losses import (
    gather_own_traces,
    held_dead,
    lost_items,
    unrecorded,
    world_events,
)
from services.devtools.chaos.monitor import (
    HTTP_S,
    SAMPLE_S,
    TERMINAL,
    Monitor,
    Sample,
    back_at,
    recovery,
)
from services.devtools.chaos.schedule import INFRA, KINDS, ROLE_TARGETS, Fault
from services.devtools.testbed import (
    LocalDeployment,
    deployment_ready,
    poll,
    process_running,
    start_deployment,
    stop_deployment,
)
from services.devtools.trace_check import TraceCheckError, check_dir

INJECTOR_WAIT_S = 20.0  # a rule due while the fault injector is down waits this long for it
ROLE_WAIT_S = 5.0  # a fault on a role waits this long for a robot to hold it
READY_TIMEOUT_S = 120.0
START_TIMEOUT_S = 60.0
SETTLE_S = 5.0
BACK_WAIT_S = 20.0  # a robot paused past the mission's end has this long to come back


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
    """One deployment, one mission, one schedule (see the rules in
    services/devtools/chaos/__init__.py)."""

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
        self.log_read_traces: Path | None = None  # the traces when the event log was read
        self.unrecorded: list[dict[str, Any]] = []  # what the recorder lacks (losses.py)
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
        stops = any(a.fault.kind == "robot_stop" for a in self.faults)
        self.monitor = Monitor(dep, mission_id, self.now_s, robots=stops)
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
        # The recorder's copy against what the sources had written when the log was read
        # (they go on writing): once it holds what they said they hold.
        res["recorder"] = self._recorded(dep, mission_id)
        if self.log_read_traces is not None:
            self.unrecorded = unrecorded(
                self.log_read_traces, dep.trace_dir(mission_id), self._killed()
            )
        # Robots still paused: resumed now that the event log is read, and given until
        # BACK_WAIT_S after their SIGCONT to come back (`_back`).
        self._continue_all("the mission's end")
        self._await_back()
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
        if f.kind != "robot_stop" or f.target not in ROLE_TARGETS:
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
            target = f.target
            if target in ROLE_TARGETS:
                holder = self._role_holder(dep, ROLE_TARGETS[target])
                if holder is None:
                    if at < f.at_s + ROLE_WAIT_S:
                        return False  # nobody holds it right now: again on the next pass
                    rec["error"] = f"no robot held the role {ROLE_TARGETS[target]}"
                    return True
                target = holder
                rec["robot"], rec["role"] = holder, ROLE_TARGETS[f.target]
            pid = dep.pid(target)
            if pid is None or not process_running(pid):
                rec["error"] = f"no running process of {target} in launcher.json"
                return True
            # The time of the signal, not of the pass: asking who holds the role takes an
            # HTTP round trip, and the role may have begun during it.
            at = round(self.now_s(), 2)
            if f.target in ROLE_TARGETS:
                say(f"    {at:6.1f} s  {f.kind} {target} (holding {ROLE_TARGETS[f.target]})")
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

    def _role_holder(self, dep: LocalDeployment, role: str) -> str | None:
        """The first team robot (by id) holding `role` in the commander's view, alive,
        in this mission, and not the target of another robot fault of the run."""
        robots = dep.try_get("/api/v1/robots", timeout=HTTP_S)
        if not isinstance(robots, list):
            return None
        taken = {a.record.get("robot", a.fault.target) for a in self.faults}
        for r in sorted((r for r in robots if isinstance(r, dict)), key=lambda r: str(r.get("id"))):
            rid = str(r.get("id"))
            mine = r.get("mission") == self.result["mission_id"] and r.get("alive")
            if mine and r.get("role") == role and rid in self.robots and rid not in taken:
                return rid
        return None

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
            a.record["method"] += f"; SIGCONT at {why} ({at:g} s)"
        else:
            say(f"    {at:6.1f} s  SIGCONT {a.record.get('robot', a.fault.target)}")
        a.pgid = None
        a.cont_at = None

    def _continue_all(self, why: str) -> None:
        for a in self.faults:
            if a.pgid is not None:
                self._continue(a, why)

    def _paused(self) -> list[_Applied]:
        """The robot_stop faults applied and resumed."""
        return [
            a
            for a in self.faults
            if a.fault.kind == "robot_stop"
            and a.record["applied_at_s"] is not None
            and a.record["ended_at_s"] is not None
        ]

    def _await_back(self) -> None:
        """Poll the monitor's samples until every paused robot is back (`back_at`) or
        BACK_WAIT_S passed since the SIGCONT of each that is not."""
        paused = self._paused()
        if not paused or self.monitor is None:
            return
        monitor, tick = self.monitor, self.config.tick
        began = time.monotonic()

        def all_back() -> bool:
            samples = monitor.history()
            return all(
                back_at(self._robot(a), a.record["ended_at_s"], tick, samples) is not None
                for a in paused
            )

        latest = max(a.record["ended_at_s"] for a in paused)
        poll(all_back, max(0.0, latest + BACK_WAIT_S - self.now_s()), SAMPLE_S)
        self.timings["back"] = round(time.monotonic() - began, 1)
        samples = monitor.history()
        for a in paused:
            rid, resumed = self._robot(a), a.record["ended_at_s"]
            if a.record.get("ended_by_mission"):
                say(f"    {resumed:6.1f} s  SIGCONT {rid} (the mission's end)")
            seen = back_at(rid, resumed, tick, samples)
            if seen is not None:
                say(f"    {seen:6.1f} s  {rid} back, {seen - resumed:.1f} s after its SIGCONT")
            else:
                say(f"    {self.now_s():6.1f} s  {rid} NOT back since its SIGCONT at {resumed:g} s")

    @staticmethod
    def _robot(a: _Applied) -> str:
        return str(a.record.get("robot", a.fault.target))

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
        """The event log, read again until it lacks nothing of the traces or SETTLE_S.

        The traces as they were at that read are kept (`log_read_traces`): the robots go on
        stepping after the mission ends, so what they write afterwards, before the
        deployment stops, is not missing from a log read earlier."""
        deadline = time.monotonic() + SETTLE_S
        snapshot = dep.data / "log-read-traces"
        sources = [*self.robots, "world"]
        while True:
            # What each source wrote on its own disk, against what the commander logged.
            gather_own_traces(partial(dep.own_trace, mission_id=mission_id), sources, snapshot)
            events = self._events(dep, mission_id)
            gaps = lost_items(snapshot, events, self.robots, self._killed(), {})
            if not any(g["kind"] != "robot" for g in gaps) or time.monotonic() > deadline:
                self.log_read_traces = snapshot
                return events
            time.sleep(0.25)

    def _recorded(self, dep: LocalDeployment, mission_id: str) -> dict[str, Any] | None:
        """The recorder's account of the trace, once complete or after SETTLE_S."""
        deadline = time.monotonic() + SETTLE_S
        while True:
            status = dep.try_get(f"/api/v1/missions/{mission_id}/trace", timeout=HTTP_S)
            done = isinstance(status, dict) and status.get("complete") is True
            if done or time.monotonic() > deadline:
                return status if isinstance(status, dict) else None
            time.sleep(0.25)

    def _processes(self, dep: LocalDeployment) -> dict[str, Any]:
        services = dep.plan().get("services")
        if not isinstance(services, dict):
            return {}
        return {rid: services.get(rid, {}) for rid in self.robots}

    def _killed(self) -> set[str]:
        """The robots the schedule killed. A paused one is resumed, and whether it came
        back is its fault's `came_back` (`_back`)."""
        return {
            self._robot(a)
            for a in self.faults
            if a.record["applied_at_s"] is not None and a.fault.kind == "robot_kill"
        }

    # -- after the deployment stopped

    def _back(
        self, samples: Sequence[Sample], world: Sequence[Mapping[str, Any]]
    ) -> list[dict[str, Any]]:
        """Each paused robot's `resumed_after_mission`, `came_back`, `back_after_resume_s`
        and `back` (how), and the lost items of those not back: back is seen by the monitor
        (`back_at`: alive at the commander, stepping again since its SIGCONT) and not held
        dead by the world at the end of its trace."""
        dead = held_dead(world)
        end = next((e for e in world if e.get("ev") == "end"), None)
        end_s = int(end["step"]) * self.config.tick if end is not None else None
        out: list[dict[str, Any]] = []
        for a in self._paused():
            rec, rid = a.record, self._robot(a)
            resumed = float(rec["ended_at_s"])
            # resumed at the mission's end, or on schedule but after the world's `end` (the
            # harness sees the terminal state a sample later): only back after the mission
            after = bool(rec.get("ended_by_mission")) or (end_s is not None and resumed >= end_s)
            when = "after the mission's end" if after else "during the mission"
            rec["resumed_after_mission"] = after
            seen = back_at(rid, resumed, self.config.tick, samples)
            kill = dead.get(rid)
            rec["came_back"] = seen is not None and kill is None
            if rec["came_back"]:
                assert seen is not None
                rec["back_after_resume_s"] = round(max(0.0, seen - resumed), 2)
                rec["back"] = (
                    f"back {rec['back_after_resume_s']:g} s after its SIGCONT at {resumed:g} s"
                    f" ({when}): alive at the commander, stepping again"
                )
                continue
            rec["back_after_resume_s"] = None
            looked = samples[-1].t - resumed if samples else 0.0
            why = []
            if seen is None:
                why.append("the commander never listed it alive and stepping since")
            if kill is not None:
                why.append(f"the world holds it dead since step {kill.get('step')}")
            rec["back"] = (
                f"NOT back {max(0.0, looked):.1f} s after its SIGCONT at {resumed:g} s"
                f" ({when}): " + "; ".join(why)
            )
            out.append(
                {
                    "kind": "robot",
                    "robot": rid,
                    "detail": f"{rid}: paused at {rec['applied_at_s']:g} s, {rec['back']}",
                }
            )
        return out

    def _finish(
        self,
        dep: LocalDeployment,
        events: list[dict[str, Any]] | None,
        processes: Mapping[str, Any],
    ) -> None:
        res = self.result
        samples = self.monitor.history() if self.monitor is not None else []
        mission_id = res["mission_id"]
        trace_dir = dep.trace_dir(mission_id) if mission_id is not None else None
        not_back = self._back(samples, world_events(trace_dir) if trace_dir else [])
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
        if trace_dir is None:
            return
        res["trace_dir"] = str(trace_dir)
        if self.start_at is not None:
            # the event log against the traces as they were when it was read; deaths and
            # revives against the final world trace; a paused robot not back is its own
            # item (`_back`), not the world's "never back"
            own, sources = dep.data / "own-traces", [*self.robots, "world"]
            gather_own_traces(partial(dep.own_trace, mission_id=mission_id), sources, own)
            read = self.log_read_traces or own
            logged = lost_items(read, events, self.robots, self._killed(), processes)
            final = lost_items(own, [], self.robots, self._killed(), processes)
            res["lost"].extend(self.unrecorded)
            paused = {self._robot(a) for a in self._paused()}
            res["lost"].extend(
                [g for g in logged if g["kind"] not in ("robot", "robot_process")]
                + [
                    g
                    for g in final
                    if g["kind"] == "robot_process"
                    or (g["kind"] == "robot" and g.get("robot") not in paused)
                ]
                + not_back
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
