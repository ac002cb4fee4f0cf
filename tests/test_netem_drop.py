"""The agents' netem layer (robot_agent/drop.py) applies the rules as
services/protocol/faults.py states them."""

from __future__ import annotations

import random

import pytest

from robot_agent.drop import DropLayer
from services.protocol.faults import FaultRule, FaultRules

NOW = 1_000.0


def rule(rule_id: str, type_: str, targets: list[str], **kw: object) -> FaultRule:
    return FaultRule.model_validate({"id": rule_id, "type": type_, "targets": targets, **kw})


def layer(robot: str, *rules: FaultRule, seed: int = 1, version: int = 1) -> DropLayer:
    d = DropLayer(robot, random.Random(seed))
    assert d.update(FaultRules(version=version, rules=list(rules)))
    return d


def kept(d: DropLayer, src: str, kind: str = "status", n: int = 20_000) -> float:
    return sum(d.keep_incoming(src, kind, NOW) for _ in range(n)) / n


def test_no_rules_keeps_everything_and_draws_no_randomness() -> None:
    d = layer("r1")
    before = d.rng.getstate()
    assert all(d.keep_incoming("r2", "bid", NOW) for _ in range(100))
    assert d.rng.getstate() == before
    assert d.dropped_in == 0


def test_single_drop_rate_is_applied() -> None:
    d = layer("r1", rule("a", "drop", ["*"], rate=0.3))
    assert kept(d, "r2") == pytest.approx(0.7, abs=0.02)
    assert d.drop_rate_for("r2", NOW) == pytest.approx(0.3)


def test_drop_rules_compound() -> None:
    d = layer("r1", rule("a", "drop", ["*"], rate=0.5), rule("b", "drop", ["r1"], rate=0.5))
    assert d.drop_rate_for("r2", NOW) == pytest.approx(0.75)
    assert kept(d, "r2") == pytest.approx(0.25, abs=0.02)


def test_rate_one_drops_all_and_counts() -> None:
    d = layer("r1", rule("a", "drop", ["*"], rate=1.0))
    assert not any(d.keep_incoming("r2", "bid", NOW) for _ in range(50))
    assert d.dropped_in == 50


def test_drop_applies_when_sender_or_receiver_is_a_target() -> None:
    r = rule("a", "drop", ["r2"], rate=1.0)
    assert not layer("r1", r).keep_incoming("r2", "bid", NOW)  # sender targeted
    assert not layer("r2", r).keep_incoming("r3", "bid", NOW)  # receiver targeted
    assert layer("r1", r).keep_incoming("r3", "bid", NOW)  # neither


def test_kinds_filter() -> None:
    d = layer("r1", rule("a", "drop", ["*"], rate=1.0, kinds=["bid", "award"]))
    assert not d.keep_incoming("r2", "bid", NOW)
    assert not d.keep_incoming("r2", "award", NOW)
    assert d.keep_incoming("r2", "status", NOW)
    # a kinds-filtered rule is not part of the every-kind rate shown on status displays
    assert d.drop_rate_for("r2", NOW) == 0.0


def test_partition_cuts_both_ways_and_keeps_each_side_whole() -> None:
    p = rule("p", "partition", ["r1", "r2"])
    r1, r2, r3, _r4 = (layer(r, p) for r in ("r1", "r2", "r3", "r4"))
    assert not r1.keep_incoming("r3", "status", NOW)  # outside -> island
    assert not r3.keep_incoming("r1", "status", NOW)  # island -> outside
    assert r1.keep_incoming("r2", "status", NOW)  # inside the island
    assert r2.keep_incoming("r1", "status", NOW)
    assert r3.keep_incoming("r4", "status", NOW)  # among the others
    assert r1.dropped_in == 1 and r3.dropped_in == 1


def test_delay_is_the_largest_matching_rule_of_the_sender() -> None:
    d = layer(
        "r1",
        rule("a", "delay", ["*"], ms=100),
        rule("b", "delay", ["r1"], ms=250, kinds=["bid"]),
        rule("c", "delay", ["r2"], ms=900),
    )
    assert d.outgoing_delay_s("bid", NOW) == pytest.approx(0.25)
    assert d.outgoing_delay_s("status", NOW) == pytest.approx(0.1)
    assert d.delayed_out == 2
    assert layer("r3", rule("c", "delay", ["r2"], ms=900)).outgoing_delay_s("bid", NOW) == 0.0


def test_delay_does_not_drop() -> None:
    d = layer("r1", rule("a", "delay", ["*"], ms=100))
    assert all(d.keep_incoming("r2", "bid", NOW) for _ in range(100))


def test_expired_rules_stop_applying() -> None:
    drop = rule("a", "drop", ["*"], rate=1.0, expires_at=NOW + 5)
    part = rule("p", "partition", ["r1"], expires_at=NOW + 5)
    delay = rule("d", "delay", ["*"], ms=100, expires_at=NOW + 5)
    d = layer("r1", drop, part, delay)
    assert not d.keep_incoming("r2", "bid", NOW + 4.9)
    assert d.outgoing_delay_s("bid", NOW + 4.9) == pytest.approx(0.1)
    assert d.keep_incoming("r2", "bid", NOW + 5)  # expires_at is exclusive
    assert d.outgoing_delay_s("bid", NOW + 5) == 0.0
    assert d.drop_rate_for("r2", NOW + 5) == 0.0


def test_kill_rules_are_ignored_by_the_layer() -> None:
    d = layer("r1", rule("k", "kill", ["r1"]))
    assert d.keep_incoming("r2", "bid", NOW)
    assert d.outgoing_delay_s("bid", NOW) == 0.0


def test_only_newer_versions_are_adopted() -> None:
    d = DropLayer("r1", random.Random(1))
    assert d.update(FaultRules(version=5, rules=[rule("a", "drop", ["*"], rate=1.0)]))
    assert not d.update(FaultRules(version=5, rules=[]))  # same version: a re-publication
    assert not d.update(FaultRules(version=4, rules=[]))  # older: out of order
    assert not d.keep_incoming("r2", "bid", NOW)
    assert d.update(FaultRules(version=6, rules=[]))
    assert d.keep_incoming("r2", "bid", NOW)


def test_first_rule_set_is_adopted_whatever_its_version() -> None:
    d = DropLayer("r1", random.Random(1))
    assert d.update(FaultRules(version=0, rules=[rule("a", "drop", ["*"], rate=1.0)]))
    assert not d.keep_incoming("r2", "bid", NOW)


def test_same_seed_same_drops_other_seed_other_drops() -> None:
    r = rule("a", "drop", ["*"], rate=0.5)

    def pattern(seed: int) -> list[bool]:
        d = layer("r1", r, seed=seed)
        return [d.keep_incoming("r2", "bid", NOW) for _ in range(200)]

    assert pattern(7) == pattern(7)
    assert pattern(7) != pattern(8)


def test_a_version_far_ahead_of_the_clock_is_refused() -> None:
    """Versions are an injector's clock in ms: a forged 1e15 would lock out every later
    set (and POST /reset) for good."""
    d = DropLayer("r1", random.Random(1))
    now = 1_800_000_000.0
    assert not d.update(FaultRules(version=10**15, rules=[rule("a", "drop", ["*"], rate=1.0)]), now)
    assert d.rules.rules == []
    assert d.update(FaultRules(version=int(now * 1000), rules=[]), now)
