"""`mrcf up` itself: the `Launcher` runs a launch plan (start order, dependency conditions,
supervision, the mission upload, the clean stop) and `up()` plans compose.yaml and runs it.
The rules are those of services/devtools/launcher/__init__.py."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx

from services import credentials
from services.devtools.launcher import joiners
from services.devtools.launcher.compose import plan_with_profiled
from services.devtools.launcher.follow import MissionFollower
from services.devtools.launcher.options import PORT_FLAGS, Options
from services.devtools.launcher.plans import ComposeError, Dependency, ServicePlan
from services.devtools.launcher.probes import probe_passes
from services.devtools.launcher.processes import (
    Child,
    pdeathsig_hook,
    port_free,
    signal_group,
    tail,
)
from services.devtools.launcher.rest import alive_robots, auth_headers, http_error_lines
from services.devtools.launcher.state import (
    TOKEN_FILE,
    launcher_running,
    read_state,
    resolve_token,
    write_state,
    write_token,
)
from services.protocol.mission import MissionError, load_mission
from services.protocol.ports import API_PORT, FAULTS_PORT

COMMANDER = "commander"
FAULTS = "faults"
POLL_S = 0.1
REQUESTS_POLL_S = 0.2  # how often the loop looks for `mrcf robot add` requests


@dataclass(frozen=True, slots=True)
class UpConfig:
    compose: Path
    options: Options
    mission: Path | None = None
    health_timeout_s: float = 60.0
    robots_timeout_s: float = 60.0
    grace_s: float = 10.0


class Launcher:
    """Runs a launch plan until SIGTERM/SIGINT; see services/devtools/launcher/__init__.py
    for the rules."""

    def __init__(
        self,
        plans: Sequence[ServicePlan],
        config: UpConfig,
        token: str = "",
        token_generated: bool = False,
        out: IO[str] | None = None,
        profiled: Mapping[str, ServicePlan] | None = None,
    ) -> None:
        self.plans = list(plans)
        # compose's services not started (their profiles are not active): joiners that
        # `mrcf robot add ID` starts (services/devtools/launcher/joiners.py).
        self.profiled = dict(profiled or {})
        router = joiners.router_auth_dir(self.plans)
        self.router_name: str | None = router[0].name if router else None
        self.auth_dir: Path | None = router[1] if router else None
        # The principals the router knew when it last started (users.txt then).
        self.router_users: frozenset[str] = frozenset()
        self._next_requests = 0.0
        self.config = config
        self.options = config.options
        self.data = config.options.data_path()
        self.out = out or sys.stdout
        self.children = {p.name: Child(p) for p in self.plans}
        self.started: list[str] = []
        self.token = token
        self.token_generated = token_generated
        self.stop_event = threading.Event()
        self.signals = 0
        self.stopping = False
        self.width = max([len(p.name) for p in self.plans] + [8])
        self._preexec = pdeathsig_hook()
        self.api_url = self.options.local_url(API_PORT)
        self.faults_url = self.options.local_url(FAULTS_PORT)

    # -- output and state

    def say(self, who: str, message: str) -> None:
        print(f"{who:<{self.width}}  {message}", file=self.out, flush=True)

    def write_state(self) -> None:
        state = {
            "launcher_pid": os.getpid(),
            "running": not self.stopping,
            "compose": str(self.config.compose),
            "data_dir": str(self.data),
            "api_url": self.api_url if COMMANDER in self.children else None,
            "faults_url": self.faults_url if FAULTS in self.children else None,
            "token_file": str(self.data / TOKEN_FILE) if self.token else None,
            "services": {name: c.entry() for name, c in self.children.items()},
        }
        write_state(self.data, state)

    # -- processes

    def start(self, c: Child) -> None:
        name = c.plan.name
        if name == self.router_name and self.auth_dir is not None:
            self.router_users = joiners.known_principals(self.auth_dir)
        own = c.plan.environment.get("MRCF_DATA_DIR")
        if own:  # its own data directory exists, as a container's volume does
            Path(own).mkdir(parents=True, exist_ok=True)
        error = c.spawn(self._preexec)
        if error is not None or c.proc is None:
            self.say(name, f"cannot start: {error}")
            self._exited(c, 127)
            self.write_state()
            return
        if name not in self.started:
            self.started.append(name)
        what = "restarted" if c.starts > 1 else "started"
        self.say(name, f"{what} (pid {c.proc.pid}, log {c.plan.log})")
        self.write_state()

    def _exited(self, c: Child, returncode: int) -> None:
        self.say(c.plan.name, c.exited(returncode, self.stopping))

    def supervise(self) -> None:
        """Reap exited services and restart them as their policy says."""
        now = time.monotonic()
        for c in self.children.values():
            if c.state == "running" and c.proc is not None:
                rc = c.reap()
                if rc is None:
                    continue
                self._exited(c, rc)
                self.write_state()
            elif c.state == "restarting" and now >= c.restart_at and not self.stopping:
                c.restarts += 1
                self.start(c)

    def healthy(self, c: Child) -> bool:
        return c.running() and probe_passes(c.plan.probe, time.monotonic() - c.started_at)

    def condition(self, dep: Dependency) -> bool | None:
        """Whether `dep` is met now; None when it never will be."""
        c = self.children[dep.service]
        if dep.condition == "service_started":
            return c.starts > 0
        if dep.condition == "service_completed_successfully":
            if c.state == "exited":
                return c.returncode == 0 or None
            return False
        if c.state == "exited":
            return None
        return self.healthy(c)

    def wait(self, check: Callable[[], bool | None], timeout_s: float) -> bool:
        """Poll `check` (supervising meanwhile) until true, impossible, the deadline or stop."""
        deadline = time.monotonic() + timeout_s
        while not self.stop_event.is_set():
            self.supervise()
            ok = check()
            if ok:
                return True
            if ok is None or time.monotonic() >= deadline:
                return False
            self.stop_event.wait(POLL_S)
        return False

    # -- the run

    def _on_signal(self, signum: int, _frame: types.FrameType | None) -> None:
        self.signals += 1
        self.stop_event.set()

    def run(self) -> int:
        previous = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGTERM, signal.SIGINT)
        }
        try:
            return self._run()
        finally:
            self.shutdown()
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _preflight(self) -> str | None:
        if launcher_running(read_state(self.data)):
            return f"another `mrcf up` is running on {self.data}; stop it first"
        for p in self.plans:
            for local, container in p.ports:
                if not port_free(local):
                    flag = PORT_FLAGS.get(container)
                    hint = f" (choose another with {flag})" if flag else ""
                    return f"port {local} of service {p.name} is already in use{hint}"
        return None

    def _write_token(self) -> None:
        path = write_token(self.data, self.token)
        if self.token:
            how = "generated" if self.token_generated else "given"
            self.say("token", f"{self.token} ({how}; also in {path}, mode 0600)")
        else:
            self.say("token", "none: the API runs without authentication")

    def _run(self) -> int:
        problem = self._preflight()
        if problem:
            print(f"mrcf up: {problem}", file=sys.stderr)
            return 1
        (self.data / "logs").mkdir(parents=True, exist_ok=True)
        self._write_token()
        self.write_state()
        for p in self.plans:
            for dep in p.depends_on:
                ok = self.wait(functools.partial(self.condition, dep), self.config.health_timeout_s)
                if self.stop_event.is_set():
                    return 0
                if not ok:
                    self._dependency_failed(p, dep)
                    return 1
            self.start(self.children[p.name])
        self.say("up", f"{len(self.plans)} services started; Ctrl-C stops them all")
        if COMMANDER in self.children:
            self.say("dashboard", f"{self.api_url}/")
            self.say("api", f"{self.api_url}/api/v1")
        if FAULTS in self.children:
            self.say("faults", f"{self.faults_url}/api/v1")
        if self.config.mission is not None:
            self._upload(self.config.mission)
        follower = MissionFollower(self.api_url, self.say) if COMMANDER in self.children else None
        while not self.stop_event.is_set():
            self.supervise()
            self.serve_requests()
            if follower is not None:
                follower.poll()
            self.stop_event.wait(POLL_S)
        return 0

    # -- `mrcf robot add` (services/devtools/launcher/joiners.py)

    def serve_requests(self) -> None:
        """Handle the `mrcf robot add` requests waiting in the data directory."""
        now = time.monotonic()
        if now < self._next_requests or self.stopping:
            return
        self._next_requests = now + REQUESTS_POLL_S
        for rid, request in joiners.take_requests(self.data):
            if isinstance(request, str):
                result = joiners.answer(None, id=rid, ok=False, error=request)
            else:
                result = self.add_robot(request)
            if not result.get("ok"):
                self.say(rid, f"not added: {result.get('error')}")
            joiners.write_result(self.data, rid, result)

    def add_robot(self, request: joiners.JoinRequest) -> dict[str, Any]:
        """Plan, provision and start the robot of `request`; the answer for the CLI."""
        rid = request.id

        def refused(why: str) -> dict[str, Any]:
            return joiners.answer(request, ok=False, error=why)

        known = self.children.get(rid)
        if known is not None:
            if known.state in ("running", "restarting", "pending"):
                pid = f" (pid {known.proc.pid})" if known.proc is not None else ""
                return refused(f"{rid} is already running{pid}")
            return refused(
                f"{rid} is a service of this deployment ({known.state}); a new robot needs a new id"
            )
        template = joiners.template_for(rid, self.plans, self.profiled)
        if template is None:
            return refused("compose.yaml has no robot service to copy")
        try:
            new = joiners.robot_plan(request, template)
        except ValueError as exc:
            return refused(str(exc))
        root = joiners.credentials_root(new)
        restart_s: float | None = None
        if root is not None:
            try:
                credentials.ensure(root, [rid])
            except (ValueError, OSError) as exc:
                return refused(f"cannot make its credentials: {exc}")
        router = self.children.get(self.router_name or "")
        if router is not None and joiners.router_must_restart(
            self.auth_dir, self.router_users, rid
        ):
            t0 = time.monotonic()
            if not self.restart_router(router, rid):
                return refused(f"the router did not come back healthy; see {router.plan.log}")
            restart_s = round(time.monotonic() - t0, 3)
        c = Child(new)
        self.children[rid] = c
        self.plans.append(new)
        self.width = max(self.width, len(rid))
        self.start(c)
        if c.proc is None:
            return refused(f"cannot start; see {new.log}")
        return joiners.answer(
            request,
            ok=True,
            pid=c.proc.pid,
            log=str(new.log),
            command=list(new.argv),
            router_restarted=restart_s is not None,
            router_restart_s=restart_s,
        )

    def restart_router(self, c: Child, rid: str) -> bool:
        """Stop the router and start it again at once, so that it reads the credentials
        with `rid` in them; whether it is healthy again within the health timeout."""
        name = c.plan.name
        self.say(name, f"restarting to admit {rid} (it reads its users only at start)")
        if c.proc is not None and not c.group_gone:
            signal_group(c.proc.pid, signal.SIGTERM)
            deadline = time.monotonic() + self.config.grace_s
            while not c.gone() and time.monotonic() < deadline:
                time.sleep(0.02)
            if not c.gone():
                signal_group(c.proc.pid, signal.SIGKILL)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.proc.wait(timeout=5.0)
                c.group_gone = True
            c.returncode = c.proc.returncode
            with contextlib.suppress(OSError), c.plan.log.open("ab") as log:
                log.write(f"--- mrcf up: stopped to admit {rid}\n".encode())
        c.restarts += 1
        self.start(c)
        return self.wait(
            lambda: True if self.healthy(c) else (None if c.state == "exited" else False),
            self.config.health_timeout_s,
        )

    def _dependency_failed(self, p: ServicePlan, dep: Dependency) -> None:
        c = self.children[dep.service]
        need = {
            "service_started": "started",
            "service_healthy": "healthy",
            "service_completed_successfully": "completed successfully",
        }[dep.condition]
        why = (
            f"exited with code {c.returncode}"
            if c.state == "exited"
            else f"not {need} within {self.config.health_timeout_s:g} s"
        )
        print(
            f"mrcf up: {dep.service} {why}, so {p.name} cannot start; see {c.plan.log}",
            file=sys.stderr,
        )
        for line in tail(c.plan.log):
            print(f"  | {line}", file=sys.stderr)

    def _upload(self, mission_path: Path) -> None:
        commander = self.children.get(COMMANDER)
        if commander is None:
            self.say("mission", "no commander service: mission not uploaded")
            return
        try:
            mission = load_mission(mission_path)
            data = json.loads(mission_path.read_text(encoding="utf-8"))
        except (MissionError, OSError, ValueError) as exc:
            self.say("mission", f"{mission_path}: not uploaded: {exc}")
            return
        healthy = Dependency(COMMANDER, "service_healthy")
        if not self.wait(lambda: self.condition(healthy), self.config.health_timeout_s):
            if not self.stop_event.is_set():
                self.say(
                    "mission",
                    f"commander not healthy: mission not uploaded; see {commander.plan.log}",
                )
            return
        team = [r.id for r in mission.team or ()]
        missing: list[str] = list(team)

        def all_alive() -> bool:
            try:
                r = httpx.get(
                    f"{self.api_url}/api/v1/robots", headers=auth_headers(self.token), timeout=2.0
                )
                alive = alive_robots(r.json()) if r.is_success else set()
            except (httpx.HTTPError, ValueError):
                alive = set()
            missing[:] = [rid for rid in team if rid not in alive]
            return not missing

        if team:
            self.say("mission", f"waiting for robots {', '.join(team)}")
        if not self.wait(all_alive, self.config.robots_timeout_s):
            if self.stop_event.is_set():
                return
            self.say(
                "mission",
                f"robots not alive after {self.config.robots_timeout_s:g} s: "
                f"{', '.join(missing)}; uploading anyway",
            )
        self._post_mission(mission.name, data)

    def _post_mission(self, name: str, data: Any) -> None:
        try:
            r = httpx.post(
                f"{self.api_url}/api/v1/missions",
                json=data,
                headers=auth_headers(self.token),
                timeout=30.0,
            )
        except httpx.HTTPError as exc:
            self.say("mission", f"upload failed: {exc}")
            return
        if r.is_success:
            body = r.json() if r.content else {}
            self.say("mission", f"{name} uploaded: id {body.get('id')}, state {body.get('state')}")
        else:
            self.say("mission", f"{name} rejected")
            for line in http_error_lines(r):
                self.say("mission", line)

    def shutdown(self) -> None:
        """SIGTERM every process group, SIGKILL what is left after the grace period."""
        first = not self.stopping
        self.stopping = True
        live = [
            self.children[n]
            for n in reversed(self.started)
            if self.children[n].proc is not None and not self.children[n].group_gone
        ]
        if live and first:
            self.say("down", f"stopping {len(live)} services")
        for c in live:
            assert c.proc is not None
            signal_group(c.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.config.grace_s
        signals_seen = self.signals
        while live and time.monotonic() < deadline and self.signals <= signals_seen:
            live = [c for c in live if not c.gone()]
            if live:
                time.sleep(0.02)
        for c in live:
            assert c.proc is not None
            self.say(c.plan.name, "did not stop in time: SIGKILL")
            signal_group(c.proc.pid, signal.SIGKILL)
        for c in live:
            assert c.proc is not None
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=5.0)
            c.group_gone = True
        for c in self.children.values():
            if c.state in ("running", "restarting"):
                if c.proc is not None and c.proc.returncode is not None:
                    c.returncode = c.proc.returncode
                c.state = "stopped"
        with contextlib.suppress(OSError):
            self.write_state()


def _mission_problem(path: Path) -> str | None:
    """Why the mission file is invalid (one line, then one `  - error` line each), or None."""
    try:
        load_mission(path)
    except MissionError as exc:
        return "\n".join([f"{path}: invalid mission", *(f"  - {err}" for err in exc.errors)])
    return None


def up(config: UpConfig) -> int:
    """`mrcf up`: plan compose.yaml and run it until SIGTERM/SIGINT. Returns the exit code."""
    token, generated = resolve_token(config.options)
    config = dataclasses.replace(config, options=dataclasses.replace(config.options, token=token))
    try:
        plans, profiled = plan_with_profiled(config.compose, config.options)
    except ComposeError as exc:
        print(f"mrcf up: {exc}", file=sys.stderr)
        return 1
    problem = None if config.mission is None else _mission_problem(config.mission)
    if problem:
        print(f"mrcf up: {problem}", file=sys.stderr)
        return 1
    config.options.data_path().mkdir(parents=True, exist_ok=True)
    return Launcher(plans, config, token=token, token_generated=generated, profiled=profiled).run()
