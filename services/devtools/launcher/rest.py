"""The REST helpers the launcher and the CLI share: the bearer header, a non-2xx answer as
readable lines, and which robots a GET /api/v1/robots answer shows ready."""

from __future__ import annotations

import json
import re
from typing import Any

import httpx


def auth_headers(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def _names_its_place(reason: str, where: str) -> bool:
    """Whether a 422 message already starts with its location, as the commander's do
    (`tasks[1].reqno: ...`, `team[0] (id 'r9'): ...` for loc `tasks.1.reqno`, `team.0.id`)."""
    head, sep, _ = reason.partition(": ")
    if not sep or not where:
        return False
    head = re.sub(r"\[(\d+)\]", r".\1", re.sub(r" \(id [^)]*\)", "", head))
    return where == head or where.startswith(head + ".")


def http_error_lines(response: httpx.Response) -> list[str]:
    """A non-2xx answer as readable lines; a 422's `detail` becomes one `field: reason` each."""
    try:
        body: Any = response.json()
    except ValueError:
        body = response.text.strip()
    detail = body.get("detail", body) if isinstance(body, dict) else body
    if isinstance(detail, dict) and "errors" in detail:
        detail = detail["errors"]
    head = f"{response.status_code} {response.reason_phrase}"
    if isinstance(detail, list) and detail:
        lines = [head + ":"]
        for item in detail:
            if isinstance(item, dict):
                loc = [str(p) for p in item.get("loc", ())]
                if loc and loc[0] == "body":
                    loc = loc[1:]
                reason = str(item.get("msg", item)).removeprefix("Value error, ")
                where = ".".join(loc)
                if _names_its_place(reason, where):
                    lines.append(f"  {reason}")  # the commander's messages do
                else:
                    lines.append(f"  {where or '(body)'}: {reason}")
            else:
                lines.append(f"  {item}")
        return lines
    text = detail if isinstance(detail, str) else json.dumps(detail)
    return [f"{head}: {text}" if text else head]


def alive_robots(payload: object) -> set[str]:
    """Robot ids ready for a mission in a GET /api/v1/robots answer: a list (or
    {"robots": ...}) of objects with `id`, `alive` (missing counts as alive) and `speed`,
    which the commander shows once the robot's spec (RobotAnnounce) arrived: a robot that is
    alive but has a null `speed` is not ready yet (missing counts as ready)."""
    if isinstance(payload, dict):
        payload = payload.get("robots", payload)
    entries: list[tuple[str, Any]] = []
    if isinstance(payload, dict):
        entries = [(str(k), v) for k, v in payload.items()]
    elif isinstance(payload, list):
        entries = [(str(e.get("id")), e) for e in payload if isinstance(e, dict) and "id" in e]
    return {
        rid
        for rid, e in entries
        if not isinstance(e, dict)
        or (e.get("alive", True) is not False and ("speed" not in e or e["speed"] is not None))
    }
