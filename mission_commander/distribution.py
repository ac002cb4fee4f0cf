"""Reliable distribution: every target acknowledges, or the phase fails at its deadline.

Rules:
- A delivery is query/reply: the payload goes to one key (`mrcf/world/mission`,
  `mrcf/robot/{id}/mission`, `mrcf/world/control`, `mrcf/robot/{id}/control`) by
  `session.get`, and the target answers with an Ack. It is delivered when one reply
  decodes as an Ack with robot == the target ("world" for the world), mission_id == the
  mission, op == the operation and ok == True. For "abort" any such Ack will do, ok or not:
  a target that answers "mission not received" does not run the mission either.
- Anything else (no reply, an error reply, a refusal, a malformed or foreign Ack, a
  timeout, a failing query) is retried after a back-off that starts at `initial_s`,
  doubles per failed attempt up to `max_s`, and is multiplied by a jitter factor in
  [0.5, 1) drawn from a `random.Random` seeded by (seed, op, target): one seed, one retry
  schedule. The retries are what makes distribution survive lossy links (an agent drops a
  query silently at the fault injector's drop rate).
- All targets of a phase run in parallel, each with its own retry loop, until every one
  has acknowledged or the phase deadline passes; the result names every target that never
  did, with its attempts and last error.
- Targets must treat a repeated query as idempotent and acknowledge it again: a reply can
  be lost after the target acted on the query.
- `session.get` blocks until its replies are in or its timeout passes, so it runs on the
  given executor (a thread pool), never on the event loop.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Literal

import zenoh

from services.protocol.wire import Ack, WireError, decode

Op = Literal["mission", "start", "abort"]


@dataclass(frozen=True, slots=True)
class Reply:
    ok: bool  # a reply sample (True) or an error reply (False)
    payload: bytes


QueryFn = Callable[[str, bytes, float], list[Reply]]
"""(key, payload, timeout_s) -> the replies; blocking, runs on the executor."""


def zenoh_query(session: zenoh.Session) -> QueryFn:
    """A QueryFn that asks `session` (one `session.get`, replies collected until done)."""

    def query(key: str, payload: bytes, timeout: float) -> list[Reply]:
        out: list[Reply] = []
        for reply in session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                out.append(Reply(True, reply.ok.payload.to_bytes()))
            elif reply.err is not None:
                out.append(Reply(False, reply.err.payload.to_bytes()))
        return out

    return query


@dataclass(frozen=True, slots=True)
class Target:
    name: str  # a robot id, or "world"
    key: str


@dataclass(frozen=True, slots=True)
class Backoff:
    initial_s: float = 0.2
    max_s: float = 2.0
    factor: float = 2.0

    def delay(self, failures: int, rng: random.Random) -> float:
        """The pause after the `failures`-th failed attempt (1-based), jittered."""
        base = min(self.max_s, self.initial_s * self.factor ** max(0, failures - 1))
        return base * (0.5 + 0.5 * rng.random())


@dataclass
class Delivery:
    target: str
    op: Op
    ok: bool = False
    attempts: int = 0
    error: str = ""  # the last failure, while not delivered
    detail: str = ""  # the accepted Ack's detail


@dataclass(frozen=True)
class PhaseResult:
    op: Op
    deliveries: list[Delivery] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(d.ok for d in self.deliveries)

    def missing(self) -> list[Delivery]:
        return [d for d in self.deliveries if not d.ok]

    def failure(self, what: str, deadline_s: float) -> str:
        """One sentence a person can act on: which targets never acknowledged and why."""
        parts = [
            f"{d.target} ({d.attempts} attempt{'s' if d.attempts != 1 else ''}; last: {d.error})"
            for d in self.missing()
        ]
        return f"no acknowledgement of the {what} within {deadline_s:g} s from " + ", ".join(parts)


def check_reply(replies: Sequence[Reply], target: str, mission_id: str, op: Op) -> tuple[bool, str]:
    """(delivered, detail or the reason it was not) for the replies of one attempt."""
    if not replies:
        return False, "no reply"
    problems: list[str] = []
    for r in replies:
        if not r.ok:
            problems.append("error reply: " + r.payload.decode(errors="replace")[:200])
            continue
        try:
            ack = decode(Ack, r.payload)
        except WireError as exc:
            problems.append(f"malformed reply: {exc}")
            continue
        if ack.robot != target or ack.mission_id != mission_id or ack.op != op:
            problems.append(
                f"unexpected Ack (robot {ack.robot!r}, mission {ack.mission_id!r}, op {ack.op})"
            )
            continue
        if not ack.ok and op != "abort":
            problems.append(f"refused: {ack.detail or 'no detail given'}")
            continue
        return True, ack.detail
    return False, "; ".join(problems)


class Distributor:
    """Delivers payloads to targets with acknowledgements and retries (module rules)."""

    def __init__(
        self,
        query: QueryFn,
        executor: Executor,
        backoff: Backoff,
        query_timeout_s: float,
        on_result: Callable[[str, Delivery], None] | None = None,
    ) -> None:
        self._query = query
        self._executor = executor
        self.backoff = backoff
        self.query_timeout_s = query_timeout_s
        self._on_result = on_result

    async def deliver(
        self, target: Target, payload: bytes, mission_id: str, op: Op, seed: int, deadline: float
    ) -> Delivery:
        """Query `target` until it acknowledges or `deadline` (time.monotonic()) passes.

        There is always at least one attempt."""
        loop = asyncio.get_running_loop()
        rng = random.Random(f"{seed}:{op}:{target.name}")
        d = Delivery(target.name, op)
        while True:
            d.attempts += 1
            timeout = min(self.query_timeout_s, max(0.05, deadline - time.monotonic()))
            try:
                replies = await loop.run_in_executor(
                    self._executor, self._query, target.key, payload, timeout
                )
            except (zenoh.ZError, RuntimeError, OSError) as exc:
                ok, text = False, f"query failed: {exc}"
            else:
                ok, text = check_reply(replies, target.name, mission_id, op)
            if ok:
                d.ok, d.error, d.detail = True, "", text
                break
            d.error = text
            pause = self.backoff.delay(d.attempts, rng)
            if time.monotonic() + pause >= deadline:
                break
            await asyncio.sleep(pause)
        if self._on_result is not None:
            self._on_result(mission_id, d)
        return d

    async def deliver_all(
        self,
        targets: Sequence[Target],
        payload: bytes,
        mission_id: str,
        op: Op,
        seed: int,
        deadline: float,
    ) -> PhaseResult:
        """Deliver to every target in parallel (each with its own retries)."""
        deliveries = await asyncio.gather(
            *(self.deliver(t, payload, mission_id, op, seed, deadline) for t in targets)
        )
        return PhaseResult(op, list(deliveries))
