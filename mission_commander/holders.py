"""Who still holds a running mission the commander reloaded at its start.

Rules:
- Each robot of the team is sent the mission's Control(start) again: idempotent for a
  holder (it keeps the first start_at it got), while an agent that does not hold the
  mission answers "mission not received" (an Ack with ok = False).
- Robots that have not answered usably are asked again after a back-off (the settings'
  retry_initial_s doubling to retry_max_s, jitter seeded by the mission's seed), until
  every one has answered or HOLDERS_WAIT_S passed, or the mission is no longer running.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Awaitable, Callable, Sequence

from mission_commander.config import CommanderSettings
from mission_commander.distribution import Backoff, Reply
from mission_commander.lifecycle import MissionRecord
from services.protocol import keys
from services.protocol.wire import Ack, Control, WireError, decode, encode

HOLDERS_WAIT_S = 10.0  # a reloaded running mission's robots are asked this long if they hold it

Ask = Callable[[str, bytes, float], Awaitable[list[Reply]]]  # one query, off the event loop


async def ask_holders(rec: MissionRecord, ask: Ask, settings: CommanderSettings) -> dict[str, bool]:
    """Robot -> whether it holds `rec`, for every robot of the team that answered."""
    control = encode(Control(op="start", mission_id=rec.id, start_at=rec.start_at or 0.0))
    backoff = Backoff(settings.retry_initial_s, settings.retry_max_s)
    rng = random.Random(f"{rec.seed}:holders")
    answers: dict[str, bool] = {}
    deadline = time.monotonic() + HOLDERS_WAIT_S
    attempt = 0
    while rec.state == "running" and time.monotonic() < deadline:
        todo = [r for r in rec.team if r not in answers]
        if not todo:
            break
        attempt += 1
        timeout = settings.query_timeout_s
        results = await asyncio.gather(
            *(ask(keys.control_query(r), control, timeout) for r in todo),
            return_exceptions=True,
        )
        for rid, res in zip(todo, results, strict=True):
            held = None if isinstance(res, BaseException) else holds(res, rid, rec.id)
            if held is not None:
                answers[rid] = held
        if len(answers) < len(rec.team):
            await asyncio.sleep(backoff.delay(attempt, rng))
    return answers


def holds(replies: Sequence[Reply], robot: str, mission_id: str) -> bool | None:
    """What a robot's replies to Control(start) say: it holds the mission (True), it does
    not (False: it refused, "mission not received"), or nothing usable (None)."""
    for r in replies:
        if not r.ok:
            continue
        try:
            ack = decode(Ack, r.payload)
        except WireError:
            continue
        if ack.robot == robot and ack.mission_id == mission_id and ack.op == "start":
            return ack.ok
    return None
