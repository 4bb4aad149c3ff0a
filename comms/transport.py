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


class _MemoryToken:
    def __init__(self, bus: "MemoryBus", key: str) -> None:
        self.key = key
        self._bus = bus
        self.closed = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._bus._drop_token(self)


class _LivelinessSub:
    def __init__(self, bus: "MemoryBus", key_expr: str, handler: Callable[[str, bool], None]) -> None:
        self.key_expr = key_expr
        self.handler = handler
        self._bus = bus
        self.closed = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._bus._drop_liveliness_sub(self)


class MemoryBus:
    """An in-process message bus shared by MemoryTransports.

    Delivery is **synchronous and deterministic**: ``put`` calls every matching handler, in
    subscription order, in the caller's thread, before it returns. There is no queue and no
    thread, so a single-threaded harness sees each message at its receivers immediately; add a
    LatencyTransport to defer delivery to an explicit ``pump()``. Like zenoh, a transport also
    receives its own publications when it subscribes to a matching key. Liveliness tokens work
    the same way (synchronous join/leave callbacks), so presence code runs on either transport.

    Like ZenohTransport, the bus keeps the latest payload of every key whose last chunk is in
    ``cached_topics``; ``subscribe(..., history=True)`` (the default) first replays the matching
    ones, synchronously inside ``subscribe``, in key order.
    """

    def __init__(self, cached_topics: tuple[str, ...] = ("samples", "status")) -> None:
        self.cached_topics = tuple(cached_topics)
        self._latest: dict[str, bytes] = {}
        self._subs: list[_MemorySub] = []
        self._tokens: list[_MemoryToken] = []
        self._live_subs: list[_LivelinessSub] = []
        self._lock = threading.Lock()
        self.delivered = 0  # handler calls made
        self.handler_errors = 0  # handlers that raised
        self.bytes_put: dict[str, int] = {}
        """Payload bytes published, per topic (the key's last chunk: ``samples``, ``kernel``, ...)."""

    def _add(self, sub: _MemorySub) -> None:
        with self._lock:
            self._subs.append(sub)

    def _remove(self, sub: _MemorySub) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def _history(self, key_expr: str) -> list[tuple[str, bytes]]:
        with self._lock:
            return sorted((k, p) for k, p in self._latest.items() if key_matches(key_expr, k))

    def _publish(self, key: str, payload: bytes) -> None:
        topic = key.rsplit("/", 1)[-1]
        with self._lock:
            self.bytes_put[topic] = self.bytes_put.get(topic, 0) + len(payload)
            if topic in self.cached_topics:
                self._latest[key] = payload
            targets = [s for s in self._subs if key_matches(s.key_expr, key)]
        for sub in targets:
            if sub.closed:
                continue
            ok = call_handler(sub.handler, key, payload)
            with self._lock:
                self.delivered += 1
                self.handler_errors += 0 if ok else 1


    # liveliness
    def _notify_liveliness(self, key: str, alive: bool, only: "_LivelinessSub | None" = None) -> None:
        with self._lock:
            targets = [only] if only is not None else [s for s in self._live_subs if key_matches(s.key_expr, key)]
        for sub in targets:
            if not sub.closed:
                try:
                    sub.handler(key, alive)
                except Exception:
                    log.exception("liveliness handler failed on %s", key)

    def _add_token(self, token: _MemoryToken) -> None:
        with self._lock:
            first = all(t.key != token.key for t in self._tokens)
            self._tokens.append(token)
        if first:
            self._notify_liveliness(token.key, True)

    def _drop_token(self, token: _MemoryToken) -> None:
        with self._lock:
            if token in self._tokens:
                self._tokens.remove(token)
            last = all(t.key != token.key for t in self._tokens)
        if last:
            self._notify_liveliness(token.key, False)

    def _add_liveliness_sub(self, sub: _LivelinessSub, history: bool) -> None:
        with self._lock:
            self._live_subs.append(sub)
            existing = sorted({t.key for t in self._tokens if key_matches(sub.key_expr, t.key)})
        if history:
            for key in existing:
                self._notify_liveliness(key, True, only=sub)

    def _drop_liveliness_sub(self, sub: _LivelinessSub) -> None:
        with self._lock:
            if sub in self._live_subs:
                self._live_subs.remove(sub)


class MemoryTransport:
    """One participant on a MemoryBus (the in-process twin of ZenohTransport)."""

    def __init__(self, bus: MemoryBus) -> None:
        self._bus = bus
        self._subs: list = []
        self._closed = False

    def put(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise TransportError("put on a closed MemoryTransport")
        if "*" in key:
            raise TransportError(f"put needs a concrete key, got {key!r}")
        self._bus._publish(key, bytes(payload))

    def subscribe(self, key_expr: str, handler: Handler, history: bool = True) -> _MemorySub:
        """Deliver matching payloads; with history, first the bus's latest cached ones."""
        if self._closed:
            raise TransportError("subscribe on a closed MemoryTransport")
        sub = _MemorySub(self._bus, key_expr, handler, self)
        self._subs.append(sub)
        backlog = self._bus._history(key_expr) if history else []
        self._bus._add(sub)
        for key, payload in backlog:
            if not sub.closed:
                call_handler(handler, key, payload)
        return sub

    def declare_token(self, key: str) -> _MemoryToken:
        """A liveliness token on ``key``, alive until closed or until this transport closes."""
        if self._closed:
            raise TransportError("declare_token on a closed MemoryTransport")
        token = _MemoryToken(self._bus, key)
        self._subs.append(token)
        self._bus._add_token(token)
        return token

    def subscribe_liveliness(self, key_expr: str, handler: Callable[[str, bool], None],
                             history: bool = True) -> _LivelinessSub:
        """Call ``handler(key, alive)`` on token joins/leaves (existing ones first when history)."""
        if self._closed:
            raise TransportError("subscribe_liveliness on a closed MemoryTransport")
        sub = _LivelinessSub(self._bus, key_expr, handler)
        self._subs.append(sub)
        self._bus._add_liveliness_sub(sub, history)
        return sub

    def close(self) -> None:
        """Close every subscription and token (peers see this transport's tokens leave)."""
        self._closed = True
        for sub in self._subs:
            sub.close()
        self._subs.clear()
