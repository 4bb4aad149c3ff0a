"""Origin signatures of kernel blocks (field mode).

A kernel message carries its sender's own block and relayed blocks of other origins, and every
receiver keeps, per origin, the block of the highest version (``onboard.core.fusion.join``). The
access-control rules make sure a message on ``agent/<i>/kernel`` comes from agent i; they say
nothing about the relayed blocks inside it. Without signatures a compromised certified agent could
put a made-up block claiming another origin with a higher version, and every agent and the ground
station would join it and relay it on, in place of that origin's readings.

In field mode each origin signs each block it makes with its node key (ECDSA P-256 over
``comms.schema.kernel_block_signed_bytes``: the swarm, the grid and the block's wire bytes), the
signature travels in the block (``KernelBlockMsg.sig``, 64 bytes) and relays forward it unchanged.
A receiver verifies, with the origin's certificate from the key directory (checked against the
swarm CA and its CN ``agent<i>`` when loaded), every block that would change its state; a block
that fails changes nothing and is counted. A compromised agent can then lie only about its own
readings, as it could with the sample map.

Key material: every node needs the roster's certificates ``agent<i>.pem`` beside ``ca.pem``
(they are public; ``python -m comms keys init`` writes them all into one directory). ``cryptography``
loads only when this module does.
"""
from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Mapping

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import decode_dss_signature, encode_dss_signature

from ..schema import KERNEL_SIG_BYTES, kernel_block_signed_bytes
from .errors import KeyMaterialError
from .keygen import KeyLayout, parse_sysids

__all__ = ["BlockSigning"]

_ECDSA = ec.ECDSA(hashes.SHA256())
_HALF = KERNEL_SIG_BYTES // 2


class BlockSigning:
    """Sign our own kernel blocks and verify every other origin's, for one swarm."""

    def __init__(self, swarm: str, origin_keys: Mapping[int, ec.EllipticCurvePublicKey],
                 own_sysid: int | None = None, own_key: ec.EllipticCurvePrivateKey | None = None) -> None:
        """``origin_keys``: each roster agent's public key; ``own_key``: this agent's private key
        (None on the ground station, which verifies only)."""
        if (own_sysid is None) != (own_key is None):
            raise KeyMaterialError("a block signer needs both its sysid and its key")
        self.swarm = str(swarm)
        self.origin_keys = dict(origin_keys)
        self.own_sysid = own_sysid
        self._own_key = own_key

    @classmethod
    def from_key_dir(cls, key_dir: str | os.PathLike, swarm: str, node_cn: str,
                     agents: str | tuple[int, ...]) -> "BlockSigning":
        """From a directory of ``python -m comms keys init``: the CA, every roster agent's
        certificate (each checked: issued by the CA, CN ``agent<i>``, valid now, an EC P-256 key)
        and, for ``node_cn`` = ``agent<i>``, its private key (which must match its certificate).
        KeyMaterialError naming the file otherwise."""
        lay = KeyLayout(Path(key_dir))
        sysids = parse_sysids(agents) if isinstance(agents, str) else tuple(int(a) for a in agents)
        ca = _load_cert(lay.ca_cert)
        keys = {s: _roster_key(lay.cert(f"agent{s}"), ca, f"agent{s}") for s in sysids}
        own_sysid = own_key = None
        if node_cn.startswith("agent"):
            try:
                own_sysid = int(node_cn[len("agent"):])
            except ValueError:
                raise KeyMaterialError(f"node name {node_cn!r} is not agent<sysid>") from None
            if own_sysid not in keys:
                raise KeyMaterialError(f"{node_cn} is not on the roster {sysids}")
            own_key = _load_key(lay.key(node_cn))
            if own_key.public_key().public_numbers() != keys[own_sysid].public_numbers():
                raise KeyMaterialError(f"{lay.key(node_cn)} does not belong to {lay.cert(node_cn)}")
        return cls(swarm, keys, own_sysid, own_key)

    def sign(self, nx: int, ny: int, block) -> bytes:
        """The 64-byte signature of our own ``block`` on an nx x ny grid."""
        if self._own_key is None or int(block.origin) != self.own_sysid:
            raise KeyMaterialError(f"cannot sign origin {block.origin}'s block (this node signs for "
                                   f"{self.own_sysid})")
        der = self._own_key.sign(kernel_block_signed_bytes(self.swarm, nx, ny, block), _ECDSA)
        r, s = decode_dss_signature(der)
        return r.to_bytes(_HALF, "big") + s.to_bytes(_HALF, "big")

    def verify(self, nx: int, ny: int, block) -> bool:
        """Whether ``block`` carries a valid signature of its origin (a roster agent)."""
        key = self.origin_keys.get(int(block.origin))
        sig = bytes(getattr(block, "sig", b"") or b"")
        if key is None or len(sig) != KERNEL_SIG_BYTES:
            return False
        der = encode_dss_signature(int.from_bytes(sig[:_HALF], "big"), int.from_bytes(sig[_HALF:], "big"))
        try:
            key.verify(der, kernel_block_signed_bytes(self.swarm, nx, ny, block), _ECDSA)
        except (InvalidSignature, ValueError):
            return False
        return True


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise KeyMaterialError(f"{path}: no such file (field mode verifies every origin's kernel blocks: "
                               "give every node the roster's certificates, which are public)") from None
    except OSError as exc:
        raise KeyMaterialError(f"{path}: cannot read ({exc})") from exc


def _load_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(_read(path))
    except ValueError as exc:
        raise KeyMaterialError(f"{path}: not a PEM certificate ({exc})") from None


def _load_key(path: Path) -> ec.EllipticCurvePrivateKey:
    try:
        key = serialization.load_pem_private_key(_read(path), password=None)
    except (ValueError, TypeError) as exc:
        raise KeyMaterialError(f"{path}: not an unencrypted PEM private key ({exc})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey) or not isinstance(key.curve, ec.SECP256R1):
        raise KeyMaterialError(f"{path}: not an EC P-256 key")
    return key


def _roster_key(path: Path, ca: x509.Certificate, cn: str) -> ec.EllipticCurvePublicKey:
    cert = _load_cert(path)
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise KeyMaterialError(f"{path}: not issued by the swarm CA") from None
    names = [a.value for a in cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)]
    if names != [cn]:
        raise KeyMaterialError(f"{path}: CN {names} is not {cn!r}")
    now = _dt.datetime.now(_dt.timezone.utc)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise KeyMaterialError(f"{path}: not valid now (valid {cert.not_valid_before_utc:%Y-%m-%d} to "
                               f"{cert.not_valid_after_utc:%Y-%m-%d})")
    key = cert.public_key()
    if not isinstance(key, ec.EllipticCurvePublicKey) or not isinstance(key.curve, ec.SECP256R1):
        raise KeyMaterialError(f"{path}: not an EC P-256 key")
    return key
