"""Killing an agent for real: SIGKILL on this host, or a KillOrder it obeys.

Rules:
- The injector SIGKILLs a process itself only when every check passes: the agent's last
  RobotAnnounce names this host (`socket.gethostname()`), the announced pid is running,
  it is not the injector, and it is that robot's agent: one of its command-line
  arguments contains "robot_agent", and the robot id is one of its arguments (`--id r4`,
  or `--id=r4`) or its MRCF_ROBOT_ID environment variable.
- In every other case (another host or container, pid gone or reused, nothing announced)
  the injector publishes a KillOrder on `mrcf/robot/{id}/kill`; the agent SIGKILLs
  itself on receipt. Either way the process dies without cleanup, as a crash would.
- The outcome names the method and the reason, so an operator sees what happened.
"""

from __future__ import annotations

import os
import signal
import socket
from dataclasses import dataclass
from typing import Literal

import psutil

from services.protocol.wire import RobotAnnounce


@dataclass(frozen=True, slots=True)
class LocalKill:
    """Whether and why a robot's agent can be SIGKILLed from here."""

    ok: bool
    detail: str


def _is_agent_of(proc: psutil.Process, robot: str) -> tuple[bool, str]:
    try:
        cmdline = proc.cmdline()
    except (psutil.NoSuchProcess, psutil.ZombieProcess):
        return False, "is not running"
    except psutil.AccessDenied:
        return False, "has a command line this injector may not read"
    if not any("robot_agent" in arg for arg in cmdline):
        return False, "is not a robot_agent process"
    if any(arg == robot or arg.endswith(f"={robot}") for arg in cmdline):
        return True, "command line names the robot"
    try:
        env_id = proc.environ().get("MRCF_ROBOT_ID")
    except (psutil.Error, OSError):
        env_id = None
    if env_id == robot:
        return True, "MRCF_ROBOT_ID names the robot"
    return False, f"is a robot_agent process, but not {robot}'s"


def check_local(announce: RobotAnnounce | None, hostname: str | None = None) -> LocalKill:
    """Whether `announce`'s process is this robot's agent, running on this host."""
    if announce is None:
        return LocalKill(False, "no RobotAnnounce received (pid and host unknown)")
    here = hostname or socket.gethostname()
    if announce.host != here:
        return LocalKill(False, f"announced host {announce.host!r} is not this host {here!r}")
    pid = announce.pid
    if pid <= 1 or pid == os.getpid():
        return LocalKill(False, f"pid {pid} is not a killable agent")
    try:
        proc = psutil.Process(pid)
    except psutil.NoSuchProcess:
        return LocalKill(False, f"pid {pid} is not running on this host")
    ok, why = _is_agent_of(proc, announce.id)
    return LocalKill(ok, f"pid {pid} {why}")


def sigkill(pid: int) -> Literal["killed", "gone"]:
    """SIGKILL `pid`; "gone" when it exited between the check and the kill."""
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        return "gone"
    return "killed"
