"""Presence: liveliness tokens ``d2oc/<swarm>/alive/<kind>/<sysid>`` and a monitor of joins/leaves.

Works over any transport that offers ``declare_token(key)`` and
``subscribe_liveliness(key_expr, handler(key, alive), history)``: ZenohTransport (tokens die
with the session or after the link lease when a process is killed) and MemoryTransport.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol

from .errors import KeyExprError
from .keys import Keys

__all__ = ["Presence", "PresenceEvent", "PresenceMonitor", "PresenceTable", "declare_presence"]

log = logging.getLogger(__name__)


class LivelinessTransport(Protocol):
    def declare_token(self, key: str): ...
    def subscribe_liveliness(self, key_expr: str, handler: Callable[[str, bool], None], history: bool = True): ...


@dataclass(frozen=True)
class PresenceEvent:
    kind: str     # "agent", "vehicle" or "gcs"
    sysid: int
    alive: bool   # True = joined, False = left
    key: str
    wall_time_s: float  # time.monotonic() when seen (for rates and logs only)


class PresenceTable:
    """Pure bookkeeping: which (kind, sysid) are alive; turns raw token changes into events."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self._alive: dict[tuple[str, int], float] = {}
        self._lock = threading.Lock()

    def apply(self, key: str, alive: bool, now_s: float) -> PresenceEvent | None:
        """An event when the state changed, else None (duplicates and foreign keys ignored)."""
        try:
            parsed = self.keys.parse(key)
        except KeyExprError:
            log.debug("ignoring liveliness key %s", key)
            return None
        if parsed.kind != "alive" or parsed.sysid is None:
            return None
        ident = (parsed.topic, parsed.sysid)
        with self._lock:
            was = ident in self._alive
            if alive and not was:
                self._alive[ident] = now_s
            elif not alive and was:
                del self._alive[ident]
            else:
                return None
        return PresenceEvent(parsed.topic, parsed.sysid, alive, key, now_s)

    def alive(self, kind: str | None = None) -> list[tuple[str, int]]:
        with self._lock:
            return sorted(k for k in self._alive if kind is None or k[0] == kind)

    def sysids(self, kind: str = "agent") -> list[int]:
        return [s for _, s in self.alive(kind)]


class PresenceMonitor:
    """Reports joins and leaves of every presence token in the swarm through ``on_change``."""

    def __init__(self, transport: LivelinessTransport, keys: Keys,
                 on_change: Callable[[PresenceEvent], None] | None = None, kind: str | None = None) -> None:
        self.table = PresenceTable(keys)
        self._on_change = on_change
        self.events: list[PresenceEvent] = []  # every event seen, in order (bounded)
        self._events_lock = threading.Lock()
        self._sub = transport.subscribe_liveliness(keys.all_alive(kind), self._handle, history=True)

    def _handle(self, key: str, alive: bool) -> None:
        ev = self.table.apply(key, alive, time.monotonic())
        if ev is None:
            return
        with self._events_lock:
            self.events.append(ev)
            del self.events[:-1000]
        log.info("presence: %s %d %s", ev.kind, ev.sysid, "joined" if ev.alive else "left")
        if self._on_change is not None:
            try:
                self._on_change(ev)
            except Exception:
                log.exception("presence callback failed")

    def alive(self, kind: str | None = None) -> list[tuple[str, int]]:
        return self.table.alive(kind)

    def sysids(self, kind: str = "agent") -> list[int]:
        return self.table.sysids(kind)

    def close(self) -> None:
        self._sub.close()


class Presence:
    """This process's own tokens (e.g. agent 3 and, in a vehicle process, vehicle 3)."""

    def __init__(self, transport: LivelinessTransport, keys: Keys) -> None:
        self._transport = transport
        self._keys = keys
        self._tokens: dict[tuple[str, int], object] = {}

    def announce(self, sysid: int, kind: str = "agent") -> None:
        ident = (kind, sysid)
        if ident not in self._tokens:
            self._tokens[ident] = self._transport.declare_token(self._keys.alive(sysid, kind))

    def withdraw(self, sysid: int, kind: str = "agent") -> None:
        token = self._tokens.pop((kind, sysid), None)
        if token is not None:
            token.close()

    def close(self) -> None:
        for ident in list(self._tokens):
            self.withdraw(ident[1], ident[0])


def declare_presence(transport: LivelinessTransport, keys: Keys, sysid: int, kind: str = "agent"):
    """One token; close() it (or the transport) to leave."""
    return transport.declare_token(keys.alive(sysid, kind))
