"""A real parameter table for each personality, with typed values, ranges and wire encodings.

PX4 sends INT32 parameters *bytewise* (the int32 bits reinterpreted as the float32 field, as
announced by MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them to float.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from .errors import ParamError

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter's definition."""

    name: str
    """Parameter id (<= 16 characters)."""
    default: float
    """Default value (integers for INT32 parameters)."""
    is_int: bool
    """True for MAV_PARAM_TYPE_INT32, False for REAL32."""
    min_value: float
    """Smallest accepted value."""
    max_value: float
    """Largest accepted value."""
    doc: str
    """What the parameter does in this simulator (with units)."""


def _f(name, default, lo, hi, doc):
    return ParamSpec(name, float(default), False, float(lo), float(hi), doc)


def _i(name, default, lo, hi, doc):
    return ParamSpec(name, int(default), True, int(lo), int(hi), doc)


def px4_param_specs(sysid: int, battery_capacity_mah: float, sense_dt_s: float,
                    max_speed_m_s: float) -> list[ParamSpec]:
    """PX4 parameters the simulator honours (names and meanings as in PX4)."""
    return [
        _i("MAV_SYS_ID", sysid, 1, 250, "MAVLink system id (informational; takes effect on restart)"),
        _i("MAV_COMP_ID", 1, 1, 250, "MAVLink component id of the autopilot"),
        _i("MAV_TYPE", 2, 0, 40, "MAV_TYPE reported in HEARTBEAT (2 = quadrotor)"),
        _i("SYS_AUTOSTART", 10016, 0, 9999999, "Airframe id (informational)"),
        _i("SYS_HITL", 0, 0, 2, "HITL mode (informational, always 0)"),
        _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 120.0, "Takeoff altitude above home when NAV_TAKEOFF has no altitude (m)"),
        _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "Offboard setpoint timeout before the failsafe (s)"),
        _i("COM_OBL_RC_ACT", 5, 0, 7, "Offboard-loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
        _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "Auto-disarm delay after landing (s, <= 0 disables)"),
        _f("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "Auto-disarm if armed but not taking off (s, <= 0 disables)"),
        _i("COM_LOW_BAT_ACT", 3, 0, 3, "Battery failsafe: 0 warning, 1 Return at critical, 2 Land at critical, 3 Return at critical / Land at emergency"),
        _f("COM_DL_LOSS_T", 10.0, 5.0, 300.0, "GCS data-link loss timeout (s, informational)"),
        _i("NAV_DLL_ACT", 0, 0, 6, "GCS data-link loss action (0 disabled; not simulated)"),
        _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "Low battery warning threshold (fraction remaining)"),
        _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "Critical battery threshold (fraction remaining)"),
        _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "Emergency battery threshold (fraction remaining)"),
        _f("BAT1_CAPACITY", battery_capacity_mah, 100.0, 100000.0, "Battery capacity (mAh)"),
        _i("BAT1_N_CELLS", 4, 1, 14, "Battery cells in series"),
        _f("BAT1_V_CHARGED", 4.05, 3.0, 4.5, "Cell voltage when full (V)"),
        _f("BAT1_V_EMPTY", 3.5, 2.5, 4.0, "Cell voltage when empty (V)"),
        _f("SIM_BAT_HOVER_A", 16.0, 0.0, 200.0, "Simulated current while flying (A)"),
        _f("SIM_BAT_IDLE_A", 0.5, 0.0, 50.0, "Simulated current while on the ground (A)"),
        _f("MPC_XY_VEL_MAX", max_speed_m_s, 0.0, 20.0, "Horizontal speed limit in all modes (m/s)"),
        _f("MPC_XY_CRUISE", min(5.0, max_speed_m_s), 0.0, 20.0, "Horizontal speed of RTL and repositioning (m/s)"),
        _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "Climb speed limit (m/s)"),
        _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "Descent speed limit (m/s)"),
        _f("MPC_TKO_SPEED", 1.5, 0.5, 5.0, "Takeoff climb speed (m/s)"),
        _f("MPC_LAND_SPEED", 0.7, 0.3, 4.0, "Final landing descent speed (m/s)"),
        _f("MPC_YAWRAUTO_MAX", 45.0, 5.0, 360.0, "Yaw rate limit (deg/s)"),
        _f("RTL_RETURN_ALT", 30.0, 0.0, 150.0, "RTL climbs to at least this altitude above home (m)"),
        _i("GF_ACTION", 2, 0, 5, "Geofence action (field extent and uploaded polygon): 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land"),
        _i("GF_PREDICT", 1, 0, 1, "Trigger the geofence action when the predicted stopping point is outside the uploaded polygon"),
        _f("GF_MAX_VER_DIST", 120.0, 0.0, 1000.0, "Maximum altitude above home (m, 0 disables)"),
        _f("SIM_GAS_DT", sense_dt_s, 0.01, 10.0, "Gas-sensor frame period (s of sim time)"),
    ]


def ardupilot_param_specs(sysid: int, battery_capacity_mah: float, sense_dt_s: float,
                          max_speed_m_s: float, ekf_wait_s: float) -> list[ParamSpec]:
    """ArduPilot Copter parameters the simulator honours (units as in ArduPilot)."""
    return [
        _i("SYSID_THISMAV", sysid, 1, 255, "MAVLink system id (informational)"),
        _i("FRAME_CLASS", 1, 0, 20, "Frame class (1 = quad)"),
        _f("GUID_TIMEOUT", 3.0, 0.1, 5.0, "GUIDED: stop after this long without setpoints (s)"),
        _f("WPNAV_SPEED", 100.0 * min(5.0, max_speed_m_s), 20.0, 2000.0, "Horizontal speed of RTL/LAND repositioning (cm/s)"),
        _f("WPNAV_SPEED_UP", 250.0, 10.0, 1000.0, "Climb speed (cm/s)"),
        _f("WPNAV_SPEED_DN", 150.0, 10.0, 500.0, "Descent speed (cm/s)"),
        _f("LAND_SPEED", 50.0, 30.0, 200.0, "Final landing descent speed (cm/s)"),
        _f("RTL_ALT", 3000.0, 0.0, 8000.0, "RTL altitude above home (cm)"),
        _f("PILOT_TKOFF_ALT", 250.0, 0.0, 1000.0, "Takeoff altitude when NAV_TAKEOFF has none (cm)"),
        _f("DISARM_DELAY", 10.0, 0.0, 127.0, "Auto-disarm delay on the ground (s)"),
        _f("ANGLE_MAX", 1000.0, 1000.0, 8000.0, "Maximum lean angle (cdeg, informational)"),
        _i("FENCE_ENABLE", 1, 0, 1, "Geofence enabled (the field extent, and the uploaded polygon when FENCE_TYPE has bit 4)"),
        _i("FENCE_TYPE", 7, 0, 15, "Fence types (bitmask): 1 max altitude (informational here), 2 circle (informational here), 4 polygon (the uploaded MISSION_TYPE_FENCE polygon), 8 min altitude (informational)"),
        _i("FENCE_ACTION", 4, 0, 7, "Fence action: 0 report, 1 RTL/Land, 2 Land, 3 SmartRTL, 4 Brake/Land"),
        _f("FENCE_MARGIN", 2.0, 1.0, 10.0, "Avoidance stops the vehicle this far inside the polygon fence (m)"),
        _i("AVOID_ENABLE", 3, 0, 7, "Avoidance sources (bitmask): 1 fence (GUIDED velocity is capped to stop FENCE_MARGIN inside the polygon), 2 proximity (informational)"),
        _f("BATT_CAPACITY", battery_capacity_mah, 100.0, 100000.0, "Battery capacity (mAh)"),
        _f("BATT_LOW_MAH", 0.15 * battery_capacity_mah, 0.0, 100000.0, "Low battery failsafe remaining capacity (mAh)"),
        _i("BATT_FS_LOW_ACT", 2, 0, 5, "Low battery action: 0 none, 1 Land, 2 RTL"),
        _f("SIM_BAT_HOVER_A", 16.0, 0.0, 200.0, "Simulated current while flying (A)"),
        _f("SIM_BAT_IDLE_A", 0.5, 0.0, 50.0, "Simulated current while on the ground (A)"),
        _f("SIM_EKF_WAIT", ekf_wait_s, 0.0, 120.0, "Sim time until the EKF uses GPS and arming is allowed (s)"),
        _f("SIM_GAS_DT", sense_dt_s, 0.01, 10.0, "Gas-sensor frame period (s of sim time)"),
    ]


class ParamTable:
    """Ordered, typed parameter values; ``set`` validates and never corrupts the table."""

    def __init__(self, specs: list[ParamSpec], bytewise_ints: bool):
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values: dict[str, float] = {s.name: s.default for s in specs}
        self.bytewise_ints = bytewise_ints

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def names(self) -> list[str]:
        return list(self._order)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index_of(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def set(self, name: str, value: float) -> float:
        """Set a (decoded) value; raises ParamError naming the parameter if invalid."""
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: value {value} is not finite")
        if spec.is_int:
            if value != int(value):
                raise ParamError(f"{name}: {value} is not an integer")
            value = int(value)
        if not (spec.min_value <= value <= spec.max_value):
            raise ParamError(f"{name}: {value} outside [{spec.min_value:g}, {spec.max_value:g}]")
        self._values[name] = value
        return value

    # --- wire encoding ---------------------------------------------------------------------
    def wire_type(self, name: str) -> int:
        return MAV_PARAM_TYPE_INT32 if self._specs[name].is_int else MAV_PARAM_TYPE_REAL32

    def encode(self, name: str) -> float:
        """The float carried in PARAM_VALUE.param_value."""
        v = self._values[name]
        if self._specs[name].is_int and self.bytewise_ints:
            return struct.unpack("<f", struct.pack("<i", int(v)))[0]
        return float(v)

    def decode(self, name: str, wire_value: float, wire_type: int) -> float:
        """The value a PARAM_SET means, given its param_type."""
        if wire_type in (1, 2, 3, 4, 5, 6) and self.bytewise_ints:  # integer types, bytewise
            raw = struct.pack("<f", wire_value)
            if wire_type in (1, 3, 5):
                fmt = {1: "<B3x", 3: "<H2x", 5: "<I"}[wire_type]
            else:
                fmt = {2: "<b3x", 4: "<h2x", 6: "<i"}[wire_type]
            return float(struct.unpack(fmt, raw)[0])
        return float(wire_value)
