"""The per-vehicle MAVLink state machine (no I/O): messages in, messages and a velocity command out.

The server feeds every decoded message with ``handle(msg, link, now_s)``, which hands it to the
vehicle's ``MessageHandler`` (protocol.py; it is given this vehicle and declares, as
``ProtocolTarget``, what of it it uses). It asks
for the velocity command with ``control(now_s)`` before each physics step, and reports the true
state back with ``after_step(now_s, pos, vel, tilt, dt_s)``. Everything the vehicle wants to send
accumulates in ``outbox`` as ``Out(link, msg)`` (``link`` None = every link) and is drained with
``take()``. Personalities (PX4, ArduPilot) subclass this and override the mode rules.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from typing import Any

import numpy as np

from comms.dialect import footprint_messages
from comms.mavlink.enums import (MAV_AUTOPILOT_PX4, MAV_COMP_ID_AUTOPILOT1, MAV_RESULT_ACCEPTED,
                                 MAV_RESULT_DENIED, MAV_RESULT_TEMPORARILY_REJECTED,
                                 MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING)

from .common import GROUND_Z_M, LINKS, Out, SensorFn, mavlink
from .config import VehicleConfig
from .fence import FenceProtocol, polygon_field_m, signed_distance_m, stopping_distance_m
from .flight import Battery, clip_velocity, track
from .geo import EkfFrame, projection_for
from .modes import FlightMode
from .params import ParamTable
from .protocol import MessageHandler
from .setpoints import Setpoint
from .telemetry import (BUILDERS, GAS_FOOTPRINT_STREAM, LANDED_IN_AIR, LANDED_LANDING,
                        LANDED_ON_GROUND, LANDED_TAKEOFF, StreamSchedule, estimate_noise_step)

log = logging.getLogger(__name__)


class VehicleEndpoint:
    """Shared machinery: parameters, streams, flight behaviours, failsafes; messages go to its
    ``protocol`` handler."""

    autopilot_type = MAV_AUTOPILOT_PX4
    """HEARTBEAT autopilot (MAV_AUTOPILOT)."""
    bytewise_params = True
    """Integer parameters travel bytewise (PX4) rather than as C casts (ArduPilot)."""
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255
    """AUTOPILOT_VERSION flight_sw_version (major, minor, patch, type)."""
    handler_class: type[MessageHandler] = MessageHandler
    """Message handler of this personality."""

    def __init__(self, cfg: VehicleConfig, params: ParamTable, sensor_fn: SensorFn | None,
                 rng: np.random.Generator, stream_defaults: dict[str, dict[str, float]]):
        self.cfg = cfg
        self.sysid = cfg.sysid
        self.params = params
        self.rng = rng
        self.sensor_fn = sensor_fn
        self.enc = mavlink.MAVLink(None, srcSystem=cfg.sysid, srcComponent=MAV_COMP_ID_AUTOPILOT1)
        self.outbox: list[Out] = []
        self.now_s = 0.0
        self.home_m = (float(cfg.start_pos_m[0]), float(cfg.start_pos_m[1]))
        self.truth_pos = np.array([self.home_m[0], self.home_m[1], 0.0])
        self.truth_vel = np.zeros(3)
        self.truth_tilt = np.zeros(2)
        self.est_err = np.zeros(3)
        self.yaw_rad = 0.0
        self.yaw_rate_rad_s = 0.0
        self.armed = False
        self.armed_since_s = 0.0
        self.flown_since_arm = False
        self.landed = True
        self.landed_since_s = 0.0
        self.mode = FlightMode.HOLD
        self.mode_since_s = 0.0
        """Sim time of the last mode change (for tests and the status)."""
        self.hold_target = self.truth_pos.copy()
        self.takeoff_z_m = 0.0
        self.hold_brake = False
        self.rtl_phase = "climb"
        self.setpoint: Setpoint | None = None
        self.setpoint_time_s = -math.inf
        self.failsafe_critical = False
        self.fence_breached = False
        self.prearm_fail_reason: str | None = None  # test hook
        self.battery = Battery(capacity_mah=cfg.battery_capacity_mah)
        self.link_names = tuple(dict.fromkeys([*LINKS, *stream_defaults]))
        self.streams = {link: StreamSchedule(stream_defaults.get(link, {})) for link in self.link_names}
        self.next_heartbeat_s = 0.0
        self.next_sense_s = 0.0
        self.frame_seq = 0
        self.counters: dict[str, int] = {
            "rx": 0, "wrong_target": 0, "rejected_setpoint": 0, "unknown_command": 0,
            "rejected_command": 0, "bad_param": 0, "accepted_setpoint": 0, "faults": 0,
        }
        self.ekf = EkfFrame(cfg.origin, cfg.ekf_origin_m, projection_for(self.autopilot_type))
        """Local frame about the EKF origin: LOCAL_POSITION_NED out, LOCAL_NED setpoints in."""
        self._origin_announced = False
        self.geofence = FenceProtocol(cfg.sysid, self.enc)
        """Uploaded fence (MISSION_TYPE_FENCE, sim_vehicle/fence.py), enforced on top of the field extent."""
        self._fence_poly: tuple[int, np.ndarray | None] = (-1, None)
        self.last_inside_m = self.truth_pos.copy()
        """Latest estimated position at least 1 m inside the uploaded polygon (breach hold target)."""
        self.protocol = self.handler_class(self)

    # ------------------------------------------------------------------ messages in
    def handle(self, msg, link: str, now_s: float) -> None:
        """Process one decoded message that arrived on ``link`` at sim time ``now_s``."""
        self.now_s = max(self.now_s, now_s)
        self.protocol.handle(msg, link)

    def local_est_pos(self) -> np.ndarray:
        """The position estimate in the vehicle's local frame (about its EKF origin)."""
        return self.ekf.local_pos(self.est_pos)

    def setpoint_from_local(self, sp: Setpoint) -> Setpoint:
        """A setpoint parsed in the local frame (about the EKF origin) in the field frame."""
        if self.ekf.shared:
            return sp
        return replace(sp, pos_m=self.ekf.field_pos(sp.pos_m),
                       vel_m_s=self.ekf.field_vel(sp.vel_m_s, self.est_pos))

    def origin_ready(self) -> bool:
        """The EKF has its origin (ArduPilot: once it uses GPS; PX4 SITL: from boot)."""
        return bool(getattr(self, "ekf_ok", True))

    def accept_setpoint(self, sp: Setpoint) -> None:
        """A valid offboard setpoint arrived (it is fresh from now on)."""
        self.setpoint = sp
        self.setpoint_time_s = self.now_s
        self.counters["accepted_setpoint"] += 1

    def on_param_changed(self, name: str) -> None:
        """Hook after a PARAM_SET changed ``name``."""

    # ------------------------------------------------------------------ small helpers
    def take(self) -> list[Out]:
        out, self.outbox = self.outbox, []
        return out

    def send(self, msg, link: str | None = None) -> None:
        self.outbox.append(Out(link, msg))

    def statustext(self, severity: int, text: str) -> None:
        log.info("sysid %d: %s", self.sysid, text)
        self.send(self.enc.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    def time_boot_ms(self) -> int:
        return int(self.now_s * 1000) & 0xFFFFFFFF

    @property
    def est_pos(self) -> np.ndarray:
        return self.truth_pos + self.est_err

    @property
    def est_vel(self) -> np.ndarray:
        return self.truth_vel

    def geodetic(self) -> tuple[float, float, float]:
        p = self.est_pos
        return self.cfg.origin.to_geodetic(float(p[0]), float(p[1]), float(p[2]))

    def in_air(self) -> bool:
        return not self.landed

    def landed_state(self) -> int:
        if self.landed:
            return LANDED_ON_GROUND
        if self.mode == FlightMode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode == FlightMode.LAND or (self.mode == FlightMode.RTL and self.rtl_phase == "land"):
            return LANDED_LANDING
        return LANDED_IN_AIR

    def setpoint_fresh(self, now_s: float | None = None) -> bool:
        t = self.now_s if now_s is None else now_s
        return self.setpoint is not None and t - self.setpoint_time_s <= self.offboard_timeout_s()

    # ------------------------------------------------------------------ personality hooks
    def custom_mode(self) -> int:
        raise NotImplementedError

    def mode_name(self, mode: FlightMode) -> str:
        return mode.value

    def offboard_timeout_s(self) -> float:
        raise NotImplementedError

    def on_offboard_timeout(self) -> None:
        raise NotImplementedError

    def prearm_failure(self) -> str | None:
        """Reason arming must be refused now, or None."""
        if self.prearm_fail_reason:
            return self.prearm_fail_reason
        if not self.landed:
            return "not landed"
        if self.battery.warning_level >= 2:
            return "battery critically low"
        if not self.inside_fence(self.truth_pos):
            return "outside geofence"
        return None

    def prearm_ok(self) -> bool:
        return self.prearm_failure() is None

    def limits(self) -> tuple[float, float, float]:
        """(max horizontal, max up, max down) speeds in m/s."""
        raise NotImplementedError

    def speeds(self) -> dict[str, float]:
        """takeoff / land / cruise speeds (m/s) and RTL altitude (m)."""
        raise NotImplementedError

    def fence_action(self) -> str:
        """'none' | 'warn' | 'hold' | 'rtl' | 'land' | 'terminate'."""
        raise NotImplementedError

    def battery_action(self, level: int) -> str:
        """Action for reaching warning level 1/2/3: 'warn' | 'rtl' | 'land'."""
        raise NotImplementedError

    def handle_command(self, cmd: int, p: list[float], frame: int | None, link: str, src: tuple[int, int]) -> int | None:
        """Personality commands; return a MAV_RESULT or None if unknown."""
        return None

    def request_custom_mode(self, main_or_number: int, sub: float, link: str) -> int:
        """A mode change by HEARTBEAT custom_mode (SET_MODE); returns a MAV_RESULT."""
        raise NotImplementedError

    # ------------------------------------------------------------------ mode changes
    def set_mode(self, mode: FlightMode, reason: str = "") -> None:
        if mode == self.mode:
            return
        old = self.mode
        self.mode = mode
        self.mode_since_s = self.now_s
        p = self.est_pos  # targets live in the estimate's frame, like the controller
        if mode in (FlightMode.HOLD, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.MANUAL,
                    FlightMode.BRAKE, FlightMode.READY, FlightMode.MISSION):
            self.hold_target = p.copy()
            self.hold_brake = not self.landed  # brake first, then hold where it stopped
            if self.landed:
                self.hold_target[2] = 0.0
        elif mode == FlightMode.RTL:
            self.rtl_phase = "climb"
        elif mode == FlightMode.LAND:
            self.hold_target = p.copy()
        elif mode == FlightMode.TAKEOFF:
            self.hold_target = p.copy()
            if self.takeoff_z_m <= 0:
                self.takeoff_z_m = self.default_takeoff_alt_m()
        text = f"{self.mode_name(old)} -> {self.mode_name(mode)}"
        self.statustext(MAV_SEVERITY_INFO if not reason else MAV_SEVERITY_WARNING, f"{reason}: {text}" if reason else f"Mode {text}")
        self.send(BUILDERS["HEARTBEAT"](self))  # announce at once, not only at the next 1 Hz beat

    def default_takeoff_alt_m(self) -> float:
        raise NotImplementedError

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return MAV_RESULT_ACCEPTED
        reason = None if force else self.prearm_failure()
        if reason:
            self.statustext(MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
            return MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        self.armed_since_s = self.now_s
        self.flown_since_arm = False
        self.statustext(MAV_SEVERITY_INFO, "Armed")
        self.send(BUILDERS["HEARTBEAT"](self))
        return MAV_RESULT_ACCEPTED

    def disarm(self, reason: str = "", force: bool = False) -> int:
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if self.in_air() and not force:
            self.statustext(MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return MAV_RESULT_DENIED
        self.armed = False
        self.failsafe_critical = False
        self.statustext(MAV_SEVERITY_INFO, f"Disarmed{(' (' + reason + ')') if reason else ''}")
        self.send(BUILDERS["HEARTBEAT"](self))
        return MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ physics interface
    def control(self, now_s: float) -> tuple[np.ndarray, bool]:
        """Velocity command (3,) in the field frame for the next physics step, and whether the
        vehicle is airborne (horizontal motion allowed)."""
        self.now_s = max(self.now_s, now_s)
        pos = self.est_pos  # the autopilot controls on its estimate (truth + --gps-noise-m error)
        max_xy, max_up, max_dn = self.limits()
        if not self.armed:
            return np.zeros(3), not self.landed
        m = self.mode
        sp = self.speeds()
        if m == FlightMode.OFFBOARD:
            if self.setpoint is None or not self.setpoint_fresh():
                cmd = np.zeros(3)
            else:
                cmd = track(self.setpoint.pos_m, self.setpoint.vel_m_s, pos)
        elif m == FlightMode.TAKEOFF:
            tgt = np.array([self.hold_target[0], self.hold_target[1], self.takeoff_z_m])
            cmd = track(tgt, np.full(3, np.nan), pos)
            cmd[2] = min(cmd[2], sp["takeoff"]) if cmd[2] > 0 else cmd[2]
            if self.landed:
                cmd[2] = sp["takeoff"]
        elif m == FlightMode.LAND or (m == FlightMode.RTL and self.rtl_phase == "land"):
            cmd = track(np.array([self.hold_target[0], self.hold_target[1], np.nan]),
                        np.full(3, np.nan), pos)
            cmd[2] = -(sp["land"] if pos[2] < 10.0 else max_dn)
            if self.landed:
                cmd = np.zeros(3)
        elif m == FlightMode.RTL:
            cmd = self._rtl_command(pos, sp)
            max_xy = min(max_xy, sp["cruise"])
        else:  # HOLD and friends
            if self.landed:
                cmd = np.zeros(3)
            elif self.hold_brake:
                cmd = track(np.array([np.nan, np.nan, self.hold_target[2]]), np.full(3, np.nan), pos)
                if math.hypot(self.truth_vel[0], self.truth_vel[1]) < 0.2:
                    self.hold_brake = False
                    self.hold_target[:2] = pos[:2]
            else:
                cmd = track(self.hold_target, np.full(3, np.nan), pos)
        cmd = clip_velocity(self.fence_limit_velocity(cmd, pos), max_xy, max_up, max_dn)
        if self.landed and cmd[2] <= 0:
            cmd = np.zeros(3)
        return cmd, (not self.landed) or cmd[2] > 0

    def _rtl_command(self, pos: np.ndarray, sp: dict[str, float]) -> np.ndarray:
        home = np.array([self.home_m[0], self.home_m[1]])
        if self.rtl_phase == "climb":
            alt = max(sp["rtl_alt"], self.hold_target[2] if self.hold_target[2] > 0 else 0.0)
            if pos[2] >= sp["rtl_alt"] - 0.3:
                self.rtl_phase = "cruise"
            else:
                return track(np.array([self.hold_target[0], self.hold_target[1], alt]), np.full(3, np.nan), pos)
        if self.rtl_phase == "cruise":
            z = max(pos[2], 0.0)
            if math.hypot(*(pos[:2] - home)) < 0.5:
                self.rtl_phase = "land"
                self.hold_target = np.array([home[0], home[1], z])
            return track(np.array([home[0], home[1], max(z, sp["rtl_alt"])]), np.full(3, np.nan), pos)
        return np.zeros(3)

    def after_step(self, now_s: float, pos: np.ndarray, vel: np.ndarray, tilt: np.ndarray, dt_s: float) -> None:
        """Take the true state after a physics step; run timers, failsafes and telemetry."""
        self.now_s = now_s
        self.truth_pos = np.asarray(pos, dtype=float)
        self.truth_vel = np.asarray(vel, dtype=float)
        self.truth_tilt = np.asarray(tilt, dtype=float)
        self.est_err = estimate_noise_step(self.est_err, self.cfg.gps_noise_m, self.cfg.gps_noise_tau_s,
                                           dt_s, self.rng)
        self._update_yaw(dt_s)
        self._update_landed()
        self._update_battery(dt_s)
        self._update_fence()
        for out in self.geofence.poll(now_s):
            self.send(out.msg, out.link)
        if self.mode == FlightMode.OFFBOARD and not self.setpoint_fresh():
            self.on_offboard_timeout()
        if self.mode == FlightMode.TAKEOFF and not self.landed and self.truth_pos[2] >= self.takeoff_z_m - 0.15:
            self.statustext(MAV_SEVERITY_INFO, f"Takeoff to {self.takeoff_z_m:.1f} m complete")
            self.takeoff_done()
        self._auto_disarm()
        self._telemetry()

    def takeoff_done(self) -> None:
        self.set_mode(FlightMode.HOLD)
        self.hold_target[2] = self.takeoff_z_m

    def _update_yaw(self, dt_s: float) -> None:
        rate = 0.0
        sp = self.setpoint
        if self.mode == FlightMode.OFFBOARD and sp is not None and self.setpoint_fresh():
            max_rate = math.radians(45.0)
            if math.isfinite(sp.yaw_rad):
                err = math.atan2(math.sin(sp.yaw_rad - self.yaw_rad), math.cos(sp.yaw_rad - self.yaw_rad))
                rate = max(-max_rate, min(max_rate, 2.0 * err))
            elif math.isfinite(sp.yaw_rate_rad_s):
                rate = max(-max_rate, min(max_rate, sp.yaw_rate_rad_s))
        if self.landed:
            rate = 0.0
        self.yaw_rate_rad_s = rate
        self.yaw_rad = (self.yaw_rad + rate * dt_s) % (2 * math.pi)

    def _update_landed(self) -> None:
        on_ground = self.truth_pos[2] <= GROUND_Z_M and self.truth_vel[2] <= 0.05
        if self.landed and not on_ground:
            self.landed = False
            self.flown_since_arm = True
        elif not self.landed and on_ground and self.truth_pos[2] <= GROUND_Z_M:
            self.landed = True
            self.landed_since_s = self.now_s
            self.statustext(MAV_SEVERITY_INFO, "Landing detected")
            self.hold_target = self.est_pos.copy()
            self.hold_target[2] = 0.0

    def _auto_disarm(self) -> None:
        raise NotImplementedError

    def _update_battery(self, dt_s: float) -> None:
        bat = self.battery
        if self.armed and not self.landed:
            cur = self.params["SIM_BAT_HOVER_A"]
        else:
            cur = self.params["SIM_BAT_IDLE_A"] * (1.0 if self.armed else 0.5)
        bat.drain(cur, dt_s)
        level = self.battery_level()
        if level > bat.warning_level:
            bat.warning_level = level
            names = {1: "Low battery", 2: "Critical battery", 3: "Emergency battery"}
            action = self.battery_action(level) if (self.armed and not self.landed) else "warn"
            sev = MAV_SEVERITY_WARNING if level == 1 else MAV_SEVERITY_CRITICAL
            self.statustext(sev, f"{names[level]} {bat.remaining * 100:.0f}% remaining")
            if action == "rtl" and self.mode not in (FlightMode.RTL, FlightMode.LAND):
                self.failsafe_critical = True
                self.set_mode(FlightMode.RTL, "Battery failsafe")
            elif action == "land" and self.mode != FlightMode.LAND:
                self.failsafe_critical = True
                self.set_mode(FlightMode.LAND, "Battery failsafe")

    def battery_level(self) -> int:
        raise NotImplementedError

    def inside_fence(self, p: np.ndarray) -> bool:
        """Inside the field extent (and altitude) and inside the uploaded polygon, if any."""
        if not self._inside_extent(p):
            return False
        poly = self.fence_polygon_m()
        return poly is None or signed_distance_m(poly, p) <= 0.0

    # --- the uploaded polygon fence (sim_vehicle/fence.py)
    def polygon_fence_enabled(self) -> bool:
        """The personality enforces an uploaded polygon (PX4: GF_ACTION; ArduPilot: FENCE_ENABLE
        and FENCE_TYPE bit 4)."""
        return self.fence_action() != "none"

    def fence_predicts(self) -> bool:
        """Trigger the fence action when the predicted stopping point is outside (PX4 GF_PREDICT)."""
        return False

    def fence_polygon_m(self) -> np.ndarray | None:
        """The enforced polygon in the field frame (m), or None (no fence stored, or disabled)."""
        if not self.polygon_fence_enabled():
            return None
        version, poly = self._fence_poly
        if version != self.geofence.version:
            poly = polygon_field_m(self.geofence.vertices, self.cfg.origin)
            self._fence_poly = (self.geofence.version, poly)
        return poly

    def fence_limit_velocity(self, cmd: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Hook: the personality's fence avoidance on the velocity command (none by default)."""
        return cmd

    def fence_sensor_bits(self) -> tuple[int, int, int]:
        """MAV_SYS_STATUS_GEOFENCE (present, enabled, healthy) bits of SYS_STATUS: present (the
        field-extent fence is always there), enabled when it acts, healthy unless breached (set
        even when disabled, as ArduPilot does; MAVProxy says "fence breach" on a missing bit)."""
        bit = mavlink.MAV_SYS_STATUS_GEOFENCE
        return bit, bit if self.fence_action() != "none" else 0, 0 if self.fence_breached else bit

    def max_alt_m(self) -> float:
        return math.inf

    def _update_fence(self) -> None:
        p = self.truth_pos
        if self.landed or not self.armed:
            self.fence_breached = False
            return
        poly = self.fence_polygon_m()
        in_extent = self._inside_extent(p)
        predicted_out = False
        inside = in_extent
        if poly is not None:  # one distance to the polygon per tick
            d = signed_distance_m(poly, p)
            inside = in_extent and d <= 0.0
            if d <= -1.0:
                self.last_inside_m = self.est_pos.copy()
            speed = math.hypot(self.truth_vel[0], self.truth_vel[1])
            if self.fence_predicts() and speed > 0.3:
                stop = p[:2] + self.truth_vel[:2] / speed * stopping_distance_m(speed)
                predicted_out = signed_distance_m(poly, stop) > 0.0
        if inside and not predicted_out:
            x0, x1, y0, y1 = self.cfg.fence_extent_m
            margin = 1.0
            if x0 + margin <= p[0] <= x1 - margin and y0 + margin <= p[1] <= y1 - margin:
                self.fence_breached = False
            return
        if self.fence_breached:
            return
        self.fence_breached = True
        action = self.fence_action()
        if action == "none":
            return
        if predicted_out or in_extent:  # the uploaded polygon, not the field extent
            what = "predicted, stopping" if predicted_out else "polygon"
            self.statustext(MAV_SEVERITY_CRITICAL, f"Geofence breached ({what})")
        else:
            self.statustext(MAV_SEVERITY_CRITICAL, "Geofence breached (field extent)")
        if action == "hold":
            self.set_mode(FlightMode.HOLD if self.autopilot_type == MAV_AUTOPILOT_PX4 else FlightMode.BRAKE, "Geofence")
            if predicted_out:
                self.hold_brake = True  # brake now, then hold where it stopped: inside the fence
            elif in_extent:  # outside the polygon: back to where it last was inside
                self.hold_target = self.last_inside_m.copy()
                self.hold_brake = False
            else:
                self.hold_target = self.clamp_to_fence(self.est_pos)
                self.hold_brake = False
        elif action == "rtl":
            self.set_mode(FlightMode.RTL, "Geofence")
        elif action == "land":
            self.set_mode(FlightMode.LAND, "Geofence")
        elif action == "terminate":
            self.disarm("geofence termination", force=True)

    def _inside_extent(self, p: np.ndarray) -> bool:
        x0, x1, y0, y1 = self.cfg.fence_extent_m
        return x0 <= p[0] <= x1 and y0 <= p[1] <= y1 and p[2] <= self.max_alt_m()

    def clamp_to_fence(self, p: np.ndarray, margin_m: float = 2.0) -> np.ndarray:
        x0, x1, y0, y1 = self.cfg.fence_extent_m
        q = p.copy()
        q[0] = min(max(q[0], x0 + margin_m), x1 - margin_m)
        q[1] = min(max(q[1], y0 + margin_m), y1 - margin_m)
        q[2] = min(q[2], self.max_alt_m() - margin_m)
        return q

    # ------------------------------------------------------------------ telemetry
    def _telemetry(self) -> None:
        now = self.now_s
        if now + 1e-9 >= self.next_heartbeat_s:
            self.send(BUILDERS["HEARTBEAT"](self))
            self.next_heartbeat_s = max(self.next_heartbeat_s + 1.0, now - 1.0)
        if not self._origin_announced and self.origin_ready():
            self._origin_announced = True  # as PX4 and ArduPilot do when the EKF origin is set
            self.send(BUILDERS["GPS_GLOBAL_ORIGIN"](self))
        built: dict[str, Any] = {}
        for link in self.link_names:
            for name in self.streams[link].due(now):
                if name == GAS_FOOTPRINT_STREAM:
                    continue
                msg = built.get(name)
                if msg is None:
                    msg = built[name] = BUILDERS[name](self)
                if msg is not None:  # None: not available yet (GPS_GLOBAL_ORIGIN before the EKF has one)
                    self.send(msg, link)
        self._sense()

    def _sense(self) -> None:
        if self.sensor_fn is None or self.now_s + 1e-9 < self.next_sense_s:
            return
        period = self.params["SIM_GAS_DT"]
        self.next_sense_s = max(self.next_sense_s + period, self.now_s - period)
        links = [l for l in self.link_names if GAS_FOOTPRINT_STREAM in self.streams[l].interval_s]
        if not links:
            return
        frame = self.sensor_fn(self.truth_pos.copy())
        msgs = footprint_messages(mavlink, int(self.now_s * 1e6), self.frame_seq, frame.offsets_m,
                                  frame.values, self.cfg.sensor_radius_m)
        self.frame_seq += 1
        for link in links:
            for m in msgs:
                self.send(m, link)

    # ------------------------------------------------------------------ test hooks
    def force_mode(self, mode: FlightMode, reason: str = "Forced by test hook") -> None:
        self.set_mode(mode, reason)
