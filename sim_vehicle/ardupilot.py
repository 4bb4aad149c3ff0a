"""A small ArduPilot Copter personality (autopilot 3): mode numbers, GUIDED velocity setpoints with
GUID_TIMEOUT, streams only on request per link, arming gated on the (simulated) EKF using GPS.

Transport stays UDP with the PX4 port scheme (see docs/SIM_VEHICLE.md); only the behaviour
differs. Facts from DESIGN.md §5 (measured against a real ArduCopter SITL).
"""

from __future__ import annotations

import math

import numpy as np

from comms.mavlink.enums import (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED,
                                 MAV_RESULT_FAILED, MAV_RESULT_TEMPORARILY_REJECTED,
                                 MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO)

from .common import SensorFn, mavlink
from .config import VehicleConfig
from .endpoint import VehicleEndpoint
from .fence import avoid_velocity
from .modes import FlightMode, ardu_custom_mode, ardu_mode_from_number
from .params import ParamTable, ardupilot_param_specs
from .protocol import MessageHandler

READY_AT_S = 1.0
"""Sim time at which the autopilot says "ArduPilot Ready"."""
# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM_*) -> our stream names
DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("GPS_RAW_INT",),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "BATTERY_STATUS"),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("EXTENDED_SYS_STATE", "HOME_POSITION", "SYSTEM_TIME"),
}
_MODE_NAMES = {
    FlightMode.MANUAL: "STABILIZE", FlightMode.ALTCTL: "ALT_HOLD", FlightMode.POSCTL: "POSHOLD",
    FlightMode.READY: "STABILIZE", FlightMode.TAKEOFF: "GUIDED", FlightMode.HOLD: "LOITER",
    FlightMode.MISSION: "AUTO", FlightMode.RTL: "RTL", FlightMode.LAND: "LAND",
    FlightMode.OFFBOARD: "GUIDED", FlightMode.BRAKE: "BRAKE",
}
_FENCE_ACTIONS = {0: "warn", 1: "rtl", 2: "land", 3: "rtl", 4: "hold", 5: "hold", 6: "land", 7: "hold"}


class ArduMessageHandler(MessageHandler):
    """ArduCopter's answers where they differ from PX4's: REQUEST_DATA_STREAM groups, and a
    LOCAL_NED setpoint ends GUIDED's stop-and-hold."""

    vehicle: "ArduVehicle"

    def _on_set_position_target_local_ned(self, msg, link: str) -> None:
        super()._on_set_position_target_local_ned(msg, link)
        self.vehicle.guided_holding = False

    def _on_request_data_stream(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        v = self.vehicle
        groups = list(DATA_STREAMS) if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for g in groups:
            for name in DATA_STREAMS.get(g, ()):
                v.streams[link].set_rate(name, rate, v.now_s)


class ArduVehicle(VehicleEndpoint):
    """ArduCopter look-alike."""

    autopilot_type = MAV_AUTOPILOT_ARDUPILOTMEGA
    bytewise_params = False
    flight_sw_version = (4 << 24) | (5 << 16) | (7 << 8) | 255
    handler_class = ArduMessageHandler

    def __init__(self, cfg: VehicleConfig, sensor_fn: SensorFn | None, rng: np.random.Generator):
        params = ParamTable(ardupilot_param_specs(cfg.sysid, cfg.battery_capacity_mah, cfg.sense_dt_s,
                                                  cfg.max_speed_m_s, cfg.ekf_wait_s), bytewise_ints=False)
        # a new link gets only heartbeats until it asks; the gas payload streams on the API link
        streams = {"api": {"GAS_FOOTPRINT": 1.0 / cfg.sense_dt_s}, "gcs": {}}
        if cfg.tcp_link:
            streams["tcp"] = {"GAS_FOOTPRINT": 1.0 / cfg.sense_dt_s}
        if cfg.sensor_on_gcs:
            streams["gcs"]["GAS_FOOTPRINT"] = 1.0 / cfg.sense_dt_s
        super().__init__(cfg, params, sensor_fn, rng, streams)
        self.mode = FlightMode.MANUAL
        self.ready = False
        self.ekf_ok = False
        self.guided_holding = False

    # --- personality hooks
    def custom_mode(self) -> int:
        return ardu_custom_mode(self.mode)

    def mode_name(self, mode: FlightMode) -> str:
        return _MODE_NAMES[mode]

    def offboard_timeout_s(self) -> float:
        return self.params["GUID_TIMEOUT"]

    def on_offboard_timeout(self) -> None:
        # GUIDED: stop and hold where it stopped; no mode change
        if not self.guided_holding:
            self.guided_holding = True
            self.hold_target = self.est_pos.copy()
            self.hold_brake = not self.landed

    def control(self, now_s: float):
        if self.mode == FlightMode.OFFBOARD and self.armed and not self.landed and not self.setpoint_fresh(now_s):
            self.on_offboard_timeout()
            self.mode = FlightMode.BRAKE  # borrow the hold behaviour for this one call
            try:
                return super().control(now_s)
            finally:
                self.mode = FlightMode.OFFBOARD
        return super().control(now_s)

    def default_takeoff_alt_m(self) -> float:
        return max(1.0, self.params["PILOT_TKOFF_ALT"] / 100.0)

    def takeoff_done(self) -> None:
        z = self.takeoff_z_m
        self.mode = FlightMode.OFFBOARD  # GUIDED; the custom_mode number does not change
        self.setpoint = None
        self.guided_holding = True
        self.hold_target = self.est_pos.copy()
        self.hold_target[2] = z
        self.hold_brake = False

    def limits(self) -> tuple[float, float, float]:
        return (min(self.cfg.max_speed_m_s, 20.0), self.params["WPNAV_SPEED_UP"] / 100.0,
                self.params["WPNAV_SPEED_DN"] / 100.0)

    def speeds(self) -> dict[str, float]:
        return {"takeoff": self.params["WPNAV_SPEED_UP"] / 100.0, "land": self.params["LAND_SPEED"] / 100.0,
                "cruise": self.params["WPNAV_SPEED"] / 100.0, "rtl_alt": self.params["RTL_ALT"] / 100.0}

    def fence_action(self) -> str:
        if not int(self.params["FENCE_ENABLE"]):
            return "none"
        return _FENCE_ACTIONS.get(int(self.params["FENCE_ACTION"]), "hold")

    def polygon_fence_enabled(self) -> bool:
        return bool(int(self.params["FENCE_ENABLE"])) and bool(int(self.params["FENCE_TYPE"]) & 4)

    def fence_limit_velocity(self, cmd: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """AC_Avoid: in GUIDED (AVOID_ENABLE bit 1) the velocity towards the polygon is capped so
        the vehicle stops FENCE_MARGIN inside it, silently (no breach, no mode change)."""
        poly = self.fence_polygon_m()
        if poly is None or self.mode != FlightMode.OFFBOARD or not int(self.params["AVOID_ENABLE"]) & 1:
            return cmd
        out = np.array(cmd, dtype=float)
        out[:2] = avoid_velocity(poly, pos[:2], out[:2], self.params["FENCE_MARGIN"])
        return out

    def battery_level(self) -> int:
        left_mah = self.battery.capacity_mah - self.battery.used_mah
        return 1 if left_mah <= self.params["BATT_LOW_MAH"] else 0

    def battery_action(self, level: int) -> str:
        act = int(self.params["BATT_FS_LOW_ACT"])
        return {1: "land", 2: "rtl"}.get(act, "warn")

    def prearm_failure(self) -> str | None:
        if not self.ready:
            return "initialising"
        if not self.ekf_ok:
            return "EKF3 waiting for GPS"
        reason = super().prearm_failure()
        if reason:
            return reason
        if self.mode in (FlightMode.RTL, FlightMode.LAND, FlightMode.MISSION):
            return f"Mode not armable ({self.mode_name(self.mode)})"
        return None

    def arm(self, force: bool = False) -> int:
        result = super().arm(force)
        if result == MAV_RESULT_TEMPORARILY_REJECTED:
            return MAV_RESULT_FAILED  # ArduPilot answers FAILED after a "PreArm: ..." text
        return result

    def statustext(self, severity: int, text: str) -> None:
        if text.startswith("Arming denied: "):
            text = "PreArm: " + text[len("Arming denied: "):]
        super().statustext(severity, text)

    def _auto_disarm(self) -> None:
        if not (self.armed and self.landed):
            return
        if self.flown_since_arm and self.mode in (FlightMode.LAND, FlightMode.RTL):
            if self.now_s - self.landed_since_s >= 1.0:
                self.disarm("Disarming: landed")
            return
        since = self.landed_since_s if self.flown_since_arm else self.armed_since_s
        delay = self.params["DISARM_DELAY"]
        if delay > 0 and self.now_s - since >= delay:
            self.disarm("auto disarm")

    def after_step(self, now_s, pos, vel, tilt, dt_s) -> None:
        if not self.ready and now_s >= READY_AT_S:
            self.ready = True
            self.statustext(MAV_SEVERITY_INFO, "ArduPilot Ready")
        if not self.ekf_ok and now_s >= READY_AT_S + self.params["SIM_EKF_WAIT"]:
            self.ekf_ok = True
            self.statustext(MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        super().after_step(now_s, pos, vel, tilt, dt_s)

    # --- modes and commands
    def request_custom_mode(self, number: int, sub: float, link: str) -> int:
        mode = ardu_mode_from_number(number)
        if mode is None:
            self.statustext(MAV_SEVERITY_CRITICAL, f"Mode change to {number} failed: unknown mode")
            return MAV_RESULT_DENIED
        if not self.ready:
            return MAV_RESULT_TEMPORARILY_REJECTED
        if mode == FlightMode.MISSION:
            self.statustext(MAV_SEVERITY_CRITICAL, "Mode change to AUTO failed: no mission")
            return MAV_RESULT_FAILED
        if mode == FlightMode.OFFBOARD:
            self.setpoint = None
            self.guided_holding = True
            self.hold_target = self.est_pos.copy()
            self.hold_brake = not self.landed
        self.set_mode(mode)
        return MAV_RESULT_ACCEPTED

    def set_mode(self, mode: FlightMode, reason: str = "") -> None:
        super().set_mode(mode, reason)
        if mode == FlightMode.OFFBOARD:
            self.guided_holding = not self.setpoint_fresh()

    def handle_command(self, cmd: int, p: list[float], frame: int | None, link: str, src) -> int | None:
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:  # param1 bit 0 custom, param2 mode number
            if not (math.isfinite(p[0]) and int(p[0]) & 1 and math.isfinite(p[1])):
                return MAV_RESULT_DENIED
            return self.request_custom_mode(int(p[1]), 0.0, link)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:  # param7 = altitude above home
            if self.mode != FlightMode.OFFBOARD or not self.armed or not self.landed:
                self.statustext(MAV_SEVERITY_CRITICAL, "Takeoff: need GUIDED, armed and landed")
                return MAV_RESULT_FAILED
            alt = p[6] if math.isfinite(p[6]) and p[6] > 0 else self.default_takeoff_alt_m()
            self.takeoff_z_m = max(1.0, float(alt))
            self.mode = FlightMode.TAKEOFF  # still GUIDED on the wire
            self.hold_target = self.est_pos.copy()
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            self.set_mode(FlightMode.LAND)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(FlightMode.RTL)
            return MAV_RESULT_ACCEPTED
        return None
