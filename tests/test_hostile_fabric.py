"""Hostile payloads on every key of a real deployment: counted and dropped, never a crash.

`mrcf up` runs the router, the world, the commander, the fault injector and the 9 agents
of construction-9; while the mission runs over REST, a raw Zenoh client puts the hostile
corpus of tests/test_wire_fuzz.py (nesting bombs, huge numbers, NaN, invalid UTF-8, lone
surrogates, oversized strings, wrong versions, ...) on every key family: the running
mission's coordination keys (broadcast and directed), every robot's state, spec, events,
effort and kill keys, the world's state and events, the fault rules and the mission
announcement; and sends it as the payload of mission and control queries to every robot
and to the world. The fabric admits only its own principals (docs/design.md § Who may talk
on the fabric), so each key's payloads come with the credentials of the principal entitled
to it (the robot, the world, the fault injector, the commander; the queries as the
commander): an authenticated peer with a bug, which must not crash anyone either.

Then: no process exited (the pids of launcher.json unchanged and alive), every query
was answered with a refusal, the mission completes, its merged trace passes the
validator, and every robot's `malformed` counter rose by at least the corpus.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import httpx

from services.devtools.testbed import ROOT, wait_for
from services.lab.validator import format_violations, validate
from services.protocol import keys
from services.protocol.deploy_trace import merge
from services.protocol.fabric import Publishers
from services.protocol.faults import FaultRules
from services.protocol.mission import load_mission
from services.protocol.wire import (
    MAX_PAYLOAD,
    Ack,
    AgentEvents,
    Control,
    Effort,
    KillOrder,
    MissionAnnounce,
    MissionPackage,
    RobotAnnounce,
    RobotState,
    WireError,
    WireModel,
    WorldEvents,
    WorldState,
    decode,
    decode_message,
)
from tests.deployment import Deployment, deployed, recorded, running
from tests.test_wire_fuzz import HOSTILE

MISSION = ROOT / "missions" / "construction-9.json"
ROBOTS = [f"r{i}" for i in range(1, 10)]
# Payloads beyond a message's limit are refused by their length alone; carrying one to
# every key would move gigabytes: they go to the queries (and one coordination key) only.
SMALL = [(name, data) for name, data in HOSTILE if len(data) <= 2 * MAX_PAYLOAD]
LARGE = [(name, data) for name, data in HOSTILE if len(data) > 2 * MAX_PAYLOAD]


def refuses(model: type[WireModel] | None, data: bytes) -> bool:
    try:
        if model is None:
            decode_message(data)
        else:
            decode(model, data)
    except WireError:
        return True
    return False


def key_families(mission_id: str) -> list[tuple[str, type[WireModel] | None]]:
    """Every key a service of the deployment subscribes to, with what it decodes there
    (None: a coordination message)."""
    out: list[tuple[str, type[WireModel] | None]] = []
    for i, r in enumerate(ROBOTS):
        out += [
            (keys.coord(mission_id, r, None), None),
            (keys.coord(mission_id, r, ROBOTS[(i + 1) % len(ROBOTS)]), None),
            (keys.state(r), RobotState),
            (keys.spec(r), RobotAnnounce),
            (keys.events(r), AgentEvents),
            (keys.effort(r), Effort),
            (keys.kill(r), KillOrder),
        ]
    out += [
        (keys.WORLD_STATE, WorldState),
        (keys.WORLD_EVENTS, WorldEvents),
        (keys.FAULT_RULES, FaultRules),
        (keys.MISSION_CURRENT, MissionAnnounce),
    ]
    return out


def publisher(key: str) -> str:
    """The principal entitled to put on `key` (services/protocol/keys.py's table): the
    router lets no one else (docs/design.md § Who may talk on the fabric), so a hostile
    payload comes from an authenticated but buggy peer."""
    parts = key.split("/")
    if parts[1] == "coord":
        return parts[3]
    if key in (keys.WORLD_STATE, keys.WORLD_EVENTS):
        return "world"
    if key == keys.FAULT_RULES or (parts[1] == "robot" and parts[3] == "kill"):
        return "faults"
    if key == keys.MISSION_CURRENT:
        return "commander"
    return keys.robot_of(key)


def _pids(dep: Deployment) -> dict[str, int]:
    """The pids of the long-running services (not the one-shot credentials service)."""
    services = dep.plan()["services"]
    return {name: dep.pid(name) for name in services if services[name]["state"] != "exited"}


def _robots(dep: Deployment) -> dict[str, dict[str, Any]]:
    return {r["id"]: r for r in dep.try_get("/api/v1/robots") or []}


def _mission(dep: Deployment, mission_id: str) -> dict[str, Any] | None:
    m: dict[str, Any] | None = dep.try_get(f"/api/v1/missions/{mission_id}")
    return m


def test_hostile_payloads_on_every_key_leave_every_process_running(tmp_path: Path) -> None:
    with deployed(tmp_path) as dep:
        pids = _pids(dep)
        assert all(running(pid) for pid in pids.values()), pids
        r = httpx.post(
            f"{dep.api}/api/v1/missions", json=json.loads(MISSION.read_text()), headers=dep.auth
        )
        assert r.status_code == 202, r.text
        mission_id = r.json()["id"]
        wait_for(
            "the mission to run",
            lambda: (m := _mission(dep, mission_id)) is not None and m["state"] == "running",
            60,
        )
        # The agents' figures restart at each mission: the baseline is this one's.
        base = {rid: row["malformed"] for rid, row in _robots(dep).items()}
        families = key_families(mission_id)
        # Not a valid payload anywhere (a valid KillOrder would kill for real).
        for key, model in families:
            for name, data in SMALL:
                assert refuses(model, data), (key, name)
        sent = 0
        by_principal: dict[str, list[str]] = {}
        for key, _model in families:
            by_principal.setdefault(publisher(key), []).append(key)
        sessions = {p: dep.fabric(p) for p in by_principal}
        try:
            pubs = {p: Publishers(s) for p, s in sessions.items()}
            for _, data in SMALL:
                for p, family in by_principal.items():
                    for key in family:
                        pubs[p].put(key, data)
                        sent += 1
                time.sleep(0.02)  # spread over a second or two of the mission
            first = families[0][0]
            for _, data in LARGE:
                pubs[publisher(first)].put(first, data)
                sent += 1
            for publishers in pubs.values():
                publishers.close()
        finally:
            for session in sessions.values():
                session.close()
        # Only the commander may query the robots and the world.
        with dep.fabric("commander") as session:
            answered = 0
            everyone = [(keys.mission_query(r), keys.control_query(r)) for r in ROBOTS]
            everyone.append((keys.WORLD_MISSION, keys.WORLD_CONTROL))
            for name, data in HOSTILE:
                # every robot and the world at once (the replies come within a tick);
                # a payload beyond a message's limit only to r1 and the world
                targets = everyone if len(data) <= 2 * MAX_PAYLOAD else everyone[:1] + everyone[-1:]
                asked = []
                for mission_key, control_key in targets:
                    for key, model in ((mission_key, MissionPackage), (control_key, Control)):
                        assert refuses(model, data), (key, name)
                        asked.append((key, session.get(key, payload=data, timeout=10.0)))
                for key, replies in asked:
                    got = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
                    assert len(got) == 1, (key, name, got)
                    ack = decode(Ack, got[0])
                    assert not ack.ok, (key, name, ack)
                    answered += 1
        print(f"hostile fabric: {sent} puts on {len(families)} keys, {answered} queries answered")

        # Every robot counted at least the corpus: its broadcast keys alone carry it 8 times.
        def counted() -> dict[str, int] | None:
            rows = _robots(dep)
            rose = {rid: rows[rid]["malformed"] - base.get(rid, 0) for rid in ROBOTS if rid in rows}
            return rose if len(rose) == 9 and min(rose.values()) >= len(SMALL) else None

        rose = wait_for("every robot to count the hostile payloads", counted, 60, every=0.5)
        print(f"hostile fabric: malformed counted per robot {rose}")
        done = wait_for(
            "the mission to complete",
            lambda: (
                (m := _mission(dep, mission_id)) is not None and m["state"] == "completed" and m
            ),
            120,
            every=0.5,
        )
        assert done["achieved"] == len(done["tasks"])
        after = _pids(dep)
        assert after == pids, f"a process was restarted: {pids} -> {after}"
        assert all(running(pid) for pid in after.values()), after
        spec = load_mission(MISSION).to_spec()
        trace = merge(spec, recorded(dep, mission_id))
        violations = validate(spec, trace)
        assert not violations, format_violations(violations)
        assert trace[-1]["ev"] == "end" and trace[-1]["completed"] is True
