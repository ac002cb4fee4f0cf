"""services/protocol/presence.py: deaths confirmed only while connected, blinks forgiven,
returns seen."""

from __future__ import annotations

from services.protocol.presence import Presence


def test_a_deletion_while_connected_is_confirmed_after_confirm_s() -> None:
    p = Presence(confirm_s=0.3, rejoin_s=3.0)
    p.token("r1", True, 0.0)
    p.token("r1", False, 10.0)
    assert p.poll(10.1, connected=True).lost == []
    assert p.poll(10.31, connected=True).lost == ["r1"]
    assert "r1" not in p.alive and "r1" in p.lost
    assert p.poll(11.0, connected=True).lost == []  # once


def test_a_router_blink_loses_nobody() -> None:
    p = Presence(confirm_s=0.3, rejoin_s=3.0)
    for r in ("r1", "r2", "r3"):
        p.token(r, True, 0.0)
    # the router dies: every token vanishes and the session is disconnected
    for r in ("r1", "r2", "r3"):
        p.token(r, False, 5.0)
    for t in (5.1, 5.5, 6.0):
        assert p.poll(t, connected=False).lost == []
    # reconnected at 6.2; the others come back over the next second or two
    assert p.poll(6.2, connected=True).lost == []
    p.token("r1", True, 6.3)
    p.token("r2", True, 7.5)
    assert p.poll(8.0, connected=True).lost == []
    assert p.blinking
    # r3 never came back: lost once the rejoin grace has passed
    assert p.poll(9.3, connected=True).lost == ["r3"]
    assert p.alive == {"r1", "r2"}


def test_a_deletion_that_precedes_the_disconnection_waits_for_the_rejoin() -> None:
    p = Presence(confirm_s=0.3, rejoin_s=3.0)
    p.token("r1", True, 0.0)
    p.token("r1", False, 5.0)  # seen a moment before the session notices the link is down
    assert p.poll(5.2, connected=False).lost == []
    assert p.poll(5.8, connected=True).lost == []
    p.token("r1", True, 6.0)
    assert p.poll(10.0, connected=True).lost == []
    assert p.alive == {"r1"}


def test_a_robot_back_after_it_was_lost_is_reported_once() -> None:
    p = Presence(confirm_s=0.3, rejoin_s=3.0)
    p.token("r1", True, 0.0)
    p.token("r1", False, 1.0)
    assert p.poll(2.0, connected=True).lost == ["r1"]
    p.token("r1", True, 20.0)
    changes = p.poll(20.1, connected=True)
    assert changes.back == ["r1"] and changes.lost == []
    assert p.poll(20.2, connected=True).back == []
    assert "r1" in p.alive and "r1" not in p.lost


def test_an_unknown_robot_deleted_is_ignored() -> None:
    p = Presence()
    p.token("ghost", False, 1.0)
    assert p.poll(10.0, connected=True).lost == []
