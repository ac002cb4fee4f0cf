"""Who may talk on the fabric (docs/design.md § Who may talk on the fabric).

- services/credentials.py: idempotent, modes 0600/0700, users.txt lines, acl.json for
  exactly the principals; services/protocol/acl.py: deny by default, one subject each.
- On a real router configured from generated files (an in-process router session, as
  services/router.py opens it) with real client sessions: an anonymous client cannot
  open a session; r2 cannot publish under r1's keys, nor the commander's, the world's or
  the injector's, cannot forge r1's liveliness token, cannot query a robot's mission or
  control queryable; r2 still hears broadcasts and what is addressed to it, the commander
  queries a robot's mission queryable, the injector publishes fault rules.
- On a real `mrcf up` deployment: an anonymous client is refused, and the mission runs to
  completion with a valid trace.
"""

from __future__ import annotations

import json
import queue
import shutil
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from services import credentials
from services.devtools.testbed import free_port, wait_for
from services.protocol import acl, keys
from services.protocol.fabric import Publishers, session_config
from services.protocol.wire import KillOrder, encode
from tests.deployment import (
    achieved_at_least,
    completed,
    deployed,
    running,
    upload,
    valid_trace,
)
from tests.fabric_client import Client

PRINCIPALS = ["router", "world", "commander", "faults", "r1", "r2", "r3"]


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


# --------------------------------------------------------------------------- unit


def test_credentials_are_private_idempotent_and_extensible(tmp_path: Path) -> None:
    root = tmp_path / "credentials"
    assert credentials.main([str(root), *PRINCIPALS]) == 0
    everyone = [*PRINCIPALS, "observer"]
    for p in everyone:
        path = root / p / "zenoh.json"
        data = json.loads(path.read_text())
        assert data["user"] == p and len(data["password"]) >= 24
        assert _mode(path) == 0o600 and _mode(root / p) == 0o700, p
    assert _mode(root) == 0o700
    users = root / "router" / "users.txt"
    lines = users.read_text().splitlines()
    assert _mode(users) == 0o600 and _mode(root / "router" / "acl.json") == 0o600
    pairs = dict(line.split(":") for line in lines)
    assert sorted(pairs) == sorted(everyone)
    assert pairs["r1"] == json.loads((root / "r1" / "zenoh.json").read_text())["password"]
    before = {p: (root / p / "zenoh.json").read_text() for p in everyone}
    # Rerun: nothing changes; with a new robot: it is added, the others keep theirs.
    assert credentials.main([str(root), *PRINCIPALS]) == 0
    assert {p: (root / p / "zenoh.json").read_text() for p in everyone} == before
    assert credentials.main([str(root), "r9"]) == 0
    assert {p: (root / p / "zenoh.json").read_text() for p in everyone} == before
    assert "r9" in dict(line.split(":") for line in users.read_text().splitlines())
    control = json.loads((root / "router" / "acl.json").read_text())
    assert {s["id"] for s in control["subjects"]} == {*everyone, "r9"}
    for subject in control["subjects"]:  # the password and the certificate of one principal
        if subject["id"] == "router":  # another router: by its certificate (two sites)
            assert subject == {"id": "router", "cert_common_names": ["router"]}
            continue
        assert subject["usernames"] == subject["cert_common_names"] == [subject["id"]]
    assert credentials.main([str(root), "not/a robot"]) == 1
    assert credentials.main([str(root)]) == 2


def test_access_control_denies_by_default_and_keeps_to_the_key_table() -> None:
    control = acl.access_control(["router", "world", "commander", "faults", "observer", "r1"])
    assert control["enabled"] is True and control["default_permission"] == "deny"
    rules = {r["id"]: r for r in control["rules"]}
    assert len(rules) == len(control["rules"]), "rule ids are unique"
    for policy in control["policies"]:
        (subject,) = policy["subjects"]
        assert all(rule.startswith(f"{subject}-") for rule in policy["rules"])

    def allowed(principal: str, flow: str, message: str) -> set[str]:
        return {
            k
            for flow_, messages, exprs in acl.grants(principal).rules
            if flow_ == flow and message in messages
            for k in exprs
        }

    assert allowed("r1", "ingress", "put") == {
        keys.spec("r1"),
        keys.state("r1"),
        keys.events("r1"),
        keys.effort("r1"),
        "mrcf/coord/*/r1/*",
        "mrcf/coord/*/r1/all/*",
    }
    assert allowed("r1", "ingress", "liveliness_token") == {keys.alive("r1")}
    assert allowed("r1", "ingress", "query") == set()
    assert allowed("commander", "ingress", "query") == {
        "mrcf/robot/*/mission",
        "mrcf/robot/*/control",
        keys.WORLD_MISSION,
        keys.WORLD_CONTROL,
        "mrcf/robot/*/trace",
        keys.WORLD_TRACE,
    }
    # the trace keys: the commander alone reads them; a robot answers pulls on its own
    trace_keys = {keys.EVENTS_ALL, keys.WORLD_EVENTS}
    assert trace_keys <= allowed("commander", "ingress", "declare_subscriber")
    for p in ("world", "faults", "observer", "r1"):
        subscribed = allowed(p, "ingress", "declare_subscriber")
        assert not subscribed & trace_keys and acl.EVERYTHING not in subscribed, p
    assert keys.trace_query("r1") in allowed("r1", "ingress", "reply")
    assert keys.trace_query("r2") not in allowed("r1", "ingress", "reply")
    assert allowed("faults", "ingress", "put") == {keys.FAULT_RULES, "mrcf/robot/*/kill"}
    assert allowed("world", "ingress", "put") == {keys.WORLD_STATE, keys.WORLD_EVENTS}
    assert allowed("observer", "ingress", "put") == set()
    # Another router (two sites) relays everything under mrcf's keys, both ways.
    assert {(f, k) for f, _m, exprs in acl.grants("router").rules for k in exprs} == {
        ("ingress", "mrcf/**"),
        ("egress", "mrcf/**"),
    }
    assert allowed("router", "ingress", "put") == allowed("router", "egress", "put")
    with pytest.raises(ValueError, match="not a principal"):
        acl.grants("r*")


# --------------------------------------------------------------------------- a real router


@pytest.fixture
def fabric(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """A router with the users and access control of generated files; (endpoint, dir)."""
    root = tmp_path / "credentials"
    credentials.ensure(root, PRINCIPALS)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = zenoh.open(session_config("router", endpoint, auth_dir=root / "router"))
    try:
        yield endpoint, root
    finally:
        router.close()


def _config(endpoint: str, root: Path, principal: str) -> zenoh.Config:
    """A client config as `principal`, with its credentials from `root`."""
    return session_config("client", endpoint, credentials=root / principal / "zenoh.json")


def test_anonymous_and_wrong_password_are_refused(fabric: tuple[str, Path]) -> None:
    endpoint, root = fabric
    ca = root / "router" / "ca.pem"
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config("client", endpoint, credentials=None, root_ca=ca))
    # r1's certificate (tests/test_fabric_tls.py has the certificates), a guessed password.
    home = root.parent / "wrong"
    home.mkdir()
    for name in ("cert.pem", "key.pem", "ca.pem"):
        shutil.copy(root / "r1" / name, home / name)
    wrong = home / "zenoh.json"
    wrong.write_text(json.dumps({"user": "r1", "password": "guessed"}))
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config("client", endpoint, credentials=wrong))


MISSION = "m1"
# What r2 must not publish: r1's keys, the commander's, the world's, the injector's.
FORGED = [
    keys.coord(MISSION, "r1", None),
    keys.coord(MISSION, "r1", "r1"),
    keys.coord_region(MISSION, "r1", (0, 0)),
    keys.state("r1"),
    keys.spec("r1"),
    keys.events("r1"),
    keys.effort("r1"),
    keys.MISSION_CURRENT,
    keys.WORLD_STATE,
    keys.WORLD_EVENTS,
    keys.FAULT_RULES,
    keys.kill("r1"),
]


def test_each_principal_publishes_only_its_own_keys(fabric: tuple[str, Path]) -> None:
    endpoint, root = fabric
    names = ["r1", "r2", "r3", "commander", "faults", "world", "observer"]
    clients = {p: Client(_config(endpoint, root, p)) for p in names}
    watch = None
    try:
        r1, r2, r3 = clients["r1"], clients["r2"], clients["r3"]
        cmd, faults, world, obs = (clients[p] for p in ("commander", "faults", "world", "observer"))
        for rid, c in (("r1", r1), ("r2", r2), ("r3", r3)):
            c.subscribe(*keys.coord_inbox(MISSION, rid), keys.coord_region(MISSION, "*", None))
            c.subscribe(keys.FAULT_RULES, keys.kill(rid), keys.WORLD_STATE)
        cmd.subscribe(keys.STATE_ALL, keys.SPEC_ALL, keys.EVENTS_ALL, keys.WORLD_STATE)
        cmd.subscribe(keys.WORLD_EVENTS)
        world.subscribe(keys.EFFORT_ALL)
        faults.subscribe(keys.FAULT_RULES, keys.SPEC_ALL, keys.MISSION_CURRENT)
        obs.subscribe(*acl.OBSERVED)
        # The trace keys are the recorder's (the commander's) alone: these are refused.
        obs.subscribe(keys.EVENTS_ALL, keys.WORLD_EVENTS)
        r2.subscribe(keys.EVENTS_ALL, keys.WORLD_EVENTS)
        tokens: queue.SimpleQueue[str] = queue.SimpleQueue()
        watch = cmd.session.liveliness().declare_subscriber(
            keys.ALIVE_ALL, lambda s: tokens.put(str(s.key_expr)), history=True
        )
        forged_token = r2.session.liveliness().declare_token(keys.alive("r1"))
        real_token = r3.session.liveliness().declare_token(keys.alive("r3"))
        legit = [
            (r1, keys.coord(MISSION, "r1", None), r2),
            (r1, keys.coord(MISSION, "r1", "r2"), r2),
            (r1, keys.coord_region(MISSION, "r1", (1, 2)), r2),
            (r1, keys.state("r1"), cmd),
            (r1, keys.events("r1"), cmd),
            (world, keys.WORLD_EVENTS, cmd),
            (r1, keys.effort("r1"), world),
            (faults, keys.FAULT_RULES, r2),
            (faults, keys.kill("r2"), r2),
            (world, keys.WORLD_STATE, r2),
            (cmd, keys.MISSION_CURRENT, faults),
        ]

        # Declared publishers, as the services use (fabric.Publishers): they send only
        # once the router has told them of a matching subscriber.
        pubs = {c: Publishers(c.session) for c in (r1, r2, faults, world, cmd)}

        def delivered() -> bool:
            for key in FORGED:
                pubs[r2].put(key, b"forged")
                r2.session.put(key, b"forged")
            for sender, key, _ in legit:
                pubs[sender].put(key, b"ok")
            return all((key, b"ok") in to.heard() for _, key, to in legit)

        # Polled: a route is in place once the router has seen the subscription.
        wait_for("every legitimate put to reach its subscriber", delivered, 20, every=0.2)
        for key in FORGED:  # once more, every route surely in place
            pubs[r2].put(key, b"forged")
        pubs[r1].put(keys.state("r1"), b"last")
        wait_for("r1's last state", lambda: (keys.state("r1"), b"last") in obs.heard(), 10)
        for name in ("r1", "r3", "commander", "faults", "world", "observer"):
            forged = {k for k, p in clients[name].heard() if p == b"forged"}
            assert not forged, (name, forged)
        trace_keys = {keys.events("r1"), keys.WORLD_EVENTS}
        for name in ("observer", "r2"):  # (r2 hears its own forgeries, in its own session)
            heard = {k for k, p in clients[name].heard() if p == b"ok"} & trace_keys
            assert not heard, (name, heard)
        # r1 never hears what is addressed to r2, r3 neither: directed means directed.
        assert (keys.coord(MISSION, "r1", "r2"), b"ok") not in r3.heard()
        # The commander sees r3's token, never r2's forgery of r1's.
        seen: set[str] = set()
        wait_for("r3's token", lambda: keys.alive("r3") in _drain(tokens, seen), 10)
        assert keys.alive("r1") not in seen
        forged_token.undeclare()
        real_token.undeclare()
    finally:
        if watch is not None:
            watch.undeclare()
        for c in clients.values():
            c.close()


def _drain(q: queue.SimpleQueue[str], into: set[str]) -> set[str]:
    while not q.empty():
        into.add(q.get())
    return into


def test_only_the_commander_queries_robots(fabric: tuple[str, Path]) -> None:
    endpoint, root = fabric
    clients = {p: Client(_config(endpoint, root, p)) for p in ["r1", "r2", "commander", "observer"]}
    try:
        for key in (keys.mission_query("r1"), keys.control_query("r1")):
            clients["r1"].session.declare_queryable(key, lambda q: q.reply(q.key_expr, b"ack"))

        def replies(who: str, key: str) -> list[bytes]:
            got = clients[who].session.get(key, timeout=1.0)
            return [r.ok.payload.to_bytes() for r in got if r.ok is not None]

        wait_for(
            "the commander's query to be answered",
            lambda: replies("commander", keys.mission_query("r1")) == [b"ack"],
            15,
            every=0.2,
        )
        assert replies("commander", keys.control_query("r1")) == [b"ack"]
        for who in ("r2", "observer"):
            for key in (keys.mission_query("r1"), keys.control_query("r1"), "mrcf/robot/*/mission"):
                assert replies(who, key) == [], (who, key)
        # r2 cannot answer as r1 either: its queryable on r1's key is never asked.
        clients["r2"].session.declare_queryable(
            keys.mission_query("r1"), lambda q: q.reply(q.key_expr, b"forged")
        )
        for _ in range(5):
            assert b"forged" not in replies("commander", keys.mission_query("r1"))
    finally:
        for c in clients.values():
            c.close()


# --------------------------------------------------------------------------- mrcf up


def test_a_deployment_refuses_anonymous_clients_and_completes(tmp_path: Path) -> None:
    with deployed(tmp_path) as dep:
        root = dep.data / "credentials"
        assert _mode(root) == 0o700
        assert _mode(dep.credentials("r1")) == 0o600
        # No credentials: the router refuses the session, so a forged `achieved` (or a
        # kill order, a fault rule, an abort) cannot even be sent.
        with pytest.raises(zenoh.ZError):
            dep.fabric(None)
        # The read-only observer hears the fabric but its puts reach no one.
        with dep.fabric() as tap:
            heard: queue.SimpleQueue[str] = queue.SimpleQueue()
            sub = tap.declare_subscriber(keys.SPEC_ALL, lambda s: heard.put(str(s.key_expr)))
            wait_for("a robot spec at the observer", lambda: not heard.empty(), 30)
            sub.undeclare()
        mission_id = upload(dep)
        r1 = dep.pid("r1")
        # A valid kill order for r1, from r2's credentials and from the observer's: the
        # router drops both (only the fault injector may), so r1 lives on.
        for who in ("r2", "observer"):
            with dep.fabric(who) as session:
                session.put(keys.kill("r1"), encode(KillOrder(robot="r1")))
        wait_for("the mission to run", lambda: achieved_at_least(dep, mission_id, 0), 60)
        m = completed(dep, mission_id)
        assert running(r1) and dep.pid("r1") == r1
        assert m["achieved"] == len(m["tasks"])
        valid_trace(dep, mission_id)


def test_the_attempts_table_of_mrcf_bench_deploy_auth() -> None:
    from services.lab import bench_auth

    got = {row["attempt"]: row["got"] for row in bench_auth.run()}
    assert got["no credentials"].startswith("refused")
    assert got["r1's name, wrong password"].startswith("refused")
    assert got["control: r1 puts its own state"] == "delivered to the observer"
    assert got["r2 publishes as r1 (coordination, state, effort)"].startswith("0 of ")
    assert got["r2 publishes on the commander's, world's and injector's keys"].startswith("0 of ")
    assert got["r2 queries r1's mission queryable (the commander's right)"].startswith(
        "r1 was asked 0 times, 0 replies"
    )
    assert got["r2 subscribes to ** (while r1 and r3 publish)"].startswith("heard 0 samples")
