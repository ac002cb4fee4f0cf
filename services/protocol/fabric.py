"""Zenoh session helpers: the one place that builds session configs and subscriptions.

Rules:
- Multicast scouting is always off; endpoints are explicit (MRCF_ZENOH_ENDPOINT).
- Callbacks only enqueue (`queue.SimpleQueue.put`, never blocking, never calling Zenoh);
  the owner's loop drains the queue. `Inbox` packages that rule. `ChannelInbox` goes one
  step further for the hot loops (agents, world): no Python callback at all, Zenoh's own
  FIFO channel holds the samples until the loop drains them with `try_recv`, so the
  receiving threads never contend for the GIL with the loop.
- Publishers declare `reliability=RELIABLE` explicitly (the Python default is best effort)
  and block on congestion rather than drop: message loss is injected by netem, on purpose,
  never by the fabric.
- Every client session carries its process's own credentials (MRCF_ZENOH_CREDENTIALS, a
  `zenoh.json` of services/credentials.py, with its certificate and key and the project
  CA's certificate beside it) unless its caller passes others; a router given an auth
  directory (MRCF_ZENOH_AUTH_DIR) admits only the users of its dictionary and enforces
  its access control (docs/design.md § *Who may talk on the fabric*).
- Links are TLS (`tls/` endpoints, the default): a client verifies the router's
  certificate against the project CA, and a router with an auth directory demands the
  client's certificate (mutual TLS) and accepts no other protocol. `tcp/` still works
  where a caller asks for it (benchmarks comparing the two), never by default.
- Every session is closed by its owner (`with open_session(...)` or `close()`): a Python
  process holding an unclosed session with callback subscribers hangs at exit.
"""

from __future__ import annotations

import contextlib
import json
import queue
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import zenoh

from services.protocol.config import FabricSettings, parse_endpoints


class _FromEnvironment:
    """The default credentials: this process's MRCF_ZENOH_CREDENTIALS, if set."""


FROM_ENVIRONMENT: Final = _FromEnvironment()
USERS_FILE = "users.txt"
ACL_FILE = "acl.json"
# A principal's TLS files, beside its zenoh.json (services/credentials.py): the project CA's
# certificate, its own certificate (common name: the principal) and its private key.
CA_FILE = "ca.pem"
CERT_FILE = "cert.pem"
KEY_FILE = "key.pem"
# The router's own credentials in its auth directory (services/credentials.py writes every
# principal's `zenoh.json`): what it authenticates with when it dials another router.
ROUTER_CREDENTIALS = "zenoh.json"


def read_credentials(path: Path) -> tuple[str, str]:
    """(user, password) of a `zenoh.json`; ValueError naming the file if it is not one."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        user, password = data["user"], data["password"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a credentials file ({exc})") from None
    if not (isinstance(user, str) and isinstance(password, str) and user and password):
        raise ValueError(f"{path}: user and password must be non-empty strings")
    if ":" in user or ":" in password or "\n" in user + password:
        raise ValueError(f"{path}: user and password may contain no ':' and no newline")
    return user, password


def router_auth(auth_dir: Path, mtls: bool = True) -> dict[str, Any]:
    """The router's config entries for `auth_dir`: its user-password dictionary and access
    control (users.txt and acl.json, as services/credentials.py writes them).

    acl.json's subjects match a principal by user name and by certificate common name
    (both must match). Without mutual TLS (`mtls` False: a `tcp/` router, or
    MRCF_ZENOH_MTLS=0) no face has a common name, so the subjects match by user name
    alone."""
    users, acl = auth_dir / USERS_FILE, auth_dir / ACL_FILE
    try:
        access_control = json.loads(acl.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{acl}: cannot read the access control ({exc})") from None
    if not users.is_file():
        raise ValueError(f"{users}: no user-password dictionary")
    if not isinstance(access_control, dict) or access_control.get("enabled") is not True:
        raise ValueError(f"{acl}: access control must be an object with enabled: true")
    if not mtls:
        subjects = access_control.get("subjects") or []
        stripped = [
            {k: v for k, v in subject.items() if k != "cert_common_names"}
            for subject in subjects
            if isinstance(subject, dict)
        ]
        # A subject matched by its certificate alone (another router's) matches no one
        # without certificates: it goes, with the policies left without a subject
        # (an empty subject would match every face).
        access_control["subjects"] = [s for s in stripped if set(s) - {"id"}]
        kept = {s.get("id") for s in access_control["subjects"]}
        access_control["policies"] = [
            {**p, "subjects": [x for x in p.get("subjects", []) if x in kept]}
            for p in access_control.get("policies") or []
            if isinstance(p, dict) and any(x in kept for x in p.get("subjects", []))
        ]
    return {
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(users.resolve())}}},
        "access_control": access_control,
    }


def _credentials(given: Path | _FromEnvironment | None) -> Path | None:
    if isinstance(given, _FromEnvironment):
        return FabricSettings().zenoh_credentials
    return given


def root_ca_of(
    credentials: Path | None,
    given: Path | _FromEnvironment | None = FROM_ENVIRONMENT,
    settings: FabricSettings | None = None,
) -> Path | None:
    """The CA certificate a client verifies the router with: `given` if a path (or None);
    by default the `ca.pem` beside its credentials, else MRCF_ZENOH_ROOT_CA (`settings`'
    or this process's: clients without credentials, such as taps on an open fabric)."""
    if not isinstance(given, _FromEnvironment):
        return given
    if credentials is not None and (credentials.parent / CA_FILE).is_file():
        return credentials.parent / CA_FILE
    return (settings or FabricSettings()).zenoh_root_ca


def _endpoint_list(endpoint: str | Sequence[str]) -> list[str]:
    if isinstance(endpoint, str):
        return parse_endpoints(endpoint)
    return parse_endpoints(",".join(endpoint))


def is_tls(endpoint: str | Sequence[str]) -> bool:
    """Whether the endpoint (or every one of several: all are TLS or none) is TLS."""
    return all(e.startswith("tls/") for e in _endpoint_list(endpoint))


def _existing(path: Path, what: str) -> str:
    if not path.is_file():
        raise ValueError(f"{path}: no {what}")
    return str(path.resolve())


# How long a router keeps dialling another router that does not answer: for ever (-1; 0
# would mean one try only), in the background (exit_on_failure false: it starts at once).
PEER_RETRY_TIMEOUT_MS = -1

# How long a put may wait for room in a link's full queue before Zenoh closes that link.
BLOCK_WAIT_US = 500_000


def session_config(
    mode: str,
    endpoint: str | Sequence[str],
    lease_ms: int = 3000,
    listen: bool | None = None,
    credentials: Path | _FromEnvironment | None = FROM_ENVIRONMENT,
    auth_dir: Path | None = None,
    root_ca: Path | _FromEnvironment | None = FROM_ENVIRONMENT,
    tls_dir: Path | None = None,
    mtls: bool = True,
    connect: str | Sequence[str] = (),
) -> zenoh.Config:
    """A Zenoh config: `router` listens on `endpoint`, `client`/`peer` connect to it.

    `endpoint` is one endpoint or several (a sequence, or a comma-separated string:
    MRCF_ZENOH_ENDPOINT, `parse_endpoints`); a client lists the routers it may use, its
    own site's first, connects to the first that answers and, when that link drops, to
    whichever answers then (docs/design.md § Two sites). A router listens on each.

    A router with `connect` (other routers' endpoints, MRCF_ZENOH_CONNECT) links to each,
    retrying for as long as it runs: over TLS it verifies the other router's certificate
    against its ca.pem and presents its own, and with `auth_dir` it authenticates as the
    `router` principal (the zenoh.json of its auth directory), whose access-control
    subject lets a router relay everything (services/protocol/acl.py).

    A client or peer authenticates with `credentials` (a `zenoh.json`; by default this
    process's MRCF_ZENOH_CREDENTIALS, none if unset); on a `tls/` endpoint it verifies the
    router's certificate against `root_ca` (`root_ca_of`) and presents its own certificate
    (`cert.pem`, `key.pem` beside its credentials) when it has one.

    A router with `auth_dir` admits only the users of its dictionary and enforces its
    access control; on a `tls/` endpoint it presents the certificate of `tls_dir` (by
    default `auth_dir`: cert.pem, key.pem, ca.pem), accepts TLS links only, and with
    `auth_dir` and `mtls` demands a client certificate signed by its ca.pem whose common
    name, with the user name, picks the client's access-control subject. Without
    `auth_dir` it admits anyone who speaks TLS to it (an open fabric, for tests)."""
    if mode not in ("router", "client", "peer"):
        raise ValueError(f"unknown zenoh mode {mode!r}")
    endpoints = _endpoint_list(endpoint)
    peers = _endpoint_list(connect) if connect else []
    if peers and mode != "router":
        raise ValueError("only a router connects to other routers (connect)")
    if peers and is_tls(endpoints) != is_tls(peers):
        raise ValueError(f"{','.join(peers)}: all TLS or none, as {','.join(endpoints)}")
    tls: dict[str, Any] = {}
    conf: dict[str, Any] = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            # Shared memory is for large payloads between processes of one host; mrcf's
            # are small and its processes are meant for separate hosts. Left on, each
            # session maps and touches a 16 MiB segment and runs two more threads
            # (docs/agent-cost.md).
            "shared_memory": {"enabled": False},
            "link": {
                "tx": {
                    "lease": lease_ms,
                    "keep_alive": 4,
                    # A peer cut off the network leaves a half-open link whose queue fills:
                    # a put that must reach it blocks (publishers block, never drop), and
                    # with it the router's routing of that put to everyone else. Zenoh
                    # closes such a link after 5 s by default, long enough to stall the
                    # whole fabric; after BLOCK_WAIT_US here (docs/design.md § 5.1).
                    "queue": {
                        "congestion_control": {"block": {"wait_before_close": BLOCK_WAIT_US}}
                    },
                },
                "tls": tls,
            },
        },
    }
    # Reconnect fast after a router restarts (Zenoh's default waits up to 4 s between
    # tries): the others' liveliness tokens come back with the connection.
    retry = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}
    if listen or (listen is None and mode == "router"):
        conf["listen"] = {"endpoints": endpoints}
        if peers:
            # The other routers: dialled in the background, again whenever a link drops;
            # the router starts (and serves its clients) whether they answer or not.
            conf["connect"] = {
                "endpoints": peers,
                "timeout_ms": PEER_RETRY_TIMEOUT_MS,
                "exit_on_failure": False,
                "retry": retry,
            }
    else:
        conf["connect"] = {"endpoints": endpoints, "retry": retry}
        # Without a listener of its own, a peer or client only talks through the router.
        conf["listen"] = {"endpoints": []}
    if mode == "router":
        own = tls_dir or auth_dir
        mutual = mtls and auth_dir is not None and is_tls(endpoints)
        if is_tls(endpoints):
            if own is None:
                raise ValueError(
                    f"{endpoint}: a TLS router needs its certificate "
                    "(MRCF_ZENOH_AUTH_DIR or MRCF_ZENOH_TLS_DIR)"
                )
            tls["listen_certificate"] = _existing(own / CERT_FILE, "router certificate")
            tls["listen_private_key"] = _existing(own / KEY_FILE, "router private key")
            tls["root_ca_certificate"] = _existing(own / CA_FILE, "project CA certificate")
            tls["enable_mtls"] = mutual
            # Cleartext is refused: the router opens and accepts TLS links only.
            conf["transport"]["link"]["protocols"] = ["tls"]
            if peers:
                # Dialling another router: its certificate must name the host dialled
                # (services/credentials.py ROUTER_DNS_NAMES), and with mutual TLS this one's
                # is presented (it is valid for client authentication too).
                tls["verify_name_on_connect"] = True
                tls["connect_certificate"] = tls["listen_certificate"]
                tls["connect_private_key"] = tls["listen_private_key"]
        if auth_dir is not None:
            auth = router_auth(auth_dir, mtls=mutual)
            conf["transport"]["auth"] = auth["transport"]["auth"]
            conf["access_control"] = auth["access_control"]
            if peers:
                # The other router's dictionary knows this one as the `router` principal.
                user, password = read_credentials(auth_dir / ROUTER_CREDENTIALS)
                conf["transport"]["auth"]["usrpwd"] |= {"user": user, "password": password}
    else:
        path = _credentials(credentials)
        if path is not None:
            user, password = read_credentials(path)
            conf["transport"]["auth"] = {"usrpwd": {"user": user, "password": password}}
        if is_tls(endpoints):
            ca = root_ca_of(path, root_ca)
            if ca is None:
                raise ValueError(
                    f"{endpoint}: a TLS client needs the project CA's certificate "
                    "(ca.pem beside MRCF_ZENOH_CREDENTIALS, or MRCF_ZENOH_ROOT_CA)"
                )
            tls["root_ca_certificate"] = _existing(ca, "project CA certificate")
            # The router's certificate must name the host dialled (services/credentials.py
            # makes it valid for 127.0.0.1, localhost and compose's `router`).
            tls["verify_name_on_connect"] = True
            if path is not None:
                cert, key = path.parent / CERT_FILE, path.parent / KEY_FILE
                if cert.is_file() and key.is_file():
                    # enable_mtls on a client: present this certificate when asked.
                    tls["connect_certificate"] = str(cert.resolve())
                    tls["connect_private_key"] = str(key.resolve())
                    tls["enable_mtls"] = True
    return zenoh.Config.from_json5(json.dumps(conf))


def open_session(settings: FabricSettings | None = None) -> zenoh.Session:
    s = settings or FabricSettings()
    return zenoh.open(
        session_config(
            s.zenoh_mode,
            s.zenoh_endpoints,
            s.zenoh_lease_ms,
            credentials=s.zenoh_credentials,
            root_ca=root_ca_of(s.zenoh_credentials, settings=s),
        )
    )


def connected(session: zenoh.Session) -> bool:
    """Whether `session` is connected to a router (or a peer) right now."""
    try:
        if session.is_closed():
            return False
        info = session.info
        return bool(list(info.routers_zid()) or list(info.peers_zid()))
    except zenoh.ZError:
        return False


@dataclass(frozen=True, slots=True)
class Received:
    key: str
    payload: bytes
    deleted: bool = False


class Inbox:
    """Subscriptions whose callbacks only enqueue; `drain()` empties the queue."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._queue: queue.SimpleQueue[Received] = queue.SimpleQueue()
        self._subs: list[Any] = []

    def _put(self, sample: zenoh.Sample) -> None:
        self._queue.put(
            Received(
                str(sample.key_expr),
                sample.payload.to_bytes(),
                sample.kind == zenoh.SampleKind.DELETE,
            )
        )

    def subscribe(self, key_expr: str) -> None:
        self._subs.append(self.session.declare_subscriber(key_expr, self._put))

    def subscribe_liveliness(self, key_expr: str, history: bool = True) -> None:
        self._subs.append(
            self.session.liveliness().declare_subscriber(key_expr, self._put, history=history)
        )

    def drain(self, limit: int | None = None) -> Iterator[Received]:
        n = 0
        while limit is None or n < limit:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            n += 1
            yield item

    def get(self, timeout: float) -> Received | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(zenoh.ZError):  # the session may be closed already
                sub.undeclare()
        self._subs.clear()


class ChannelInbox:
    """Subscriptions with Zenoh FIFO channels, drained by the owner's loop."""

    CAPACITY = 16384  # samples per subscription; a loop drains it at every tick

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._subs: dict[str, Any] = {}  # key expression -> its subscriber

    def subscribe(self, key_expr: str) -> None:
        """Subscribe to `key_expr` (once: subscribing again changes nothing)."""
        if key_expr in self._subs:
            return
        handler: zenoh.handlers.FifoChannel[zenoh.Sample] = zenoh.handlers.FifoChannel(
            self.CAPACITY
        )
        self._subs[key_expr] = self.session.declare_subscriber(key_expr, handler)

    def unsubscribe(self, key_expr: str) -> None:
        """Stop the subscription to `key_expr`; what it received and was not drained yet
        is dropped with it."""
        sub = self._subs.pop(key_expr, None)
        if sub is not None:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()

    def subscribe_liveliness(self, key_expr: str, history: bool = True) -> None:
        handler: zenoh.handlers.FifoChannel[zenoh.Sample] = zenoh.handlers.FifoChannel(
            self.CAPACITY
        )
        self._subs[f"liveliness:{key_expr}"] = self.session.liveliness().declare_subscriber(
            key_expr, handler, history=history
        )

    def drain(self) -> Iterator[Received]:
        for sub in list(self._subs.values()):
            while (sample := sub.try_recv()) is not None:
                yield Received(
                    str(sample.key_expr),
                    sample.payload.to_bytes(),
                    sample.kind == zenoh.SampleKind.DELETE,
                )

    def close(self) -> None:
        for sub in self._subs.values():
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        self._subs.clear()


class Publishers:
    """Reliable publishers declared once per key and reused."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._pubs: dict[str, zenoh.Publisher] = {}

    def put(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                key,
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
        pub.put(payload)

    def close(self) -> None:
        for pub in self._pubs.values():
            with contextlib.suppress(zenoh.ZError):
                pub.undeclare()
        self._pubs.clear()
