"""Build telemetry messages from an endpoint's state, and schedule streams per link (sim time)."""

from __future__ import annotations

import functools
import math
import operator
from typing import Any, Callable, Protocol

import numpy as np

from comms.mavlink.enums import (MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_LANDING,
                                 MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_TAKEOFF,
                                 MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED,
                                 MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_STANDBY,
                                 MAV_TYPE_QUADROTOR)

from .common import mavlink
from .config import VehicleConfig
from .flight import Battery
from .geo import EkfFrame

# MAV_SYS_STATUS_SENSOR bits the simulated autopilot reports present, enabled and healthy
SENSOR_BITS = functools.reduce(operator.or_, (getattr(mavlink, f"MAV_SYS_STATUS_{name}") for name in (
    "SENSOR_3D_GYRO", "SENSOR_3D_ACCEL", "SENSOR_3D_MAG", "SENSOR_ABSOLUTE_PRESSURE", "SENSOR_GPS",
    "SENSOR_ANGULAR_RATE_CONTROL", "SENSOR_ATTITUDE_STABILIZATION", "SENSOR_YAW_POSITION",
    "SENSOR_Z_ALTITUDE_CONTROL", "SENSOR_XY_POSITION_CONTROL", "SENSOR_MOTOR_OUTPUTS", "AHRS",
    "SENSOR_BATTERY")))
SENSOR_PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK
LANDED_ON_GROUND, LANDED_IN_AIR = MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF, LANDED_LANDING = MAV_LANDED_STATE_TAKEOFF, MAV_LANDED_STATE_LANDING
MAV_VERSION = 3  # HEARTBEAT mavlink_version


class TelemetrySource(Protocol):
    """What the builders read from a vehicle (``VehicleEndpoint`` provides it)."""

    cfg: VehicleConfig
    enc: Any
    """The vehicle's pymavlink encoder (its sysid, component 1)."""
    armed: bool
    failsafe_critical: bool
    autopilot_type: int
    battery: Battery
    now_s: float
    yaw_rad: float
    yaw_rate_rad_s: float
    truth_tilt: np.ndarray
    home_m: tuple[float, float]
    ekf: EkfFrame
    """The vehicle's local frame about its EKF origin (what LOCAL_POSITION_NED is about)."""

    @property
    def est_pos(self) -> np.ndarray: ...
    @property
    def est_vel(self) -> np.ndarray: ...
    def custom_mode(self) -> int: ...
    def prearm_ok(self) -> bool: ...
    def fence_sensor_bits(self) -> tuple[int, int, int]: ...
    def geodetic(self) -> tuple[float, float, float]: ...
    def time_boot_ms(self) -> int: ...
    def landed_state(self) -> int: ...
    def origin_ready(self) -> bool: ...


def _wrap_2pi(a: float) -> float:
    return a % (2 * math.pi)


def build_heartbeat(ep: TelemetrySource):
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if ep.armed else 0)
    if ep.failsafe_critical:
        status = MAV_STATE_CRITICAL
    else:
        status = MAV_STATE_ACTIVE if ep.armed else MAV_STATE_STANDBY
    return ep.enc.heartbeat_encode(MAV_TYPE_QUADROTOR, ep.autopilot_type, base, ep.custom_mode(),
                                   status, MAV_VERSION)


def build_sys_status(ep: TelemetrySource):
    health = SENSOR_BITS | (SENSOR_PREARM_CHECK if ep.prearm_ok() else 0)
    present = SENSOR_BITS | SENSOR_PREARM_CHECK
    fence_present, fence_enabled, fence_healthy = ep.fence_sensor_bits()  # MAV_SYS_STATUS_GEOFENCE
    bat = ep.battery
    return ep.enc.sys_status_encode(
        present | fence_present, present | fence_enabled, health | fence_healthy, 200, int(bat.voltage_v * 1000), int(bat.current_a * 100),
        int(round(bat.remaining * 100)), 0, 0, 0, 0, 0, 0)


def build_battery_status(ep: TelemetrySource):
    bat = ep.battery
    cells = [65535] * 10
    for k in range(min(10, bat.n_cells)):
        cells[k] = int(bat.voltage_v / bat.n_cells * 1000)
    charge_state = {0: 1, 1: 2, 2: 3, 3: 4}[bat.warning_level]
    time_left = int(bat.time_remaining_s()) if math.isfinite(bat.time_remaining_s()) else 0
    return ep.enc.battery_status_encode(
        0, 0, 1, 32767, cells, int(bat.current_a * 100), int(bat.used_mah), -1,
        int(round(bat.remaining * 100)), time_left, charge_state)


def build_gps_raw_int(ep: TelemetrySource):
    lat, lon, alt = ep.geodetic()
    vel = ep.est_vel
    gs = math.hypot(vel[0], vel[1])
    cog = int(math.degrees(math.atan2(vel[0], vel[1])) % 360 * 100) if gs > 0.2 else 65535
    return ep.enc.gps_raw_int_encode(
        int(ep.now_s * 1e6), 3, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 80, 120,
        int(gs * 100), cog, 12, int(alt * 1000), 500, 800, 300, 0, 0)


def build_global_position_int(ep: TelemetrySource):
    lat, lon, alt = ep.geodetic()
    v = ep.est_vel
    hdg = int(math.degrees(_wrap_2pi(ep.yaw_rad)) * 100) % 36000
    return ep.enc.global_position_int_encode(
        ep.time_boot_ms(), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
        int(ep.est_pos[2] * 1000), int(v[1] * 100), int(v[0] * 100), int(-v[2] * 100), hdg)


def build_local_position_ned(ep: TelemetrySource):
    p, v = ep.ekf.local_pos(ep.est_pos), ep.ekf.local_vel(ep.est_vel, ep.est_pos)
    return ep.enc.local_position_ned_encode(
        ep.time_boot_ms(), float(p[1]), float(p[0]), float(-p[2]), float(v[1]), float(v[0]), float(-v[2]))


def _roll_pitch(ep: TelemetrySource) -> tuple[float, float]:
    te, tn = float(ep.truth_tilt[0]), float(ep.truth_tilt[1])
    c, s = math.cos(ep.yaw_rad), math.sin(ep.yaw_rad)
    pitch = -(tn * c + te * s)  # nose down to accelerate forward
    roll = te * c - tn * s
    return roll, pitch


def build_attitude(ep: TelemetrySource):
    roll, pitch = _roll_pitch(ep)
    yaw = math.atan2(math.sin(ep.yaw_rad), math.cos(ep.yaw_rad))
    return ep.enc.attitude_encode(ep.time_boot_ms(), roll, pitch, yaw, 0.0, 0.0, ep.yaw_rate_rad_s)


def build_attitude_quaternion(ep: TelemetrySource):
    roll, pitch = _roll_pitch(ep)
    yaw = ep.yaw_rad
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    return ep.enc.attitude_quaternion_encode(ep.time_boot_ms(), *q, 0.0, 0.0, ep.yaw_rate_rad_s,
                                             [0.0, 0.0, 0.0, 0.0])


def build_extended_sys_state(ep: TelemetrySource):
    return ep.enc.extended_sys_state_encode(0, ep.landed_state())


def build_home_position(ep: TelemetrySource):
    hx, hy = ep.home_m
    lat, lon, alt = ep.cfg.origin.to_geodetic(hx, hy, 0.0)
    le, ln, lu = (float(v) for v in ep.ekf.local_pos([hx, hy, 0.0]))  # x, y, z about the EKF origin
    return ep.enc.home_position_encode(
        round(lat * 1e7), round(lon * 1e7), round(alt * 1000), ln, le, -lu,
        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(ep.now_s * 1e6))


def build_gps_global_origin(ep: TelemetrySource):
    """The EKF origin (None until the vehicle's EKF has one: ArduPilot sets it once it uses GPS)."""
    if not ep.origin_ready():
        return None
    o = ep.ekf.origin  # already quantized: exactly what the local frame is about
    return ep.enc.gps_global_origin_encode(round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
                                           round(o.alt_m * 1000), int(ep.now_s * 1e6))


def build_system_time(ep: TelemetrySource):
    return ep.enc.system_time_encode(int((ep.cfg.epoch_unix_s + ep.now_s) * 1e6), ep.time_boot_ms())


def build_vfr_hud(ep: TelemetrySource):
    v = ep.est_vel
    gs = math.hypot(v[0], v[1])
    hdg = int(math.degrees(_wrap_2pi(ep.yaw_rad))) % 360
    throttle = 50 if ep.armed and ep.est_pos[2] > 0.05 else 0
    return ep.enc.vfr_hud_encode(gs, gs, hdg, throttle, float(ep.geodetic()[2]), float(v[2]))


BUILDERS: dict[str, Callable] = {
    "HEARTBEAT": build_heartbeat,
    "SYS_STATUS": build_sys_status,
    "BATTERY_STATUS": build_battery_status,
    "GPS_RAW_INT": build_gps_raw_int,
    "GLOBAL_POSITION_INT": build_global_position_int,
    "LOCAL_POSITION_NED": build_local_position_ned,
    "ATTITUDE": build_attitude,
    "ATTITUDE_QUATERNION": build_attitude_quaternion,
    "EXTENDED_SYS_STATE": build_extended_sys_state,
    "HOME_POSITION": build_home_position,
    "GPS_GLOBAL_ORIGIN": build_gps_global_origin,
    "SYSTEM_TIME": build_system_time,
    "VFR_HUD": build_vfr_hud,
}


GAS_FOOTPRINT_STREAM = "GAS_FOOTPRINT"
# message-id -> telemetry stream name (for SET_MESSAGE_INTERVAL / REQUEST_MESSAGE)
STREAM_IDS = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): name for name in BUILDERS}
STREAM_IDS[mavlink.MAVLINK_MSG_ID_GAS_FOOTPRINT] = GAS_FOOTPRINT_STREAM


class StreamSchedule:
    """Per-link message intervals in sim time (SET_MESSAGE_INTERVAL applies to one link)."""

    def __init__(self, defaults_hz: dict[str, float], now_s: float = 0.0):
        self.defaults_hz = dict(defaults_hz)
        self.interval_s: dict[str, float] = {}
        self.next_due_s: dict[str, float] = {}
        self.earliest_s = math.inf
        for name, hz in defaults_hz.items():
            self.set_rate(name, hz, now_s)

    def set_rate(self, name: str, hz: float, now_s: float) -> None:
        if hz <= 0 or not math.isfinite(hz):
            self.interval_s.pop(name, None)
            self.next_due_s.pop(name, None)
        else:
            self.interval_s[name] = 1.0 / hz
            self.next_due_s[name] = now_s
        self.earliest_s = min(self.next_due_s.values(), default=math.inf)

    def set_interval_us(self, name: str, interval_us: float, now_s: float) -> None:
        """MAVLink semantics: -1 disable, 0 default rate, > 0 interval in microseconds."""
        if interval_us == 0:
            self.set_rate(name, self.defaults_hz.get(name, 0.0), now_s)
        elif interval_us < 0:
            self.set_rate(name, 0.0, now_s)
        else:
            self.set_rate(name, 1e6 / interval_us, now_s)

    def interval_us(self, name: str) -> int:
        iv = self.interval_s.get(name)
        return -1 if iv is None else int(iv * 1e6)

    def due(self, now_s: float) -> list[str]:
        eps = 1e-9
        if now_s + eps < self.earliest_s:
            return []
        out = []
        for name, t in self.next_due_s.items():
            if now_s + eps >= t:
                out.append(name)
                iv = self.interval_s[name]
                t += iv
                if t < now_s - iv:  # fell far behind (e.g. after a link outage): no burst
                    t = now_s + iv
                self.next_due_s[name] = t
        self.earliest_s = min(self.next_due_s.values(), default=math.inf)
        return out


def estimate_noise_step(err: np.ndarray, std_m: float, tau_s: float, dt_s: float,
                        rng: np.random.Generator) -> np.ndarray:
    """One step of a first-order Gauss-Markov position error with stationary std ``std_m``."""
    if std_m <= 0:
        return err
    a = math.exp(-dt_s / tau_s)
    return a * err + std_m * math.sqrt(1 - a * a) * rng.standard_normal(3) * np.array([1.0, 1.0, 0.5])
