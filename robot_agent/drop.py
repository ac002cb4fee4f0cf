"""The agents' message-fault layer: every coordination message in and out passes here.

Zenoh runs over TCP, so packet loss on the wire only becomes delay; message loss is
injected here, per delivery, from the fault injector's rules (services/protocol/faults.py).
The layer owns a seeded `random.Random`, so a seed fixes which deliveries an agent drops.
"""

from __future__ import annotations

import random
import time

from services.protocol.faults import MAX_AHEAD_MS, FaultRules


class DropLayer:
    def __init__(self, robot: str, rng: random.Random) -> None:
        self.robot = robot
        self.rng = rng
        self.rules = FaultRules()
        self.dropped_in = 0
        self.delayed_out = 0

    def update(self, rules: FaultRules, now_s: float | None = None) -> bool:
        """Adopt a newer rule set; returns whether it was adopted. A version more than
        MAX_AHEAD_MS ahead of this clock is no injector's (they are its clock in ms): a
        forgery that would lock out every later set, refused."""
        now_ms = (time.time() if now_s is None else now_s) * 1000
        if rules.version > now_ms + MAX_AHEAD_MS:
            return False
        if rules.version <= self.rules.version and self.rules.version:
            return False
        self.rules = rules
        return True

    def keep_incoming(self, src: str, kind: str, now_s: float) -> bool:
        """Whether a delivery from `src` of a message of `kind` reaches this robot."""
        keep = 1.0
        me = self.robot
        for rule in self.rules.rules:
            if not rule.active(now_s):
                continue
            if rule.type == "partition":
                inside = rule.targets_robot(me)
                if inside != rule.targets_robot(src):
                    self.dropped_in += 1
                    return False
            elif rule.type == "drop" and rule.rate > 0:
                if rule.kinds is not None and kind not in rule.kinds:
                    continue
                if rule.targets_robot(me) or rule.targets_robot(src):
                    keep *= 1.0 - rule.rate
        if keep < 1.0 and self.rng.random() >= keep:
            self.dropped_in += 1
            return False
        return True

    def partitioned_from(self, other: str, now_s: float) -> bool:
        """Whether an active partition puts `other` (a robot, or a service such as the
        commander, which no partition names) on the other side from this robot."""
        me = self.robot
        return any(
            rule.type == "partition"
            and rule.active(now_s)
            and rule.targets_robot(me) != rule.targets_robot(other)
            for rule in self.rules.rules
        )

    def outgoing_delay_s(self, kind: str, now_s: float) -> float:
        """How long this robot must hold a message it sends (delay rules)."""
        delay_ms = 0
        for rule in self.rules.rules:
            if (
                rule.type == "delay"
                and rule.active(now_s)
                and rule.targets_robot(self.robot)
                and (rule.kinds is None or kind in rule.kinds)
            ):
                delay_ms = max(delay_ms, rule.ms)
        if delay_ms:
            self.delayed_out += 1
        return delay_ms / 1000.0

    def drop_rate_for(self, src: str, now_s: float) -> float:
        """The effective loss probability of a delivery from `src` (for status displays)."""
        keep = 1.0
        for rule in self.rules.rules:
            if (
                rule.type == "drop"
                and rule.active(now_s)
                and rule.kinds is None
                and (rule.targets_robot(self.robot) or rule.targets_robot(src))
            ):
                keep *= 1.0 - rule.rate
        return 1.0 - keep
