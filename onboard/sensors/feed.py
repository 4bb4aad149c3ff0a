"""``SensorFeed``: one adapter + the position history + the latency + the no-readings watchdog.

The agent calls ``observe_position`` for every new telemetry position, ``poll`` every tick
(drains the adapter and places what can be placed), ``take`` at every D²OC step (the readings of
that step as ``onboard.core.Readings``) and ``silent_s`` for the watchdog. Pure apart from the
adapter's own I/O; time is vehicle time throughout.
"""
from __future__ import annotations

import logging
import math
from collections import deque

import numpy as np

from ..core import Readings
from ..link import VehicleLink
from .base import SensorAdapter, SensorFrame
from .config import SensorConfig
from .footprint import FootprintAdapter
from .history import PositionHistory
from .lines import LineSensorAdapter, SerialLineSource, UdpLineSource
from .replay import ReplayAdapter

__all__ = ["SensorFeed", "make_adapter"]

log = logging.getLogger(__name__)

MAX_POSITION_RATE_HZ = 50.0
FUTURE_LIMIT_S = 5.0
"""A reading stamped this far beyond the newest position is a clock mismatch, not a late position."""


def make_adapter(cfg: SensorConfig, link: VehicleLink, dt_s: float, sysid: int) -> SensorAdapter:
    u = cfg.parsed
    if u.kind == "footprint":
        return FootprintAdapter(link, 1.0 / dt_s)
    if u.kind == "udp":
        return LineSensorAdapter(UdpLineSource(u.host, u.port), cfg, sysid)
    if u.kind == "serial":
        return LineSensorAdapter(SerialLineSource(u.path, u.baud), cfg, sysid)
    return ReplayAdapter(cfg, sysid)


class SensorFeed:
    def __init__(self, adapter: SensorAdapter, cfg: SensorConfig, sysid: int):
        self.adapter = adapter
        self.cfg = cfg
        self.sysid = sysid
        self.history = PositionHistory(int(cfg.history_s * MAX_POSITION_RATE_HZ) + 8)
        self._pending: deque[SensorFrame] = deque(maxlen=4096)
        self._placed: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=cfg.max_batch)
        self._newest_frame: SensorFrame | None = None
        self._t_first: float | None = None
        self.last_arrival_s: float | None = None
        self.counters = {"frames": 0, "readings": 0, "placed": 0, "before_history": 0, "future": 0,
                         "pending_overflow": 0, "batch_overflow": 0, "frames_superseded": 0}

    # ------------------------------------------------------------------ inputs
    def observe_position(self, t_s: float, pos_m: np.ndarray) -> None:
        if math.isfinite(t_s) and t_s >= 0 and np.all(np.isfinite(pos_m)):
            self.history.add(t_s, pos_m)

    def poll(self, vehicle_time_s: float) -> None:
        if vehicle_time_s >= 0 and self._t_first is None:
            self._t_first = vehicle_time_s
        frames = self.adapter.read(vehicle_time_s)
        if frames:
            self.last_arrival_s = vehicle_time_s
            self.counters["frames"] += len(frames)
            self.counters["readings"] += sum(len(f.values) for f in frames)
        if self.adapter.placement == "nearest":
            if frames:
                if self._newest_frame is not None:
                    self.counters["frames_superseded"] += 1
                self.counters["frames_superseded"] += len(frames) - 1
                self._newest_frame = frames[-1]
            return
        for f in frames:
            if len(self._pending) == self._pending.maxlen:
                self.counters["pending_overflow"] += 1
            self._pending.append(f)
        self._place()

    def _place(self) -> None:
        newest = self.history.newest_s
        while self._pending:
            f = self._pending[0]
            if f.positions_m is not None:
                self._pending.popleft()
                self._keep(f.t_s, f.positions_m, f.values)
                continue
            tp = f.t_s - self.cfg.latency_s
            if newest is None or tp > newest:
                if newest is not None and tp > newest + FUTURE_LIMIT_S:
                    self._pending.popleft()
                    self.counters["future"] += 1
                    continue
                break  # wait for the telemetry to catch up with the reading
            self._pending.popleft()
            p = self.history.interpolate(tp)
            if p is None:
                self.counters["before_history"] += 1
                continue
            self._keep(f.t_s, p[:2] + f.offsets_m, f.values)

    def _keep(self, t_s: float, pos: np.ndarray, values: np.ndarray) -> None:
        if len(self._placed) == self._placed.maxlen:
            self.counters["batch_overflow"] += 1
        self._placed.append((t_s, np.asarray(pos, float).reshape(-1, 2), np.asarray(values, float)))
        self.counters["placed"] += len(values)

    # ------------------------------------------------------------------ outputs
    def take(self, fallback_pos_m: np.ndarray) -> Readings | None:
        """The readings for one D²OC step (None: none arrived since the last step)."""
        if self.adapter.placement == "nearest":
            f, self._newest_frame = self._newest_frame, None
            if f is None:
                return None
            p = self.history.nearest(f.t_s - self.cfg.latency_s)
            p = np.asarray(fallback_pos_m, float) if p is None else p
            self.counters["placed"] += len(f.values)
            return Readings(positions_m=p[:2] + f.offsets_m, values=f.values)
        if not self._placed:
            return None
        items = list(self._placed)
        self._placed.clear()
        return Readings(positions_m=np.concatenate([p for _, p, _ in items]),
                        values=np.concatenate([v for _, _, v in items]))

    def clock_restarted(self) -> None:
        """The vehicle's clock began again (a reboot): silence counts from the next poll."""
        self.last_arrival_s = None
        self._t_first = None

    def silent_s(self, vehicle_time_s: float) -> float:
        """Vehicle time since the last reading arrived (since the first poll if none ever did)."""
        ref = self.last_arrival_s if self.last_arrival_s is not None else self._t_first
        if ref is None or vehicle_time_s < 0:
            return 0.0
        return max(0.0, vehicle_time_s - ref)

    @property
    def bad_lines(self) -> dict[str, int]:
        bad = getattr(self.adapter, "bad", None)
        return dict(bad.counts) if bad is not None else {}

    def summary(self) -> dict:
        out = {"kind": self.adapter.kind, "url": self.cfg.url, "latency_s": self.cfg.latency_s,
               "time_base": self.cfg.time_base, **self.counters, "bad_lines": self.bad_lines}
        off = getattr(self.adapter, "clock_offset_s", None)
        if off is not None:
            out["clock_offset_s"] = off
        return out

    def close(self) -> None:
        try:
            self.adapter.close()
        except OSError as exc:
            log.warning("agent %d: closing sensor %s: %s", self.sysid, self.cfg.url, exc)
