"""The agent's side of the lockstep rule as a pure state machine (no sockets, no clock).

The rule (docs/ONBOARD.md, "Lockstep"; the simulator's side in docs/SIM_VEHICLE.md): the
simulator ends each period at vehicle time T_k with ``SYSTEM_TIME{time_boot_ms: T_k}`` as the
period's last message on the agent's link and waits for the answer. The agent

- keeps what arrives in a buffer and ticks only when a *new* end-of-period marker arrives, with
  every message up to and including it (so it works from exactly the data up to T_k, whatever
  the datagrams' timing; what arrives after the marker waits for the next one);
- ticks on vehicle time T_k (its link and flight-sequence timers too), sends what the tick
  produced, then answers ``SYSTEM_TIME{time_unix_usec: 0, time_boot_ms: T_k}``;
- answers a repeated marker (the simulator re-sends while it waits) again, without ticking, but
  only once its tick has answered it: a re-send found in the same read as the original (a busy
  agent) is answered by that tick's own answer, never before the tick, or the simulator would run
  the next period before the tick's setpoints arrived and they would act one period late;
- *attaches* at its first marker T_a (T = 0 when it was up before the clock started): it answers
  it without ticking and discards what arrived before it or before any repeat of it, then ticks
  from the next period on. Whether a process saw the simulator's first datagrams (the telemetry
  of T = 0, with a streamed SYSTEM_TIME at 0 among it) depends on start order; what the first
  tick sees does not: only what period T_a + 1 produced, and the vehicle's answers to nothing
  (the agent sent nothing but answers before it);
- takes a marker that is more than ``restart_back_s`` older than the last one as a restarted
  simulator and follows it.

A marker is a SYSTEM_TIME from the own vehicle's autopilot whose ``time_boot_ms`` is a whole
number of lockstep periods (a streamed SYSTEM_TIME between period ends is ordinary data; the
simulator drops the one that would coincide with a marker).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from comms.dialect import load_mavlink
from comms.mavlink.lockstep import is_period_end_ms

__all__ = ["MarkerGate", "Tick", "answer_message", "is_marker"]

log = logging.getLogger(__name__)
mavlink = load_mavlink()


def answer_message(ms: int):
    """The answer to the end-of-period marker ``ms``: ``SYSTEM_TIME{0, ms}``."""
    return mavlink.MAVLink_system_time_message(0, int(ms) & 0xFFFFFFFF)


def is_marker(msg, sysid: int, period_ms: int) -> bool:
    """An end-of-period marker of vehicle ``sysid`` (a lockstep period of ``period_ms``)."""
    return (msg.get_type() == "SYSTEM_TIME" and msg.get_srcSystem() == sysid
            and msg.get_srcComponent() != 191 and is_period_end_ms(msg.time_boot_ms, period_ms))


@dataclass(frozen=True)
class Tick:
    """One new end-of-period marker: tick at ``t_s`` with ``msgs`` (ending with the marker)."""

    ms: int
    msgs: list[Any]

    @property
    def t_s(self) -> float:
        return self.ms / 1000.0


@dataclass
class MarkerGate:
    """Buffers the vehicle's messages and cuts them at end-of-period markers."""

    sysid: int
    period_ms: int
    restart_back_s: float = 10.0
    last_ms: int | None = None
    """The newest marker answered (None before the first)."""
    attached_ms: int | None = None
    """The marker the agent attached at (answered without a tick)."""
    counters: dict = field(default_factory=lambda: {"ticks": 0, "repeats": 0, "old_markers": 0,
                                                    "discarded_before_first": 0, "restarts": 0})
    _buf: list = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.period_ms < 1:
            raise ValueError(f"lockstep period must be >= 1 ms, got {self.period_ms}")

    def push(self, msgs: list[Any]) -> tuple[list[Tick], list[int]]:
        """Take received messages; return (new ticks in order, markers to answer without a tick:
        the attaching one and repeats)."""
        ticks: list[Tick] = []
        repeats: list[int] = []
        for m in msgs:
            if not is_marker(m, self.sysid, self.period_ms):
                self._buf.append(m)
                continue
            ms = int(m.time_boot_ms)
            if self.last_ms is None or (ms == self.attached_ms and self.counters["ticks"] == 0):
                self.counters["discarded_before_first"] += len(self._buf)
                self._buf = []
                self.counters["repeats"] += self.last_ms is not None
                self.last_ms = self.attached_ms = ms
                repeats.append(ms)
                continue
            if ms <= self.last_ms:
                if ms == self.last_ms:
                    self.counters["repeats"] += 1
                    if not (ticks and ticks[-1].ms == ms):   # its tick, in this batch, answers it
                        repeats.append(ms)
                    continue
                if ms / 1000.0 + self.restart_back_s >= self.last_ms / 1000.0:
                    self.counters["old_markers"] += 1
                    continue
                self.counters["restarts"] += 1
                log.warning("sysid %d: lockstep marker went back from %.1f to %.1f s: simulator "
                            "restarted, following it", self.sysid, self.last_ms / 1e3, ms / 1e3)
            self._buf.append(m)
            ticks.append(Tick(ms, self._buf))
            self._buf = []
            self.last_ms = ms
            self.counters["ticks"] += 1
        return ticks, repeats

    @property
    def buffered(self) -> int:
        """Messages held for the next marker."""
        return len(self._buf)
