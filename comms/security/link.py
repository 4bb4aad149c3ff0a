"""Signing state of one MAVLink node, for the thin socket adapters of sim_vehicle, onboard, groundstation.

    signing = LinkSigning(key, name="vehicle1", own_sysid=1, may_rekey=lambda: not vehicle.armed)
    signing.attach(tx_mav, link_id=0)      # every frame tx_mav packs is signed (none without a key)
    data = signing.gate(datagram)          # only accepted frames; unchanged when no key is set
    signing.sender_verified(data)          # may the datagram's sender become our peer address?
    gate_mavutil(conn, signing)            # same gate in front of a pymavlink mavutil connection

Without a key nothing changes (no signing, nothing dropped). With one, ``gate`` runs our
``SignatureVerifier`` (unsigned frames other than HEARTBEAT / RADIO_STATUS, bad signatures,
replays, stale streams and unknown ids are dropped, counted and logged) and a SETUP_SIGNING
addressed to ``own_sysid`` installs a new key when ``may_rekey()`` (PX4: only while disarmed;
an all-zero key turns signing off). Time comes from ``clock`` (Unix seconds, default time.time).

Signed mode, the rule for everything behind the gate: an unsigned frame (HEARTBEAT, RADIO_STATUS,
let through as PX4 does) changes no state and teaches no address. Only a datagram that holds a
verified signed frame (``sender_verified``) may make its sender a peer; ``message_is_signed``
tells a decoded message apart (docs/SECURITY.md, "What unsigned frames may do").
"""

from __future__ import annotations

import logging
import time
from typing import Any, Callable

from ..mavlink import MavDecoder
from .mavsign import SignatureVerifier, TimestampStore, VerifierConfig, frames_signed, setup_signing

__all__ = ["LinkSigning", "gate_mavutil"]

log = logging.getLogger(__name__)
MSG_SETUP_SIGNING = 256


class LinkSigning:
    """Key, verifier and the MAVLink objects whose outgoing frames are signed."""

    def __init__(self, key: bytes | None, name: str = "mavlink", own_sysid: int | None = None,
                 may_rekey: Callable[[], bool] | None = None, config: VerifierConfig | None = None,
                 store: TimestampStore | None = None, clock: Callable[[], float] = time.time) -> None:
        self.name = name
        self.own_sysid = own_sysid
        self.may_rekey = may_rekey
        self.config = config or VerifierConfig()
        self.store = store
        self.clock = clock
        self._attached: list[tuple[Any, int]] = []
        self.verifier: SignatureVerifier | None = None
        self.rekeys = 0
        self.rekeys_refused = 0
        self._set(key)

    @property
    def enabled(self) -> bool:
        return self.verifier is not None

    def counts(self) -> dict[str, int]:
        return dict(self.verifier.counts) if self.verifier is not None else {}

    @property
    def rejected(self) -> int:
        return self.verifier.rejected if self.verifier is not None else 0

    def _set(self, key: bytes | None) -> None:
        if key is not None and not any(key):
            key = None  # an all-zero key means "signing off" (as SETUP_SIGNING uses it)
        if key is None:
            self.verifier = None
            for mav, _ in self._attached:
                mav.signing.secret_key = None
                mav.signing.sign_outgoing = False
            return
        old = self.verifier
        self.verifier = SignatureVerifier(bytes(key), self.config, name=self.name)
        if old is not None:  # keep the counters across a rekey
            for r, n in old.counts.items():
                self.verifier.counts[r] = self.verifier.counts.get(r, 0) + n
        for mav, link_id in self._attached:
            setup_signing(mav, key, link_id, self.clock(), self.store, clock=self.clock)

    def attach(self, mav, link_id: int = 0) -> None:
        """Sign what ``mav`` (a pymavlink MAVLink object) packs, now and after any rekey."""
        self._attached.append((mav, int(link_id)))
        if self.verifier is not None:
            setup_signing(mav, self.verifier.key, link_id, self.clock(), self.store, clock=self.clock)

    def save_timestamps(self) -> None:
        """Persist the newest outgoing timestamp (call on shutdown when a store is set)."""
        if self.store is not None and self._attached:
            self.store.save(max(m.signing.timestamp for m, _ in self._attached))

    def set_key(self, key: bytes | None) -> None:
        self._set(key)

    def gate(self, data: bytes) -> bytes:
        """The accepted frames of one datagram (all of ``data`` when signing is off)."""
        if self.verifier is None or not data:
            return data
        now = self.clock()
        kept = []
        for verdict, frame in self.verifier.verify_datagram(data, now):
            if not verdict.accepted:
                continue
            if verdict.msgid == MSG_SETUP_SIGNING:
                self._setup_signing(frame)
                continue
            kept.append(frame)
        return b"".join(kept)

    def sender_verified(self, accepted: bytes) -> bool:
        """May the sender of a datagram become a peer address? ``accepted`` is what ``gate`` kept.

        True when signing is off (any sender, as before), else only when the datagram held at
        least one verified signed frame: an unsigned HEARTBEAT must not redirect our traffic.
        """
        return self.verifier is None or frames_signed(accepted) > 0

    def _setup_signing(self, frame: bytes) -> None:
        msgs = MavDecoder().decode(frame)
        if not msgs:
            log.warning("%s: undecodable SETUP_SIGNING frame", self.name)
            return
        for msg in msgs:
            if msg.get_type() != "SETUP_SIGNING" or msg.target_system != self.own_sysid:
                continue
            if self.may_rekey is not None and not self.may_rekey():
                self.rekeys_refused += 1
                log.warning("%s: SETUP_SIGNING refused (armed)", self.name)
                continue
            key = bytes(msg.secret_key)
            self.rekeys += 1
            log.warning("%s: signing key %s by SETUP_SIGNING from %d/%d", self.name,
                        "cleared" if not any(key) else "replaced", msg.get_srcSystem(), msg.get_srcComponent())
            self._set(key if any(key) else None)


def gate_mavutil(conn, signing: LinkSigning) -> None:
    """Put ``signing.gate`` in front of a mavutil connection's reads and sign its sends.

    Works for datagram links (each ``recv`` is one datagram); on stream links (TCP, serial) a
    frame split across reads would be dropped, so use it on UDP only. pymavlink's UDP link
    learns where to send from every datagram (``clients`` of ``udpin``, ``last_address`` of a
    broadcast ``udpout``); a datagram without a verified signed frame is undone there, so a
    forged unsigned HEARTBEAT cannot make the agent send its setpoints to the forger.
    """
    signing.attach(conn.mav)
    orig = conn.recv

    def recv(n=None):
        peers = _peers(conn)
        data = orig() if n is None else orig(n)
        if not data:
            return data
        data = signing.gate(data)
        if not signing.sender_verified(data):
            _restore_peers(conn, peers)
        return data

    conn.recv = recv


def _peers(conn) -> tuple:
    clients = getattr(conn, "clients", None)
    alive = getattr(conn, "clients_last_alive", None)
    return (None if clients is None else set(clients), None if alive is None else dict(alive),
            getattr(conn, "last_address", None))


def _restore_peers(conn, peers: tuple) -> None:
    clients, alive, last_address = peers
    if clients is not None:
        conn.clients = clients
    if alive is not None:
        conn.clients_last_alive = alive
    if hasattr(conn, "last_address"):
        conn.last_address = last_address
