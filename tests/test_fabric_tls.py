"""TLS on every link (docs/design.md § Who may talk on the fabric, § What each credential
protects).

- services/credentials.py makes one project CA per credentials directory and one
  certificate and key per principal (common name: the principal; the router's valid for
  127.0.0.1, localhost, `router`,
  `router-a` and `router-b`), private modes, kept across reruns; a robot's
  certificate and the CA rotate by removing them and rerunning.
- On a real router process (`python -m services.router`, TLS endpoint, the router
  directory of generated files): the deployment's principals talk; a cleartext `tcp/`
  client with valid user credentials, a client whose certificate another CA signed, an
  anonymous TLS client (no certificate, no password), a client with the password and no
  certificate, with the certificate and no password, and a client that trusts another CA
  never get a session. A client with r1's password and r2's certificate gets a session
  that can neither publish nor receive anything on mrcf keys (the access control's
  subject needs the user name and the common name of one principal).
- MRCF_ZENOH_MTLS=0: TLS one way, user names alone pick the subject.
- Two sites: MRCF_ZENOH_ENDPOINT lists are validated; two routers linked (one dials the
  other as the `router` principal) carry a site's client to the other's, and the client
  fails over to its second router when its first closes.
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
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services import credentials
from services.devtools.testbed import ProcessSet, free_port, port_open, wait_for
from services.protocol import acl, keys
from services.protocol.config import FabricSettings, SettingsError, parse_endpoints
from services.protocol.fabric import Publishers, session_config
from tests.fabric_client import Client

PRINCIPALS = ["router", "world", "commander", "faults", "r1", "r2", "r3"]
MISSION = "m1"


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


# --------------------------------------------------------------------------- the files


def test_a_project_ca_and_a_certificate_per_principal(tmp_path: Path) -> None:
    root = tmp_path / "credentials"
    everyone = credentials.ensure(root, PRINCIPALS)
    assert "observer" in everyone
    ca_dir = root / credentials.CA_DIR
    assert _mode(ca_dir) == 0o700
    assert _mode(ca_dir / "ca.pem") == 0o600 and _mode(ca_dir / "ca.key") == 0o600
    ca = _cert(ca_dir / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for p in everyone:
        home = root / p
        assert _mode(home) == 0o700, p
        for name in ("ca.pem", "cert.pem", "key.pem", "zenoh.json"):
            assert _mode(home / name) == 0o600, (p, name)
        assert not (home / "ca.key").exists(), "the CA's key stays in _ca"
        assert (home / "ca.pem").read_bytes() == (ca_dir / "ca.pem").read_bytes()
        cert = _cert(home / "cert.pem")
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        assert [a.value for a in cn] == [p]
        cert.verify_directly_issued_by(ca)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in usage
    router = _cert(root / "router" / "cert.pem")
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {"localhost", "router"} <= set(san.get_values_for_type(x509.DNSName))
    assert "127.0.0.1" in {str(a) for a in san.get_values_for_type(x509.IPAddress)}
    assert ExtendedKeyUsageOID.SERVER_AUTH in (
        router.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    )

    # A rerun keeps everything: passwords, the CA, every certificate and key.
    before = _files(root)
    credentials.ensure(root, PRINCIPALS)
    after = _files(root)
    assert {k: v for k, v in after.items() if not k.startswith("router/")} == {
        k: v for k, v in before.items() if not k.startswith("router/")
    }
    assert after["router/cert.pem"] == before["router/cert.pem"]

    # A robot's certificate rotates: removed and made again; nobody else's changes.
    (root / "r1" / "cert.pem").unlink()
    (root / "r1" / "key.pem").unlink()
    credentials.ensure(root, [])
    rotated = _files(root)
    assert rotated["r1/cert.pem"] != before["r1/cert.pem"]
    assert rotated["r1/key.pem"] != before["r1/key.pem"]
    assert rotated["r1/zenoh.json"] == before["r1/zenoh.json"]
    for p in everyone:
        if p != "r1":
            assert rotated[f"{p}/cert.pem"] == before[f"{p}/cert.pem"], p

    # Someone else's certificate in r1's place is replaced by r1's own.
    shutil.copy(root / "r2" / "cert.pem", root / "r1" / "cert.pem")
    shutil.copy(root / "r2" / "key.pem", root / "r1" / "key.pem")
    credentials.ensure(root, [])
    cn = _cert(root / "r1" / "cert.pem").subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    assert [a.value for a in cn] == ["r1"]

    # The CA rotates: a new CA, every certificate issued again, the passwords kept.
    shutil.rmtree(ca_dir)
    credentials.ensure(root, [])
    new_ca = _cert(ca_dir / "ca.pem")
    assert new_ca.public_bytes != ca.public_bytes and new_ca.subject != ca.subject
    final = _files(root)
    for p in everyone:
        assert final[f"{p}/zenoh.json"] == before[f"{p}/zenoh.json"], p
        assert final[f"{p}/ca.pem"] == final[f"{credentials.CA_DIR}/ca.pem"], p
        _cert(root / p / "cert.pem").verify_directly_issued_by(new_ca)


# --------------------------------------------------------------------------- a real router


class Fabric:
    """`python -m services.router` on a TLS endpoint with generated credentials, and a
    second credentials directory (`other`) of another CA with the same principals."""

    def __init__(self, tmp: Path, env: dict[str, str] | None = None) -> None:
        self.root = tmp / "credentials"
        credentials.ensure(self.root, PRINCIPALS)
        self.other = tmp / "other-ca"
        credentials.ensure(self.other, PRINCIPALS)
        self.tmp = tmp
        self.port = free_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.procs = ProcessSet(tmp / "logs", {})
        self.procs.start(
            "router",
            "-m",
            "services.router",
            env={
                "MRCF_ZENOH_ENDPOINT": f"tls/127.0.0.1:{self.port}",
                "MRCF_ZENOH_AUTH_DIR": str(self.root / "router"),
                **(env or {}),
            },
        )
        try:
            wait_for("the router's port", lambda: port_open(self.port), 20)
            wait_for("the router's banner", lambda: "listening" in self.procs.log("router"), 20)
        except BaseException:
            self.procs.close()
            raise

    def principal(
        self, name: str, user: str | None, password_of: str | None, tls_from: Path | None
    ) -> Path:
        """A credentials directory `name`: `user` with the password of `password_of` (None:
        no zenoh.json content of its own is used), the TLS files of `tls_from` (a
        principal's directory); its zenoh.json."""
        home = self.tmp / "made" / name
        home.mkdir(parents=True)
        if tls_from is not None:
            for f in ("ca.pem", "cert.pem", "key.pem"):
                shutil.copy(tls_from / f, home / f)
        path = home / credentials.CREDENTIALS_FILE
        if user is not None and password_of is not None:
            data = json.loads((self.root / password_of / credentials.CREDENTIALS_FILE).read_text())
            path.write_text(json.dumps({"user": user, "password": data["password"]}))
        return path

    def creds(self, principal: str) -> Path:
        return self.root / principal / credentials.CREDENTIALS_FILE

    def close(self) -> None:
        self.procs.close()


@pytest.fixture
def fabric(tmp_path: Path) -> Iterator[Fabric]:
    f = Fabric(tmp_path)
    try:
        yield f
    finally:
        f.close()


def _with_certificate(config: zenoh.Config, home: Path) -> zenoh.Config:
    """`config` presenting the certificate and key of `home` (a principal's directory)."""
    tls = json.loads(config.get_json("transport/link/tls"))
    tls |= {
        "connect_certificate": str(home / "cert.pem"),
        "connect_private_key": str(home / "key.pem"),
        "enable_mtls": True,
    }
    config.insert_json5("transport/link/tls", json.dumps(tls))
    return config


def _refused(config: zenoh.Config) -> bool:
    """Whether the router refuses the session (opening fails); a session that opens is
    closed at once and counts as not refused."""
    try:
        session = zenoh.open(config)
    except zenoh.ZError:
        return True
    session.close()
    return False


def test_only_clients_with_a_certificate_of_the_project_ca_get_a_session(
    fabric: Fabric,
) -> None:
    ep, ca = fabric.endpoint, fabric.root / "router" / "ca.pem"
    tcp = f"tcp/127.0.0.1:{fabric.port}"
    assert "TLS, client certificates" in fabric.procs.log("router")
    # The control: r1 as the deployment makes it opens a session.
    assert not _refused(session_config("client", ep, credentials=fabric.creds("r1")))
    # Also by the name localhost: the router's certificate is valid for it.
    localhost = f"tls/localhost:{fabric.port}"
    assert not _refused(session_config("client", localhost, credentials=fabric.creds("r1")))
    refused = {
        # Cleartext with r1's valid user and password: the router speaks TLS only.
        "tcp, valid password": session_config("client", tcp, credentials=fabric.creds("r1")),
        # r1's password, a certificate (common name r1) that another CA signed.
        "another CA's certificate": session_config(
            "client",
            ep,
            credentials=fabric.principal("foreign", "r1", "r1", fabric.other / "r1"),
            root_ca=ca,
        ),
        # TLS, no client certificate and no password.
        "anonymous": session_config("client", ep, credentials=None, root_ca=ca),
        # r1's password, no certificate: TLS one way only.
        "password, no certificate": session_config(
            "client", ep, credentials=fabric.principal("nocert", "r1", "r1", None), root_ca=ca
        ),
        # r1's certificate and key, no password.
        "certificate, no password": _with_certificate(
            session_config("client", ep, credentials=None, root_ca=ca), fabric.root / "r1"
        ),
        # r1 whole, but trusting another CA: the router's certificate does not verify.
        "trusts another CA": session_config(
            "client", ep, credentials=fabric.creds("r1"), root_ca=fabric.other / "r1" / "ca.pem"
        ),
    }
    # The controls of the two halves: the password-only and the certificate-only
    # directories, put together, are r1.
    whole = session_config(
        "client", ep, credentials=fabric.principal("both", "r1", "r1", None), root_ca=ca
    )
    assert not _refused(_with_certificate(whole, fabric.root / "r1"))
    got = {what: _refused(config) for what, config in refused.items()}
    assert got == dict.fromkeys(refused, True)


def test_a_password_with_another_principals_certificate_is_no_one(fabric: Fabric) -> None:
    """r1's password with r2's certificate opens a session (both are the project's), but
    the access control's subjects need the user name and the common name of one
    principal, so the session can neither publish nor receive anything on mrcf keys."""
    mixed = fabric.principal("mixed", "r1", "r1", fabric.root / "r2")
    clients: dict[str, Client] = {}
    try:
        for p in ("observer", "r1", "r3"):
            clients[p] = Client(
                session_config("client", fabric.endpoint, credentials=fabric.creds(p))
            )
        clients["mixed"] = Client(session_config("client", fabric.endpoint, credentials=mixed))
        obs, r1, r3, bad = (clients[p] for p in ("observer", "r1", "r3", "mixed"))
        obs.subscribe(*acl.OBSERVED)  # everything but the trace keys
        r1.subscribe(*keys.coord_inbox(MISSION, "r1"))
        # What r1 and r2 may hear: broadcasts, what is addressed to them, the world state.
        bad.subscribe(*keys.coord_inbox(MISSION, "r1"), *keys.coord_inbox(MISSION, "r2"))
        bad.subscribe(keys.WORLD_STATE, keys.FAULT_RULES, keys.kill("r1"), keys.kill("r2"))
        r3_broadcast = keys.coord(MISSION, "r3", None)
        r3_to_r1 = keys.coord(MISSION, "r3", "r1")
        own = [keys.state("r1"), keys.state("r2"), keys.coord(MISSION, "r1", None)]
        own += [keys.coord(MISSION, "r2", None), keys.spec("r1"), keys.effort("r2")]

        def sent() -> bool:
            for key in own:
                bad.pubs.put(key, b"mixed")
                bad.session.put(key, b"mixed")
            r3.pubs.put(r3_broadcast, b"ok")
            r3.pubs.put(r3_to_r1, b"ok")
            r1.pubs.put(keys.state("r1"), b"ok")
            return {(r3_broadcast, b"ok"), (r3_to_r1, b"ok")} <= r1.heard() and (
                keys.state("r1"),
                b"ok",
            ) in obs.heard()

        # Polled: every route is in place once the legitimate puts arrive.
        wait_for("r3's and r1's legitimate puts", sent, 20, every=0.2)
        for key in own:  # once more, every route surely in place
            bad.pubs.put(key, b"mixed")
        r1.pubs.put(keys.state("r1"), b"last")
        wait_for("r1's last state", lambda: (keys.state("r1"), b"last") in obs.heard(), 10)
        assert not {k for k, p in obs.heard() | r1.heard() if p == b"mixed"}
        # It hears nothing of others (its own puts come back within its own session).
        assert {k for k, p in bad.heard() if p != b"mixed"} == set()
    finally:
        for c in clients.values():
            c.close()


def test_without_mutual_tls_user_names_alone_pick_the_subject(tmp_path: Path) -> None:
    fabric = Fabric(tmp_path, env={"MRCF_ZENOH_MTLS": "0"})
    clients: list[Client] = []
    try:
        assert "client certificates" not in fabric.procs.log("router")
        ca = fabric.root / "router" / "ca.pem"
        nocert = fabric.principal("nocert", "r1", "r1", None)
        ep = fabric.endpoint
        # TLS one way: r1's password and no certificate is r1; none at all is refused.
        assert _refused(session_config("client", ep, credentials=None, root_ca=ca))
        r1 = Client(session_config("client", ep, credentials=nocert, root_ca=ca))
        clients.append(r1)
        obs = Client(session_config("client", ep, credentials=fabric.creds("observer")))
        clients.append(obs)
        obs.subscribe(keys.STATE_ALL)

        def heard() -> bool:
            r1.pubs.put(keys.state("r1"), b"ok")
            return (keys.state("r1"), b"ok") in obs.heard()

        wait_for("r1's state at the observer", heard, 20, every=0.2)
        # Cleartext is still refused: the router speaks TLS only.
        tcp = f"tcp/127.0.0.1:{fabric.port}"
        assert _refused(session_config("client", tcp, credentials=fabric.creds("r1")))
    finally:
        for c in clients:
            c.close()
        fabric.close()


# --------------------------------------------------------------------------- two sites


def test_endpoint_lists_are_validated() -> None:
    assert parse_endpoints("tls/router:7447") == ["tls/router:7447"]
    assert parse_endpoints("tls/router-a:7447, tls/router-b:7447") == [
        "tls/router-a:7447",
        "tls/router-b:7447",
    ]
    settings = FabricSettings(zenoh_endpoint="tls/a:1,tls/b:2")
    assert settings.zenoh_endpoints == ["tls/a:1", "tls/b:2"]
    assert FabricSettings().zenoh_connect_endpoints == []
    for bad in ("", "tls/a:1,", "tls/a", "tls/a:1,tls/a:1", "tls/a:1,tcp/b:2", "a:1"):
        with pytest.raises(ValueError):
            parse_endpoints(bad)
        with pytest.raises(SettingsError):
            FabricSettings(zenoh_endpoint=bad)
    with pytest.raises(ValueError, match="only a router"):
        session_config("client", "tls/a:1", connect="tls/b:2", credentials=None)


def test_two_linked_routers_carry_a_site_and_its_clients_fail_over(tmp_path: Path) -> None:
    """router-b dials router-a as the `router` principal (TLS, password and certificate;
    router-a known to it by its certificate); a robot of site b listing router-b then
    router-a reaches the world at router-a through the link, and after router-b closes it
    reaches it on router-a directly."""
    root = tmp_path / "creds"
    credentials.ensure(root, ["router", "world", "r6"])
    port_a, port_b = free_port(), free_port()
    a, b = f"tls/127.0.0.1:{port_a}", f"tls/localhost:{port_b}"
    auth = root / "router"
    router_a = zenoh.open(session_config("router", a, auth_dir=auth))
    router_b = zenoh.open(
        session_config("router", f"tls/127.0.0.1:{port_b}", auth_dir=auth, connect=a)
    )
    sessions = [router_a, router_b]
    try:
        wait_for("the routers linked", lambda: list(router_b.info.routers_zid()), 10)
        world = zenoh.open(session_config("client", a, credentials=root / "world" / "zenoh.json"))
        r6 = zenoh.open(
            session_config("client", f"{b},{a}", credentials=root / "r6" / "zenoh.json")
        )
        sessions[:0] = [world, r6]
        assert [str(z) for z in r6.info.routers_zid()] == [str(router_b.info.zid())]
        got: queue.SimpleQueue[str] = queue.SimpleQueue()
        world.declare_subscriber(keys.EFFORT_ALL, lambda s: got.put(str(s.key_expr)))
        pubs = Publishers(r6)

        def heard() -> bool:
            pubs.put(keys.effort("r6"), b"x")
            try:
                return got.get(timeout=0.1) == keys.effort("r6")
            except queue.Empty:
                return False

        wait_for("r6's put across the routers' link", heard, 10)
        router_b.close()
        wait_for(
            "r6 on router-a",
            lambda: [str(z) for z in r6.info.routers_zid()] == [str(router_a.info.zid())],
            10,
        )
        wait_for("r6's put at router-a directly", heard, 10)
    finally:
        for s in sessions:
            if not s.is_closed():
                s.close()
