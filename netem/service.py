"""The fault injector's Zenoh driver: one session, one loop thread, one FaultInjector.

Duties, in order:
1. Open the session (client or peer of MRCF_ZENOH_ENDPOINT), retrying for up to
   `connect_timeout_s` so the injector may start before the router.
2. Subscribe to `mrcf/robot/*/spec` (RobotAnnounce), `mrcf/mission/current`
   (MissionAnnounce) and liveliness `mrcf/alive/*` (with history: agents already up are
   seen at once). The callbacks only enqueue (services.protocol.fabric.Inbox).
3. Publish the initial, empty rule set, then loop until closed: feed every queued sample
   to the injector, call `tick()`, and wait for the next sample or the next deadline.
4. On close: stop the loop, undeclare subscribers and publishers, close the session.

Publishing failures (a closed or broken session) are logged, never raised into a REST
request: the change is kept and goes out with the next periodic publication.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from netem.docker import Containers
from netem.injector import FaultInjector
from netem.schedule import Schedule
from services.protocol import keys
from services.protocol.config import DeploymentSettings, FabricSettings
from services.protocol.fabric import Inbox, Publishers, session_config

log = logging.getLogger("netem")

MAX_WAIT_S = 0.2  # the loop's longest sleep: how fast it notices `close()`


def open_with_retry(settings: FabricSettings, timeout_s: float) -> zenoh.Session:
    """Open a session, retrying while the router is not reachable yet."""
    deadline = time.monotonic() + timeout_s
    delay = 0.1
    while True:
        try:
            conf = session_config(
                settings.zenoh_mode, settings.zenoh_endpoint, settings.zenoh_lease_ms
            )
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() + delay > deadline:
                raise RuntimeError(
                    f"cannot reach the Zenoh router at {settings.zenoh_endpoint} "
                    f"(MRCF_ZENOH_ENDPOINT) after {timeout_s:.0f} s: {exc}"
                ) from None
            log.info("router %s not reachable yet, retrying", settings.zenoh_endpoint)
            time.sleep(delay)
            delay = min(delay * 2, 2.0)


class InjectorService:
    def __init__(
        self,
        settings: FabricSettings,
        schedule: Schedule | None = None,
        connect_timeout_s: float = 30.0,
        containers: Containers | None = None,
    ) -> None:
        self.session = open_with_retry(settings, connect_timeout_s)
        self._inbox = Inbox(self.session)
        self._pubs = Publishers(self.session)
        self._stop = threading.Event()
        # The rule set survives a restart of the injector (DATA_DIR/faults/rules.json).
        state = (
            settings.data_dir / "faults" / "rules.json"
            if isinstance(settings, DeploymentSettings)
            else None
        )
        self.injector = FaultInjector(
            self._put, schedule=schedule, state_path=state, containers=containers
        )
        try:
            self._inbox.subscribe(keys.FAULT_RULES)  # anyone else's set is superseded
            self._inbox.subscribe(keys.SPEC_ALL)
            self._inbox.subscribe(keys.MISSION_CURRENT)
            self._inbox.subscribe_liveliness(keys.ALIVE_ALL, history=True)
            self.injector.publish_now()
        except BaseException:
            self._close_fabric()
            raise
        self._thread = threading.Thread(target=self._loop, name="netem-injector", daemon=True)
        self._thread.start()

    def _put(self, key: str, payload: bytes) -> None:
        try:
            self._pubs.put(key, payload)
        except zenoh.ZError as exc:
            log.warning("publish on %s failed: %s", key, exc)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                deadline = self.injector.tick()
                wait = min(max(deadline - time.time(), 0.0), MAX_WAIT_S)
                item = self._inbox.get(timeout=wait)
                if item is not None:
                    self.injector.handle(item)
                    for more in self._inbox.drain(limit=1000):
                        self.injector.handle(more)
            except Exception:  # one bad iteration must not end fault injection silently
                log.exception("injector loop iteration failed")
                self._stop.wait(MAX_WAIT_S)

    def _close_fabric(self) -> None:
        self._inbox.close()
        self._pubs.close()
        self.session.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._close_fabric()
