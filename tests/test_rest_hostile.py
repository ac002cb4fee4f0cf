"""Hostile input on the two REST APIs, each case a regression test against the real apps.

The commander runs as its own process (`python -m mission_commander`, so its RSS is its
own) on a Zenoh router of this test process, with a fake robot and world from
tests/test_commander_api.py so that a real mission exists; the fault injector runs on
uvicorn in a thread (tests/test_netem_api.py). Raw sockets show what is answered before
a body arrives; a 30 MB upload goes through httpx while /health is polled. Every wait
polls against a deadline; every process and session is closed in finally.
"""

from __future__ import annotations

import json
import math
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from netem.main import create_app as create_injector
from services.devtools.testbed import ProcessSet, free_port, wait_for, zenoh_router
from services.protocol.config import DeploymentSettings
from services.protocol.http_limits import MAX_ECHO
from services.protocol.mission import MAX_ERRORS
from services.protocol.wire import MAX_PACKAGE
from tests.test_commander_api import FakeRobot, FakeWorld
from tests.test_netem_api import serving

TOKEN = "hostile-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JSON = {"Content-Type": "application/json"}
MiB = 1024 * 1024
UPLOAD = 30 * 1000 * 1000  # the 30 MB body
SMALL_ANSWER = 4096  # bytes: what an error about one huge value may take at most
MANY_ERRORS = 32 * 1024  # bytes: a 422 listing the most problems it lists (100)
FAULTS_LIMIT = 64 * 1024


def task(tid: str, **kw: Any) -> dict[str, Any]:
    base = {"id": tid, "kind": "scan", "reqcap": ["sense"], "reqno": 1, "location": [3, 4]}
    return base | {"work": 5} | kw


# --------------------------------------------------------------------- helpers


@dataclass
class Answer:
    status: int
    headers: dict[str, str]
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body)


def raw_exchange(port: int, head: str, body_part: bytes = b"", timeout: float = 10.0) -> Answer:
    """Send a request head and the start of its body, then read the answer without ever
    sending the rest: an answer proves the server did not wait for (or read) the body."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as sock:
        sock.sendall(head.replace("\n", "\r\n").encode() + b"\r\n" + body_part)
        data = b""
        deadline = time.monotonic() + timeout
        while b"\r\n\r\n" not in data:
            sock.settimeout(max(0.1, deadline - time.monotonic()))
            chunk = sock.recv(65536)
            assert chunk, f"connection closed before an answer: {data!r}"
            data += chunk
        top, _, rest = data.partition(b"\r\n\r\n")
        lines = top.decode("latin-1").split("\r\n")
        headers = {
            k.strip().lower(): v.strip() for k, _, v in (h.partition(":") for h in lines[1:])
        }
        length = int(headers.get("content-length", "0"))
        while len(rest) < length:
            sock.settimeout(max(0.1, deadline - time.monotonic()))
            chunk = sock.recv(65536)
            assert chunk, "connection closed in the middle of the answer"
            rest += chunk
        return Answer(int(lines[0].split()[1]), headers, rest[:length])


def documented(openapi: dict[str, Any], method: str, path: str, status: int) -> bool:
    """Whether the OpenAPI document lists `status` for the operation."""
    op = openapi["paths"][path][method.lower()]
    return str(status) in op["responses"]


def assert_small_error(r: httpx.Response, status: int, most: int = SMALL_ANSWER) -> Any:
    assert r.status_code == status, r.text[:500]
    assert len(r.content) < most, f"{len(r.content)} bytes: {r.text[:300]}"
    assert r.headers["content-type"].startswith("application/json")
    return r.json()


def mission_chunks(total: int) -> tuple[int, Iterator[bytes]]:
    """A JSON mission of about `total` bytes (tasks repeated), as one reused 1 MiB chunk:
    valid JSON, so a server without a limit would read, parse and validate all of it."""
    unit = json.dumps(task("t")).encode() + b","
    chunk = unit * (MiB // len(unit))
    head, tail = b'{"name": "huge", "tasks": [', json.dumps(task("last")).encode() + b"]}"
    n = max(1, (total - len(head) - len(tail)) // len(chunk))

    def gen() -> Iterator[bytes]:
        yield head
        for _ in range(n):
            yield chunk
        yield tail

    return len(head) + n * len(chunk) + len(tail), gen()


@dataclass
class Watch:
    """Samples a process's RSS and polls /health in two threads while a request runs."""

    pid: int
    health_url: str
    rss: list[int] = field(default_factory=list)
    health: list[tuple[float, float, int]] = field(default_factory=list)  # end, latency, code
    stop: threading.Event = field(default_factory=threading.Event)

    def _sample(self) -> None:
        proc = psutil.Process(self.pid)
        while not self.stop.is_set():
            self.rss.append(proc.memory_info().rss)
            self.stop.wait(0.005)

    def _poll(self) -> None:
        with httpx.Client(timeout=30) as client:
            while not self.stop.is_set():
                t = time.monotonic()
                code = client.get(self.health_url).status_code
                end = time.monotonic()
                self.health.append((end, end - t, code))
                self.stop.wait(0.01)

    def __enter__(self) -> Watch:
        self.baseline = psutil.Process(self.pid).memory_info().rss
        self.threads = [threading.Thread(target=f, daemon=True) for f in (self._sample, self._poll)]
        for t in self.threads:
            t.start()
        wait_for("a first /health answer", lambda: self.health, 10)
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=35)

    def growth(self) -> int:
        return max(self.rss) - self.baseline

    def during(self, start: float, end: float) -> list[tuple[float, float, int]]:
        return [h for h in self.health if start <= h[0] <= end]


# --------------------------------------------------------------------- fixtures


@dataclass
class CommanderProcess:
    port: int
    pid: int
    openapi: dict[str, Any]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/api/v1"


@contextmanager
def commander_process(
    router_endpoint: str, tmp: Path, env_extra: dict[str, str] | None = None
) -> Iterator[CommanderProcess]:
    """`python -m mission_commander` on a free port (its log in tmp/logs)."""
    port = free_port()
    env = {
        "MRCF_ZENOH_ENDPOINT": router_endpoint,
        "MRCF_ZENOH_MODE": "client",
        "MRCF_API_PORT": str(port),
        "MRCF_FAULTS_PORT": str(free_port()),
        "MRCF_DATA_DIR": str(tmp / "data"),
        "MRCF_API_TOKEN": TOKEN,
        "MRCF_BIND": "127.0.0.1",
    } | (env_extra or {})
    procs = ProcessSet(tmp / "logs", env)
    try:
        proc = procs.start("commander", "-m", "mission_commander")

        def up() -> bool:
            assert proc.poll() is None, procs.log("commander")
            try:
                return httpx.get(f"http://127.0.0.1:{port}/api/v1/health").status_code == 200
            except httpx.HTTPError:
                return False

        wait_for("the commander to answer /health", up, 60)
        openapi = httpx.get(f"http://127.0.0.1:{port}/api/v1/openapi.json").json()
        yield CommanderProcess(port, proc.pid, openapi)
    finally:
        procs.close()


@pytest.fixture(scope="module")
def commander(
    router_endpoint: str, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[CommanderProcess]:
    with commander_process(router_endpoint, tmp_path_factory.mktemp("commander")) as proc:
        yield proc


@pytest.fixture(scope="module")
def http(commander: CommanderProcess) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=commander.url, timeout=30) as client:
        yield client


@pytest.fixture(scope="module")
def mission_id(router_endpoint: str, http: httpx.Client) -> Iterator[str]:
    """A real mission in the commander's store (one fake robot, a fake world)."""
    world = FakeWorld(router_endpoint)
    robot: FakeRobot | None = None
    try:
        robot = FakeRobot(router_endpoint, "h1", ["sense"])

        def announced() -> bool:
            rows = http.get("/robots").json()
            return any(r["id"] == "h1" and r["alive"] and r["speed"] is not None for r in rows)

        wait_for("robot h1 to be live and announced", announced, 60)
        body = {"name": "hostile", "tasks": [task("scan")]}
        r = http.post("/missions", json=body, headers=AUTH)
        assert r.status_code == 202, r.text
        mid: str = r.json()["id"]
        wait_for(
            "the mission's first events", lambda: http.get(f"/missions/{mid}/events").json(), 30
        )
        yield mid
        http.post(f"/missions/{mid}/abort", headers=AUTH)
    finally:
        if robot is not None:
            robot.close()
        world.close()


@dataclass
class Injector:
    port: int
    http: httpx.Client
    openapi: dict[str, Any]


@pytest.fixture(scope="module")
def injector(router_endpoint: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Injector]:
    cfg = DeploymentSettings(
        zenoh_endpoint=router_endpoint,
        zenoh_mode="client",
        api_token=TOKEN,
        data_dir=tmp_path_factory.mktemp("hostile-injector"),
    )
    with serving(create_injector(cfg)) as url, httpx.Client(base_url=f"{url}/api/v1") as client:
        port = int(url.rsplit(":", 1)[1])
        yield Injector(port, client, client.get("/openapi.json").json())


# --------------------------------------------------------------------- size limit


@dataclass
class Upload:
    """What one 30 MB upload did: its answer, time, the RSS growth and /health meanwhile."""

    response: httpx.Response
    start: float
    seconds: float
    rss_growth: int
    health: list[tuple[float, float, int]]  # answers that completed while it ran (+0.5 s)

    def inside(self, margin: float) -> list[tuple[float, float, int]]:
        """The /health answers that completed well inside the request (`margin` s in)."""
        lo, hi = self.start + margin, self.start + self.seconds - margin
        return [h for h in self.health if lo <= h[0] <= hi]

    def summary(self) -> str:
        lat = sorted(latency for _, latency, _ in self.health)
        median = lat[len(lat) // 2] * 1000 if lat else math.nan
        worst = lat[-1] * 1000 if lat else math.nan
        return (
            f"{self.response.status_code} after {self.seconds:.2f} s, RSS +"
            f"{self.rss_growth / MiB:.1f} MiB, /health {len(lat)} answers meanwhile"
            f" (median {median:.0f} ms, max {worst:.0f} ms)"
        )


def watched_post(
    commander: CommanderProcess, content: bytes | Iterator[bytes], headers: dict[str, str]
) -> Upload:
    """POST /missions (with the token) while sampling the RSS and polling /health."""
    with (
        Watch(commander.pid, f"{commander.url}/health") as watch,
        httpx.Client(timeout=300) as client,
    ):
        start = time.monotonic()
        r = client.post(f"{commander.url}/missions", content=content, headers=AUTH | headers)
        end = time.monotonic()
        # /health answers after the upload too (and has been polled all along)
        wait_for("a /health answer after the upload", lambda: watch.during(end, math.inf), 60)
    return Upload(r, start, end - start, watch.growth(), watch.during(start, end + 0.5))


def upload(commander: CommanderProcess, framing: str, total: int = UPLOAD) -> Upload:
    """A `total`-byte JSON mission, with its Content-Length or chunked."""
    size, chunks = mission_chunks(total)
    length = {"Content-Length": str(size)} if framing == "content-length" else {}
    return watched_post(commander, chunks, JSON | length)


def slow_upload(commander: CommanderProcess) -> Upload:
    """A 0.8 MB mission naming 80,000 unknown dependencies (seconds to validate)."""
    body = {"name": "slow", "tasks": [task("t", hard_deps=[f"d{i}" for i in range(80_000)])]}
    return watched_post(commander, json.dumps(body).encode(), JSON)


@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_a_30_mb_upload_is_refused_quickly_without_memory_or_stalls(
    commander: CommanderProcess, framing: str
) -> None:
    done = upload(commander, framing)
    detail = assert_small_error(done.response, 413)["detail"]
    assert str(MAX_PACKAGE) in detail
    assert ("Content-Length" in detail) == (framing == "content-length")
    assert done.seconds < 10, done.summary()
    assert done.rss_growth < 50 * MiB, done.summary()
    assert done.health and all(code == 200 for _, _, code in done.health), done.health
    assert max(latency for _, latency, _ in done.health) < 2.0, done.summary()
    assert documented(commander.openapi, "POST", "/api/v1/missions", 413)


def test_a_too_long_content_length_is_refused_before_any_body(commander: CommanderProcess) -> None:
    head = (
        f"POST /api/v1/missions HTTP/1.1\nHost: x\nAuthorization: Bearer {TOKEN}\n"
        f"Content-Type: application/json\nContent-Length: {UPLOAD}\n"
    )
    answer = raw_exchange(commander.port, head)
    assert answer.status == 413, answer
    assert "at most 8388608 bytes" in answer.json()["detail"]


def test_an_upload_just_under_the_limit_is_read(http: httpx.Client) -> None:
    """The limit is the fabric's: a body of about MAX_PACKAGE is read and validated (a 422
    for its content, at once: more tasks than a deployment runs), not refused for its size."""
    size, chunks = mission_chunks(MAX_PACKAGE - 64 * 1024)
    start = time.monotonic()
    r = http.post("/missions", content=b"".join(chunks), headers=AUTH | JSON)
    assert size < MAX_PACKAGE
    (err,) = assert_small_error(r, 422)["detail"]
    assert err["type"] == "too_many_tasks" and err["loc"] == ["body", "tasks"], err
    assert time.monotonic() - start < 15


def test_an_upload_of_thousands_of_problems_lists_a_hundred(commander: CommanderProcess) -> None:
    """80,000 unknown dependencies (0.8 MB): the validator builds at most MAX_ERRORS
    problems (services/protocol/mission.py), the last saying more were found, and /health answers
    all along (the validation runs off the event loop anyway)."""
    done = slow_upload(commander)
    errors = assert_small_error(done.response, 422, MANY_ERRORS)["detail"]
    assert len(errors) == MAX_ERRORS, len(errors)
    assert errors[-1]["type"] == "too_many_errors", errors[-1]
    assert all(e["type"] == "unknown_dependency" for e in errors[:-1]), errors[0]
    assert all(code == 200 for _, _, code in done.health), done.summary()


def test_the_injector_refuses_bodies_over_64_kib(injector: Injector) -> None:
    pad = "x" * FAULTS_LIMIT
    body = json.dumps({"type": "drop", "rate": 0.1, "targets": ["*"], "pad": pad}).encode()
    r = injector.http.post("/faults", content=body, headers=AUTH | JSON)
    assert "65536" in assert_small_error(r, 413)["detail"]

    def chunked() -> Iterator[bytes]:
        for _ in range(4):
            yield body[: len(body) // 2]

    r = injector.http.post("/faults", content=chunked(), headers=AUTH | JSON)
    assert_small_error(r, 413)
    head = (
        f"POST /api/v1/reset HTTP/1.1\nHost: x\nAuthorization: Bearer {TOKEN}\n"
        f"Content-Length: {UPLOAD}\n"
    )
    assert raw_exchange(injector.port, head).status == 413
    assert documented(injector.openapi, "POST", "/api/v1/faults", 413)


# --------------------------------------------------------------------- auth before body


@pytest.mark.parametrize("token", [None, "wrong"])
@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_no_token_is_401_before_the_body_arrives(
    commander: CommanderProcess, injector: Injector, token: str | None, framing: str
) -> None:
    auth = f"Authorization: Bearer {token}\n" if token else ""
    length = "Content-Length: 60000\n" if framing == "content-length" else ""
    chunked = "Transfer-Encoding: chunked\n" if framing == "chunked" else ""
    start = b'{"name": "never finished", "tasks": ['
    part = start if framing == "content-length" else f"{len(start):x}\r\n".encode() + start
    for port, path in (
        (commander.port, "/api/v1/missions"),
        (commander.port, "/api/v1/dashboard/faults"),
        (injector.port, "/api/v1/faults"),
    ):
        head = f"POST {path} HTTP/1.1\nHost: x\n{auth}Content-Type: application/json\n"
        head += length + chunked
        answer = raw_exchange(port, head, part)  # the rest of the body is never sent
        assert answer.status == 401, answer
        assert answer.headers["www-authenticate"] == "Bearer"
        assert "bearer token" in answer.json()["detail"]


def test_documented_401s(commander: CommanderProcess, injector: Injector) -> None:
    for path, method in [
        ("/api/v1/missions", "POST"),
        ("/api/v1/missions/{mission_id}/abort", "POST"),
        ("/api/v1/dashboard/faults", "POST"),
        ("/api/v1/dashboard/faults/{rule_id}", "DELETE"),
        ("/api/v1/dashboard/faults/reset", "POST"),
    ]:
        assert documented(commander.openapi, method, path, 401), (method, path)
    for path, method in [
        ("/api/v1/faults", "POST"),
        ("/api/v1/faults/{rule_id}", "DELETE"),
        ("/api/v1/reset", "POST"),
    ]:
        assert documented(injector.openapi, method, path, 401), (method, path)


# --------------------------------------------------------------------- content type


@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded", None])
def test_a_body_that_is_not_json_is_415(
    http: httpx.Client, commander: CommanderProcess, injector: Injector, content_type: str | None
) -> None:
    headers = AUTH | ({"Content-Type": content_type} if content_type else {})
    for client, path, openapi in (
        (http, "/missions", commander.openapi),
        (http, "/dashboard/faults", commander.openapi),
        (injector.http, "/faults", injector.openapi),
    ):
        r = client.post(path, content=b'{"type": "drop"}', headers=headers)
        detail = assert_small_error(r, 415)["detail"]
        assert "application/json" in detail and "valid dictionary" not in detail
        assert documented(openapi, "POST", f"/api/v1{path}", 415)


def test_json_with_a_charset_or_a_json_suffix_is_accepted(http: httpx.Client) -> None:
    body = json.dumps({"name": "x", "tasks": [task("bad id")]}).encode()
    for ct in ("application/json; charset=utf-8", "application/mission+json"):
        r = http.post("/missions", content=body, headers=AUTH | {"Content-Type": ct})
        (err,) = assert_small_error(r, 422)["detail"]  # read and validated, not refused
        assert err["loc"] == ["body", "tasks", 0, "id"], err


def test_undecodable_json_is_422_not_400(http: httpx.Client, injector: Injector) -> None:
    for body in (b"[" * 50_000, b'{"a": ' + b"9" * 5000 + b"}", b"\x80{"):
        for client, path in ((http, "/missions"), (injector.http, "/faults")):
            errors = assert_small_error(client.post(path, content=body, headers=AUTH | JSON), 422)
            assert errors["detail"][0]["type"] == "json_invalid", errors


# --------------------------------------------------------------------- parameters


def test_after_beyond_sqlite_is_422_and_its_bound_answers(
    http: httpx.Client, mission_id: str, commander: CommanderProcess
) -> None:
    path = f"/missions/{mission_id}/events"
    assert http.get(path, params={"after": 0}).json(), "the mission has events"
    assert http.get(path, params={"after": 2**63 - 1}).json() == []
    cases: list[tuple[str, int | str]] = [
        ("after", 2**63),
        ("after", 2**64 + 5),
        ("after", -1),
        ("after", "9" * 5000),
        ("limit", 0),
        ("limit", 10_001),
        ("limit", 2**63),
    ]
    for name, value in cases:
        r = http.get(path, params={name: value})
        (err,) = assert_small_error(r, 422)["detail"]
        assert err["loc"] == ["query", name], err
    assert documented(commander.openapi, "GET", "/api/v1/missions/{mission_id}/events", 422)


def test_seed_and_path_parameters_are_bounded(http: httpx.Client, injector: Injector) -> None:
    r = http.post("/missions", params={"seed": 2**31}, json={}, headers=AUTH)
    assert [e["loc"] for e in assert_small_error(r, 422)["detail"]] == [["query", "seed"]]
    long_id = "m" * 5000
    for path in (f"/missions/{long_id}", f"/missions/{long_id}/events", f"/robots/{long_id}"):
        (err,) = assert_small_error(http.get(path), 422)["detail"]
        assert err["loc"][0] == "path" and err["type"] == "string_too_long", err
    (err,) = assert_small_error(injector.http.delete(f"/faults/{long_id}", headers=AUTH), 422)[
        "detail"
    ]
    assert err["field"] == "rule_id" and err["loc"] == ["path", "rule_id"], err


@settings(
    max_examples=60,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    after=st.one_of(st.integers(), st.integers(min_value=2**60, max_value=2**70)),
    limit=st.integers(min_value=-(2**64), max_value=2**64),
)
def test_event_paging_never_fails(
    http: httpx.Client, mission_id: str, after: int, limit: int
) -> None:
    """Any integers for `after` and `limit`: 200 inside the bounds, else a 422 naming them."""
    r = http.get(f"/missions/{mission_id}/events", params={"after": after, "limit": limit})
    valid = 0 <= after <= 2**63 - 1 and 1 <= limit <= 10_000
    if valid:
        assert r.status_code == 200, r.text
        assert len(r.json()) <= limit and all(e["seq"] > after for e in r.json())
    else:
        names = {e["loc"][1] for e in assert_small_error(r, 422)["detail"]}
        expected = {
            n
            for n, ok in (("after", 0 <= after < 2**63), ("limit", 1 <= limit <= 10_000))
            if not ok
        }
        assert names == expected, r.text


# --------------------------------------------------------------------- echoes


def test_a_1_mb_task_id_is_not_echoed(http: httpx.Client, commander: CommanderProcess) -> None:
    huge = "a" * 1_000_000
    body = {
        "name": "echo",
        "tasks": [task(huge)],
        "team": [{"id": "r1", "capabilities": ["sense"]}],
    }
    errors = assert_small_error(http.post("/missions", json=body, headers=AUTH), 422)["detail"]
    err = next(e for e in errors if e["loc"] == ["body", "tasks", 0, "id"])
    assert "characters cut" in err["msg"] and "at most 64 characters" in err["msg"], err
    assert documented(commander.openapi, "POST", "/api/v1/missions", 422)


@pytest.mark.parametrize(
    "body",
    [
        "b" * 1_000_000,  # pydantic's `input` is the whole body
        {"name": "k", "tasks": [], "c" * 500_000: 1},  # an unknown key, echoed in loc and msg
        {"name": "k", "tasks": [task("t", soft_deps=["q" * 1_000_000])]},
        {"name": "deep", "tasks": [task("t", reqcap=[["x"] * 50_000])]},
    ],
)
def test_commander_422s_stay_small(http: httpx.Client, body: Any) -> None:
    errors = assert_small_error(http.post("/missions", json=body, headers=AUTH), 422)["detail"]
    for e in errors:
        for value in (e.get("msg", ""), json.dumps(e.get("input"))):
            assert len(value) < 2 * MAX_ECHO + 1000, e


@pytest.mark.parametrize(
    "body",
    [
        {"type": "x" * 60_000, "targets": ["*"]},  # the tag is repeated in pydantic's msg
        {"type": "drop", "rate": 0.1, "targets": ["*"], "y" * 60_000: 1},
        {"type": "drop", "rate": 0.1, "targets": ["z" * 60_000]},
        {"type": "drop", "rate": 0.1, "targets": ["*"], "kinds": ["k" * 100] * 10},
        {"type": "drop", "rate": 0.1, "targets": ["*"], "kinds": ["gossip"] * 64},
    ],
)
def test_injector_422s_stay_small(injector: Injector, body: dict[str, Any]) -> None:
    errors = assert_small_error(injector.http.post("/faults", json=body, headers=AUTH), 422)
    for e in errors["detail"]:
        assert len(e["reason"]) <= 1000 and len(e["field"]) <= 2 * MAX_ECHO, e


# --------------------------------------------------------------------- injector bounds


@pytest.mark.parametrize("duration", [5e-324, 1e-9, 0.05, 0.0999, 86_400.5, 1e308])
def test_degenerate_durations_are_422(injector: Injector, duration: float) -> None:
    body = {"type": "drop", "rate": 0.3, "targets": ["*"], "duration_s": duration}
    errors = assert_small_error(injector.http.post("/faults", json=body, headers=AUTH), 422)
    assert [e["field"] for e in errors["detail"]] == ["duration_s"]


@settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(duration=st.floats(allow_nan=False, allow_infinity=False, min_value=0.0, max_value=1e6))
def test_an_accepted_rule_can_be_listed_and_deleted(injector: Injector, duration: float) -> None:
    """Any duration the injector accepts leaves time to see and delete the rule: 201 only
    for 0.1 s .. a day, and a DELETE sent before `expires_at` always finds it."""
    body = {"type": "drop", "rate": 0.3, "targets": ["*"], "duration_s": duration}
    r = injector.http.post("/faults", json=body, headers=AUTH)
    if not 0.1 <= duration <= 86_400:
        assert r.status_code == 422, r.text
        return
    assert r.status_code == 201, r.text
    rule = r.json()
    assert rule["expires_at"] - rule["created_at"] >= 0.1 - 1e-9
    sent = time.time()
    gone = injector.http.delete(f"/faults/{rule['id']}", headers=AUTH)
    if sent < rule["expires_at"]:
        assert gone.status_code == 200, gone.text
    else:
        assert gone.status_code in (200, 404), gone.text


# --------------------------------------------------------------------- OpenAPI paths


def test_one_openapi_convention(commander: CommanderProcess, injector: Injector) -> None:
    for port, title in ((commander.port, "mission commander"), (injector.port, "fault injector")):
        base = f"http://127.0.0.1:{port}"
        doc = httpx.get(f"{base}/api/v1/openapi.json")
        assert doc.status_code == 200 and title in doc.json()["info"]["title"]
        assert httpx.get(f"{base}/openapi.json").status_code == 404
        docs = httpx.get(f"{base}/docs")
        assert docs.status_code == 200 and "/api/v1/openapi.json" in docs.text


# --------------------------------------------------------------------- measurement


def main() -> int:
    """`python -m tests.test_rest_hostile`: the figures of docs/results.md: a 30 MB upload
    with the default limit and with the largest MRCF_MAX_BODY_BYTES (64 MiB, so 30 MB is
    read), and the slow invalid upload."""
    import tempfile

    with zenoh_router() as ep, tempfile.TemporaryDirectory() as tmp:
        for label, extra in (
            ("8 MiB limit", {}),
            ("64 MiB limit", {"MRCF_MAX_BODY_BYTES": str(64 * MiB)}),
        ):
            with commander_process(ep, Path(tmp) / label.split()[0], extra) as proc:
                for framing in ("content-length", "chunked"):
                    print(f"{label:13} {framing:15} {upload(proc, framing).summary()}", flush=True)
                if not extra:
                    slow = slow_upload(proc)
                    print(f"{label:13} {'slow invalid':15} {slow.summary()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
