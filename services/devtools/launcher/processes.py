"""Child processes: one service's process, its process group, its log and its restart
policy (rules "Lifecycle" of services/devtools/launcher/__init__.py)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from services.devtools.launcher.options import LOCALHOST
from services.devtools.launcher.plans import ServicePlan

RESTART_DELAY_S = 0.1
RESTART_DELAY_MAX_S = 60.0
RESTART_RESET_AFTER_S = 10.0

ServiceState = Literal["pending", "running", "restarting", "exited", "stopped"]


@dataclass(slots=True)
class Child:
    """One service's process across its restarts."""

    plan: ServicePlan
    proc: subprocess.Popen[bytes] | None = None
    state: ServiceState = "pending"
    starts: int = 0
    restarts: int = 0
    returncode: int | None = None
    started_at: float = 0.0
    restart_at: float = 0.0
    delay_s: float = RESTART_DELAY_S
    group_gone: bool = True

    def spawn(self, preexec: Callable[[], None] | None) -> OSError | None:
        """Start the process in a session of its own, output appended to its log; the
        error when it cannot start (it then counts as started and not running)."""
        p = self.plan
        self.starts += 1
        self.returncode = None
        stamp = datetime.now(UTC).isoformat(timespec="seconds")
        with p.log.open("ab") as log:
            log.write(f"--- mrcf up {stamp}: starting {shlex.join(p.argv)}\n".encode())
            log.flush()
            try:
                self.proc = subprocess.Popen(
                    list(p.argv),
                    env=dict(p.env),
                    cwd=p.cwd,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                    # Safe here: the launcher is single-threaded.
                    preexec_fn=preexec,
                )
            except OSError as exc:
                log.write(f"--- mrcf up: cannot start: {exc}\n".encode())
                self.proc = None
                self.started_at = time.monotonic()
                return exc
        self.state = "running"
        self.group_gone = False
        self.started_at = time.monotonic()
        return None

    def reap(self) -> int | None:
        """The exit code once the main process has exited, after killing whatever is left of
        its group (like a container whose PID 1 ended); None while it runs."""
        if self.proc is None:
            return None
        rc = self.proc.poll()
        if rc is None:
            return None
        signal_group(self.proc.pid, signal.SIGKILL)
        self.group_gone = True
        return rc

    def exited(self, returncode: int, stopping: bool) -> str:
        """Record an exit and schedule the restart its policy asks for; what to tell."""
        now = time.monotonic()
        self.returncode = returncode
        with contextlib.suppress(OSError), self.plan.log.open("ab") as log:
            log.write(f"--- mrcf up: exited with code {returncode}\n".encode())
        policy = self.plan.restart
        if not stopping and policy.should_restart(returncode, self.restarts):
            if now - self.started_at >= RESTART_RESET_AFTER_S:
                self.delay_s = RESTART_DELAY_S
            self.restart_at = now + self.delay_s
            message = (
                f"exited with code {returncode}; restarting in {self.delay_s:.1f} s "
                f"(restart: {policy})"
            )
            self.delay_s = min(self.delay_s * 2, RESTART_DELAY_MAX_S)
            self.state = "restarting"
            return message
        self.state = "exited"
        return f"exited with code {returncode}" + ("" if stopping else f" (restart: {policy})")

    def running(self) -> bool:
        """Whether the main process is running now."""
        return self.state == "running" and self.proc is not None and self.proc.poll() is None

    def gone(self) -> bool:
        """Whether the main process has exited and nothing of its group is left."""
        assert self.proc is not None
        self.proc.poll()
        if self.proc.returncode is None:
            return False
        if group_alive(self.proc.pid):
            return False
        self.group_gone = True
        return True

    def entry(self) -> dict[str, Any]:
        """The service's entry in launcher.json."""
        return {
            "pid": self.proc.pid if self.proc else None,
            "state": self.state,
            "restarts": self.restarts,
            "returncode": self.returncode,
            "restart": str(self.plan.restart),
            "command": list(self.plan.argv),
            "log": str(self.plan.log),
        }


def pdeathsig_hook() -> Callable[[], None] | None:
    """On Linux, a preexec hook asking the kernel to SIGTERM the child if we die."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None
    parent = os.getpid()
    pr_set_pdeathsig = 1

    def hook() -> None:
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the launcher died before prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return hook


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def signal_group(pgid: int, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def tail(path: Path, lines: int = 12) -> list[str]:
    """The last lines of a log (at most its last 4 KiB)."""
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return []
    return text.splitlines()[-lines:]


def port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOCALHOST, port))
        except OSError:
            return False
    return True
