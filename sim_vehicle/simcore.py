"""The pure simulation core: N vehicle endpoints + the world's physics on one fixed-step clock.

No sockets and no wall clock: ``step()`` advances sim time by one physics tick. The server
drives it in real time (x speedup); tests drive it directly (virtual time). For lockstep
(docs/SIM_VEHICLE.md) ``step_period()`` runs one period of ticks and queues each vehicle's
end-of-period marker, and ``handle_inbox()`` applies the messages that arrived meanwhile at the
period end, in arrival order, so every driver (UDP server, in-memory harness) gives the same bytes.

Random streams: vehicle index i draws its sensor noise from ``default_rng([seed, 1, i])`` and its
position-estimate noise from ``default_rng([seed, 2, i])`` (the layout experiments/harness.py
uses for the sensor).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sim_vehicle.world import FootprintSensor, QuadParams, SensorConfig, initial_state, step_quad
from sim_vehicle.world.field import Field

from .ardupilot import ArduVehicle
from .common import Out
from .config import VehicleConfig
from .endpoint import VehicleEndpoint
from .lockstep import marker_ms, ticks_per_period
from .px4 import Px4Vehicle

log = logging.getLogger(__name__)

MARKER_LINKS = ("api", "tcp")
"""Links that carry the lockstep end-of-period marker (the agent's links; not the GCS link)."""


def sensor_rng(seed: int, index: int) -> np.random.Generator:
    """Sensor-noise stream of vehicle ``index`` (shared with experiments/harness.py)."""
    return np.random.default_rng([seed, 1, index])


def estimate_rng(seed: int, index: int) -> np.random.Generator:
    """Position-estimate-noise stream of vehicle ``index``."""
    return np.random.default_rng([seed, 2, index])


@dataclass(frozen=True)
class SimConfig:
    """World-level settings of one simulation."""

    physics_rate_hz: float = 50.0
    """Fixed physics/state-machine rate (Hz of sim time)."""
    wind_m_s: tuple[float, float] = (0.0, 0.0)
    """Steady wind (east, north) in m/s."""
    quad: QuadParams = QuadParams()
    """Quadrotor limits and gains (world.quadrotor)."""
    sensor: SensorConfig = SensorConfig()
    """Footprint sensor model (world.sensor)."""
    seed: int = 0
    """Seed of every random stream (sensor noise, position-estimate noise)."""
    autopilot: str = "px4"
    """Personality: 'px4' or 'ardupilot'."""


class SimCore:
    """N vehicles sharing one field and one clock."""

    def __init__(self, cfg: SimConfig, field: Field, vehicle_cfgs: list[VehicleConfig]):
        from sim_vehicle.world import quadrotor_loops
        quadrotor_loops.warm()  # load the compiled physics now (~0.4 s), not in the first tick
        self.cfg = cfg
        self.field = field
        self.dt_s = 1.0 / cfg.physics_rate_hz
        self.now_s = 0.0
        self.ticks = 0
        self.sensor = FootprintSensor(cfg.sensor)
        self.vehicles: list[VehicleEndpoint] = []
        for i, vc in enumerate(vehicle_cfgs):
            self.vehicles.append(self._make_vehicle(vc, self._sensor_fn(sensor_rng(cfg.seed, i)),
                                                    estimate_rng(cfg.seed, i)))
        starts = np.array([vc.start_pos_m for vc in vehicle_cfgs], dtype=float).reshape(-1, 2)
        self.state = initial_state(starts)
        self.wind = np.asarray(cfg.wind_m_s, dtype=float)
        for v in self.vehicles:
            v.after_step(0.0, v.truth_pos, v.truth_vel, v.truth_tilt, 0.0)

    def _make_vehicle(self, vc: VehicleConfig, sensor_fn, rng) -> VehicleEndpoint:
        if self.cfg.autopilot == "px4":
            return Px4Vehicle(vc, sensor_fn, rng)
        if self.cfg.autopilot == "ardupilot":
            return ArduVehicle(vc, sensor_fn, rng)
        raise ValueError(f"unknown autopilot {self.cfg.autopilot!r}")

    def _sensor_fn(self, rng: np.random.Generator):
        sensor, field = self.sensor, self.field

        def read(true_pos_m: np.ndarray):
            return sensor.read(true_pos_m[:2], field, rng)
        return read

    def step(self) -> None:
        """Advance every vehicle by one physics tick."""
        n = len(self.vehicles)
        cmd = np.zeros((n, 3))
        airborne = np.zeros(n, dtype=bool)
        for i, v in enumerate(self.vehicles):
            try:
                cmd[i], airborne[i] = v.control(self.now_s)
            except Exception:  # a bug in one vehicle must not stop the others (logged, counted)
                self._fault(v, "control")
                cmd[i], airborne[i] = 0.0, v.truth_pos[2] > 0.02
        self.state = step_quad(self.state, cmd, self.cfg.quad, self.dt_s, self.wind, airborne)
        self.ticks += 1
        self.now_s = self.ticks * self.dt_s
        s = self.state
        for i, v in enumerate(self.vehicles):
            try:
                v.after_step(self.now_s, s.pos_m[i], s.vel_m_s[i], s.tilt_rad[i], self.dt_s)
            except Exception:
                self._fault(v, "after_step")

    def _fault(self, v: VehicleEndpoint, where: str) -> None:
        v.counters["faults"] = v.counters.get("faults", 0) + 1
        if v.counters["faults"] <= 3 or v.counters["faults"] % 1000 == 0:
            log.exception("vehicle sysid %d: error in %s (%d so far)", v.sysid, where, v.counters["faults"])

    def run_for(self, duration_s: float) -> None:
        """Advance by ``duration_s`` (rounded to whole ticks) — for tests and offline use."""
        for _ in range(int(round(duration_s / self.dt_s))):
            self.step()

    def period_ticks(self, period_s: float) -> int:
        """``period_s`` in physics ticks (ConfigError unless a whole number >= 1)."""
        return ticks_per_period(period_s, self.dt_s)

    def step_period(self, period_s: float) -> int:
        """Run one lockstep period (``period_s`` of sim time, whole ticks), then queue every
        vehicle's end-of-period marker as its last outgoing message; return the marker's
        time_boot_ms (T_k in ms). Everything the period produced stays queued before the marker.
        """
        for _ in range(self.period_ticks(period_s)):
            self.step()
        return self.queue_markers()

    def queue_markers(self) -> int:
        """Queue the end-of-period marker ``SYSTEM_TIME{time_unix_usec, time_boot_ms: now}`` on
        every vehicle's API link (and TCP link if it has one); return its time_boot_ms. The
        server also calls this for the T = 0 marker and for re-sends.

        A streamed SYSTEM_TIME of the same instant still queued for those links is dropped in
        favour of the marker (same content, later place): on the agent's link the marker is the
        only SYSTEM_TIME carrying T_k, and nothing of the period follows it.
        """
        ms = marker_ms(self.now_s)
        for v in self.vehicles:
            v.outbox[:] = [o for o in v.outbox if not (o.link in MARKER_LINKS and o.msg.get_type() == "SYSTEM_TIME"
                                                       and o.msg.time_boot_ms in (ms, v.time_boot_ms()))]
            msg = v.enc.system_time_encode(int((v.cfg.epoch_unix_s + self.now_s) * 1e6), ms)
            for link in MARKER_LINKS:
                if link in v.link_names:
                    v.send(msg, link)
        return ms

    def handle_inbox(self, index: int, items) -> int:
        """Handle ``(link, msg)`` pairs that arrived for vehicle ``index``, in order, at the
        current sim time (the lockstep rule: what arrived while the clock stood at T_k acts at
        T_k, before period k+1). A failing message is logged and skipped. Returns the count."""
        v = self.vehicles[index]
        n = 0
        for link, msg in items:
            try:
                v.handle(msg, link, self.now_s)
            except Exception:  # a bug on one message must not kill the vehicle
                log.exception("vehicle %d: error handling %s", index, msg.get_type())
            n += 1
        return n

    def take_outgoing(self) -> list[tuple[int, Out]]:
        out = []
        for i, v in enumerate(self.vehicles):
            out.extend((i, o) for o in v.take())
        return out
