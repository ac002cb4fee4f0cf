"""The launcher's files in the data directory: DATA_DIR/launcher.json (the running state,
which `mrcf status` and the tests read) and DATA_DIR/api-token (the token in force, for the
CLI); and which token is in force."""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import psutil

from services.devtools.launcher.options import Options

STATE_FILE = "launcher.json"
TOKEN_FILE = "api-token"


def read_state(data_dir: Path) -> dict[str, Any] | None:
    """DATA_DIR/launcher.json, or None when absent or unreadable."""
    try:
        state = json.loads((data_dir / STATE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) else None


def write_state(data_dir: Path, state: Mapping[str, Any]) -> None:
    """Replace DATA_DIR/launcher.json atomically (a reader sees the old or the new one)."""
    path = data_dir / STATE_FILE
    tmp = path.with_name(STATE_FILE + ".tmp")
    tmp.write_text(json.dumps(state, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def launcher_running(state: Mapping[str, Any] | None) -> bool:
    """Whether the launcher that wrote `state` is still running."""
    if not state or not state.get("running"):
        return False
    pid = state.get("launcher_pid")
    if not isinstance(pid, int) or pid == os.getpid():
        return False
    try:
        proc = psutil.Process(pid)
        return proc.status() != psutil.STATUS_ZOMBIE and "up" in proc.cmdline()
    except (psutil.Error, OSError):
        return False


def resolve_token(options: Options) -> tuple[str, bool]:
    """The token in force (--token, else MRCF_API_TOKEN, else a fresh one) and whether it
    was generated."""
    if options.token is not None:
        return options.token, False
    if options.environ.get("MRCF_API_TOKEN"):
        return options.environ["MRCF_API_TOKEN"], False
    return secrets.token_urlsafe(24), True


def write_token(data_dir: Path, token: str) -> Path:
    """Write the token in force to DATA_DIR/api-token, mode 0600 (removed when empty)."""
    path = data_dir / TOKEN_FILE
    if not token:
        path.unlink(missing_ok=True)
        return path
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, (token + "\n").encode())
    finally:
        os.close(fd)
    return path
