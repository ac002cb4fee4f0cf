"""The simulator's lossy network.

Rules:
- Every message reaches every recipient independently with probability 1 - loss: a
  broadcast goes to every other live robot, a directed message to its `dst` only.
- A delivered message arrives `delay` steps after it was sent (>= 1), in send order.
- One seeded `random.Random` draws the losses, in a fixed order (senders by id, messages
  in send order, recipients by id), so a seed fixes the run.
- Links can be cut one way (`block(src, dst)`) for scenario tests: a cut link drops
  everything without drawing from the random stream.
- `route(message)`, when given, returns a broadcast's recipients instead of the whole
  team, leaving out robots that would ignore it anyway (a large team's scoped broadcasts,
  see `interest.py`); they are skipped before any draw. It is the simulator's stand-in
  for routing by key, so the cost of a broadcast does not grow with the team.
"""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Callable

from robot_agent.core.messages import Message


class Network:
    def __init__(self, robots: list[str], loss: float, delay: int, rng: random.Random) -> None:
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {loss}")
        if delay < 1:
            raise ValueError(f"delay must be >= 1 step, got {delay}")
        self.robots = sorted(robots)
        self.loss = loss
        self.delay = delay
        self.rng = rng
        self.sent = 0
        self.delivered = 0
        self.dropped = 0
        self.sent_by: dict[str, int] = dict.fromkeys(self.robots, 0)
        self._queue: dict[int, dict[str, list[Message]]] = defaultdict(lambda: defaultdict(list))
        self.blocked: set[tuple[str, str]] = set()

    def join(self, robot: str) -> None:
        """A robot that joined the team hears broadcasts from now on."""
        if robot not in self.sent_by:
            self.robots = sorted([*self.robots, robot])
            self.sent_by[robot] = 0

    def block(self, src: str, dst: str) -> None:
        self.blocked.add((src, dst))

    def unblock_all(self) -> None:
        self.blocked.clear()

    def send(
        self,
        step: int,
        src: str,
        messages: list[Message],
        alive: set[str],
        route: Callable[[Message], list[str]] | None = None,
    ) -> None:
        due = self._queue[step + self.delay]
        loss, rnd = self.loss, self.rng.random
        self.sent += len(messages)
        self.sent_by[src] += len(messages)
        for m in messages:
            if m.dst is None:
                team = self.robots if route is None else route(m)
                recipients = [r for r in team if r != src and r in alive]
            elif m.dst in alive:
                recipients = [m.dst]
            else:
                continue
            for r in recipients:
                if self.blocked and (src, r) in self.blocked:
                    self.dropped += 1
                    continue
                if loss and rnd() < loss:
                    self.dropped += 1
                    continue
                due[r].append(m)
                self.delivered += 1

    def take(self, step: int, robot: str) -> list[Message]:
        due = self._queue.get(step)
        if due is None:
            return []
        return due.pop(robot, [])

    def forget(self, step: int) -> None:
        self._queue.pop(step, None)
