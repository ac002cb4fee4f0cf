"""`python -m services.credentials DIR PRINCIPAL...`: the fabric's credentials, made once.

For each principal (`router`, `world`, `commander`, `faults`, a robot id; `observer`, the
read-only principal of taps and tools, is always added) it writes `DIR/<principal>/zenoh.json`,
`{"user": ..., "password": ...}`, and for the router `DIR/router/users.txt` (Zenoh's
user-password dictionary, `user:password` lines) and `DIR/router/acl.json` (the
`access_control` section of services/protocol/acl.py for exactly these principals).

Rules (docs/design.md § *Who may talk on the fabric*):
- Idempotent: what exists is kept (a restart reuses its passwords), what is missing is
  created; users.txt and acl.json are rewritten from every principal on disk and given, so
  a robot added later gets in by rerunning with it.
- Files are mode 0600 and directories 0700, written atomically (a reader never sees half a
  file); passwords are `secrets.token_urlsafe`, never in an image or an environment.
"""

from __future__ import annotations

import json
import os
import secrets
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from services.protocol.acl import OBSERVER, ROUTER, access_control, grants
from services.protocol.fabric import ACL_FILE, USERS_FILE, read_credentials

CREDENTIALS_FILE = "zenoh.json"


def _write_private(path: Path, text: str) -> None:
    """Write `text` to `path` atomically, mode 0600."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _private_dir(path: Path) -> None:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    path.chmod(0o700)


def principal_password(root: Path, principal: str) -> str:
    """The principal's password, created (with its directory and file) if missing."""
    grants(principal)  # refuses what is not a principal
    home = root / principal
    _private_dir(home)
    path = home / CREDENTIALS_FILE
    if path.exists():
        user, password = read_credentials(path)
        if user != principal:
            raise ValueError(f"{path}: user {user!r} is not {principal!r}")
        path.chmod(0o600)
        return password
    password = secrets.token_urlsafe(24)
    _write_private(path, json.dumps({"user": principal, "password": password}) + "\n")
    return password


def existing_principals(root: Path) -> list[str]:
    """The principals that already have credentials under `root`."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / CREDENTIALS_FILE).is_file())


def ensure(root: Path, principals: Iterable[str]) -> list[str]:
    """Make the credentials of `principals` (and `observer`, `router`) under `root`, keep
    what exists, rewrite the router's users.txt and acl.json; returns every principal."""
    _private_dir(root)
    wanted = [*dict.fromkeys([ROUTER, *principals, OBSERVER])]
    everyone = [*dict.fromkeys([*wanted, *existing_principals(root)])]
    passwords = {p: principal_password(root, p) for p in everyone}
    router = root / ROUTER
    _write_private(router / USERS_FILE, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    _write_private(router / ACL_FILE, json.dumps(access_control(everyone), indent=1) + "\n")
    return everyone


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 2 or args[0].startswith("-"):
        print(
            "usage: python -m services.credentials DIR PRINCIPAL [PRINCIPAL ...]\n"
            "  principals: router, world, commander, faults, observer, or a robot id",
            file=sys.stderr,
        )
        return 2
    try:
        everyone = ensure(Path(args[0]), args[1:])
    except (ValueError, OSError) as exc:
        print(f"credentials: {exc}", file=sys.stderr)
        return 1
    print(f"credentials in {args[0]}: {', '.join(everyone)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
