"""The fault injector's state: rules, agents, kills and the schedule, behind one lock.

Rules:
- The rule set is the active drop / delay / partition rules. Every change (add, delete,
  reset, expiry) bumps `version` and publishes the whole set on `mrcf/faults/rules`; the
  set is also re-published every `publish_every_s` (1 s) so that late agents catch up.
- `version` starts at the start time in milliseconds and grows by at least one per
  change (`max(version + 1, now_ms)`): a restarted injector's set supersedes the old one
  at every agent (robot_agent/drop.py adopts only newer versions, and none more than
  MAX_AHEAD_MS ahead of its clock).
- The injector is the one source of the rule set (one injector per fabric): a set on
  `mrcf/faults/rules` that is not its own is counted as malformed; when the agents would
  adopt it (its version is not below the injector's, and not beyond MAX_AHEAD_MS), the
  injector answers with its own set under a version above it, at most once per
  `publish_every_s`, so the agents follow the injector again. (Until the fabric has
  access control, issue 15, a forger that keeps publishing keeps winning a second at a
  time.)
- With a `state_path`, the set (rules and version) is saved on every change and read
  back at start: a restarted injector's rules come back (those expired meanwhile
  excepted), under a newer version.
- Expired rules (`expires_at <= now`) are pruned by `tick()`; agents also stop applying
  them on their own at `expires_at`.
- A kill is not a rule: it acts at once and is kept in a bounded list of recent kills.
  Kill targets must be known agents (announced on `mrcf/robot/*/spec` or alive on
  `mrcf/alive/*`); if one is unknown, nobody is killed. With a Docker backend
  (`containers`, netem/docker.py) the robot's container is SIGKILLed through the engine
  (`method: "docker"`); without one, or when the engine refuses, netem/killer.py's local
  SIGKILL or fabric KillOrder applies.
- With a Docker backend a partition rule also cuts each target's container off the
  network for as long as the rule is active: cut when it is added (or restored), healed
  when it is deleted, reset or expires and no other active partition names the robot.
  The rule itself still goes to the agents (their message layer keeps the island apart
  from the others in any case). An engine failure is logged and named in the answer's
  `cuts`; the rule stays.
- The injector does no I/O of its own but `publish(key, payload)` and the kill itself;
  a driver (netem/service.py) feeds it the fabric's samples and calls `tick()`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from netem import killer
from netem.docker import Containers, DockerError
from netem.schedule import Schedule, ScheduleEntry
from netem.schemas import (
    AgentView,
    CutOutcome,
    FaultBody,
    FaultCreated,
    FaultsView,
    Health,
    KillMethod,
    KillOutcome,
    KillRequest,
    ResetDone,
    ScheduleItem,
    ScheduleView,
    to_rule,
)
from services.protocol import keys
from services.protocol.fabric import Received
from services.protocol.faults import MAX_AHEAD_MS, FaultRule, FaultRules
from services.protocol.wire import (
    KillOrder,
    MissionAnnounce,
    RobotAnnounce,
    WireError,
    decode,
    encode,
)

log = logging.getLogger("netem")

Publish = Callable[[str, bytes], None]
PUBLISH_EVERY_S = 1.0
KILL_HISTORY = 100


class UnknownRule(LookupError):
    def __init__(self, rule_id: str) -> None:
        super().__init__(f"no active fault rule with id {rule_id!r}")
        self.rule_id = rule_id


class UnknownRobots(LookupError):
    def __init__(self, robots: list[str], known: list[str]) -> None:
        super().__init__(
            f"unknown robots {robots}: the injector has seen no announcement or liveliness "
            f"token from them (known: {known or 'none'}); nobody was killed"
        )
        self.robots = robots


@dataclass
class _Agent:
    announce: RobotAnnounce | None = None
    announced_at: float | None = None
    alive: bool = False


class FaultInjector:
    def __init__(
        self,
        publish: Publish,
        *,
        schedule: Schedule | None = None,
        clock: Callable[[], float] = time.time,
        hostname: str | None = None,
        publish_every_s: float = PUBLISH_EVERY_S,
        state_path: Path | None = None,
        containers: Containers | None = None,
    ) -> None:
        self._publish = publish
        self._containers = containers
        self._cut: set[str] = set()  # robots whose containers are off the network
        self._clock = clock
        self._hostname = hostname
        self._every = publish_every_s
        self._lock = threading.RLock()
        self._rules: dict[str, FaultRule] = {}
        self._version = int(clock() * 1000)
        self._last_publish = -math.inf
        self._superseded_at = -math.inf
        self._agents: dict[str, _Agent] = {}
        self._kills: deque[KillOutcome] = deque(maxlen=KILL_HISTORY)
        self._malformed = 0
        self._schedule = schedule
        self._armed = False
        self._run: tuple[str, float] | None = None
        self._next = 0
        self._items: list[ScheduleItem] = self._fresh_items()
        self._state_path = state_path
        self._restore()
        if containers is not None:  # a partition that ended while no injector ran
            held = {t for r in self._rules.values() if r.type == "partition" for t in r.targets}
            try:
                containers.reconcile(held)
            except DockerError as exc:
                log.error("could not heal the robots no partition holds: %s", exc)
        self._sync_cuts()

    # ------------------------------------------------------------------ API

    @property
    def version(self) -> int:
        with self._lock:
            return self._version

    def add(self, req: FaultBody) -> FaultCreated:
        """Create a rule (drop, delay, partition) or kill now; raises UnknownRobots."""
        with self._lock:
            now = self._clock()
            rule = to_rule(req, _new_id(req.type), now)
            if isinstance(req, KillRequest):
                kills = self._kill(req, rule, now)
                return FaultCreated(**rule.model_dump(), version=self._version, kills=kills)
            self._rules[rule.id] = rule
            self._changed(now)
            log.info("rule %s added: %s", rule.id, rule.model_dump_json(exclude={"v"}))
            cuts = self._sync_cuts() if rule.type == "partition" else None
            return FaultCreated(**rule.model_dump(), version=self._version, cuts=cuts)

    def remove(self, rule_id: str) -> FaultRule:
        with self._lock:
            rule = self._rules.pop(rule_id, None)
            if rule is None:
                raise UnknownRule(rule_id)
            self._changed(self._clock())
            log.info("rule %s deleted", rule_id)
            self._sync_cuts()
            return rule

    def reset(self) -> ResetDone:
        """Clear every rule (not the kill history, not the schedule)."""
        with self._lock:
            n = len(self._rules)
            self._rules.clear()
            self._changed(self._clock())
            log.info("reset: %d rules cleared", n)
            self._sync_cuts()
            return ResetDone(version=self._version, cleared=n)

    def view(self) -> FaultsView:
        with self._lock:
            sched = None
            if self._schedule is not None:
                sched = ScheduleView(
                    source=self._schedule.source,
                    armed=self._armed,
                    mission_id=self._run[0] if self._run else None,
                    start_at=self._run[1] if self._run else None,
                    items=[i.model_copy() for i in self._items],
                )
            return FaultsView(
                version=self._version,
                rules=list(self._rules.values()),
                kills=list(self._kills),
                schedule=sched,
            )

    def agents(self) -> list[AgentView]:
        with self._lock:
            now = self._clock()
            out = []
            for robot, a in sorted(self._agents.items()):
                ann = a.announce
                out.append(
                    AgentView(
                        id=robot,
                        alive=a.alive,
                        pid=ann.pid if ann else None,
                        host=ann.host if ann else None,
                        announced_s_ago=(
                            round(now - a.announced_at, 3) if a.announced_at is not None else None
                        ),
                    )
                )
            return out

    def health(self) -> Health:
        with self._lock:
            return Health(
                version=self._version,
                rules=len(self._rules),
                agents=len(self._agents),
                malformed=self._malformed,
            )

    # ------------------------------------------------------------------ driver

    def handle(self, item: Received) -> None:
        """One sample from the fabric: a RobotAnnounce, a liveliness change, a mission."""
        with self._lock:
            try:
                self._handle(item)
            except (WireError, ValueError) as exc:
                self._malformed += 1
                log.debug("dropped payload on %s: %s", item.key, exc)

    def tick(self) -> float:
        """Prune, run due schedule entries, publish when due; returns the next deadline."""
        with self._lock:
            now = self._clock()
            changed = self._prune(now)
            changed |= self._run_schedule(now)
            if changed:
                self._changed(now)
                self._sync_cuts()
            elif now - self._last_publish >= self._every:
                self._publish_rules(now)
            return self._next_deadline()

    def publish_now(self) -> None:
        with self._lock:
            self._publish_rules(self._clock())

    # ------------------------------------------------------------------ internals

    def _handle(self, item: Received) -> None:
        key = item.key
        if key == keys.FAULT_RULES:
            if not item.deleted:
                self._on_rules(decode(FaultRules, item.payload))
            return
        if key == keys.MISSION_CURRENT:
            if not item.deleted:
                self._on_mission(decode(MissionAnnounce, item.payload))
            return
        robot = keys.robot_of(key)
        agent = self._agents.setdefault(robot, _Agent())
        if key == keys.alive(robot):
            agent.alive = not item.deleted
        elif key == keys.spec(robot) and not item.deleted:
            ann = decode(RobotAnnounce, item.payload)
            if ann.id != robot:
                raise WireError(f"RobotAnnounce for {ann.id!r} on {key}")
            agent.announce = ann
            agent.announced_at = self._clock()

    def _sync_cuts(self) -> list[CutOutcome] | None:
        """Cut the containers active partitions name and heal the others (Docker only)."""
        if self._containers is None:
            return None
        want = {t for r in self._rules.values() if r.type == "partition" for t in r.targets}
        outcomes: list[CutOutcome] = []
        for robot in sorted(want - self._cut):
            outcomes.append(self._docker_cut(robot, cut=True))
        for robot in sorted(self._cut - want):
            outcomes.append(self._docker_cut(robot, cut=False))
        return outcomes

    def _docker_cut(self, robot: str, cut: bool) -> CutOutcome:
        assert self._containers is not None
        try:
            detail = self._containers.cut(robot) if cut else self._containers.heal(robot)
        except DockerError as exc:
            log.error("%s of %s failed: %s", "cut" if cut else "heal", robot, exc)
            if not cut:  # gone or unreachable: nothing more to heal
                self._cut.discard(robot)
            return CutOutcome(
                robot=robot, action="cut" if cut else "heal", ok=False, detail=str(exc)
            )
        if cut:
            self._cut.add(robot)
        else:
            self._cut.discard(robot)
        log.warning("%s %s: %s", "cut" if cut else "healed", robot, detail)
        return CutOutcome(robot=robot, action="cut" if cut else "heal", ok=True, detail=detail)

    def _changed(self, now: float) -> None:
        self._version = max(self._version + 1, int(now * 1000))
        self._publish_rules(now)
        self._save()

    def _on_rules(self, rules: FaultRules) -> None:
        """A rule set on the fabric: ours (a re-publication) or not (module docstring)."""
        if rules.version == self._version and rules.rules == list(self._rules.values()):
            return
        self._malformed += 1
        now = self._clock()
        adopted = self._version <= rules.version <= int(now * 1000) + MAX_AHEAD_MS
        if not adopted or now - self._superseded_at < self._every:
            return
        log.warning("a rule set not the injector's (version %d): superseding it", rules.version)
        self._superseded_at = now
        self._version = rules.version
        self._changed(now)

    def _save(self) -> None:
        if self._state_path is None:
            return
        path = self._state_path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        try:
            tmp.write_bytes(
                encode(FaultRules(version=self._version, rules=list(self._rules.values())))
            )
            os.replace(tmp, path)
        except OSError as exc:  # the rules still apply; only a restart would lose them
            log.error("could not keep the rule set in %s: %s", path, exc)

    def _restore(self) -> None:
        if self._state_path is None:
            return
        try:
            saved = decode(FaultRules, self._state_path.read_bytes())
        except FileNotFoundError:
            return
        except WireError as exc:
            log.error("%s unreadable, starting with no rules: %s", self._state_path, exc)
            with contextlib.suppress(OSError):
                self._state_path.unlink()
            return
        now = self._clock()
        self._rules = {r.id: r for r in saved.rules if r.active(now)}
        self._version = max(self._version, saved.version + 1)
        log.info("%d rules restored from %s", len(self._rules), self._state_path)

    def _publish_rules(self, now: float) -> None:
        self._last_publish = now
        rules = FaultRules(version=self._version, rules=list(self._rules.values()))
        self._publish(keys.FAULT_RULES, encode(rules))

    def _prune(self, now: float) -> bool:
        expired = [r.id for r in self._rules.values() if not r.active(now)]
        for rule_id in expired:
            del self._rules[rule_id]
            log.info("rule %s expired", rule_id)
        return bool(expired)

    def _next_deadline(self) -> float:
        deadline = self._last_publish + self._every
        for rule in self._rules.values():
            if rule.expires_at is not None:
                deadline = min(deadline, rule.expires_at)
        if self._armed and self._run is not None and self._schedule is not None:
            entries = self._schedule.entries
            if self._next < len(entries):
                deadline = min(deadline, self._run[1] + entries[self._next].at_s)
        return deadline

    def _kill(self, req: KillRequest, rule: FaultRule, now: float) -> list[KillOutcome]:
        unknown = [r for r in req.targets if r not in self._agents]
        if unknown:
            raise UnknownRobots(unknown, sorted(self._agents))
        outcomes = []
        for robot in req.targets:
            ann = self._agents[robot].announce
            if self._containers is not None:
                try:
                    detail = self._containers.kill(robot)
                except DockerError as exc:
                    log.error("docker kill of %s failed, trying the others: %s", robot, exc)
                else:
                    outcome = KillOutcome(
                        rule_id=rule.id,
                        robot=robot,
                        at=now,
                        method="docker",
                        pid=ann.pid if ann else None,
                        host=ann.host if ann else None,
                        detail=detail,
                    )
                    self._record_kill(outcome)
                    outcomes.append(outcome)
                    continue
            local = killer.check_local(ann, self._hostname)
            pid, host = (ann.pid, ann.host) if ann else (None, None)
            method: KillMethod
            if local.ok and pid is not None and killer.sigkill(pid) == "killed":
                method, detail = "sigkill", f"SIGKILL sent to pid {pid} ({local.detail})"
            else:
                if local.ok and pid is not None:
                    local = killer.LocalKill(False, f"pid {pid} exited before the SIGKILL")
                self._publish(keys.kill(robot), encode(KillOrder(robot=robot)))
                method = "kill_order"
                detail = f"KillOrder published on {keys.kill(robot)} ({local.detail})"
            outcome = KillOutcome(
                rule_id=rule.id,
                robot=robot,
                at=now,
                method=method,
                pid=pid,
                host=host,
                detail=detail,
            )
            self._record_kill(outcome)
            outcomes.append(outcome)
        return outcomes

    def _record_kill(self, outcome: KillOutcome) -> None:
        self._kills.append(outcome)
        log.warning("killed %s by %s: %s", outcome.robot, outcome.method, outcome.detail)

    # ------------------------------------------------------------------ schedule

    def _fresh_items(self) -> list[ScheduleItem]:
        if self._schedule is None:
            return []
        return [
            ScheduleItem(index=e.index, at_s=e.at_s, type=e.fault.type)
            for e in self._schedule.entries
        ]

    def _on_mission(self, ann: MissionAnnounce) -> None:
        if self._schedule is None:
            return
        if ann.state == "running":
            run = (ann.mission_id, ann.start_at)
            if run != self._run:
                self._armed, self._run, self._next = True, run, 0
                self._items = self._fresh_items()
                log.info("schedule armed for %s (start_at %.3f)", *run)
        elif self._armed:
            self._armed = False
            for item in self._items:
                if item.state == "pending":
                    item.state, item.detail = "skipped", f"mission {ann.state} before it was due"
            log.info("schedule disarmed: mission %s is %s", ann.mission_id, ann.state)

    def _run_schedule(self, now: float) -> bool:
        if not self._armed or self._run is None or self._schedule is None:
            return False
        changed = False
        entries = self._schedule.entries
        while self._next < len(entries) and self._run[1] + entries[self._next].at_s <= now:
            entry = entries[self._next]
            changed |= self._apply(entry, self._items[self._next], self._run[1] + entry.at_s, now)
            self._next += 1
        return changed

    def _apply(self, entry: ScheduleEntry, item: ScheduleItem, due: float, now: float) -> bool:
        fault = entry.fault
        rule_id = _new_id(fault.type)
        item.rule_id = rule_id
        duration = getattr(fault, "duration_s", None)
        expires_at = due + duration if duration is not None else None
        if expires_at is not None and expires_at <= now:
            item.state, item.detail = "skipped", "its duration had passed when the injector saw it"
            return False
        rule = to_rule(fault, rule_id, now, expires_at)
        if isinstance(fault, KillRequest):
            try:
                kills = self._kill(fault, rule, now)
            except UnknownRobots as exc:
                item.state, item.detail = "failed", str(exc)
                log.warning("schedule entry %d: %s", entry.index, exc)
                return False
            item.state = "applied"
            item.detail = "; ".join(f"{k.robot}: {k.method}" for k in kills)
            return False
        self._rules[rule.id] = rule
        item.state, item.detail = "applied", f"late by {now - due:.3f} s"
        log.info("schedule entry %d applied: rule %s", entry.index, rule.id)
        return True


def _new_id(kind: str) -> str:
    return f"{kind}-{uuid.uuid4().hex[:10]}"
