"""Wrappers around any Transport: range gate (the algorithm's neighbour rule), loss, latency.

All three act on the **receive** side (inside ``subscribe``), so each receiver judges, loses and
delays independently, as with radios; ``put`` passes straight through. Compose them freely:
``RangeGate(LossyTransport(LatencyTransport(MemoryTransport(bus), 0.05, clock), 0.1, rng), pos, 20)``.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import threading
import time
from typing import Callable, Protocol

import numpy as np

from .errors import DecodeError, DropReason
from .inbox import DropCounter
from .schema import peek_header
from .transport import Handler, Subscription, Transport, call_handler

__all__ = ["Clock", "LatencyTransport", "LossyTransport", "ManualClock", "MonotonicClock", "RangeGate"]

log = logging.getLogger(__name__)

PositionFn = Callable[[], "tuple[float, float] | np.ndarray | None"]


class Clock(Protocol):
    def now_s(self) -> float: ...


class ManualClock:
    """Virtual time for tests and the in-process harness: advances only when told."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t = float(t0_s)

    def now_s(self) -> float:
        return self._t

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError("time does not go backwards")
        self._t += dt_s

    def set(self, t_s: float) -> None:
        self._t = float(t_s)


class MonotonicClock:
    """Wall time (time.monotonic)."""

    def now_s(self) -> float:
        return time.monotonic()


class _Wrapper:
    def __init__(self, inner: Transport) -> None:
        self.inner = inner

    def put(self, key: str, payload: bytes) -> None:
        self.inner.put(key, payload)

    def close(self) -> None:
        self.inner.close()


class RangeGate(_Wrapper):
    """Deliver a payload iff ||p_sender - p_own|| <= r_c_m (inclusive).

    ``p_sender`` is the position tagged in the payload header (peek_header, no body decode);
    ``own_pos_fn()`` gives the receiver's own (x, y) at delivery time, or None when unknown, in
    which case nothing is delivered. Payloads whose header fails are dropped and counted.
    """

    def __init__(self, inner: Transport, own_pos_fn: PositionFn, r_c_m: float,
                 counter: DropCounter | None = None) -> None:
        super().__init__(inner)
        if not (math.isfinite(r_c_m) and r_c_m >= 0):
            raise ValueError(f"r_c_m must be finite >= 0, got {r_c_m}")
        self.own_pos_fn = own_pos_fn
        self.r_c_m = float(r_c_m)
        self.drops = counter if counter is not None else DropCounter("range gate")
        self.passed = 0
        self.gated_out = 0
        self._lock = threading.Lock()

    @staticmethod
    def distance_m(sender_pos_m, own_pos_m) -> float:
        """Planar distance between the sender's tagged position and ours (m)."""
        return math.hypot(float(sender_pos_m[0]) - float(own_pos_m[0]),
                          float(sender_pos_m[1]) - float(own_pos_m[1]))

    def in_range(self, sender_pos_m, own_pos_m) -> bool:
        """The neighbour rule, judged on delivery here and again on merge by
        ``onboard.wire.PeerExchange.take_fresh``."""
        return self.distance_m(sender_pos_m, own_pos_m) <= self.r_c_m

    def subscribe(self, key_expr: str, handler: Handler) -> Subscription:
        def gated(key: str, payload: bytes) -> None:
            try:
                h = peek_header(payload)
            except DecodeError as exc:
                self.drops.add(exc.reason, str(exc))
                return
            own = self.own_pos_fn()
            if own is None or not self.in_range(h.sender_pos_m, own):
                with self._lock:
                    self.gated_out += 1
                return
            with self._lock:
                self.passed += 1
            handler(key, payload)

        return self.inner.subscribe(key_expr, gated)


class LossyTransport(_Wrapper):
    """Drop each received payload independently with probability ``p`` (seeded Generator)."""

    def __init__(self, inner: Transport, p: float, rng: np.random.Generator) -> None:
        super().__init__(inner)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"loss probability must be in [0, 1], got {p}")
        self.p = float(p)
        self.rng = rng
        self.passed = 0
        self.dropped = 0
        self._lock = threading.Lock()

    def subscribe(self, key_expr: str, handler: Handler) -> Subscription:
        def lossy(key: str, payload: bytes) -> None:
            with self._lock:
                lost = self.rng.random() < self.p
                if lost:
                    self.dropped += 1
                else:
                    self.passed += 1
            if not lost:
                handler(key, payload)

        return self.inner.subscribe(key_expr, lossy)


class _DelayedSub:
    def __init__(self, inner_sub: Subscription) -> None:
        self.inner_sub = inner_sub
        self.closed = False

    def close(self) -> None:
        self.closed = True
        self.inner_sub.close()


class LatencyTransport(_Wrapper):
    """Hold each received payload for ``latency_s`` (+ uniform jitter) of ``clock`` time.

    Delivery is **explicitly pumped**: ``pump()`` (call it from the receiver's loop) delivers,
    in due-time order, every held payload whose due time is <= clock.now_s(), and returns how many.
    With zero jitter the per-sender order is preserved. Thread-safe: payloads may arrive on a
    transport thread while the loop pumps.
    """

    def __init__(self, inner: Transport, latency_s: float, clock: Clock, jitter_s: float = 0.0,
                 rng: np.random.Generator | None = None, max_pending: int = 100_000) -> None:
        super().__init__(inner)
        if not (math.isfinite(latency_s) and latency_s >= 0 and math.isfinite(jitter_s) and jitter_s >= 0):
            raise ValueError(f"latency_s and jitter_s must be finite >= 0, got {latency_s}, {jitter_s}")
        if jitter_s > 0 and rng is None:
            raise ValueError("jitter needs a seeded rng")
        self.latency_s = float(latency_s)
        self.jitter_s = float(jitter_s)
        self.clock = clock
        self.rng = rng
        self.max_pending = max_pending
        self.overflow = 0
        self._heap: list[tuple[float, int, _DelayedSub, Handler, str, bytes]] = []
        self._tie = itertools.count()
        self._lock = threading.Lock()

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._heap)

    def subscribe(self, key_expr: str, handler: Handler) -> Subscription:
        holder: list[_DelayedSub] = []

        def delayed(key: str, payload: bytes) -> None:
            with self._lock:
                extra = float(self.rng.uniform(0.0, self.jitter_s)) if self.jitter_s > 0 else 0.0
                if len(self._heap) >= self.max_pending:
                    self.overflow += 1
                    return
                due = self.clock.now_s() + self.latency_s + extra
                heapq.heappush(self._heap, (due, next(self._tie), holder[0], handler, key, payload))

        sub = _DelayedSub(self.inner.subscribe(key_expr, delayed))
        holder.append(sub)
        return sub

    def pump(self) -> int:
        """Deliver everything due now; returns the number of payloads delivered."""
        now = self.clock.now_s()
        due = []
        with self._lock:
            while self._heap and self._heap[0][0] <= now:
                due.append(heapq.heappop(self._heap))
        n = 0
        for _, _, sub, handler, key, payload in due:
            if not sub.closed:
                call_handler(handler, key, payload)
                n += 1
        return n
