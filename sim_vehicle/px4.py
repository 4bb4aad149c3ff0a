"""The PX4 personality (the default and the reference): modes, commands, failsafes, parameters."""

from __future__ import annotations

import math

import numpy as np

from comms.mavlink import px4_mode_parts
from comms.mavlink.enums import (MAV_AUTOPILOT_PX4, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED,
                                 MAV_RESULT_TEMPORARILY_REJECTED, MAV_SEVERITY_CRITICAL,
                                 MAV_SEVERITY_WARNING)

from .common import SensorFn, mavlink
from .config import VehicleConfig
from .endpoint import VehicleEndpoint
from .modes import FlightMode, px4_mode_custom, px4_mode_from_parts
from .params import ParamTable, px4_param_specs

_OBL_ACTIONS = {0: FlightMode.POSCTL, 1: FlightMode.ALTCTL, 2: FlightMode.MANUAL, 3: FlightMode.RTL,
                4: FlightMode.LAND, 5: FlightMode.HOLD}
_GF_ACTIONS = {0: "none", 1: "warn", 2: "hold", 3: "rtl", 4: "terminate", 5: "land"}
_MODE_NAMES = {
    FlightMode.MANUAL: "MANUAL", FlightMode.ALTCTL: "ALTCTL", FlightMode.POSCTL: "POSCTL",
    FlightMode.READY: "AUTO_READY", FlightMode.TAKEOFF: "TAKEOFF", FlightMode.HOLD: "HOLD",
    FlightMode.MISSION: "MISSION", FlightMode.RTL: "RTL", FlightMode.LAND: "LAND",
    FlightMode.OFFBOARD: "OFFBOARD", FlightMode.BRAKE: "HOLD",
}
GLOBAL_FRAMES_AMSL = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
GLOBAL_FRAMES_REL = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


class Px4Vehicle(VehicleEndpoint):
    """A PX4 SITL look-alike (autopilot 12, PX4 custom modes, PX4 parameter names)."""

    autopilot_type = MAV_AUTOPILOT_PX4
    bytewise_params = True

    def __init__(self, cfg: VehicleConfig, sensor_fn: SensorFn | None, rng: np.random.Generator):
        params = ParamTable(px4_param_specs(cfg.sysid, cfg.battery_capacity_mah, cfg.sense_dt_s,
                                            cfg.max_speed_m_s), bytewise_ints=True)
        streams = {"api": dict(cfg.api_rates_hz), "gcs": dict(cfg.gcs_rates_hz)}
        streams["api"]["GAS_FOOTPRINT"] = 1.0 / cfg.sense_dt_s
        if cfg.sensor_on_gcs:
            streams["gcs"]["GAS_FOOTPRINT"] = 1.0 / cfg.sense_dt_s
        super().__init__(cfg, params, sensor_fn, rng, streams)
        self.battery.n_cells = int(params["BAT1_N_CELLS"])

    # --- personality hooks
    def custom_mode(self) -> int:
        return px4_mode_custom(self.mode)

    def mode_name(self, mode: FlightMode) -> str:
        return _MODE_NAMES[mode]

    def offboard_timeout_s(self) -> float:
        return self.params["COM_OF_LOSS_T"]

    def on_offboard_timeout(self) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        if act in (6, 7):
            self.statustext(MAV_SEVERITY_CRITICAL, "Offboard signal lost: failsafe")
            if not self.landed:
                self.set_mode(FlightMode.HOLD, "Offboard lost")
            self.disarm("offboard lost", force=True)
            return
        target = _OBL_ACTIONS.get(act, FlightMode.HOLD)
        self.set_mode(target, "Offboard lost, failsafe")

    def default_takeoff_alt_m(self) -> float:
        return self.params["MIS_TAKEOFF_ALT"]

    def limits(self) -> tuple[float, float, float]:
        return (self.params["MPC_XY_VEL_MAX"], self.params["MPC_Z_VEL_MAX_UP"],
                self.params["MPC_Z_VEL_MAX_DN"])

    def speeds(self) -> dict[str, float]:
        return {"takeoff": self.params["MPC_TKO_SPEED"], "land": self.params["MPC_LAND_SPEED"],
                "cruise": self.params["MPC_XY_CRUISE"], "rtl_alt": self.params["RTL_RETURN_ALT"]}

    def fence_action(self) -> str:
        return _GF_ACTIONS.get(int(self.params["GF_ACTION"]), "hold")

    def fence_predicts(self) -> bool:
        return bool(int(self.params["GF_PREDICT"]))

    def max_alt_m(self) -> float:
        v = self.params["GF_MAX_VER_DIST"]
        return v if v > 0 else math.inf

    def battery_level(self) -> int:
        p = self.params
        return self.battery.level_for(p["BAT_LOW_THR"], p["BAT_CRIT_THR"], p["BAT_EMERGEN_THR"])

    def battery_action(self, level: int) -> str:
        act = int(self.params["COM_LOW_BAT_ACT"])
        if level >= 2 and act == 1:
            return "rtl"
        if level >= 2 and act == 2:
            return "land"
        if act == 3:
            return "land" if level >= 3 else "rtl" if level == 2 else "warn"
        return "warn"

    def prearm_failure(self) -> str | None:
        reason = super().prearm_failure()
        if reason:
            return reason
        if self.mode in (FlightMode.LAND, FlightMode.RTL):
            return f"not allowed in {self.mode_name(self.mode)}"
        if self.mode == FlightMode.OFFBOARD and not self.setpoint_fresh():
            return "no offboard setpoints"
        return None

    def _auto_disarm(self) -> None:
        if not (self.armed and self.landed):
            return
        if self.flown_since_arm:
            delay = self.params["COM_DISARM_LAND"]
            if delay > 0 and self.now_s - self.landed_since_s >= delay:
                self.disarm("auto disarm after landing")
        else:
            delay = self.params["COM_DISARM_PRFLT"]
            if delay > 0 and self.now_s - self.armed_since_s >= delay:
                self.disarm("auto preflight disarm")

    # --- modes
    def request_custom_mode(self, custom_mode: int, sub: float, link: str) -> int:
        return self._request_mode(*px4_mode_parts(custom_mode))

    def _request_mode(self, main: int, sub: int) -> int:
        mode = px4_mode_from_parts(main, sub)
        if mode is None:
            self.statustext(MAV_SEVERITY_WARNING, f"Mode {main}/{sub} not supported")
            return MAV_RESULT_DENIED
        if mode == FlightMode.OFFBOARD and not self.setpoint_fresh():
            self.statustext(MAV_SEVERITY_CRITICAL, "Switching to OFFBOARD rejected: no setpoints")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if mode == FlightMode.MISSION:
            self.statustext(MAV_SEVERITY_CRITICAL, "Switching to MISSION rejected: no mission")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if mode == FlightMode.TAKEOFF:
            self.takeoff_z_m = self.default_takeoff_alt_m()
        self.set_mode(mode)
        return MAV_RESULT_ACCEPTED

    # --- commands
    def handle_command(self, cmd: int, p: list[float], frame: int | None, link: str, src) -> int | None:
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:  # only bit 0 (custom mode enabled) of param1 is read
            if not (math.isfinite(p[0]) and int(p[0]) & 1):
                return MAV_RESULT_DENIED
            if not math.isfinite(p[1]):
                return MAV_RESULT_DENIED
            return self._request_mode(int(p[1]), int(p[2]) if math.isfinite(p[2]) else 0)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p, frame)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            self.set_mode(FlightMode.LAND)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(FlightMode.RTL)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            self.set_mode(FlightMode.HOLD)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, frame)
        if cmd in (mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT):  # no mission
            return MAV_RESULT_DENIED
        return None

    def _takeoff(self, p: list[float], frame: int | None) -> int:
        if not self.armed:
            self.statustext(MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return MAV_RESULT_TEMPORARILY_REJECTED
        alt = p[6]
        if not math.isfinite(alt):
            rel = self.default_takeoff_alt_m()
        elif frame in GLOBAL_FRAMES_REL:
            rel = alt
        else:  # PX4: COMMAND_LONG param7 / global frames are altitude AMSL
            rel = alt - self.cfg.origin.alt_m
        if not (0.0 < rel <= min(self.max_alt_m(), 1000.0)):
            self.statustext(MAV_SEVERITY_CRITICAL, f"Takeoff denied: altitude {rel:.1f} m above home")
            return MAV_RESULT_DENIED
        self.takeoff_z_m = max(rel, 1.0)
        self.set_mode(FlightMode.TAKEOFF)
        self.hold_target = self.est_pos.copy()
        return MAV_RESULT_ACCEPTED

    def _reposition(self, p: list[float], frame: int | None) -> int:
        if not self.armed or self.landed:
            return MAV_RESULT_TEMPORARILY_REJECTED
        if frame is None:  # COMMAND_LONG: lat/lon as degrees in param5/6
            lat, lon = p[4], p[5]
        else:
            lat, lon = p[4] / 1e7, p[5] / 1e7
        tgt = self.est_pos.copy()
        if math.isfinite(lat) and math.isfinite(lon) and (lat != 0 or lon != 0):
            x, y, _ = self.cfg.origin.to_local(lat, lon, 0.0)
            tgt[0], tgt[1] = x, y
        if math.isfinite(p[6]):
            tgt[2] = p[6] if frame in GLOBAL_FRAMES_REL else p[6] - self.cfg.origin.alt_m
        if not (self.inside_fence(tgt) and tgt[2] > 0):
            return MAV_RESULT_DENIED
        self.set_mode(FlightMode.HOLD)
        self.hold_target = tgt
        self.hold_brake = False
        return MAV_RESULT_ACCEPTED
