"""A client session for the fabric's access tests (tests/test_fabric_auth.py,
tests/test_fabric_tls.py): its subscriptions collect what it hears, with callbacks that
only enqueue."""

from __future__ import annotations

import queue

import zenoh

from services.protocol.fabric import Publishers


class Client:
    """A client session on `config`; its subscriptions collect (key, payload) pairs."""

    def __init__(self, config: zenoh.Config) -> None:
        self.session = zenoh.open(config)
        self.pubs = Publishers(self.session)
        self._queue: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._heard: set[tuple[str, bytes]] = set()

    def subscribe(self, *key_exprs: str) -> None:
        for k in key_exprs:
            self.session.declare_subscriber(
                k, lambda s: self._queue.put((str(s.key_expr), s.payload.to_bytes()))
            )

    def heard(self) -> set[tuple[str, bytes]]:
        """Everything heard so far."""
        while not self._queue.empty():
            self._heard.add(self._queue.get())
        return self._heard

    def close(self) -> None:
        try:
            self.pubs.close()
        finally:
            self.session.close()
