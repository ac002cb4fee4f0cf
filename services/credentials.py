"""`python -m services.credentials DIR PRINCIPAL...`: the fabric's credentials, made once.

For each principal (`router`, `world`, `commander`, `faults`, a robot id; `observer`, the
read-only principal of taps and tools, is always added) it writes `DIR/<principal>/zenoh.json`,
`{"user": ..., "password": ...}`, and beside it the principal's TLS files: `ca.pem` (the
project CA's certificate), `cert.pem` (its certificate, common name the principal, signed
by the project CA) and `key.pem` (its private key). For the router also
`DIR/router/users.txt` (Zenoh's user-password dictionary, `user:password` lines) and
`DIR/router/acl.json` (the `access_control` section of services/protocol/acl.py for
exactly these principals). The project CA itself is `DIR/_ca/ca.pem` and `DIR/_ca/ca.key`
(`_ca` cannot be a principal: a robot id starts with a letter or digit); no service mounts
that directory, so the CA's key never leaves the credentials service.

Rules (docs/design.md § *Who may talk on the fabric*, *What each credential protects*):
- Idempotent: what exists is kept (a restart reuses its passwords, its CA and its
  certificates), what is missing is created; users.txt and acl.json are rewritten from
  every principal on disk and given, so a robot added later gets in by rerunning with it.
- A certificate is issued again when it is missing, not signed by the current CA (the CA
  was rotated: `DIR/_ca` removed), not for its principal, does not match its key, lacks
  the router's host names, or expires within RENEW_BEFORE.
- The router's certificate is valid for the names clients dial (ROUTER_DNS_NAMES,
  ROUTER_IPS: `mrcf up` and the testbed dial 127.0.0.1, compose dials `router`,
  compose.sites.yaml `router-a` and `router-b`, one router the other too).
- Files are mode 0600 and directories 0700, written atomically (a reader never sees half a
  file); passwords are `secrets.token_urlsafe`, keys ECDSA P-256 made here (the
  `cryptography` package), never in an image or an environment.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services.protocol.acl import OBSERVER, ROUTER, access_control, grants
from services.protocol.fabric import (
    ACL_FILE,
    CA_FILE,
    CERT_FILE,
    KEY_FILE,
    USERS_FILE,
    read_credentials,
)

CREDENTIALS_FILE = "zenoh.json"
CA_DIR = "_ca"
CA_KEY_FILE = "ca.key"
# The host names and addresses clients (and another router) dial a router by: `mrcf up`
# and the testbed (127.0.0.1, localhost), compose's network (`router`), the two sites of
# compose.sites.yaml (`router-a`, `router-b`; both routers share the `router` principal).
ROUTER_DNS_NAMES = ("localhost", "router", "router-a", "router-b")
ROUTER_IPS = ("127.0.0.1", "::1")
CA_VALIDITY = datetime.timedelta(days=3650)
CERT_VALIDITY = datetime.timedelta(days=397)
# A certificate that expires sooner is issued again at the next run.
RENEW_BEFORE = datetime.timedelta(days=30)


def _signing_only(ca: bool) -> x509.KeyUsage:
    """The key usage of mrcf's EC keys: digital signatures (TLS 1.3's handshakes), and
    for the CA the signing of certificates and revocation lists; nothing else."""
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _write_private(path: Path, text: str) -> None:
    """Write `text` to `path` atomically, mode 0600."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _private_dir(path: Path) -> None:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    path.chmod(0o700)


def principal_password(root: Path, principal: str) -> str:
    """The principal's password, created (with its directory and file) if missing."""
    grants(principal)  # refuses what is not a principal
    home = root / principal
    _private_dir(home)
    path = home / CREDENTIALS_FILE
    if path.exists():
        user, password = read_credentials(path)
        if user != principal:
            raise ValueError(f"{path}: user {user!r} is not {principal!r}")
        path.chmod(0o600)
        return password
    password = secrets.token_urlsafe(24)
    _write_private(path, json.dumps({"user": principal, "password": password}) + "\n")
    return password


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> str:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    ).decode()


def _cert_pem(cert: x509.Certificate) -> str:
    return cert.public_bytes(serialization.Encoding.PEM).decode()


def _load_key(path: Path) -> ec.EllipticCurvePrivateKey | None:
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except (OSError, ValueError, TypeError):
        return None
    return key if isinstance(key, ec.EllipticCurvePrivateKey) else None


def _load_cert(path: Path) -> x509.Certificate | None:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError):
        return None


def _same_key(cert: x509.Certificate, key: ec.EllipticCurvePrivateKey) -> bool:
    der = serialization.Encoding.DER
    spki = serialization.PublicFormat.SubjectPublicKeyInfo
    return cert.public_key().public_bytes(der, spki) == key.public_key().public_bytes(der, spki)


def project_ca(root: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """The project CA of `root` (DIR/_ca), created if missing or unusable; kept otherwise."""
    home = root / CA_DIR
    _private_dir(home)
    cert_path, key_path = home / CA_FILE, home / CA_KEY_FILE
    cert, key = _load_cert(cert_path), _load_key(key_path)
    if (
        cert is not None
        and key is not None
        and _same_key(cert, key)
        and cert.not_valid_after_utc - _now() > RENEW_BEFORE  # else: a new CA
    ):
        for path in (cert_path, key_path):
            path.chmod(0o600)
        return cert, key
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mrcf"),
            x509.NameAttribute(NameOID.COMMON_NAME, f"mrcf project CA {secrets.token_hex(4)}"),
        ]
    )
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + CA_VALIDITY)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            _signing_only(ca=True),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    # The key first: a CA certificate on disk always has its key beside it.
    _write_private(key_path, _key_pem(key))
    _write_private(cert_path, _cert_pem(cert))
    return cert, key


def _alt_names(principal: str) -> list[x509.GeneralName]:
    if principal != ROUTER:
        return [x509.DNSName(principal)]
    return [
        *(x509.DNSName(n) for n in ROUTER_DNS_NAMES),
        *(x509.IPAddress(ipaddress.ip_address(a)) for a in ROUTER_IPS),
    ]


def _certificate_ok(
    cert: x509.Certificate | None,
    key: ec.EllipticCurvePrivateKey | None,
    principal: str,
    ca: x509.Certificate,
) -> bool:
    """Whether `cert` is `principal`'s, issued by `ca`, with `key`, not about to expire and
    valid for the names the principal is dialled by."""
    if cert is None or key is None or not _same_key(cert, key):
        return False
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return False
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if [n.value for n in names] != [principal]:
        return False
    if cert.not_valid_after_utc - _now() <= RENEW_BEFORE:
        return False
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    return set(san) >= set(_alt_names(principal))


def principal_certificate(
    root: Path, principal: str, ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey]
) -> x509.Certificate:
    """The principal's certificate and key (DIR/<principal>/cert.pem, key.pem) and the CA's
    certificate beside them (ca.pem): kept when still good, issued anew otherwise."""
    grants(principal)  # refuses what is not a principal
    ca_cert, ca_key = ca
    home = root / principal
    _private_dir(home)
    cert_path, key_path, ca_path = home / CERT_FILE, home / KEY_FILE, home / CA_FILE
    ca_text = _cert_pem(ca_cert)
    try:
        ca_current = ca_path.read_text(encoding="utf-8") == ca_text
    except OSError:
        ca_current = False
    if not ca_current:
        _write_private(ca_path, ca_text)
    cert, key = _load_cert(cert_path), _load_key(key_path)
    if cert is not None and _certificate_ok(cert, key, principal, ca_cert):
        for path in (cert_path, key_path, ca_path):
            path.chmod(0o600)
        return cert
    key = ec.generate_private_key(ec.SECP256R1())
    usage = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if principal == ROUTER:
        usage.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, principal)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(min(now + CERT_VALIDITY, ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            _signing_only(ca=False),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
        .add_extension(x509.SubjectAlternativeName(_alt_names(principal)), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    # The key first, then the certificate: a reader that finds a new certificate finds its
    # key; one that reads between the two sees a mismatch and the next run mends it.
    _write_private(key_path, _key_pem(key))
    _write_private(cert_path, _cert_pem(cert))
    return cert


def existing_principals(root: Path) -> list[str]:
    """The principals that already have credentials under `root`."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / CREDENTIALS_FILE).is_file())


def ensure(root: Path, principals: Iterable[str]) -> list[str]:
    """Make the credentials of `principals` (and `observer`, `router`) under `root`: the
    passwords, the project CA and a certificate each; keep what exists, rewrite the
    router's users.txt and acl.json; returns every principal."""
    _private_dir(root)
    wanted = [*dict.fromkeys([ROUTER, *principals, OBSERVER])]
    everyone = [*dict.fromkeys([*wanted, *existing_principals(root)])]
    passwords = {p: principal_password(root, p) for p in everyone}
    ca = project_ca(root)
    for p in everyone:
        principal_certificate(root, p, ca)
    router = root / ROUTER
    _write_private(router / USERS_FILE, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    _write_private(router / ACL_FILE, json.dumps(access_control(everyone), indent=1) + "\n")
    return everyone


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 2 or args[0].startswith("-"):
        print(
            "usage: python -m services.credentials DIR PRINCIPAL [PRINCIPAL ...]\n"
            "  principals: router, world, commander, faults, observer, or a robot id",
            file=sys.stderr,
        )
        return 2
    try:
        everyone = ensure(Path(args[0]), args[1:])
    except (ValueError, OSError) as exc:
        print(f"credentials: {exc}", file=sys.stderr)
        return 1
    print(f"credentials in {args[0]}: {', '.join(everyone)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
