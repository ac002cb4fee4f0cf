"""Fan-out of live changes to server-sent-event subscribers.

Rules:
- `publish(event, data)` never blocks and never awaits: it serialises `data` (a row of
  mission_commander/schemas.py, or a trace event's object) once and puts it on every
  subscriber's queue (event-loop thread only).
- A subscriber that falls `max_backlog` events behind is cut off: its stream ends with a
  "warning" telling the client to reconnect (it then gets a fresh snapshot). One slow
  dashboard never makes the commander buffer without bound.
- `close()` ends every stream (commander shutdown).
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Callable, Mapping
from typing import Any

from pydantic import BaseModel

_END = ("", "")
_OVERFLOW = json.dumps(
    {"source": "commander", "kind": "overflow", "detail": "too far behind; reconnect"}
)


class Subscription:
    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[str, str]] = asyncio.Queue()
        self.overflowed = False

    async def __aiter__(self) -> AsyncIterator[tuple[str, str]]:
        """(event, JSON text) until the hub closes or cuts this subscriber off."""
        while True:
            item = await self.queue.get()
            if item is _END:
                if self.overflowed:
                    yield "warning", _OVERFLOW
                return
            yield item


class Hub:
    def __init__(self, max_backlog: int = 2000) -> None:
        self.max_backlog = max_backlog
        self._subs: set[Subscription] = set()

    def __len__(self) -> int:
        return len(self._subs)

    def subscribe(self) -> Subscription:
        sub = Subscription()
        self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        self._subs.discard(sub)

    async def stream(self, snapshot: Callable[[], BaseModel]) -> AsyncIterator[dict[str, str]]:
        """One client's SSE stream: a "snapshot" first, then every published change.

        Subscribing and snapshotting happen with no await in between, so no change falls
        into the gap."""
        sub = self.subscribe()
        try:
            yield {"event": "snapshot", "data": _text(snapshot())}
            async for event, data in sub:
                yield {"event": event, "data": data}
        finally:
            self.unsubscribe(sub)

    def publish(self, event: str, data: Mapping[str, Any] | BaseModel) -> None:
        if not self._subs:
            return
        text = _text(data)
        for sub in list(self._subs):
            if sub.queue.qsize() >= self.max_backlog:
                sub.overflowed = True
                self._subs.discard(sub)
                sub.queue.put_nowait(_END)
            else:
                sub.queue.put_nowait((event, text))

    def close(self) -> None:
        for sub in self._subs:
            sub.queue.put_nowait(_END)
        self._subs.clear()


def _text(data: Mapping[str, Any] | BaseModel) -> str:
    obj = data.model_dump(mode="json") if isinstance(data, BaseModel) else data
    return json.dumps(obj, separators=(",", ":"))
