"""The commander under the infrastructure's faults, end to end (`mrcf up`, real processes,
real HTTP; tests/deployment.py):

1. The commander SIGKILLed mid-mission: the launcher restarts it, the mission completes,
   and its event log holds every event of the world's trace exactly once, those of the
   commander's downtime included (pulled by the recorder from the world's own trace).
2. The Zenoh router SIGKILLed mid-mission: the commander takes nobody for dead (no
   `robot_lost` in the log, every robot alive), the mission completes, and the world's
   events published while the fabric was down reach the log too.
3. The world SIGKILLed mid-mission: restarted, it resumes the mission, which completes;
   a stall shown meanwhile, if any, is cleared.
4. A robot SIGSTOPped past its lease and SIGCONTed: shown dead, then alive again with
   `robot_back` in the log (the world revives it), and the mission completes.
5. Those missions, one after the other on the same agents, each count their own messages.
6. A robot SIGKILLed is shown dead within about a second (presence forgives blinks only).
7. `mrcf up` stopped (SIGINT, as Ctrl-C) mid-mission and started again on the same data
   directory: the mission left "running" is failed (nobody holds it any more: the agents
   say so, or report nothing of it) and the next upload is accepted.

Each prints what it measured (run with -s to see it).
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest

from services.devtools.testbed import wait_for
from tests.deployment import (
    MISSION,
    Deployment,
    achieved_at_least,
    completed,
    deployed,
    mission,
    running,
    upload,
)

PAGE = 10_000


@pytest.fixture(scope="module")
def dep(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Deployment]:
    with deployed(tmp_path_factory.mktemp("resilience")) as d:
        yield d


def try_upload(dep: Deployment) -> httpx.Response | None:
    body = json.loads(MISSION.read_text())
    try:
        return httpx.post(f"{dep.api}/api/v1/missions", json=body, headers=dep.auth, timeout=10)
    except httpx.HTTPError:
        return None


def logged(dep: Deployment, mission_id: str) -> list[dict[str, Any]]:
    """The mission's whole event log, page by page."""
    out: list[dict[str, Any]] = []
    while True:
        after = out[-1]["seq"] if out else 0
        page: list[dict[str, Any]] = dep.get(
            f"/api/v1/missions/{mission_id}/events?after={after}&limit={PAGE}"
        )
        out.extend(page)
        if len(page) < PAGE:
            return out


def world_trace(dep: Deployment, mission_id: str) -> list[dict[str, Any]]:
    path = dep.own_trace("world", mission_id)  # on the world's own disk
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def world_events_in_log(dep: Deployment, mission_id: str) -> list[str]:
    """What is wrong with the log against the world's trace ([] when nothing is): every
    world event logged exactly once, as the commander logs it live."""
    want: dict[str, int] = {}
    for e in world_trace(dep, mission_id):
        key = json.dumps({"source": "world", "mission": mission_id} | e, sort_keys=True)
        want[key] = want.get(key, 0) + 1
    have: dict[str, int] = {}
    for row in logged(dep, mission_id):
        if row["data"].get("source") == "world":
            key = json.dumps(row["data"], sort_keys=True)
            have[key] = have.get(key, 0) + 1
    problems = [
        f"missing x{n - have.get(k, 0)}: {k}" for k, n in want.items() if have.get(k, 0) < n
    ]
    problems += [
        f"logged x{n} (trace x{want.get(k, 0)}): {k}" for k, n in have.items() if n > want.get(k, 0)
    ]
    return problems


def restarted(dep: Deployment, service: str, before: int) -> bool:
    pid = dep.pid(service)
    return pid != before and running(pid)


def test_the_commander_killed_mid_mission_logs_what_it_missed(dep: Deployment) -> None:
    mission_id = upload(dep)
    wait_for("three tasks achieved", lambda: achieved_at_least(dep, mission_id, 3), 120)
    before = dep.pid("commander")
    killed = time.monotonic()
    os.kill(before, signal.SIGKILL)
    wait_for(
        "the launcher to restart the commander", lambda: restarted(dep, "commander", before), 60
    )
    back = wait_for("the commander to answer", lambda: mission(dep, mission_id), 60)
    down_s = time.monotonic() - killed
    assert back["state"] in ("running", "completed"), back
    done = completed(dep, mission_id)
    assert done["achieved"] == len(done["tasks"])
    achieved = [e for e in world_trace(dep, mission_id) if e["ev"] == "achieved"]
    assert len(achieved) == len(done["tasks"])
    # The last achievements arrive a moment after the completed state.
    wait_for(
        "every world event in the log once", lambda: not world_events_in_log(dep, mission_id), 30
    )
    events = logged(dep, mission_id)
    recovered = [e["data"] for e in events if e["kind"] == "recovered"]
    # What it missed while down is in no copy of its own: the recorder pulls it from the
    # sources' own traces (mission_commander/recorder.py), the world's first of all.
    whys = [r["why"] for r in recovered]
    assert "pulled from world" in whys, whys
    assert all(w == "commander start" or w.startswith("pulled from ") for w in whys), whys
    print(
        f"\ncommander down {down_s:.1f} s; recovered {sum(r['events'] for r in recovered)}"
        f" events from the trace ({recovered})"
    )


def test_the_router_killed_mid_mission_is_no_death_for_the_commander(dep: Deployment) -> None:
    mission_id = upload(dep)
    wait_for("three tasks achieved", lambda: achieved_at_least(dep, mission_id, 3), 120)
    before = dep.pid("router")
    killed = time.monotonic()
    os.kill(before, signal.SIGKILL)
    wait_for("the launcher to restart the router", lambda: restarted(dep, "router", before), 30)
    router_s = time.monotonic() - killed

    def zenoh_back() -> bool:
        health = dep.try_get("/api/v1/health")
        return bool(health and health["zenoh"] and health["robots_alive"] == 9)

    wait_for("the commander reconnected, nine robots alive", zenoh_back, 30)
    reconnected_s = time.monotonic() - killed
    done = completed(dep, mission_id)
    assert done["achieved"] == len(done["tasks"])
    robots = dep.get("/api/v1/robots")
    assert len(robots) == 9 and all(r["alive"] for r in robots)
    wait_for(
        "every world event in the log once", lambda: not world_events_in_log(dep, mission_id), 30
    )
    events = logged(dep, mission_id)
    kinds = [e["kind"] for e in events]
    assert "robot_lost" not in kinds, [e for e in events if e["kind"] == "robot_lost"]
    assert not any(e["kind"] == "kill" for e in events), "a router restart killed a robot"
    stalls = [e["data"]["detail"] for e in events if e["data"].get("kind") == "stalled"]
    recovered = [e["data"] for e in events if e["kind"] == "recovered"]
    print(
        f"\nrouter back (pid) after {router_s:.2f} s, commander reconnected with 9 robots"
        f" after {reconnected_s:.2f} s; stalls {stalls}; recovered {recovered}"
    )


def test_the_world_killed_mid_mission_is_a_stall_at_most(dep: Deployment) -> None:
    """The launcher restarts the world, which takes its mission back from its trace: the
    mission goes on and completes, every world event logged once; a stall, if the restart
    was slow enough to show one, cleared."""
    mission_id = upload(dep)
    wait_for("three tasks achieved", lambda: achieved_at_least(dep, mission_id, 3), 120)
    before = dep.pid("world")
    killed = time.monotonic()
    os.kill(before, signal.SIGKILL)
    wait_for("the launcher to restart the world", lambda: restarted(dep, "world", before), 30)
    step = (mission(dep, mission_id) or {}).get("steps", 0)

    def stepping() -> bool:
        m = mission(dep, mission_id)
        return m is not None and (m["steps"] > step + 5 or m["state"] == "completed")

    wait_for("the world stepping the mission again", stepping, 60)
    back_s = time.monotonic() - killed
    done = completed(dep, mission_id)
    assert done["achieved"] == len(done["tasks"])
    wait_for(
        "every world event in the log once", lambda: not world_events_in_log(dep, mission_id), 30
    )
    events = logged(dep, mission_id)
    stalls = [e["data"]["detail"] for e in events if e["data"].get("kind") == "stalled"]
    cleared = [e["data"]["after_s"] for e in events if e["kind"] == "stall_cleared"]
    assert len(cleared) == len(stalls), (stalls, cleared)
    print(
        f"\nworld stepping again {back_s:.1f} s after its SIGKILL; stalls {stalls}, cleared"
        f" after {cleared} s"
    )


def test_a_robot_presumed_dead_and_back_is_shown_alive_and_logged_back(dep: Deployment) -> None:
    """A robot SIGSTOPped past its lease is lost for everyone; SIGCONTed, it rejoins as its
    next incarnation: the commander shows it alive again and logs `robot_back`."""
    mission_id = upload(dep)
    wait_for("a task achieved", lambda: achieved_at_least(dep, mission_id, 1), 120)

    def alive(rid: str) -> bool | None:
        rows = dep.try_get("/api/v1/robots") or []
        return next((r["alive"] for r in rows if r["id"] == rid), None)

    victim = "r5"
    pid = dep.pid(victim)
    os.kill(pid, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        wait_for(f"{victim} to be taken for dead", lambda: alive(victim) is False, 30)
        lost_s = time.monotonic() - stopped
    finally:
        os.kill(pid, signal.SIGCONT)
    resumed = time.monotonic()
    wait_for(f"{victim} alive again", lambda: alive(victim) is True, 30)
    back_s = time.monotonic() - resumed
    done = completed(dep, mission_id)
    assert done["achieved"] == len(done["tasks"])
    kinds = [(e["kind"], e["data"].get("robot")) for e in logged(dep, mission_id)]
    assert kinds.index(("robot_lost", victim)) < kinds.index(("robot_back", victim)), kinds
    assert ("revive", victim) in kinds  # the world took it back
    print(
        f"\n{victim} SIGSTOPped: shown dead after {lost_s:.1f} s; SIGCONTed: alive again"
        f" after {back_s:.1f} s"
    )


def test_each_mission_counts_its_own_messages(dep: Deployment) -> None:
    """The missions above ran one after the other on the same agents: each one's figures
    are its own (the agents count from zero at each mission; the commander's tally is per
    mission, across its own restart), not everything since the agents started."""
    missions = [m for m in dep.get("/api/v1/missions")[::-1] if m["state"] == "completed"]
    assert len(missions) >= 3, [m["state"] for m in dep.get("/api/v1/missions")]
    sent = [m["messages"] for m in missions]
    assert all(n > 0 for n in sent) and all(m["dropped"] == 0 for m in missions), missions
    assert max(sent) < 2 * min(sent), sent  # cumulative counts would grow 1x, 2x, 3x, ...
    print(f"\nmessages per mission {sent}")


def test_a_robot_killed_is_seen_dead_within_a_second(dep: Deployment) -> None:
    """Presence forgives router blinks, not deaths: a SIGKILLed agent is lost at once."""
    mission_id = upload(dep)
    wait_for("a task achieved", lambda: achieved_at_least(dep, mission_id, 1), 120)
    victim = "r9"
    pid = dep.pid(victim)
    os.kill(pid, signal.SIGKILL)
    killed = time.monotonic()

    def dead() -> bool:
        rows = dep.try_get("/api/v1/robots") or []
        return any(r["id"] == victim and not r["alive"] for r in rows)

    wait_for(f"{victim} shown dead", dead, 10, every=0.02)
    seen_s = time.monotonic() - killed
    done = completed(dep, mission_id)
    assert done["achieved"] == len(done["tasks"])
    print(f"\n{victim} SIGKILLed: shown dead after {seen_s:.2f} s")
    assert seen_s < 1.5, seen_s


def test_a_deployment_restarted_under_a_running_mission_fails_it_and_takes_the_next(
    tmp_path: Path,
) -> None:
    with deployed(tmp_path) as first:
        old = upload(first)
        wait_for("two tasks achieved", lambda: achieved_at_least(first, old, 2), 120)
        first.proc.send_signal(signal.SIGINT)  # Ctrl-C
        assert first.proc.wait(timeout=60) == 0
        stopped_at = time.time()  # everything it ran has exited
    assert json.loads(first.data.joinpath("launcher.json").read_text())["services"]
    started = time.monotonic()
    with deployed(tmp_path) as again:
        commander_started = psutil.Process(again.pid("commander")).create_time()

        def accepted() -> httpx.Response | None:
            r = try_upload(again)
            assert r is None or r.status_code in (202, 409), r.text
            return r if r is not None and r.status_code == 202 else None

        wait_for("the next upload to be accepted", accepted, 60, every=0.25)
        took = time.monotonic() - started
        m = mission(again, old)
        assert m is not None and m["state"] == "failed", m
        # Asked, every agent said it has not received the mission (or, if they did not
        # answer in time, none of them reported it for 8 s).
        assert m["reason"].startswith(
            ("nobody holds the mission any more", "stalled for more than 8 s: no robot")
        ), m["reason"]
        failed_at = float(m["finished_at"])
        # The new commander took the old mission up again (it is up and observing).
        (up_at,) = [e["ts"] for e in logged(again, old) if e["kind"] == "reloaded"]
        assert up_at > stopped_at
        print(
            f"\nupload accepted {took:.1f} s after `mrcf up` again; the old mission failed"
            f" {failed_at - commander_started:.1f} s after the new commander process started,"
            f" {failed_at - up_at:.1f} s after it was up: {m['reason']}"
        )
        assert failed_at - up_at < 10, failed_at - up_at
