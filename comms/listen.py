"""The operator's traffic monitor behind ``python -m comms listen`` (mavproxy for our Zenoh keys).

One line per payload (key, sender, seq, size, sim time, valid or why dropped), one per presence
change, and every ``summary_s`` a summary of rates, drops and who is alive.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, TextIO

from .errors import DecodeError, KeyExprError
from .inbox import Inbox
from .keys import Keys
from .presence import PresenceEvent, PresenceMonitor
from .schema import AgentStatusMsg, DecodeLimits, OperatorCommandMsg, SampleSetMsg, peek_header

__all__ = ["ListenStats", "describe", "run_listener"]


def _topic_of(keys: Keys, key: str) -> str:
    try:
        p = keys.parse(key)
    except KeyExprError:
        return "other"
    return p.topic if p.kind == "agent" else p.kind


def describe(key: str, payload: bytes, inbox: Inbox) -> tuple[bool, str]:
    """(valid, one line) for one payload; the inbox validates and counts it."""
    size = len(payload)
    try:
        h = peek_header(payload)
        head = f"sender={h.sender_sysid} seq={h.seq} size={size} sim_t={h.sim_time_s:.2f}"
    except DecodeError:
        head = f"sender=? seq=? size={size} sim_t=?"
    try:
        msg = inbox.check(key, payload)
    except DecodeError as exc:
        inbox.drops.add(exc.reason, str(exc))
        return False, f"{key} {head} DROP {exc}"
    if isinstance(msg, SampleSetMsg):
        extra = f"samples n={msg.n_samples} A={msg.consumed.shape[1]} pos=({msg.sender_pos_m[0]:.1f},{msg.sender_pos_m[1]:.1f})"
    elif isinstance(msg, AgentStatusMsg):
        loss = "-" if msg.mlp_loss != msg.mlp_loss else f"{msg.mlp_loss:.4g}"
        extra = (f"status {msg.flight_state_name} step={msg.mission_step}/{msg.steps_total} map={msg.map_size} "
                 f"peers={msg.peers_in_range} merges={msg.merges} dropped={msg.dropped_msgs} loss={loss}")
    elif isinstance(msg, OperatorCommandMsg):
        extra = f"command {msg.command.name} target={msg.target_sysid or 'all'} issuer={msg.issuer!r}"
    else:  # pragma: no cover - decode returns one of the three
        extra = type(msg).__name__
    return True, f"{key} {head} ok {extra}"


@dataclass
class ListenStats:
    """Counts over the current summary period and since start."""

    period: Counter = field(default_factory=Counter)
    total: Counter = field(default_factory=Counter)
    by_sender: Counter = field(default_factory=Counter)  # (topic, sysid) -> valid payloads this period
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, topic: str, valid: bool, sender: int | None = None) -> None:
        with self.lock:
            self.period[topic] += 1
            self.total[topic] += 1
            if not valid:
                self.period["dropped"] += 1
                self.total["dropped"] += 1
            elif sender is not None:
                self.by_sender[(topic, sender)] += 1

    def take_period(self) -> tuple[Counter, Counter]:
        with self.lock:
            out, self.period = self.period, Counter()
            senders, self.by_sender = self.by_sender, Counter()
        return out, senders


def summary_line(period: Counter, elapsed_s: float, monitor: PresenceMonitor, inbox: Inbox,
                 senders: Counter | None = None) -> str:
    dt = max(elapsed_s, 1e-9)
    parts = []
    for t in ("samples", "status", "cmd", "other"):
        part = f"{t}={period.get(t, 0) / dt:.1f}/s"
        per = sorted((s, c) for (topic, s), c in (senders or {}).items() if topic == t)
        if per and t in ("samples", "status"):
            part += " (" + " ".join(f"{s}:{c / dt:.1f}" for s, c in per) + ")"
        parts.append(part)
    rates = " ".join(parts)
    alive = monitor.alive()
    agents = [s for k, s in alive if k == "agent"]
    vehicles = [s for k, s in alive if k == "vehicle"]
    others = [f"{k}{s}" for k, s in alive if k not in ("agent", "vehicle")]
    drops = inbox.drops.as_dict()
    return (f"-- summary: {rates} dropped={period.get('dropped', 0)} | alive agents={agents} vehicles={vehicles}"
            f"{' ' + ','.join(others) if others else ''} | drops total={drops or 0}")


def run_listener(transport, keys: Keys, limits: DecodeLimits, out: TextIO, summary_s: float,
                 stop: threading.Event, quiet: bool = False, key_expr: str | None = None,
                 clock: Callable[[], float] = time.monotonic) -> ListenStats:
    """Print traffic until ``stop`` is set; returns the counts."""
    inbox = Inbox(limits, keys)
    stats = ListenStats()
    lock = threading.Lock()
    t0 = clock()

    def emit(line: str) -> None:
        with lock:
            out.write(f"{clock() - t0:8.3f} {line}\n")
            out.flush()

    def on_payload(key: str, payload: bytes) -> None:
        valid, line = describe(key, payload, inbox)
        sender = None
        if valid:
            try:
                sender = peek_header(payload).sender_sysid
            except DecodeError:  # pragma: no cover - valid payloads have valid headers
                pass
        stats.add(_topic_of(keys, key), valid, sender)
        if not quiet:
            emit(line)

    def on_presence(ev: PresenceEvent) -> None:
        emit(f"presence {ev.kind} {ev.sysid} {'joined' if ev.alive else 'left'}")

    monitor = PresenceMonitor(transport, keys, on_presence)
    sub = transport.subscribe(key_expr or keys.everything(), on_payload)
    emit(f"listening on {key_expr or keys.everything()}")
    try:
        last = clock()
        while not stop.wait(min(summary_s, 0.2)):
            now = clock()
            if now - last >= summary_s:
                emit(summary_line(*_with(stats.take_period(), now - last, monitor, inbox)))
                last = now
        now = clock()
        emit(summary_line(*_with(stats.take_period(), max(now - last, 1e-3), monitor, inbox)))
    finally:
        sub.close()
        monitor.close()
    return stats


def _with(taken: tuple[Counter, Counter], elapsed_s: float, monitor: PresenceMonitor, inbox: Inbox):
    period, senders = taken
    return period, elapsed_s, monitor, inbox, senders
