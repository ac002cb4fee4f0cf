"""The mission commander end to end: a real Zenoh router, the app on real uvicorn, real HTTP.

Fake robots and a fake world stand in for the agents: real Zenoh sessions that hold
liveliness tokens, publish RobotAnnounce / RobotState / WorldState and answer the mission
and control queryables with Acks. One robot drops half the queries it gets (seeded), as an
agent does under 50% injected loss. Every Zenoh callback here only enqueues; one thread per
fake answers and publishes. Waits poll against deadlines; everything is closed in finally.
"""

from __future__ import annotations

import json
import math
import queue
import random
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
import zenoh

from mission_commander.config import CommanderSettings
from mission_commander.main import create_app
from services.devtools.testbed import free_port, wait_for
from services.protocol import keys
from services.protocol.fabric import Publishers, session_config
from services.protocol.wire import (
    Ack,
    Control,
    MissionPackage,
    RobotAnnounce,
    RobotState,
    WorldEvents,
    WorldState,
    decode,
    encode,
)

TOKEN = "s3cret"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TICK_S = 0.1


def task(tid: str, caps: list[str], reqno: int = 1, **kw: Any) -> dict[str, Any]:
    return {
        "id": tid,
        "kind": tid,
        "reqcap": caps,
        "reqno": reqno,
        "location": [3, 4],
        "work": 5,
    } | kw


MISSION: dict[str, Any] = {
    "name": "scan and lift",
    "tasks": [task("scan", ["sense"]), task("lift", ["lift"], 2, hard_deps=["scan"])],
}


# ---------------------------------------------------------------------- fakes


class _Fake:
    """A Zenoh session with queryables whose callbacks only enqueue; `_loop` answers."""

    def __init__(self, router_endpoint: str) -> None:
        self.session = zenoh.open(session_config("client", router_endpoint))
        self.pubs = Publishers(self.session)
        self.queries: queue.SimpleQueue[tuple[str, zenoh.Query]] = queue.SimpleQueue()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self._decl: list[Any] = []
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _queryable(self, key: str, what: str) -> None:
        def enqueue(query: zenoh.Query) -> None:
            self.queries.put((what, query))

        self._decl.append(self.session.declare_queryable(key, enqueue))

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                what, query = self.queries.get(timeout=0.02)
            except queue.Empty:
                pass
            else:
                self._answer(what, query)
            self._tick(time.time())

    def _answer(self, what: str, query: zenoh.Query) -> None:
        raise NotImplementedError

    def _tick(self, now: float) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10)
        for d in self._decl:
            d.undeclare()
        self.pubs.close()
        self.session.close()


class FakeRobot(_Fake):
    """An agent's outside: liveliness, announce, state, and Acks to mission/control."""

    def __init__(
        self,
        router_endpoint: str,
        rid: str,
        caps: list[str],
        drop: float = 0.0,
        seed: int = 1,
        role: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(router_endpoint)
        self.id, self.caps, self.drop = rid, caps, drop
        self.rng = random.Random(seed)
        self.role = role or {}
        self.packages: list[MissionPackage] = []
        self.controls: list[Control] = []
        self.dropped = 0
        self.mission: MissionPackage | None = None
        self.start_at: float | None = None
        self._sent = 0
        self._announced = 0.0
        self._published = 0.0
        self.token = self.session.liveliness().declare_token(keys.alive(rid))
        self._queryable(keys.mission_query(rid), "mission")
        self._queryable(keys.control_query(rid), "control")
        self._thread.start()

    def _answer(self, what: str, query: zenoh.Query) -> None:
        with query:
            if self.rng.random() < self.drop:
                self.dropped += 1
                return  # dropped silently, as an agent does under injected loss
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if what == "mission":
                pkg = decode(MissionPackage, payload)
                with self.lock:
                    self.packages.append(pkg)
                    if self.mission is None or self.mission.mission_id != pkg.mission_id:
                        self.mission, self.start_at = pkg, None
                ack = Ack(robot=self.id, mission_id=pkg.mission_id, op="mission")
            else:
                ctl = decode(Control, payload)
                with self.lock:
                    self.controls.append(ctl)
                    known = self.mission is not None and self.mission.mission_id == ctl.mission_id
                    if known and ctl.op == "start" and self.start_at is None:
                        self.start_at = ctl.start_at
                    if known and ctl.op == "abort":
                        self.mission, self.start_at = None, None
                ack = Ack(robot=self.id, mission_id=ctl.mission_id, op=ctl.op, ok=known)
            query.reply(str(query.key_expr), encode(ack))

    def _tick(self, now: float) -> None:
        if now - self._announced >= 0.3:
            self._announced = now
            self.pubs.put(
                keys.spec(self.id),
                encode(
                    RobotAnnounce(
                        id=self.id,
                        capabilities=self.caps,
                        speed=1.0,
                        start=(1, 1),
                        pid=1,
                        host="test",
                    )
                ),
            )
        with self.lock:
            mission, start_at = self.mission, self.start_at
        if mission is None or start_at is None or now < start_at or now - self._published < TICK_S:
            return
        self._published = now
        self._sent += 3
        state = RobotState.model_validate(
            {
                "robot": self.id,
                "mission": mission.mission_id,
                "step": math.floor((now - start_at) / TICK_S),
                "role": None,
                "task": None,
                "leader": None,
                "cost": 2.0,
                "position": (1.0, 1.0),
                "healthy": True,
                "capabilities": self.caps,
                "sent": self._sent,
                "received": self._sent,
                "warnings": 1,
                "task_states": {"scan": "achieved"},
            }
            | self.role
        )
        self.pubs.put(keys.state(self.id), encode(state))

    def sent_start(self, mission_id: str) -> list[float]:
        with self.lock:
            return [c.start_at for c in self.controls if c.mission_id == mission_id]

    def kill(self) -> None:
        """The process died: its liveliness token vanishes."""
        self.token.undeclare()


class FakeWorld(_Fake):
    """Acks the mission and start, publishes WorldState; achieves all on `finish()`."""

    def __init__(self, router_endpoint: str) -> None:
        super().__init__(router_endpoint)
        self.package: MissionPackage | None = None
        self.start_at: float | None = None
        self.finished = threading.Event()
        self._published = 0.0
        self._queryable(keys.WORLD_MISSION, "mission")
        self._queryable(keys.WORLD_CONTROL, "control")
        self._thread.start()

    def _answer(self, what: str, query: zenoh.Query) -> None:
        with query:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if what == "mission":
                pkg = decode(MissionPackage, payload)
                with self.lock:
                    if self.package is None or self.package.mission_id != pkg.mission_id:
                        self.package, self.start_at = pkg, None
                        self.finished.clear()
                ack = Ack(robot="world", mission_id=pkg.mission_id, op="mission")
            else:
                ctl = decode(Control, payload)
                with self.lock:
                    if ctl.op == "start" and self.start_at is None:
                        self.start_at = ctl.start_at
                    elif ctl.op == "abort":
                        self.package, self.start_at = None, None
                ack = Ack(robot="world", mission_id=ctl.mission_id, op=ctl.op)
            query.reply(str(query.key_expr), encode(ack))

    def finish(self) -> None:
        self.finished.set()

    def _tick(self, now: float) -> None:
        with self.lock:
            pkg, start_at = self.package, self.start_at
        if pkg is None or start_at is None or now < start_at or now - self._published < TICK_S:
            return
        self._published = now
        tids = [t["id"] for t in pkg.mission["tasks"]]
        done = self.finished.is_set()
        step = math.floor((now - start_at) / TICK_S)
        state = WorldState(
            mission=pkg.mission_id,
            step=step,
            progress={t: 5 if done else 1 for t in tids},
            achieved=tids if done else [],
            active_time=step * 2,
            completed=done,
        )
        self.pubs.put(keys.WORLD_STATE, encode(state))
        if done:
            events = [{"ev": "achieved", "step": step, "task": t} for t in tids]
            world_events = WorldEvents(mission=pkg.mission_id, events=events)
            self.pubs.put(keys.WORLD_EVENTS, encode(world_events))


# ---------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def world(router_endpoint: str) -> Iterator[FakeWorld]:
    w = FakeWorld(router_endpoint)
    try:
        yield w
    finally:
        w.close()


@pytest.fixture(scope="module")
def team(router_endpoint: str) -> Iterator[dict[str, FakeRobot]]:
    robots: dict[str, FakeRobot] = {}
    try:
        lead = {"role": "leader", "task": "lift", "members": ["r1", "r2"], "maxcost": 4.5}
        robots["r1"] = FakeRobot(router_endpoint, "r1", ["lift", "sense"], role=lead)
        robots["r2"] = FakeRobot(
            router_endpoint, "r2", ["lift"], role={"role": "member", "task": "lift", "leader": "r1"}
        )
        # Seed 1 draws 0.134 first: r3's very first query is always lost.
        robots["r3"] = FakeRobot(router_endpoint, "r3", ["sense"], drop=0.5, seed=1)
        yield robots
    finally:
        for r in robots.values():
            r.close()


class Commander:
    """The app on real uvicorn in a thread, on a free port."""

    def __init__(self, router_endpoint: str, data_dir: Path, **overrides: Any) -> None:
        self.port = free_port()
        self.settings = CommanderSettings(
            zenoh_endpoint=router_endpoint,
            api_port=self.port,
            data_dir=data_dir,
            api_token=TOKEN,
            tick_s=TICK_S,
            **overrides,
        )
        config = uvicorn.Config(
            create_app(self.settings),
            host="127.0.0.1",
            port=self.port,
            log_level="warning",
            timeout_graceful_shutdown=2,
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.port}/api/v1", timeout=10)

    def __enter__(self) -> Commander:
        self.thread.start()
        try:
            wait_for(
                "the commander to start",
                lambda: self.server.started or not self.thread.is_alive(),
                60,
            )
            assert self.server.started, "the commander did not start (see the log above)"
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.http.close()
        self.server.should_exit = True
        self.thread.join(timeout=30)
        assert not self.thread.is_alive(), "the commander did not stop"

    def mission(self, mid: str) -> dict[str, Any]:
        r = self.http.get(f"/missions/{mid}")
        assert r.status_code == 200, r.text
        body: dict[str, Any] = r.json()
        return body

    def wait_state(self, mid: str, state: str, timeout: float = 60.0) -> dict[str, Any]:
        def check() -> dict[str, Any] | None:
            m = self.mission(mid)
            assert m["state"] in ("distributing", "running", state), m
            return m if m["state"] == state else None

        return wait_for(f"mission {mid} to be {state}", check, timeout)

    def wait_robots(self, ids: list[str]) -> list[dict[str, Any]]:
        def check() -> list[dict[str, Any]] | None:
            rows: list[dict[str, Any]] = self.http.get("/robots").json()
            ready = {r["id"] for r in rows if r["alive"] and r["speed"] is not None}
            return rows if ready >= set(ids) else None

        return wait_for(f"robots {ids} to be live and announced", check, 60)


@contextmanager
def commander(router_endpoint: str, data_dir: Path, **overrides: Any) -> Iterator[Commander]:
    with Commander(router_endpoint, data_dir, **overrides) as c:
        yield c


def next_event(lines: Iterator[str]) -> tuple[str, dict[str, Any]]:
    """The next server-sent event (name, JSON data), skipping pings and blank lines."""
    event = ""
    for line in lines:
        if line.startswith("event:"):
            event = line.removeprefix("event:").strip()
        elif line.startswith("data:") and event:
            data: dict[str, Any] = json.loads(line.removeprefix("data:"))
            return event, data
    raise AssertionError("the event stream ended")


def _detail(r: httpx.Response) -> list[dict[str, Any]]:
    assert r.status_code == 422, r.text
    detail: list[dict[str, Any]] = r.json()["detail"]
    return detail


# ---------------------------------------------------------------------- tests


def test_health_robots_auth_and_rejections(
    router_endpoint: str, team: dict[str, FakeRobot], tmp_path: Path
) -> None:
    with commander(router_endpoint, tmp_path) as c:
        rows = c.wait_robots(["r1", "r2", "r3"])
        by_id = {r["id"]: r for r in rows}
        assert by_id["r1"]["capabilities"] == ["lift", "sense"]
        assert set(by_id["r1"]) >= {
            "id",
            "capabilities",
            "alive",
            "role",
            "task",
            "position",
            "last_seen",
            "healthy",
            "sent",
            "received",
            "dropped",
            "malformed",
            "cost",
        }

        def connected() -> dict[str, Any] | None:
            body: dict[str, Any] = c.http.get("/health").json()
            return body if body["zenoh"] else None

        health = wait_for("the health check to report zenoh connected", connected, 60)
        assert health["status"] == "ok" and health["robots_alive"] >= 3

        r = c.http.post("/missions", json=MISSION)
        assert r.status_code == 401 and "Authorization: Bearer" in r.json()["detail"]
        r = c.http.post("/missions", json=MISSION, headers={"Authorization": "Bearer nope"})
        assert r.status_code == 401 and "invalid bearer token" in r.json()["detail"]

        cycle = {
            "name": "c",
            "tasks": [task("a", [], hard_deps=["b"]), task("b", [], soft_deps=["a"])],
        }
        (err,) = _detail(c.http.post("/missions", json=cycle, headers=AUTH))
        assert err["loc"] == ["body", "tasks", 0] and "cycle" in err["msg"]
        assert err["type"] == "dependency_cycle"

        stranger = MISSION | {
            "team": [
                {"id": "r9", "capabilities": ["lift"], "speed": 1, "start": [0, 0]},
                {"id": "r1", "capabilities": ["lift", "sense"], "speed": 1, "start": [0, 0]},
            ]
        }
        (err,) = _detail(c.http.post("/missions", json=stranger, headers=AUTH))
        assert err["loc"] == ["body", "team", 0, "id"] and "'r9' is not live" in err["msg"]

        fly = {"name": "f", "tasks": [task("hover", ["fly"])]}
        (err,) = _detail(c.http.post("/missions", json=fly, headers=AUTH))
        assert err["loc"] == ["body", "tasks", 0, "reqno"] and err["type"] == "unstaffable"
        assert "cannot be staffed" in err["msg"] and "[fly]" in err["msg"]

        bad_field = {"name": "b", "tasks": [task("a", [], work=0)]}
        (err,) = _detail(c.http.post("/missions", json=bad_field, headers=AUTH))
        assert err["loc"] == ["body", "tasks", 0, "work"] and "'a'" in err["msg"]

        greedy = MISSION | {"params": {"strategy": "greedy"}}
        (err,) = _detail(c.http.post("/missions", json=greedy, headers=AUTH))
        assert err["loc"] == ["body", "params", "strategy"] and "'paper'" in err["msg"]

        assert c.http.get("/missions/none").status_code == 404
        assert c.http.post("/missions/none/abort", headers=AUTH).status_code == 404
        assert c.http.get("/missions").json() == []
        page = httpx.get(f"http://127.0.0.1:{c.port}/", timeout=10)
        assert page.status_code == 200 and 'src="static/app.js"' in page.text


def test_distribute_run_complete_and_restart(
    router_endpoint: str, team: dict[str, FakeRobot], world: FakeWorld, tmp_path: Path
) -> None:
    with commander(router_endpoint, tmp_path) as c:
        c.wait_robots(["r1", "r2", "r3"])
        with c.http.stream("GET", "/events") as stream:
            lines = stream.iter_lines()
            event, snapshot = next_event(lines)
            assert event == "snapshot"
            assert {r["id"] for r in snapshot["robots"]} >= {"r1", "r2", "r3"}
            assert snapshot["mission"] is None and snapshot["coalitions"] == []

            r = c.http.post("/missions", params={"seed": 11}, json=MISSION, headers=AUTH)
            assert r.status_code == 202, r.text
            sub = r.json()
            mid = sub["id"]
            assert sub["state"] == "distributing" and sub["team"] == ["r1", "r2", "r3"]
            # Then the live events: the new mission first shows up distributing.
            while True:
                event, data = next_event(lines)
                if event == "mission":
                    assert (data["id"], data["state"]) == (mid, "distributing")
                    break
        # An upload while one is active waits its turn, and leaves the queue when aborted.
        queued = c.http.post("/missions", json=MISSION, headers=AUTH)
        assert queued.status_code == 202 and queued.json()["state"] == "queued", queued.text
        qid = queued.json()["id"]
        assert c.mission(qid)["queue_position"] == 1 and c.mission(mid)["queue_position"] is None
        aborted = c.http.post(f"/missions/{qid}/abort", headers=AUTH)
        assert aborted.status_code == 202 and aborted.json()["state"] == "aborted"
        assert c.mission(qid)["queue_position"] is None

        m = c.wait_state(mid, "running")
        start_at = m["start_at"]
        assert start_at is not None
        assert world.package is not None and world.package.mission_id == mid
        assert world.start_at == start_at
        for robot in team.values():
            assert any(p.mission_id == mid and p.seed == 11 for p in robot.packages), robot.id
            assert set(robot.sent_start(mid)) == {start_at}, robot.id
            pkg = robot.packages[-1]
            assert [e.id for e in pkg.roster] == ["r1", "r2", "r3"]
            assert [e["id"] for e in pkg.mission["team"]] == ["r1", "r2", "r3"]
        assert team["r3"].dropped >= 1  # delivered to r3 only by retrying

        def coalition() -> list[dict[str, Any]] | None:
            rows: list[dict[str, Any]] = c.http.get("/coalitions").json()
            return rows or None

        (co,) = wait_for("the lift coalition", coalition, 60)
        assert co == {
            "task": "lift",
            "leader": "r1",
            "members": ["r1", "r2"],
            "max_cost": 4.5,
            "mission": mid,
            "step": co["step"],
        }

        def lifting() -> dict[str, Any] | None:
            m = c.mission(mid)
            tasks = {t["id"]: t for t in m["tasks"]}
            return m if tasks["lift"]["state"] == "executing" else None

        m = wait_for("lift to show as executing", lifting, 60)
        tasks = {t["id"]: t for t in m["tasks"]}
        assert tasks["scan"]["state"] == "achieved" and tasks["scan"]["progress"] == 5
        assert tasks["lift"]["leader"] == "r1" and tasks["lift"]["members"] == ["r1", "r2"]
        assert set(tasks["lift"]) == {
            "id",
            "kind",
            "reqno",
            "state",
            "leader",
            "members",
            "progress",
            "work",
            "release",
            "deadline",
        }
        assert (tasks["lift"]["release"], tasks["lift"]["deadline"]) == (0, None)
        assert c.http.get("/health").json()["mission"] == mid

    # The commander restarts while the mission runs: it comes back observing it.
    with commander(router_endpoint, tmp_path) as c:
        assert c.mission(mid)["state"] == "running"
        world.finish()
        done = c.wait_state(mid, "completed")
        assert done["steps"] > 0 and done["active_time"] > 0 and done["elapsed_s"] > 0
        assert done["warnings"] == 3 and done["messages"] > 0
        assert all(t["state"] == "achieved" for t in done["tasks"])

        def logged() -> list[dict[str, Any]] | None:
            # The world publishes its completed state before its achieved events: the
            # mission can read completed a moment before those events are logged.
            events: list[dict[str, Any]] = c.http.get(f"/missions/{mid}/events").json()
            kinds = {e["kind"] for e in events}
            return events if {"state", "ack", "start_at", "achieved"} <= kinds else None

        events = wait_for("the mission's events, its achievements included", logged, 30)
        acked = {(e["data"]["op"], e["data"]["target"]) for e in events if e["kind"] == "ack"}
        assert acked >= {
            (op, t) for op in ("mission", "start") for t in ("world", "r1", "r2", "r3")
        }

    # And again after it ended: the record is all there.
    with commander(router_endpoint, tmp_path) as c:
        again = c.mission(mid)
        assert again["state"] == "completed"
        assert (again["steps"], again["warnings"]) == (done["steps"], done["warnings"])
        assert [m["id"] for m in c.http.get("/missions").json()] == [qid, mid]  # newest first
        assert c.mission(qid)["state"] == "aborted"


def test_abort_reaches_everyone(
    router_endpoint: str, team: dict[str, FakeRobot], world: FakeWorld, tmp_path: Path
) -> None:
    with commander(router_endpoint, tmp_path) as c:
        c.wait_robots(["r1", "r2", "r3"])
        r = c.http.post("/missions", json=MISSION, headers=AUTH)
        assert r.status_code == 202, r.text
        mid = r.json()["id"]
        c.wait_state(mid, "running")
        assert c.http.post(f"/missions/{mid}/abort").status_code == 401
        r = c.http.post(f"/missions/{mid}/abort", headers=AUTH)
        assert r.status_code == 202 and r.json()["state"] == "aborted"
        assert c.http.post(f"/missions/{mid}/abort", headers=AUTH).status_code == 409

        def aborted_everywhere() -> bool:
            with_abort = [
                any(ctl.op == "abort" and ctl.mission_id == mid for ctl in rb.controls)
                for rb in team.values()
            ]
            return all(with_abort) and world.package is None

        wait_for("every robot and the world to get the abort", aborted_everywhere, 60)
        assert c.mission(mid)["state"] == "aborted"


def test_fails_when_the_live_team_cannot_staff_it(
    router_endpoint: str, world: FakeWorld, tmp_path: Path
) -> None:
    welders = [FakeRobot(router_endpoint, f"w{i}", ["weld"]) for i in (1, 2)]
    try:
        mission = {
            "name": "weld",
            "tasks": [task("seam", ["weld"], 2)],
            "team": [
                {"id": f"w{i}", "capabilities": ["weld"], "speed": 1, "start": [0, 0]}
                for i in (1, 2)
            ],
        }
        with commander(router_endpoint, tmp_path, unstaffable_grace_s=0.5) as c:
            c.wait_robots(["w1", "w2"])
            r = c.http.post("/missions", json=mission, headers=AUTH)
            assert r.status_code == 202, r.text
            mid = r.json()["id"]
            assert r.json()["team"] == ["w1", "w2"]
            c.wait_state(mid, "running")
            welders[1].kill()
            failed = wait_for(
                "the mission to fail",
                lambda: (m := c.mission(mid))["state"] == "failed" and m,
                60,
            )
            assert "cannot be staffed" in failed["reason"] and "w1" in failed["reason"]
            assert failed["finished_at"] is not None
    finally:
        for w in welders:
            w.close()
