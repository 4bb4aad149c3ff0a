"""Receive side bookkeeping: replay protection, drop counting, and an Inbox that never raises.

``Inbox.receive(key, payload)`` is what every subscriber handler should call: it decodes,
validates against the receiver's DecodeLimits, checks that the key and the header agree, rejects
stale or replayed sequence numbers per (sender, message type), counts every drop by reason, and
returns the message or None. It never raises on bad input.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter

from .errors import DecodeError, DropReason, KeyExprError
from .keys import Keys
from .schema import (AgentStatusMsg, DecodeLimits, KernelStatsMsg, Message, MsgType, OperatorCommandMsg,
                     SampleSetMsg, decode)

__all__ = ["DropCounter", "Inbox", "SequenceTracker"]

log = logging.getLogger(__name__)


class DropCounter:
    """Thread-safe counts of dropped payloads by DropReason; logs the first of each reason."""

    def __init__(self, name: str = "") -> None:
        self._name = name
        self._counts: Counter[DropReason] = Counter()
        self._lock = threading.Lock()

    def add(self, reason: DropReason, detail: str = "") -> None:
        with self._lock:
            self._counts[reason] += 1
            first = self._counts[reason] == 1
        if first:
            log.warning("%sdropping payloads: %s (%s); further drops of this kind are only counted",
                        f"{self._name}: " if self._name else "", reason.value, detail)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def count(self, reason: DropReason) -> int:
        with self._lock:
            return self._counts[reason]

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return {r.value: c for r, c in self._counts.items() if c}


class SequenceTracker:
    """Accepts a sequence number iff it is newer than the last accepted one of that stream.

    A stream is (sender sysid, message type). ``forget(sender)`` clears a sender (call it when
    presence reports the sender left, so a restarted agent whose counter restarts at 0 is heard).
    """

    def __init__(self) -> None:
        self._last: dict[tuple[int, int], int] = {}
        self._lock = threading.Lock()

    def check(self, sender: int, msg_type: int, seq: int) -> bool:
        """True and record when fresh; False for a stale or replayed seq (nothing recorded)."""
        key = (int(sender), int(msg_type))
        with self._lock:
            last = self._last.get(key)
            if last is not None and seq <= last:
                return False
            self._last[key] = int(seq)
            return True

    def last(self, sender: int, msg_type: int) -> int | None:
        with self._lock:
            return self._last.get((int(sender), int(msg_type)))

    def forget(self, sender: int) -> None:
        with self._lock:
            for key in [k for k in self._last if k[0] == sender]:
                del self._last[key]


class Inbox:
    """Decode + validate + replay check + drop counting for one receiver."""

    def __init__(self, limits: DecodeLimits, keys: Keys | None = None,
                 counter: DropCounter | None = None, tracker: SequenceTracker | None = None) -> None:
        self.limits = limits
        self.keys = keys
        self.drops = counter if counter is not None else DropCounter()
        self.tracker = tracker if tracker is not None else SequenceTracker()
        self._accepted = 0
        self._lock = threading.Lock()

    @property
    def accepted(self) -> int:
        with self._lock:
            return self._accepted

    def check(self, key: str | None, payload: bytes) -> Message:
        """Like receive() but raises DecodeError with the reason (the listen tool prints it)."""
        msg = decode(payload, self.limits)
        if key is not None and self.keys is not None:
            self._check_key(key, msg)
        if not self.tracker.check(msg.sender_sysid, _type_of(msg), msg.seq):
            last = self.tracker.last(msg.sender_sysid, _type_of(msg))
            raise DecodeError(DropReason.STALE_SEQ, f"seq {msg.seq} from {msg.sender_sysid} not newer than {last}")
        with self._lock:
            self._accepted += 1
        return msg

    def receive(self, key: str | None, payload: bytes) -> Message | None:
        """The decoded message, or None when dropped (counted). Never raises on bad input."""
        try:
            return self.check(key, payload)
        except DecodeError as exc:
            self.drops.add(exc.reason, str(exc))
            return None
        except Exception as exc:  # a decoder bug must not kill the caller's loop
            log.exception("unexpected error decoding a payload on %s", key)
            self.drops.add(DropReason.BAD_FIELD, repr(exc))
            return None

    def on_presence(self, event) -> None:
        """PresenceMonitor callback: forget a sender that left, so its restart (seq from 1) is heard."""
        if not getattr(event, "alive", True) and getattr(event, "kind", "") == "agent":
            self.tracker.forget(event.sysid)

    def _check_key(self, key: str, msg: Message) -> None:
        try:
            parsed = self.keys.parse(key)  # type: ignore[union-attr]
        except KeyExprError as exc:
            raise DecodeError(DropReason.BAD_SENDER, str(exc)) from None
        expected_topic = {MsgType.SAMPLE_SET: "samples", MsgType.STATUS: "status", MsgType.COMMAND: "cmd",
                          MsgType.KERNEL_STATS: "kernel"}
        if parsed.kind != "agent" or parsed.topic != expected_topic[_type_of(msg)]:
            raise DecodeError(DropReason.BAD_TYPE, f"{type(msg).__name__} on key {key}")
        if isinstance(msg, OperatorCommandMsg):
            if parsed.sysid != msg.target_sysid:
                raise DecodeError(DropReason.BAD_SENDER, f"command for {msg.target_sysid} on key {key}")
        elif parsed.sysid != msg.sender_sysid:
            raise DecodeError(DropReason.BAD_SENDER, f"sender {msg.sender_sysid} publishing on key {key}")


def _type_of(msg: Message) -> MsgType:
    if isinstance(msg, SampleSetMsg):
        return MsgType.SAMPLE_SET
    if isinstance(msg, AgentStatusMsg):
        return MsgType.STATUS
    if isinstance(msg, KernelStatsMsg):
        return MsgType.KERNEL_STATS
    return MsgType.COMMAND
