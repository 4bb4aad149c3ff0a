"""Key material for field mode, in one call: MAVLink signing key, a CA, one cert + key per node.

    python -m comms keys init --out DIR --agents 1-5 [--days 365] [--force]

Layout of DIR (private files mode 0600, the directory 0700)::

    mavlink.key          32 raw bytes: the MAVLink 2 signing secret shared by vehicles, agents, gcs
    ca.pem               the swarm CA certificate (give it to every node)
    ca.key               the CA private key (keep it off the drones; needed only to add nodes)
    <cn>.pem, <cn>.key   one certificate + private key per node, CN gcs, sim, agent<i>, vehicle<i>

Certificates are ECDSA P-256, carry SANs ``localhost``, ``127.0.0.1`` and the CN, and are made with
the ``cryptography`` package (no openssl shell-out). The Zenoh field profile
(comms.security.field) keys its access control on the CN.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import os
import re
import secrets
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .errors import KeyMaterialError

__all__ = ["KeyLayout", "MAVLINK_KEY_FILE", "SIGNING_KEY_BYTES", "init_keys", "load_signing_key",
           "node_names", "parse_sysids"]

SIGNING_KEY_BYTES = 32
MAVLINK_KEY_FILE = "mavlink.key"
_CN_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def parse_sysids(spec: str) -> tuple[int, ...]:
    """``"1-5"``, ``"1,3,7-9"`` -> sorted unique sysids in 1..254 (KeyMaterialError otherwise)."""
    out: set[int] = set()
    for part in str(spec).split(","):
        part = part.strip()
        if not part:
            continue
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise KeyMaterialError(f"bad sysid range {part!r} in {spec!r}: use e.g. 1-5 or 1,3,7-9")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if not 1 <= lo <= hi <= 254:
            raise KeyMaterialError(f"sysid range {part!r} not within 1..254")
        out.update(range(lo, hi + 1))
    if not out:
        raise KeyMaterialError(f"no sysids in {spec!r}")
    return tuple(sorted(out))


def node_names(sysids: tuple[int, ...], vehicles: bool = True) -> tuple[str, ...]:
    """Certificate common names for a swarm: gcs, sim, agent<i> (and vehicle<i>)."""
    names = ["gcs", "sim"] + [f"agent{i}" for i in sysids]
    if vehicles:
        names += [f"vehicle{i}" for i in sysids]
    return tuple(names)


@dataclass(frozen=True)
class KeyLayout:
    """Paths inside a key directory written by init_keys."""

    root: Path  # the key directory

    @property
    def signing_key(self) -> Path:
        return self.root / MAVLINK_KEY_FILE

    @property
    def ca_cert(self) -> Path:
        return self.root / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.root / "ca.key"

    def cert(self, cn: str) -> Path:
        return self.root / f"{cn}.pem"

    def key(self, cn: str) -> Path:
        return self.root / f"{cn}.key"


def _write_private(path: Path, data: bytes) -> None:
    """Write ``path`` so that its bytes are never in a file readable by others.

    A new file (``mkstemp``: O_CREAT|O_EXCL, mode 0600, in the same directory) takes the data and
    then replaces ``path`` (``os.replace``, atomic). Writing into an existing file instead would
    keep that file's mode (O_CREAT's mode applies only to new files) and its inode, so a reader
    that had opened an old 0644 key would read the new secret (PX4 stores its signing key the
    same way: temp file O_EXCL 0600, then rename).
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o600)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        os.unlink(tmp)
        raise
    os.close(fd)
    try:
        os.replace(tmp, path)
    except OSError:
        os.unlink(tmp)
        raise


def _write_public(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    os.chmod(path, 0o644)


def _name(cn: str):
    from cryptography.x509.oid import NameOID
    from cryptography import x509

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "d2oc swarm"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _make_ca(cn: str, days: int, now: _dt.datetime):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(_name(cn))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - _dt.timedelta(minutes=5)).not_valid_after(now + _dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def issue_node_cert(cn: str, ca_key, ca_cert, days: int = 365, hosts: tuple[str, ...] = ("localhost", "127.0.0.1"),
                    now: _dt.datetime | None = None):
    """(private key, certificate) for node ``cn`` signed by the CA; SANs = hosts + cn."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if not _CN_RE.match(cn):
        raise KeyMaterialError(f"bad node name {cn!r}: use 1-64 of [A-Za-z0-9_-]")
    now = now or _dt.datetime.now(_dt.timezone.utc)
    key = ec.generate_private_key(ec.SECP256R1())
    sans: list = []
    for h in dict.fromkeys(hosts + (cn,)):
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - _dt.timedelta(minutes=5)).not_valid_after(now + _dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def init_keys(out_dir: str | os.PathLike, sysids: tuple[int, ...], days: int = 365, force: bool = False,
              vehicles: bool = True, ca_name: str = "d2oc swarm CA",
              extra_hosts: tuple[str, ...] = ()) -> KeyLayout:
    """Write a fresh key directory (see the module docstring); refuses to overwrite unless ``force``."""
    from cryptography.hazmat.primitives import serialization

    if not 1 <= days <= 3650:
        raise KeyMaterialError(f"--days {days} not in 1..3650")
    layout = KeyLayout(Path(out_dir))
    layout.root.mkdir(parents=True, exist_ok=True)
    os.chmod(layout.root, 0o700)
    if layout.signing_key.exists() and not force:
        raise KeyMaterialError(f"{layout.signing_key} exists; pass --force to replace the whole key set")
    now = _dt.datetime.now(_dt.timezone.utc)
    _write_private(layout.signing_key, secrets.token_bytes(SIGNING_KEY_BYTES))
    ca_key, ca_cert = _make_ca(ca_name, days, now)
    _write_private(layout.ca_key, _pem_key(ca_key))
    _write_public(layout.ca_cert, ca_cert.public_bytes(serialization.Encoding.PEM))
    hosts = ("localhost", "127.0.0.1") + tuple(extra_hosts)
    for cn in node_names(sysids, vehicles):
        key, cert = issue_node_cert(cn, ca_key, ca_cert, days, hosts, now)
        _write_private(layout.key(cn), _pem_key(key))
        _write_public(layout.cert(cn), cert.public_bytes(serialization.Encoding.PEM))
    return layout


def load_signing_key(path: str | os.PathLike, check_mode: bool = True) -> bytes:
    """Read a 32-byte MAVLink signing key; refuses group/world-readable files when ``check_mode``.

    Accepts the raw 32 bytes or 64 hex characters (optionally with a trailing newline).
    """
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as exc:
        raise KeyMaterialError(f"signing key {p}: cannot read ({exc.strerror})") from exc
    if check_mode and st.st_mode & 0o077:
        raise KeyMaterialError(f"signing key {p}: mode {st.st_mode & 0o777:o} is readable by others; chmod 600 it")
    if len(data) != SIGNING_KEY_BYTES:
        text = data.strip()
        try:
            data = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            data = b""
        if len(data) != SIGNING_KEY_BYTES:
            raise KeyMaterialError(f"signing key {p}: expected {SIGNING_KEY_BYTES} raw bytes or 64 hex digits")
    return data
