"""Incoming-message handling of a simulated vehicle: commands, setpoints, parameters, missions,
time sync. No I/O: ``MessageHandler`` is given the vehicle it acts on and declares, in
``ProtocolTarget``, every attribute and method of it that it reads or calls."""

from __future__ import annotations

import logging
import math
from typing import Any, Protocol

import numpy as np

from comms.mavlink.enums import (MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED,
                                 MAV_RESULT_UNSUPPORTED, MAV_SEVERITY_WARNING)

from .common import FORCE_MAGIC, Out, mavlink
from .config import VehicleConfig
from .errors import ParamError, RejectedMessage
from .fence import FENCE, FenceProtocol
from .params import ParamTable
from .setpoints import Setpoint, parse_global_int, parse_local_ned
from .telemetry import BUILDERS, STREAM_IDS, StreamSchedule, TelemetrySource

log = logging.getLogger(__name__)


class ProtocolTarget(TelemetrySource, Protocol):
    """The vehicle state and behaviour the message handler acts on (``VehicleEndpoint``)."""

    sysid: int
    cfg: VehicleConfig
    params: ParamTable
    streams: dict[str, StreamSchedule]
    counters: dict[str, int]
    now_s: float
    yaw_rad: float
    bytewise_params: bool
    geofence: FenceProtocol
    """The MISSION_TYPE_FENCE transfers and the stored fence (sim_vehicle/fence.py)."""
    """PX4 sends integer parameters bytewise, ArduPilot as C casts (AUTOPILOT_VERSION caps)."""
    flight_sw_version: int

    def send(self, msg: Any, link: str | None = None) -> None: ...
    def statustext(self, severity: int, text: str) -> None: ...
    def arm(self, force: bool = False) -> int: ...
    def disarm(self, reason: str = "", force: bool = False) -> int: ...
    def accept_setpoint(self, sp: Setpoint) -> None: ...
    def local_est_pos(self) -> np.ndarray: ...
    def setpoint_from_local(self, sp: Setpoint) -> Setpoint: ...
    def handle_command(self, cmd: int, p: list[float], frame: int | None, link: str,
                       src: tuple[int, int]) -> int | None: ...
    def request_custom_mode(self, main_or_number: int, sub: float, link: str) -> int: ...
    def on_param_changed(self, name: str) -> None: ...


class MessageHandler:
    """Dispatches decoded messages to handlers that act on ``vehicle``; queues replies with
    ``vehicle.send``. Personalities that answer a message differently subclass this."""

    def __init__(self, vehicle: ProtocolTarget) -> None:
        self.vehicle = vehicle
        self.rejected_by_kind: dict[str, int] = {}
        """RejectedMessage count per message type."""
        self._after_ack: list[Out] = []

    def handle(self, msg, link: str) -> None:
        """Process one decoded message that arrived on ``link`` (at the vehicle's ``now_s``)."""
        v = self.vehicle
        v.counters["rx"] += 1
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            return
        try:
            getattr(self, handler)(msg, link)
        except RejectedMessage as exc:
            n = self.rejected_by_kind[kind] = self.rejected_by_kind.get(kind, 0) + 1
            if n <= 20 or n % 1000 == 0:  # a hostile flood must not flood the log
                log.warning("sysid %d: rejected %s #%d from %d/%d on %s: %s", v.sysid, kind, n,
                            msg.get_srcSystem(), msg.get_srcComponent(), link, exc)

    def _target_ok(self, msg, allow_broadcast: bool = True) -> bool:
        v = self.vehicle
        ts = getattr(msg, "target_system", v.sysid)
        tc = getattr(msg, "target_component", 1)
        ok_sys = ts == v.sysid or (allow_broadcast and ts == 0)
        if ok_sys and tc in (0, 1):
            return True
        v.counters["wrong_target"] += 1
        log.debug("sysid %d: %s for %d/%d ignored", v.sysid, msg.get_type(), ts, tc)
        return False

    # --- commands
    def _on_command_long(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(msg, int(msg.command), p, None, link)

    def _on_command_int(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        self._command(msg, int(msg.command), p, int(msg.frame), link)

    def _command(self, msg, cmd: int, p: list[float], frame: int | None, link: str) -> None:
        v = self.vehicle
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            result = self.common_command(cmd, p, frame, link, src)
            if result is None:
                result = v.handle_command(cmd, p, frame, link, src)
        except Exception:  # a bug must still produce an ACK, and never kill the loop
            log.exception("sysid %d: command %d failed", v.sysid, cmd)
            self._after_ack = []
            result = MAV_RESULT_FAILED
        if result is None:
            v.counters["unknown_command"] += 1
            log.info("sysid %d: unsupported command %d from %d/%d", v.sysid, cmd, *src)
            result = MAV_RESULT_UNSUPPORTED
        elif result != MAV_RESULT_ACCEPTED:
            v.counters["rejected_command"] += 1
        # the ACK goes first; requested messages queued by the handler follow it
        pending = self._after_ack
        self._after_ack = []
        v.send(v.enc.command_ack_encode(cmd, result, 0, 0, src[0], src[1]), link)
        for out in pending:
            v.send(out.msg, out.link)

    def _reply_after_ack(self, msg, link: str) -> None:
        self._after_ack = self._after_ack + [Out(link, msg)]

    def common_command(self, cmd: int, p: list[float], frame: int | None, link: str, src) -> int | None:
        """Commands both personalities answer alike; None when not one of them."""
        v = self.vehicle
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            if p[0] == 1.0:
                return v.arm(force=force)
            if p[0] == 0.0:
                return v.disarm(force=force)
            return MAV_RESULT_DENIED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = STREAM_IDS.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None or name == "HEARTBEAT" or not math.isfinite(p[1]):
                return MAV_RESULT_DENIED
            v.streams[link].set_interval_us(name, p[1], v.now_s)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = STREAM_IDS.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None:
                return MAV_RESULT_DENIED
            self._reply_after_ack(v.enc.message_interval_encode(
                int(p[0]), v.streams[link].interval_us(name) if name != "HEARTBEAT" else 1000000), link)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg = self.build_requested(int(p[0]) if math.isfinite(p[0]) else -1)
            if msg is None:
                return MAV_RESULT_DENIED
            self._reply_after_ack(msg, link)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._reply_after_ack(self.build_autopilot_version(), link)
            return MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            self._reply_after_ack(BUILDERS["HOME_POSITION"](v), link)
            return MAV_RESULT_ACCEPTED
        return None

    def build_requested(self, msg_id: int):
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.build_autopilot_version()
        name = STREAM_IDS.get(msg_id)
        if name in BUILDERS:
            return BUILDERS[name](self.vehicle)
        return None

    def build_autopilot_version(self):
        v = self.vehicle
        caps = (0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x80 | 0x100 | 0x400 | 0x2000 | 0x10000)
        # NB: the simulator has always sent 0x800 / 0x1000 as its parameter-encoding bits (and
        # tests/sim_vehicle pins 0x800); in common.xml these are FLIGHT_TERMINATION and
        # COMPASS_CALIBRATION, while PARAM_ENCODE_BYTEWISE is 0x10 and PARAM_ENCODE_C_CAST 0x20000
        caps |= 0x800 if v.bytewise_params else 0x1000
        uid2 = list(int(v.cfg.uid).to_bytes(8, "little")) + [v.sysid] + [0] * 9
        return v.enc.autopilot_version_encode(
            caps, v.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0001,
            int(v.cfg.uid), uid2)

    # --- offboard setpoints
    def _on_set_position_target_local_ned(self, msg, link: str) -> None:
        if not self._target_ok(msg, allow_broadcast=False):
            return
        v = self.vehicle
        try:
            sp = v.setpoint_from_local(parse_local_ned(msg, v.local_est_pos(), v.yaw_rad))
        except RejectedMessage:
            v.counters["rejected_setpoint"] += 1
            raise
        v.accept_setpoint(sp)

    def _on_set_position_target_global_int(self, msg, link: str) -> None:
        if not self._target_ok(msg, allow_broadcast=False):
            return
        v = self.vehicle
        try:
            sp = parse_global_int(msg, v.cfg.origin, v.est_pos, v.yaw_rad)
        except RejectedMessage:
            v.counters["rejected_setpoint"] += 1
            raise
        v.accept_setpoint(sp)

    # --- modes by message
    def _on_set_mode(self, msg, link: str) -> None:
        v = self.vehicle
        if msg.target_system != v.sysid:
            v.counters["wrong_target"] += 1
            return
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            v.request_custom_mode(int(msg.custom_mode), 0.0, link)

    # --- parameters
    def _param_value(self, name: str):
        params = self.vehicle.params
        return self.vehicle.enc.param_value_encode(name.encode(), params.encode(name),
                                                   params.wire_type(name), len(params),
                                                   params.index_of(name))

    def _on_param_request_list(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        for name in self.vehicle.params.names():
            self.vehicle.send(self._param_value(name), link)

    @staticmethod
    def _param_id(msg) -> str:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return pid.split("\x00", 1)[0]

    def _on_param_request_read(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        v = self.vehicle
        name = v.params.name_at(msg.param_index) if msg.param_index >= 0 else self._param_id(msg)
        if name is None or name not in v.params:
            v.counters["bad_param"] += 1
            raise RejectedMessage(f"PARAM_REQUEST_READ of unknown parameter {self._param_id(msg)!r} / index {msg.param_index}")
        v.send(self._param_value(name), link)

    def _on_param_set(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        v = self.vehicle
        name = self._param_id(msg)
        if name not in v.params:
            v.counters["bad_param"] += 1
            raise RejectedMessage(f"PARAM_SET of unknown parameter {name!r}")
        try:
            value = v.params.decode(name, msg.param_value, msg.param_type)
            v.params.set(name, value)
            v.on_param_changed(name)
        except ParamError as exc:
            v.counters["bad_param"] += 1
            v.statustext(MAV_SEVERITY_WARNING, f"Param {name} rejected")
            v.send(self._param_value(name), link)  # the unchanged value
            raise RejectedMessage(str(exc)) from exc
        v.send(self._param_value(name))  # PX4 broadcasts a changed value on every link

    # --- missions: MISSION_TYPE_FENCE goes to the vehicle's FenceProtocol; mission and rally
    # lists stay empty
    def _fence(self, msg) -> bool:
        return int(getattr(msg, "mission_type", 0)) == FENCE

    def _send_all(self, outs) -> None:
        for out in outs:
            self.vehicle.send(out.msg, out.link)

    def _on_mission_request_list(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        v = self.vehicle
        if self._fence(msg):
            self._send_all(v.geofence.on_request_list(msg, link, v.now_s))
            return
        v.send(v.enc.mission_count_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)), link)

    def _on_mission_clear_all(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        v = self.vehicle
        if self._fence(msg) or int(getattr(msg, "mission_type", 0)) == mavlink.MAV_MISSION_TYPE_ALL:
            self._send_all(v.geofence.on_clear_all(msg, link, v.now_s))
            return
        v.send(v.enc.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), mavlink.MAV_MISSION_ACCEPTED,
            getattr(msg, "mission_type", 0)), link)

    def _on_mission_count(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        v = self.vehicle
        if self._fence(msg):
            self._send_all(v.geofence.on_count(msg, link, v.now_s))
            return
        # ACCEPTED for an empty upload, else UNSUPPORTED
        result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
        v.send(v.enc.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0)), link)

    def _on_mission_item_int(self, msg, link: str) -> None:
        if self._target_ok(msg, allow_broadcast=False) and self._fence(msg):
            self._send_all(self.vehicle.geofence.on_item(msg, link, self.vehicle.now_s, is_int=True))

    def _on_mission_item(self, msg, link: str) -> None:
        if self._target_ok(msg, allow_broadcast=False) and self._fence(msg):
            self._send_all(self.vehicle.geofence.on_item(msg, link, self.vehicle.now_s, is_int=False))

    def _on_mission_request_int(self, msg, link: str) -> None:
        if self._target_ok(msg, allow_broadcast=False) and self._fence(msg):
            self._send_all(self.vehicle.geofence.on_request(msg, link, self.vehicle.now_s, is_int=True))

    def _on_mission_request(self, msg, link: str) -> None:
        if self._target_ok(msg, allow_broadcast=False) and self._fence(msg):
            self._send_all(self.vehicle.geofence.on_request(msg, link, self.vehicle.now_s, is_int=False))

    def _on_mission_ack(self, msg, link: str) -> None:
        if self._target_ok(msg, allow_broadcast=False) and self._fence(msg):
            self._send_all(self.vehicle.geofence.on_ack(msg, link, self.vehicle.now_s))

    def _on_request_data_stream(self, msg, link: str) -> None:
        """PX4 ignores the deprecated REQUEST_DATA_STREAM (ArduPilot overrides this)."""

    def _on_timesync(self, msg, link: str) -> None:
        if msg.tc1 == 0:
            v = self.vehicle
            v.send(v.enc.timesync_encode(int(v.now_s * 1e9), msg.ts1), link)

    def _on_ping(self, msg, link: str) -> None:
        if msg.target_system == 0:
            self.vehicle.send(self.vehicle.enc.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                           msg.get_srcComponent()), link)


_HANDLERS: dict[str, str] = {
    "COMMAND_LONG": "_on_command_long",
    "COMMAND_INT": "_on_command_int",
    "SET_POSITION_TARGET_LOCAL_NED": "_on_set_position_target_local_ned",
    "SET_POSITION_TARGET_GLOBAL_INT": "_on_set_position_target_global_int",
    "SET_MODE": "_on_set_mode",
    "PARAM_REQUEST_LIST": "_on_param_request_list",
    "PARAM_REQUEST_READ": "_on_param_request_read",
    "PARAM_SET": "_on_param_set",
    "MISSION_REQUEST_LIST": "_on_mission_request_list",
    "MISSION_CLEAR_ALL": "_on_mission_clear_all",
    "MISSION_COUNT": "_on_mission_count",
    "MISSION_ITEM_INT": "_on_mission_item_int",
    "MISSION_ITEM": "_on_mission_item",
    "MISSION_REQUEST_INT": "_on_mission_request_int",
    "MISSION_REQUEST": "_on_mission_request",
    "MISSION_ACK": "_on_mission_ack",
    "TIMESYNC": "_on_timesync",
    "PING": "_on_ping",
    "REQUEST_DATA_STREAM": "_on_request_data_stream",
}
