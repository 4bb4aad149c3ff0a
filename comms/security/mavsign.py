"""MAVLink 2 message signing: sender setup and our own receive-side verifier.

Sender: ``setup_signing(mav, key, link_id, store, now_s)`` turns on pymavlink's signing of every
outgoing frame, starting from max(now, last persisted timestamp + 1) so a restart never reuses a
timestamp; ``TimestampStore`` persists the last timestamp used.

Receiver: ``SignatureVerifier`` is pure (frame bytes + the current time in, a ``Verdict`` out; its
only state is the per-stream timestamps, advanced only by genuine frames) so it can be fuzzed.
It guards the pymavlink weaknesses this project found:

- pymavlink stores a stream's timestamp *before* it checks the signature, so one forged frame with
  a future timestamp makes every later genuine frame of that stream look like a replay. Here the
  timestamp is recorded only after the signature verified.
- pymavlink skips both the checksum and the signature check for a message id its dialect does
  not know (``UNKNOWN_*``). Here an unknown id is always dropped.
- unsigned frames are dropped except the allowlist (HEARTBEAT, RADIO_STATUS as PX4 does); MAVLink
  1 frames can never be signed, so they fall under the same rule.
- replays (timestamp not newer than the last accepted one of the same (sysid, compid, link id))
  and stale new streams (more than ``max_new_stream_lag_s`` behind our clock) are dropped.

Every rejection is counted by reason and logged (rate-limited). Feed only accepted bytes to a
pymavlink parser *without* a secret key (``gate_datagram`` returns them), so pymavlink's own
signature code never runs on the receive path.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import struct
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable, NamedTuple

__all__ = ["MAVLINK_EPOCH_UNIX_S", "Reason", "SignatureVerifier", "TimestampStore", "Verdict",
           "VerifierConfig", "frame_is_signed", "frames_signed", "mavlink_timestamp", "message_is_signed",
           "setup_signing", "sign_frame"]

log = logging.getLogger(__name__)

MAVLINK_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the signing timestamp epoch
TS_PER_S = 100_000  # signing timestamps count 10 microsecond units
MSG_HEARTBEAT = 0
MSG_RADIO_STATUS = 109
_V1, _V2 = 0xFE, 0xFD
_IFLAG_SIGNED = 0x01
_SIG_LEN = 13


def mavlink_timestamp(unix_s: float) -> int:
    """Signing timestamp (10 us units since 2015-01-01) of a Unix time in seconds."""
    return max(0, int((unix_s - MAVLINK_EPOCH_UNIX_S) * TS_PER_S))


def frame_is_signed(frame: bytes) -> bool:
    """The frame at the start of ``frame`` is MAVLink 2 with the signed flag set.

    Says nothing about the signature itself: behind our gate (``LinkSigning.gate``), which drops
    every signed frame that does not verify, it means "verified".
    """
    return len(frame) >= 12 and frame[0] == _V2 and bool(frame[2] & _IFLAG_SIGNED)


def message_is_signed(msg) -> bool:
    """``frame_is_signed`` of a decoded pymavlink message (its ``get_msgbuf()`` keeps the signature)."""
    try:
        return frame_is_signed(bytes(msg.get_msgbuf()))
    except (AttributeError, TypeError):
        return False


def frames_signed(data: bytes) -> int:
    """How many frames of ``data`` (whole frames, as ``gate`` returns them) carry a signature."""
    n = pos = 0
    while pos + 8 <= len(data):
        b = data[pos]
        if b == _V2 and pos + 12 <= len(data):
            signed = bool(data[pos + 2] & _IFLAG_SIGNED)
            n += signed
            pos += 12 + data[pos + 1] + (_SIG_LEN if signed else 0)
        elif b == _V1:
            pos += 8 + data[pos + 1]
        else:
            break
    return n


class Reason(str, Enum):
    """Verdict of one frame."""

    SIGNED_OK = "signed_ok"  # accepted: valid signature, fresh timestamp
    UNSIGNED_ALLOWED = "unsigned_allowed"  # accepted: unsigned but on the allowlist (HEARTBEAT, RADIO_STATUS)
    TRUNCATED = "truncated"  # shorter than its header says
    BAD_MAGIC = "bad_magic"  # not a MAVLink 1/2 start byte
    BAD_FLAGS = "bad_flags"  # unknown incompatibility flag bits
    UNKNOWN_MSGID = "unknown_msgid"  # message id not in our dialect (pymavlink would skip all checks)
    BAD_LENGTH = "bad_length"  # payload longer than the message allows
    BAD_CRC = "bad_crc"  # checksum wrong
    UNSIGNED = "unsigned"  # unsigned and not allowlisted
    BAD_SIGNATURE = "bad_signature"  # signature does not match our key
    REPLAY = "replay"  # timestamp not newer than the stream's last accepted one
    STALE_STREAM = "stale_stream"  # a new stream whose timestamp is too far behind our clock
    FUTURE = "future"  # timestamp further ahead of our clock than allowed (only if configured)

    @property
    def accepted(self) -> bool:
        return self in (Reason.SIGNED_OK, Reason.UNSIGNED_ALLOWED)


class Verdict(NamedTuple):
    """What the verifier decided about one frame (header fields are -1 when unreadable)."""

    accepted: bool
    reason: Reason
    msgid: int
    sysid: int
    compid: int
    link_id: int
    timestamp: int  # signing timestamp, -1 for unsigned frames
    length: int  # bytes of the frame consumed (0 when the rest of the buffer is unusable)


@dataclass(frozen=True)
class VerifierConfig:
    """Receive-side policy."""

    unsigned_allow_msgids: frozenset[int] = frozenset({MSG_HEARTBEAT, MSG_RADIO_STATUS})  # unsigned ids let through
    max_new_stream_lag_s: float = 60.0  # a new stream may start at most this far behind our clock (MAVLink spec: 1 min)
    max_future_s: float | None = None  # reject timestamps this far ahead of our clock (None = no limit)
    log_first: int = 5  # log the first N rejections of each reason, then every ``log_every``-th
    log_every: int = 100


def _dialect():
    # local: the generated dialect costs ~0.5 s to import, and key tools never parse messages
    from ..dialect import load_mavlink

    return load_mavlink()


@dataclass
class SignatureVerifier:
    """Checks frames against one 32-byte key; state = per-stream timestamps and counters."""

    key: bytes
    config: VerifierConfig = field(default_factory=VerifierConfig)
    name: str = "mavlink"  # label in log lines (e.g. "vehicle1")
    counts: dict[str, int] = field(default_factory=dict)  # Reason value -> frames
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)  # (sysid, compid, link) -> last ts
    local_ts: int = 0  # max(our clock, newest accepted timestamp)

    def __post_init__(self) -> None:
        if not isinstance(self.key, (bytes, bytearray)) or len(self.key) != 32:
            raise ValueError("signing key must be 32 bytes")
        self.key = bytes(self.key)
        m = _dialect()
        self._crc_extra = {mid: cls.crc_extra for mid, cls in m.mavlink_map.items()}
        self._max_len = {mid: cls.unpacker.size for mid, cls in m.mavlink_map.items()}
        self._crc = m.x25crc

    # -- bookkeeping --------------------------------------------------------------------------
    @property
    def rejected(self) -> int:
        return sum(n for r, n in self.counts.items() if not Reason(r).accepted)

    def _verdict(self, reason: Reason, msgid=-1, sysid=-1, compid=-1, link_id=-1, ts=-1, length=0) -> Verdict:
        n = self.counts.get(reason.value, 0) + 1
        self.counts[reason.value] = n
        if not reason.accepted and (n <= self.config.log_first or n % self.config.log_every == 0):
            log.warning("%s: dropped MAVLink frame (%s) msgid %d from %d/%d link %d; %d %s so far",
                        self.name, reason.value, msgid, sysid, compid, link_id, n, reason.value)
        return Verdict(reason.accepted, reason, msgid, sysid, compid, link_id, ts, length)

    # -- the check ----------------------------------------------------------------------------
    def verify(self, buf: bytes, now_s: float) -> Verdict:
        """Judge the frame at the start of ``buf`` (Unix time ``now_s``); never raises on any bytes."""
        buf = bytes(buf)
        now_ts = mavlink_timestamp(now_s)
        if now_ts > self.local_ts:
            self.local_ts = now_ts
        if len(buf) < 1 or buf[0] not in (_V1, _V2):
            return self._verdict(Reason.BAD_MAGIC)
        if buf[0] == _V1:
            if len(buf) < 8:
                return self._verdict(Reason.TRUNCATED)
            plen, sysid, compid, msgid = buf[1], buf[3], buf[4], buf[5]
            end = 6 + plen + 2
            if len(buf) < end:
                return self._verdict(Reason.TRUNCATED, msgid, sysid, compid)
            return self._check_body(buf, 6, plen, msgid, sysid, compid, end, signed=False)
        if len(buf) < 12:
            return self._verdict(Reason.TRUNCATED)
        plen, iflags = buf[1], buf[2]
        sysid, compid = buf[5], buf[6]
        msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
        if iflags & ~_IFLAG_SIGNED:
            return self._verdict(Reason.BAD_FLAGS, msgid, sysid, compid, length=0)
        signed = bool(iflags & _IFLAG_SIGNED)
        end = 10 + plen + 2 + (_SIG_LEN if signed else 0)
        if len(buf) < end:
            return self._verdict(Reason.TRUNCATED, msgid, sysid, compid)
        return self._check_body(buf, 10, plen, msgid, sysid, compid, end, signed)

    def _check_body(self, buf: bytes, hlen: int, plen: int, msgid: int, sysid: int, compid: int,
                    end: int, signed: bool) -> Verdict:
        extra = self._crc_extra.get(msgid)
        if extra is None:
            return self._verdict(Reason.UNKNOWN_MSGID, msgid, sysid, compid, length=end)
        if plen > self._max_len[msgid]:
            return self._verdict(Reason.BAD_LENGTH, msgid, sysid, compid, length=end)
        crc_end = hlen + plen
        crc = self._crc(buf[1:crc_end])
        crc.accumulate(bytes((extra,)))
        if crc.crc != (buf[crc_end] | (buf[crc_end + 1] << 8)):
            return self._verdict(Reason.BAD_CRC, msgid, sysid, compid, length=end)
        if not signed:
            if msgid in self.config.unsigned_allow_msgids:
                return self._verdict(Reason.UNSIGNED_ALLOWED, msgid, sysid, compid, length=end)
            return self._verdict(Reason.UNSIGNED, msgid, sysid, compid, length=end)
        sig_start = crc_end + 2
        link_id = buf[sig_start]
        ts = int.from_bytes(buf[sig_start + 1:sig_start + 7], "little")
        expect = hashlib.sha256(self.key + buf[:end - 6]).digest()[:6]
        if not hmac.compare_digest(expect, buf[end - 6:end]):
            return self._verdict(Reason.BAD_SIGNATURE, msgid, sysid, compid, link_id, ts, end)
        # only a genuine frame may touch the stream state (pymavlink records it before this check)
        stream = (sysid, compid, link_id)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return self._verdict(Reason.REPLAY, msgid, sysid, compid, link_id, ts, end)
        elif ts + int(self.config.max_new_stream_lag_s * TS_PER_S) < self.local_ts:
            return self._verdict(Reason.STALE_STREAM, msgid, sysid, compid, link_id, ts, end)
        if self.config.max_future_s is not None and ts > self.local_ts + int(self.config.max_future_s * TS_PER_S):
            return self._verdict(Reason.FUTURE, msgid, sysid, compid, link_id, ts, end)
        self.streams[stream] = ts
        if ts > self.local_ts:
            self.local_ts = ts
        return self._verdict(Reason.SIGNED_OK, msgid, sysid, compid, link_id, ts, end)

    def verify_datagram(self, data: bytes, now_s: float) -> list[tuple[Verdict, bytes]]:
        """Split one UDP datagram into frames and judge each; garbage ends the datagram."""
        out: list[tuple[Verdict, bytes]] = []
        data = bytes(data)
        pos = 0
        while pos < len(data):
            v = self.verify(data[pos:], now_s)
            if v.length <= 0:
                out.append((v, data[pos:]))
                break
            out.append((v, data[pos:pos + v.length]))
            pos += v.length
        return out

    def gate_datagram(self, data: bytes, now_s: float) -> bytes:
        """The accepted frames of a datagram, concatenated (feed them to an unkeyed pymavlink parser)."""
        return b"".join(frame for v, frame in self.verify_datagram(data, now_s) if v.accepted)


# ----------------------------------------------------------------------------------------------
# sender side

class TimestampStore:
    """Persists the last signing timestamp used, so a restarted sender never goes back in time."""

    def __init__(self, path: str | os.PathLike | None) -> None:
        self.path = Path(path) if path else None

    def load(self) -> int:
        if self.path is None:
            return 0
        try:
            return int(self.path.read_text().strip() or 0)
        except (OSError, ValueError):
            return 0

    def save(self, timestamp: int) -> None:
        if self.path is None:
            return
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        try:
            tmp.write_text(f"{int(timestamp)}\n")
            os.replace(tmp, self.path)
        except OSError as exc:
            log.warning("cannot persist the signing timestamp to %s: %s", self.path, exc)


_CLOCKED: dict[type, type] = {}


def _follow_clock(signing, clock: Callable[[], float]) -> None:
    """Make ``signing.timestamp`` (pymavlink's, bumped by 1 = 10 us per frame sent) never lag
    ``clock``: each frame gets max(last + 1, now), as the MAVLink signing spec and PX4 do. Without
    it a sender of fewer than 100000 frames/s drifts behind the wall clock (a simulator after 16 min:
    985 s behind), and a receiver that starts later rejects its streams as stale."""
    base = type(signing)
    if base not in _CLOCKED and not getattr(base, "_follows_clock", False):
        def _get(self):
            return max(self._ts, mavlink_timestamp(self._clock()))

        def _set(self, v):
            self._ts = int(v)
        _CLOCKED[base] = type(f"Clocked{base.__name__}", (base,),
                              {"timestamp": property(_get, _set), "_follows_clock": True})
    ts = int(signing.__dict__.get("timestamp", getattr(signing, "_ts", 0)))
    if not getattr(base, "_follows_clock", False):
        signing.__class__ = _CLOCKED[base]
    signing._clock = clock
    signing._ts = ts


def setup_signing(mav, key: bytes, link_id: int, now_s: float, store: TimestampStore | None = None,
                  clock: Callable[[], float] | None = None) -> None:
    """Sign every frame ``mav`` (a pymavlink MAVLink object) sends with ``key`` on ``link_id``.

    Only the sending half of pymavlink's signing is enabled: the receive-side check stays ours
    (``SignatureVerifier``). The first timestamp is max(now, persisted + 1); with ``clock`` (Unix
    seconds) every later one is max(last + 1, clock()), so the stream never falls behind time.
    """
    if len(key) != 32:
        raise ValueError("signing key must be 32 bytes")
    if not 0 <= int(link_id) <= 255:
        raise ValueError(f"link id {link_id} not in 0..255")
    start = mavlink_timestamp(now_s)
    if store is not None:
        start = max(start, store.load() + 1)
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = int(link_id)
    if clock is not None:
        _follow_clock(mav.signing, clock)
    mav.signing.timestamp = start
    mav.signing.sign_outgoing = True
    # pymavlink checks incoming signatures itself when secret_key is set; accept everything there
    # (our verifier has judged the bytes before they reach this parser).
    mav.signing.allow_unsigned_callback = lambda _mav, _msgid: True


def sign_frame(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign an unsigned MAVLink 2 frame (tests, proxies): set the flag, recompute CRC, append signature."""
    buf = bytearray(frame)
    if len(buf) < 12 or buf[0] != _V2:
        raise ValueError("not a MAVLink 2 frame")
    plen = buf[1]
    msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
    body_end = 10 + plen
    if buf[2] & _IFLAG_SIGNED:
        buf = buf[:body_end + 2]
    buf[2] |= _IFLAG_SIGNED
    m = _dialect()
    crc = m.x25crc(bytes(buf[1:body_end]))
    crc.accumulate(bytes((m.mavlink_map[msgid].crc_extra,)))
    buf[body_end:body_end + 2] = struct.pack("<H", crc.crc)
    del buf[body_end + 2:]
    buf += bytes((link_id,)) + int(timestamp).to_bytes(6, "little")
    buf += hashlib.sha256(bytes(key) + bytes(buf)).digest()[:6]
    return bytes(buf)
