"""The user CLI (`mrcf mission`, `mrcf status`, `mrcf faults`) against a fake REST server.

The fake is a small FastAPI app served by uvicorn on a free local port: real HTTP over a
socket. It records every request (method, path, Authorization header, JSON body) and
requires the bearer token on mutating requests, as the real services do when
MRCF_API_TOKEN is set.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from services.devtools.cli import main

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "construction-9.json"
TOKEN = "s3cret-token"


@dataclass
class Fake:
    url: str
    requests: list[dict[str, Any]] = field(default_factory=list)

    def last(self, method: str, path: str) -> dict[str, Any]:
        hits = [r for r in self.requests if r["method"] == method and r["path"] == path]
        assert hits, f"no {method} {path} in {self.requests}"
        return hits[-1]


def _app(fake: Fake) -> FastAPI:
    app = FastAPI()

    @app.middleware("http")
    async def record(request: Request, call_next: Any) -> Any:
        raw = await request.body()
        fake.requests.append(
            {
                "method": request.method,
                "path": request.url.path,
                "auth": request.headers.get("authorization"),
                "body": json.loads(raw) if raw else None,
            }
        )
        if request.method != "GET" and request.headers.get("authorization") != f"Bearer {TOKEN}":
            return JSONResponse({"detail": "missing or wrong bearer token"}, status_code=401)
        return await call_next(request)

    @app.post("/api/v1/missions")
    async def upload(request: Request) -> JSONResponse:
        body = await request.json()
        if body.get("name") == "bad":
            detail = [
                {"type": "unstaffable", "loc": ["body", "tasks", 3, "reqno"], "msg": "needs 4"},
                {"type": "missing", "loc": ["body", "name"], "msg": "Field required"},
            ]
            return JSONResponse({"detail": detail}, status_code=422)
        return JSONResponse({"id": "m-42", "state": "distributing"}, status_code=202)

    @app.get("/api/v1/missions")
    async def missions() -> list[dict[str, Any]]:
        return [
            {"id": "m-41", "name": "old", "state": "completed"},
            {"id": "m-42", "name": "construction-9", "state": "running"},
        ]

    @app.get("/api/v1/missions/{mid}")
    async def mission(mid: str) -> dict[str, Any]:
        tasks = [
            {"id": "find_a", "state": "achieved", "leader": "r1", "members": ["r1"]},
            {"id": "push_b1", "state": "executing", "leader": "r6", "members": ["r6", "r7"]},
        ]
        return {"id": mid, "name": "construction-9", "state": "running", "tasks": tasks}

    @app.post("/api/v1/missions/{mid}/abort")
    async def abort(mid: str) -> dict[str, Any]:
        return {"id": mid, "state": "aborting"}

    @app.get("/api/v1/robots")
    async def robots() -> list[dict[str, Any]]:
        return [
            {"id": "r1", "alive": True, "role": "leader", "position": [5.0, 5.5]},
            {"id": "r7", "alive": False, "role": None, "position": [95, 30]},
        ]

    @app.post("/api/v1/faults")
    async def add_fault(request: Request) -> JSONResponse:
        return JSONResponse({"id": "f-1", **(await request.json())}, status_code=201)

    @app.get("/api/v1/faults")
    async def faults() -> dict[str, Any]:
        rules = [{"id": "f-1", "type": "drop", "targets": ["*"], "rate": 0.3, "kinds": None}]
        return {"version": 3, "rules": rules}

    @app.delete("/api/v1/faults/{fid}")
    async def remove(fid: str) -> dict[str, Any]:
        return {"id": fid}

    @app.post("/api/v1/reset")
    async def reset() -> dict[str, Any]:
        return {"version": 4, "rules": []}

    return app


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture
def fake() -> Iterator[Fake]:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    fake = Fake(f"http://127.0.0.1:{sock.getsockname()[1]}")
    config = uvicorn.Config(_app(fake), log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            assert thread.is_alive() and time.monotonic() < deadline, "fake server did not start"
            time.sleep(0.01)
        yield fake
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()


@pytest.fixture(autouse=True)
def clean_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No ambient URLs or token; DATA_DIR is an empty temporary directory."""
    for var in ("MRCF_API_URL", "MRCF_FAULTS_URL", "MRCF_API_TOKEN"):
        monkeypatch.delenv(var, raising=False)
    data = tmp_path / "data"
    data.mkdir()
    monkeypatch.setenv("MRCF_DATA_DIR", str(data))
    return data


def test_upload_prints_id_and_state(fake: Fake, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["mission", "upload", str(MISSION), "--api", fake.url, "--token", TOKEN])
    out = capsys.readouterr().out
    assert code == 0
    assert "m-42" in out and "distributing" in out
    sent = fake.last("POST", "/api/v1/missions")
    assert sent["body"] == json.loads(MISSION.read_text())
    assert sent["auth"] == f"Bearer {TOKEN}"


def test_upload_422_prints_each_field_and_reason(
    fake: Fake, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "bad", "tasks": []}))
    code = main(["mission", "upload", str(bad), "--api", fake.url, "--token", TOKEN])
    err = capsys.readouterr().err
    assert code == 1
    assert "422" in err
    assert "tasks.3.reqno: needs 4" in err
    assert "name: Field required" in err
    assert "Traceback" not in err


def test_missing_token_is_explained(fake: Fake, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mission", "upload", str(MISSION), "--api", fake.url]) == 1
    err = capsys.readouterr().err
    assert "401" in err and "missing or wrong bearer token" in err
    assert "--token" in err and "api-token" in err
    assert fake.last("POST", "/api/v1/missions")["auth"] is None


def test_connection_refused_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    url = f"http://127.0.0.1:{_free_port()}"
    assert main(["mission", "list", "--api", url]) == 1
    err = capsys.readouterr().err
    assert err == f"mrcf: mission commander not reachable at {url}, is `mrcf up` running?\n"
    assert main(["faults", "kill", "r7", "--faults", url]) == 1
    err = capsys.readouterr().err
    assert err == f"mrcf: fault injector not reachable at {url}, is `mrcf up` running?\n"


def test_connection_refused_from_the_real_command() -> None:
    url = f"http://127.0.0.1:{_free_port()}"
    proc = subprocess.run(
        [sys.executable, "-m", "services.devtools.cli", "status", "--api", url],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PATH": "/usr/bin:/bin", "MRCF_DATA_DIR": str(ROOT / "tests" / "no-such-dir")},
    )
    assert proc.returncode == 1
    assert proc.stderr.strip() == (
        f"mrcf: mission commander not reachable at {url}, is `mrcf up` running?"
    )


def test_faults_drop_sends_the_rule_with_the_bearer_token(
    fake: Fake, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("MRCF_API_TOKEN", TOKEN)
    monkeypatch.setenv("MRCF_FAULTS_URL", fake.url)
    argv = ["faults", "drop", "0.3", "--targets", "r1,r2", "--kinds", "status,bid"]
    assert main([*argv, "--duration", "30"]) == 0
    sent = fake.last("POST", "/api/v1/faults")
    assert sent["auth"] == f"Bearer {TOKEN}"
    assert sent["body"] == {
        "type": "drop",
        "rate": 0.3,
        "targets": ["r1", "r2"],
        "kinds": ["status", "bid"],
        "duration_s": 30.0,
    }
    assert "f-1" in capsys.readouterr().out


def test_faults_drop_defaults_and_token_file(
    fake: Fake, clean_env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (clean_env / "api-token").write_text(TOKEN + "\n")
    assert main(["faults", "drop", "0.5", "--faults", fake.url]) == 0
    sent = fake.last("POST", "/api/v1/faults")
    assert sent["body"] == {"type": "drop", "rate": 0.5, "targets": ["*"]}
    assert sent["auth"] == f"Bearer {TOKEN}"


def test_faults_kill_partition_list_remove_reset(
    fake: Fake, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ["--faults", fake.url, "--token", TOKEN]
    assert main(["faults", "kill", "r7", "r8", *common]) == 0
    assert fake.last("POST", "/api/v1/faults")["body"] == {"type": "kill", "targets": ["r7", "r8"]}
    assert main(["faults", "partition", "r1", "r2", "--duration", "5", *common]) == 0
    assert fake.last("POST", "/api/v1/faults")["body"] == {
        "type": "partition",
        "targets": ["r1", "r2"],
        "duration_s": 5.0,
    }
    capsys.readouterr()
    assert main(["faults", "list", *common]) == 0
    out = capsys.readouterr().out
    assert "f-1" in out and "drop" in out and "0.3" in out
    assert main(["faults", "remove", "f-1", *common]) == 0
    assert fake.last("DELETE", "/api/v1/faults/f-1")["auth"] == f"Bearer {TOKEN}"
    assert main(["faults", "reset", *common]) == 0
    assert fake.last("POST", "/api/v1/reset")["auth"] == f"Bearer {TOKEN}"


def test_faults_bad_rate_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["faults", "drop", "1.5"])
    assert exc.value.code == 2
    assert "rate in [0, 1]" in capsys.readouterr().err


def test_mission_list_abort_and_status(
    fake: Fake, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("MRCF_API_URL", fake.url)
    assert main(["mission", "list"]) == 0
    out = capsys.readouterr().out
    assert "m-41" in out and "m-42" in out and "completed" in out
    assert main(["mission", "abort", "m-42", "--token", TOKEN]) == 0
    assert "aborting" in capsys.readouterr().out
    assert fake.last("POST", "/api/v1/missions/m-42/abort")["auth"] == f"Bearer {TOKEN}"
    assert main(["status"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert "mission   m-42 construction-9 running" in lines
    fake.last("GET", "/api/v1/missions/m-42")
    task = next(line for line in lines if "push_b1" in line)
    assert "executing" in task and "r6,r7" in task
    robot = next(line for line in lines if line.strip().startswith("r7"))
    assert " no " in robot


def test_a_422_message_that_names_its_place_is_not_prefixed_twice() -> None:
    import httpx

    from services.devtools.launcher import http_error_lines

    detail = [
        {"loc": ["body", "tasks"], "msg": "tasks: 4097 tasks; at most 4096", "type": "t"},
        {"loc": ["body", "tasks", 1, "reqno"], "msg": "tasks[1].reqno: cannot be staffed"},
        {"loc": ["body", "team", 0, "id"], "msg": "team[0] (id 'r9'): robot 'r9' is not live"},
        {"loc": ["body", "tasks", 3, "work"], "msg": "tasks[3] (id 'b').work: must be >= 1"},
        {"loc": ["body", "tasks", 3, "reqno"], "msg": "needs 4"},
        {"loc": ["body", "name"], "msg": "Field required"},
        {"loc": ["body", "tasks"], "msg": "team: not this place"},
    ]
    lines = http_error_lines(httpx.Response(422, json={"detail": detail}))
    assert lines == [
        "422 Unprocessable Entity:",
        "  tasks: 4097 tasks; at most 4096",
        "  tasks[1].reqno: cannot be staffed",
        "  team[0] (id 'r9'): robot 'r9' is not live",
        "  tasks[3] (id 'b').work: must be >= 1",
        "  tasks.3.reqno: needs 4",
        "  name: Field required",
        "  tasks: team: not this place",
    ]
