"""The transport interface and its in-memory twin.

A Transport moves opaque payloads (bytes) under key expressions. ``put`` never blocks the caller
on the network; handlers run on the transport's delivery thread (zenoh) or, for the in-memory
bus, synchronously inside ``put`` (see MemoryBus). Handlers must be quick and must not raise
(exceptions are caught, logged and counted, never propagated).
"""

from __future__ import annotations

import logging
import threading
from typing import Callable, Protocol, runtime_checkable

from .errors import TransportError
from .keys import key_matches

__all__ = ["Handler", "MemoryBus", "MemoryTransport", "Subscription", "Transport"]

log = logging.getLogger(__name__)

Handler = Callable[[str, bytes], None]


@runtime_checkable
class Subscription(Protocol):
    def close(self) -> None:
        """Stop delivering to this handler (idempotent)."""


@runtime_checkable
class Transport(Protocol):
    def put(self, key: str, payload: bytes) -> None:
        """Publish ``payload`` on the concrete ``key``; never blocks the caller."""

    def subscribe(self, key_expr: str, handler: Handler) -> Subscription:
        """Call ``handler(key, payload)`` for every payload whose key matches ``key_expr``."""

    def close(self) -> None:
        """Release everything; later puts raise TransportError, subscriptions stop."""


def call_handler(handler: Handler, key: str, payload: bytes) -> bool:
    """Run a handler, logging (never propagating) its exception. True when it returned normally."""
    try:
        handler(key, payload)
        return True
    except Exception:  # a subscriber's bug must not kill the publisher or the delivery thread
        log.exception("subscriber handler failed on %s", key)
        return False


class _MemorySub:
    def __init__(self, bus: "MemoryBus", key_expr: str, handler: Handler, owner: "MemoryTransport") -> None:
        self.key_expr = key_expr
        self.handler = handler
        self.owner = owner
        self._bus = bus
        self.closed = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._bus._remove(self)


class MemoryBus:
    """An in-process message bus shared by MemoryTransports.

    Delivery is **synchronous and deterministic**: ``put`` calls every matching handler, in
    subscription order, in the caller's thread, before it returns. There is no queue and no
    thread, so a single-threaded harness sees each message at its receivers immediately; add a
    LatencyTransport to defer delivery to an explicit ``pump()``. Like zenoh, a transport also
    receives its own publications when it subscribes to a matching key.
    """

    def __init__(self) -> None:
        self._subs: list[_MemorySub] = []
        self._lock = threading.Lock()
        self.delivered = 0  # handler calls made
        self.handler_errors = 0  # handlers that raised

    def _add(self, sub: _MemorySub) -> None:
        with self._lock:
            self._subs.append(sub)

    def _remove(self, sub: _MemorySub) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def _publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            targets = [s for s in self._subs if key_matches(s.key_expr, key)]
        for sub in targets:
            if sub.closed:
                continue
            ok = call_handler(sub.handler, key, payload)
            with self._lock:
                self.delivered += 1
                self.handler_errors += 0 if ok else 1


class MemoryTransport:
    """One participant on a MemoryBus (the in-process twin of ZenohTransport)."""

    def __init__(self, bus: MemoryBus) -> None:
        self._bus = bus
        self._subs: list[_MemorySub] = []
        self._closed = False

    def put(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise TransportError("put on a closed MemoryTransport")
        if "*" in key:
            raise TransportError(f"put needs a concrete key, got {key!r}")
        self._bus._publish(key, bytes(payload))

    def subscribe(self, key_expr: str, handler: Handler) -> _MemorySub:
        if self._closed:
            raise TransportError("subscribe on a closed MemoryTransport")
        sub = _MemorySub(self._bus, key_expr, handler, self)
        self._subs.append(sub)
        self._bus._add(sub)
        return sub

    def close(self) -> None:
        self._closed = True
        for sub in self._subs:
            sub.close()
        self._subs.clear()
