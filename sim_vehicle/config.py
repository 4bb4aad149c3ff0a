"""Typed, frozen configuration of the simulator: one root (ServerConfig) per process."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

from .errors import ConfigError
from .geo import GeoOrigin

SPEEDUP_MAX = 1000.0
"""Highest speedup (sim time / wall time) the real-time clock accepts."""


def check_speedup(speedup: float) -> float:
    """The one rule for the clock's speedup: a finite number in (0, SPEEDUP_MAX].

    ``ServerConfig`` applies it where the setting is defined; ``python -m sim_vehicle`` and the
    launcher (``python -m groundstation mission``) call it for their ``--speedup`` flag, so a
    value is refused by all of them or by none. Raises ConfigError naming the flag.
    """
    if not (isinstance(speedup, numbers.Real) and math.isfinite(speedup) and 0.0 < speedup <= SPEEDUP_MAX):
        raise ConfigError(f"--speedup must be a number in (0, {SPEEDUP_MAX:g}], got {speedup!r}")
    return float(speedup)

# Default telemetry rates (Hz of sim time) per link; 0 = off until requested.
PX4_API_RATES_HZ: dict[str, float] = {
    "SYS_STATUS": 1.0, "BATTERY_STATUS": 1.0, "GPS_RAW_INT": 2.0, "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0, "ATTITUDE": 10.0, "ATTITUDE_QUATERNION": 0.0,
    "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.2, "SYSTEM_TIME": 1.0, "VFR_HUD": 2.0,
}
PX4_GCS_RATES_HZ: dict[str, float] = {
    "SYS_STATUS": 1.0, "BATTERY_STATUS": 0.5, "GPS_RAW_INT": 1.0, "GLOBAL_POSITION_INT": 4.0,
    "LOCAL_POSITION_NED": 2.0, "ATTITUDE": 2.0, "ATTITUDE_QUATERNION": 0.0,
    "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.2, "SYSTEM_TIME": 1.0, "VFR_HUD": 1.0,
}


@dataclass(frozen=True)
class PortConfig:
    """UDP port families (PX4 SITL convention); vehicle i uses base + i (GCS out is shared)."""

    host: str = "127.0.0.1"
    """Host the vehicles bind to and send to."""
    api_out_base: int = 14540
    """API link: vehicle i sends to api_out_base + i (MAVSDK/onboard listen there)."""
    api_in_base: int = 14580
    """API link: vehicle i listens on api_in_base + i."""
    gcs_out: int = 14550
    """GCS link: every vehicle sends to this one port (tell them apart by sysid)."""
    gcs_in_base: int = 18570
    """GCS link: vehicle i listens on gcs_in_base + i."""
    tcp_base: int = 0
    """ArduPilot only: vehicle i also serves a TCP link on tcp_base + 10 i (0 = off; SITL uses 5760)."""

    def api_out(self, i: int) -> int:
        return self.api_out_base + i

    def api_in(self, i: int) -> int:
        return self.api_in_base + i

    def gcs_in(self, i: int) -> int:
        return self.gcs_in_base + i

    def tcp(self, i: int) -> int:
        return self.tcp_base + 10 * i


@dataclass(frozen=True)
class VehicleConfig:
    """Everything one simulated vehicle's endpoint needs to know."""

    sysid: int
    """MAVLink system id (vehicle index + 1)."""
    start_pos_m: tuple[float, float]
    """Start (and home) position in the field frame, x east / y north (m)."""
    fence_extent_m: tuple[float, float, float, float]
    """Geofence (xmin, xmax, ymin, ymax) in the field frame (m): the field's extent."""
    origin: GeoOrigin = GeoOrigin(47.397742, 8.545594, 488.0)
    """Geodetic position of the field frame's origin."""
    uid: int = 0
    """64-bit unique id reported in AUTOPILOT_VERSION."""
    battery_capacity_mah: float = 8000.0
    """Battery capacity (mAh)."""
    sense_dt_s: float = 0.2
    """Gas-sensor frame period (s of sim time); also the SIM_GAS_DT parameter default."""
    sensor_radius_m: float = 10.0
    """Footprint radius reported in GAS_FOOTPRINT (m)."""
    gps_noise_m: float = 0.0
    """Std of the (slowly varying) position-estimate error added to reported positions (m)."""
    gps_noise_tau_s: float = 10.0
    """Correlation time of the position-estimate error (s)."""
    max_speed_m_s: float = 5.0
    """Horizontal speed limit (m/s): MPC_XY_VEL_MAX default."""
    api_rates_hz: dict[str, float] = field(default_factory=lambda: dict(PX4_API_RATES_HZ))
    """Default stream rates on the API link (Hz of sim time)."""
    gcs_rates_hz: dict[str, float] = field(default_factory=lambda: dict(PX4_GCS_RATES_HZ))
    """Default stream rates on the GCS link (Hz of sim time)."""
    sensor_on_gcs: bool = False
    """Also stream GAS_FOOTPRINT on the GCS link."""
    tcp_link: bool = False
    """ArduPilot only: the vehicle has a third link, 'tcp' (streams on request like the others)."""
    ekf_wait_s: float = 2.0
    """ArduPilot only: sim time before the EKF uses GPS and arming is allowed (s)."""
    epoch_unix_s: float = 1.7e9
    """Unix time corresponding to sim time 0 (SYSTEM_TIME.time_unix_usec)."""
    ekf_origin_m: tuple[float, float] | None = None
    """Where this vehicle's EKF origin lies on the ground, x east / y north in the field frame (m):
    its LOCAL_POSITION_NED is about it (sim_vehicle.geo.EkfFrame). None: the field origin, shared
    by every vehicle, and the local frame is the field frame (``--ekf-origin shared``)."""

    def __post_init__(self) -> None:
        o = self.ekf_origin_m
        if o is not None and not (len(o) == 2 and all(isinstance(v, numbers.Real) and math.isfinite(v)
                                                      and abs(v) <= 100_000.0 for v in o)):
            raise ConfigError(f"ekf_origin_m must be two finite numbers within 100 km, got {o!r}")
