"""The MAVLink link to the agent's own vehicle as a pure state machine (no sockets, no clock).

``VehicleLink.feed(msg, now_s)`` takes every decoded message (pymavlink message objects of the
project dialect) with the agent's monotonic wall time; ``poll(now_s)`` returns the messages to
send now (own HEARTBEAT at 1 Hz, command and parameter retries); the request methods
(``command``, ``set_param``, ``read_param``, ``setpoint``, ``statustext``) queue messages for
the next ``poll``. What the vehicle reported is kept in ``VehicleState``.

Vehicle time (the mission clock) comes from the vehicle's own timestamps: SYSTEM_TIME /
LOCAL_POSITION_NED ``time_boot_ms`` and GAS_FOOTPRINT ``time_usec``, never the agent's clock.
The watchdog (``link_ok``) is on the agent's wall clock: heartbeat AND position must be fresh.

On a signed link (``LinkConfig.signed_state_only``, set by ``--signing-key`` on UDP where our
verifier gates every datagram) an unsigned message changes nothing: the verifier lets unsigned
HEARTBEATs through as PX4 does, but their mode and armed flag are anyone's word, so they are
counted (``unsigned_ignored``) and dropped here, not even counted as liveness.
"""
from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from comms.dialect import FootprintAssembler, FootprintFrame, load_mavlink
from comms.geodesy import Geodetic
from comms.mavlink.lockstep import marker_ms
from comms.mavlink.enums import (MAV_AUTOPILOT_INVALID, MAV_AUTOPILOT_PX4, MAV_COMP_ID_ONBOARD_COMPUTER,
                                 MAV_FRAME_LOCAL_NED, MAV_LANDED_STATE_ON_GROUND,
                                 MAV_MODE_FLAG_SAFETY_ARMED, MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS,
                                 MAV_STATE_ACTIVE, MAV_SYS_STATUS_SENSOR_GPS, MAV_TYPE_GCS,
                                 MAV_TYPE_ONBOARD_CONTROLLER)
from comms.security.mavsign import message_is_signed

from .errors import UnsupportedAutopilot
from .stacks import FlightStack, stack_for

__all__ = ["LinkConfig", "VehicleLink", "VehicleState", "CommandStatus", "COMPANION_COMPID",
           "VELOCITY_MASK", "MAV_RESULT_ACCEPTED"]

log = logging.getLogger(__name__)
mavlink = load_mavlink()

COMPANION_COMPID = MAV_COMP_ID_ONBOARD_COMPUTER
VELOCITY_MASK = 0x0DC7  # use vx, vy, vz; ignore position, acceleration, yaw, yaw rate
# HEARTBEAT types of the vehicle's other components (not its autopilot)
_NOT_AUTOPILOT_TYPES = (MAV_TYPE_ONBOARD_CONTROLLER, MAV_TYPE_GCS, mavlink.MAV_TYPE_GIMBAL,
                        mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_CAMERA)


@dataclass(frozen=True)
class LinkConfig:
    """Timing of the link layer (all on the agent's wall clock)."""

    sysid: int
    """System id of the vehicle (the agent uses the same sysid, component 191)."""
    heartbeat_period_s: float = 1.0
    """Own HEARTBEAT period."""
    link_timeout_s: float = 1.5
    """Link lost when no HEARTBEAT or no LOCAL_POSITION_NED arrived for this long."""
    command_retry_s: float = 0.5
    """Resend an un-ACKed COMMAND_LONG after this long."""
    command_attempts: int = 6
    """Attempts before a command counts as timed out."""
    param_retry_s: float = 0.5
    """Resend an unanswered PARAM_REQUEST_READ / PARAM_SET after this long."""
    param_attempts: int = 6
    """Attempts before a parameter request fails."""
    frames_kept: int = 8
    """Bounded queue of complete footprint frames not yet taken by the agent."""
    signed_state_only: bool = False
    """Signed link: only signed (hence verified) messages are taken; unsigned ones are counted."""


@dataclass
class CommandStatus:
    """Progress of one COMMAND_LONG: result None while pending, a MAV_RESULT, or -1 on timeout."""

    command: int
    params: list[float]
    sent_at_s: float = -math.inf
    attempts: int = 0
    result: int | None = None

    @property
    def done(self) -> bool:
        return self.result is not None and self.result != MAV_RESULT_IN_PROGRESS

    @property
    def accepted(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED


@dataclass
class _ParamRequest:
    name: str
    value: float | None  # None = read
    param_type: int
    sent_at_s: float = -math.inf
    attempts: int = 0
    failed: bool = False


@dataclass
class VehicleState:
    """What the vehicle last reported (frames: NED on the wire, our x east / y north / z up here)."""

    heartbeat_seen: bool = False
    autopilot: int = -1
    autopilot_compid: int = 1
    stack: FlightStack | None = None
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0
    last_heartbeat_s: float = -math.inf
    position_seen: bool = False
    last_position_s: float = -math.inf
    pos_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Own position estimate (x east, y north, z up) from LOCAL_POSITION_NED."""
    vel_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    position_time_s: float = -1.0
    """Vehicle time of the latest position (s)."""
    vehicle_time_s: float = -1.0
    """Latest vehicle time seen (s since the vehicle booted); -1 before any."""
    clock_restarts: int = 0
    """Times the vehicle's clock went back (a reboot): anything stamped in its old time is stale."""
    landed_state: int = 0
    gps_healthy: bool | None = None
    """SYS_STATUS GPS health bit (None before any SYS_STATUS)."""
    battery_remaining: int = -1
    home_m: tuple[float, float, float] | None = None
    home_geo: Geodetic | None = None
    """HOME_POSITION's latitude/longitude/altitude (None until one with a lat/lon other than 0, 0)."""

    @property
    def mode(self) -> str:
        return self.stack.mode_of(self.custom_mode) if self.stack else f"unknown({self.custom_mode})"

    @property
    def altitude_m(self) -> float:
        return float(self.pos_m[2])

    @property
    def on_ground(self) -> bool:
        if self.landed_state:
            return self.landed_state == MAV_LANDED_STATE_ON_GROUND
        return self.altitude_m < 0.3


class VehicleLink:
    """One vehicle, one link. Pure: no I/O; callers pass messages and wall time in."""

    def __init__(self, cfg: LinkConfig):
        self.cfg = cfg
        self.state = VehicleState()
        self.frames: deque[FootprintFrame] = deque(maxlen=cfg.frames_kept)
        self.statustexts: deque[tuple[int, str]] = deque(maxlen=64)
        self.params: dict[str, float] = {}
        self._assembler = FootprintAssembler()
        self._out: list[Any] = []
        self._commands: dict[tuple[int, float], CommandStatus] = {}
        self._params: dict[str, _ParamRequest] = {}
        self._next_heartbeat_s = -math.inf
        self.counters = {"rx": 0, "foreign": 0, "frames": 0, "frames_dropped": 0, "setpoints": 0,
                         "bad_time": 0, "acks": 0, "statustexts_out": 0, "unsigned_ignored": 0}
        self._boot_time_offset_s = 0.0
        self.listeners: list = []
        """Callables given every message of this vehicle that passed the checks (onboard.framing)."""

    def require_signed_state(self) -> None:
        """From now on take only signed messages (the link's datagrams are gated by our verifier)."""
        self.cfg = replace(self.cfg, signed_state_only=True)

    # ------------------------------------------------------------------ input
    def feed(self, msg, now_s: float) -> None:
        """Fold one received message into the state (never raises on odd content)."""
        self.counters["rx"] += 1
        if self.cfg.signed_state_only and not message_is_signed(msg):
            self.counters["unsigned_ignored"] += 1  # an unsigned HEARTBEAT is anyone's word
            return
        if msg.get_srcSystem() != self.cfg.sysid:
            self.counters["foreign"] += 1
            return
        for listener in self.listeners:
            listener(msg)
        kind = msg.get_type()
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is None:
            return
        try:
            handler(msg, now_s)
        except (TypeError, ValueError, AttributeError, UnsupportedAutopilot) as exc:
            log.warning("sysid %d: ignoring %s: %s", self.cfg.sysid, kind, exc)

    def _vehicle_time(self, t_s: float) -> None:
        if not math.isfinite(t_s) or t_s < 0:
            self.counters["bad_time"] += 1
            return
        st = self.state
        if t_s + 10.0 < st.vehicle_time_s:  # the vehicle rebooted: its clock restarted
            log.warning("sysid %d: vehicle time went back from %.1f to %.1f s (reboot?)",
                        self.cfg.sysid, st.vehicle_time_s, t_s)
            st.vehicle_time_s = t_s
            st.clock_restarts += 1
        st.vehicle_time_s = max(st.vehicle_time_s, t_s)

    def _on_heartbeat(self, msg, now_s: float) -> None:
        if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type in _NOT_AUTOPILOT_TYPES:
            return  # another companion, a GCS, a gimbal or camera of the same system
        st = self.state
        if st.autopilot != msg.autopilot:
            st.autopilot = int(msg.autopilot)
            try:
                st.stack = stack_for(st.autopilot)
                log.info("sysid %d: vehicle is %s (autopilot %d, component %d)", self.cfg.sysid,
                         st.stack.name, st.autopilot, msg.get_srcComponent())
            except UnsupportedAutopilot as exc:
                st.stack = None
                log.error("sysid %d: %s", self.cfg.sysid, exc)
        st.autopilot_compid = msg.get_srcComponent()
        st.heartbeat_seen = True
        st.custom_mode = int(msg.custom_mode)
        st.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        st.system_status = int(msg.system_status)
        st.last_heartbeat_s = now_s

    def _on_local_position_ned(self, msg, now_s: float) -> None:
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not all(math.isfinite(v) and abs(v) < 1e7 for v in vals):
            raise ValueError("non-finite LOCAL_POSITION_NED")
        st = self.state
        st.pos_m = np.array([msg.y, msg.x, -msg.z], dtype=float)
        st.vel_m_s = np.array([msg.vy, msg.vx, -msg.vz], dtype=float)
        st.position_seen = True
        st.last_position_s = now_s
        st.position_time_s = msg.time_boot_ms / 1000.0
        self._vehicle_time(st.position_time_s)

    def _on_system_time(self, msg, now_s: float) -> None:
        self._vehicle_time(msg.time_boot_ms / 1000.0)

    def _on_extended_sys_state(self, msg, now_s: float) -> None:
        self.state.landed_state = int(msg.landed_state)

    def _on_sys_status(self, msg, now_s: float) -> None:
        present = msg.onboard_control_sensors_present
        if present & MAV_SYS_STATUS_SENSOR_GPS:
            self.state.gps_healthy = bool(msg.onboard_control_sensors_health & MAV_SYS_STATUS_SENSOR_GPS)
        self.state.battery_remaining = int(msg.battery_remaining)

    def _on_home_position(self, msg, now_s: float) -> None:
        self.state.home_m = (float(msg.y), float(msg.x), float(-msg.z))
        if (msg.latitude, msg.longitude) != (0, 0):
            try:
                self.state.home_geo = Geodetic.from_mavlink_int(int(msg.latitude), int(msg.longitude),
                                                                int(msg.altitude))
            except ValueError:
                pass  # out of range: keep the last good one

    def _on_command_ack(self, msg, now_s: float) -> None:
        if msg.target_system not in (0, self.cfg.sysid) or msg.target_component not in (0, COMPANION_COMPID):
            return
        pending = [c for c in self._commands.values() if c.command == int(msg.command) and c.result is None]
        if not pending:
            pending = [c for c in self._commands.values() if c.command == int(msg.command)
                       and c.result == MAV_RESULT_IN_PROGRESS]
        if not pending:
            return
        c = min(pending, key=lambda x: x.sent_at_s)
        c.result = int(msg.result)
        self.counters["acks"] += 1
        if not c.accepted and c.done:
            log.info("sysid %d: command %d answered %d", self.cfg.sysid, c.command, c.result)

    def _on_param_value(self, msg, now_s: float) -> None:
        name = msg.param_id
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = name.split("\x00", 1)[0]
        value = _decode_param(msg.param_value, int(msg.param_type), self.state.autopilot)
        self.params[name] = value
        req = self._params.get(name)
        if req is not None and (req.value is None or abs(value - req.value) <= 1e-4 * max(1.0, abs(req.value))):
            del self._params[name]

    def _on_statustext(self, msg, now_s: float) -> None:
        text = msg.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        self.statustexts.append((int(msg.severity), text.split("\x00", 1)[0]))

    def _on_gas_footprint(self, msg, now_s: float) -> None:
        if msg.target_system not in (0, self.cfg.sysid):
            return
        self._vehicle_time(msg.time_usec / 1e6)
        before = self._assembler.dropped_frames
        frame = self._assembler.add(msg)
        self.counters["frames_dropped"] += self._assembler.dropped_frames - before
        if frame is not None:
            self.frames.append(frame)
            self.counters["frames"] += 1

    # ------------------------------------------------------------------ queries
    def link_ok(self, now_s: float) -> bool:
        """The agent's own watchdog: heartbeat and position both fresher than link_timeout_s."""
        st = self.state
        t = self.cfg.link_timeout_s
        return now_s - st.last_heartbeat_s <= t and now_s - st.last_position_s <= t

    def take_frame(self) -> FootprintFrame | None:
        """The newest complete footprint frame not taken yet (older ones are discarded)."""
        if not self.frames:
            return None
        frame = self.frames[-1]
        self.frames.clear()
        return frame

    def command_status(self, command: int) -> CommandStatus | None:
        return self._commands.get((command, 0.0))

    def param_pending(self, name: str) -> bool:
        r = self._params.get(name)
        return r is not None and not r.failed

    def param_failed(self, name: str) -> bool:
        r = self._params.get(name)
        return r is not None and r.failed

    # ------------------------------------------------------------------ requests
    def command(self, command: int, params: list[float], now_s: float) -> CommandStatus:
        """Send COMMAND_LONG ``command`` now and retry until ACKed (replaces a pending one)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        c = CommandStatus(int(command), p[:7])
        key = (c.command, p[0]) if c.command in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                 mavlink.MAV_CMD_REQUEST_MESSAGE) else (c.command, 0.0)
        self._commands[key] = c
        self._send_command(c, now_s)
        return c

    def _send_command(self, c: CommandStatus, now_s: float) -> None:
        st = self.state
        self._out.append(mavlink.MAVLink_command_long_message(
            self.cfg.sysid, st.autopilot_compid, c.command, min(c.attempts, 255), *c.params))
        c.attempts += 1
        c.sent_at_s = now_s

    def read_param(self, name: str, now_s: float) -> None:
        self._params[name] = _ParamRequest(name, None, 0)
        self._send_param(self._params[name], now_s)

    def set_param(self, name: str, value: float, now_s: float, is_int: bool = False) -> None:
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if is_int else mavlink.MAV_PARAM_TYPE_REAL32
        self._params[name] = _ParamRequest(name, float(value), ptype)
        self._send_param(self._params[name], now_s)

    def _send_param(self, r: _ParamRequest, now_s: float) -> None:
        st = self.state
        pid = r.name.encode("ascii")
        if r.value is None:
            msg = mavlink.MAVLink_param_request_read_message(self.cfg.sysid, st.autopilot_compid, pid, -1)
        else:
            wire = _encode_param(r.value, r.param_type, st.autopilot)
            msg = mavlink.MAVLink_param_set_message(self.cfg.sysid, st.autopilot_compid, pid, wire, r.param_type)
        self._out.append(msg)
        r.attempts += 1
        r.sent_at_s = now_s

    def setpoint(self, vel_enu_m_s: np.ndarray, vehicle_time_s: float) -> None:
        """Queue one velocity setpoint (x east, y north, z up in m/s) in LOCAL_NED."""
        ve, vn, vu = (float(v) for v in vel_enu_m_s)
        if not all(math.isfinite(v) for v in (ve, vn, vu)):
            raise ValueError(f"refusing a non-finite setpoint {ve, vn, vu}")
        t_ms = marker_ms(max(0.0, vehicle_time_s))  # the vehicle time it was computed from (lockstep)
        self._out.append(mavlink.MAVLink_set_position_target_local_ned_message(
            t_ms, self.cfg.sysid, self.state.autopilot_compid, MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
            0.0, 0.0, 0.0, vn, ve, -vu, 0.0, 0.0, 0.0, 0.0, 0.0))
        self.counters["setpoints"] += 1

    def statustext(self, severity: int, text: str) -> None:
        raw = text.encode("ascii", "replace")[:50]
        self._out.append(mavlink.MAVLink_statustext_message(severity, raw))
        self.counters["statustexts_out"] += 1

    def request_interval(self, msg_id: int, rate_hz: float, now_s: float) -> CommandStatus:
        """SET_MESSAGE_INTERVAL (511) for ``msg_id`` on this link."""
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                            [float(msg_id), interval_us, 0, 0, 0, 0, 0], now_s)

    # ------------------------------------------------------------------ output
    def poll(self, now_s: float) -> list[Any]:
        """Messages to send now: queued requests, retries and the own HEARTBEAT."""
        if now_s >= self._next_heartbeat_s:
            self._out.append(mavlink.MAVLink_heartbeat_message(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))
            period = self.cfg.heartbeat_period_s
            nxt = self._next_heartbeat_s + period
            self._next_heartbeat_s = nxt if nxt > now_s else now_s + period  # no burst after a gap
        for c in self._commands.values():
            if c.result is None and now_s - c.sent_at_s >= self.cfg.command_retry_s:
                if c.attempts >= self.cfg.command_attempts:
                    c.result = -1
                    log.warning("sysid %d: command %d not acknowledged after %d attempts",
                                self.cfg.sysid, c.command, c.attempts)
                else:
                    self._send_command(c, now_s)
        for r in list(self._params.values()):
            if not r.failed and now_s - r.sent_at_s >= self.cfg.param_retry_s:
                if r.attempts >= self.cfg.param_attempts:
                    r.failed = True
                    log.warning("sysid %d: no PARAM_VALUE for %s after %d attempts", self.cfg.sysid,
                                r.name, r.attempts)
                else:
                    self._send_param(r, now_s)
        out, self._out = self._out, []
        return out


def _decode_param(wire: float, ptype: int, autopilot: int) -> float:
    """PX4 sends integers byte-wise in the float field; ArduPilot casts them (C cast)."""
    import struct
    if ptype in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                 mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                 mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8) and autopilot == MAV_AUTOPILOT_PX4:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


def _encode_param(value: float, ptype: int, autopilot: int) -> float:
    import struct
    if ptype == mavlink.MAV_PARAM_TYPE_INT32 and autopilot == MAV_AUTOPILOT_PX4:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)
