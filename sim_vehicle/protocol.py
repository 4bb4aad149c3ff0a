"""Incoming-message handling of the vehicle state machine: commands, setpoints, parameters,
missions, time sync (a mixin of VehicleEndpoint; no I/O)."""

from __future__ import annotations

import logging
import math

from .common import (FORCE_MAGIC, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED,
                     MAV_RESULT_UNSUPPORTED, SEV_WARNING, STREAM_IDS, Out, mavlink)
from .errors import ParamError, RejectedMessage
from .setpoints import parse_global_int, parse_local_ned
from .telemetry import BUILDERS

log = logging.getLogger(__name__)


class ProtocolMixin:
    """Message handlers; the state they act on lives in VehicleEndpoint."""

    rejected_by_kind: dict[str, int]

    def handle(self, msg, link: str, now_s: float) -> None:
        """Process one decoded message that arrived on ``link`` at sim time ``now_s``."""
        self.now_s = max(self.now_s, now_s)
        self.counters["rx"] += 1
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            return
        try:
            getattr(self, handler)(msg, link)
        except RejectedMessage as exc:
            n = self.rejected_by_kind[kind] = self.rejected_by_kind.get(kind, 0) + 1
            if n <= 20 or n % 1000 == 0:  # a hostile flood must not flood the log
                log.warning("sysid %d: rejected %s #%d from %d/%d on %s: %s", self.sysid, kind, n,
                            msg.get_srcSystem(), msg.get_srcComponent(), link, exc)

    def _target_ok(self, msg, allow_broadcast: bool = True) -> bool:
        ts = getattr(msg, "target_system", self.sysid)
        tc = getattr(msg, "target_component", 1)
        ok_sys = ts == self.sysid or (allow_broadcast and ts == 0)
        if ok_sys and tc in (0, 1):
            return True
        self.counters["wrong_target"] += 1
        log.debug("sysid %d: %s for %d/%d ignored", self.sysid, msg.get_type(), ts, tc)
        return False

    def _ack(self, cmd: int, result: int, link: str, msg) -> None:
        self.send(self.enc.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent()), link)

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
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            result = self.common_command(cmd, p, frame, link, src)
            if result is None:
                result = self.handle_command(cmd, p, frame, link, src)
        except Exception:  # a bug must still produce an ACK, and never kill the loop
            log.exception("sysid %d: command %d failed", self.sysid, cmd)
            self._after_ack = []
            result = MAV_RESULT_FAILED
        if result is None:
            self.counters["unknown_command"] += 1
            log.info("sysid %d: unsupported command %d from %d/%d", self.sysid, cmd, *src)
            result = MAV_RESULT_UNSUPPORTED
        elif result != MAV_RESULT_ACCEPTED:
            self.counters["rejected_command"] += 1
        # the ACK goes first; requested messages queued by the handler follow it
        ack = Out(link, self.enc.command_ack_encode(cmd, result, 0, 0, src[0], src[1]))
        pending = self._after_ack
        self._after_ack = []
        self.outbox.append(ack)
        self.outbox.extend(pending)

    def _reply_after_ack(self, msg, link: str) -> None:
        self._after_ack = self._after_ack + [Out(link, msg)]

    def common_command(self, cmd: int, p: list[float], frame: int | None, link: str, src) -> int | None:
        if cmd == 400:  # COMPONENT_ARM_DISARM
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            if p[0] == 1.0:
                return self.arm(force=force)
            if p[0] == 0.0:
                return self.disarm(force=force)
            return MAV_RESULT_DENIED
        if cmd == 511:  # SET_MESSAGE_INTERVAL
            name = STREAM_IDS.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None or name == "HEARTBEAT" or not math.isfinite(p[1]):
                return MAV_RESULT_DENIED
            self.streams[link].set_interval_us(name, p[1], self.now_s)
            return MAV_RESULT_ACCEPTED
        if cmd == 510:  # GET_MESSAGE_INTERVAL
            name = STREAM_IDS.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None:
                return MAV_RESULT_DENIED
            self._reply_after_ack(self.enc.message_interval_encode(
                int(p[0]), self.streams[link].interval_us(name) if name != "HEARTBEAT" else 1000000), link)
            return MAV_RESULT_ACCEPTED
        if cmd == 512:  # REQUEST_MESSAGE
            msg = self.build_requested(int(p[0]) if math.isfinite(p[0]) else -1)
            if msg is None:
                return MAV_RESULT_DENIED
            self._reply_after_ack(msg, link)
            return MAV_RESULT_ACCEPTED
        if cmd == 520:  # REQUEST_AUTOPILOT_CAPABILITIES
            self._reply_after_ack(self.build_autopilot_version(), link)
            return MAV_RESULT_ACCEPTED
        if cmd == 410:  # GET_HOME_POSITION
            self._reply_after_ack(BUILDERS["HOME_POSITION"](self), link)
            return MAV_RESULT_ACCEPTED
        return None

    def build_requested(self, msg_id: int):
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.build_autopilot_version()
        name = STREAM_IDS.get(msg_id)
        if name in BUILDERS:
            return BUILDERS[name](self)
        return None

    def build_autopilot_version(self):
        caps = (0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x80 | 0x100 | 0x400 | 0x2000 | 0x10000)
        if self.bytewise_params:
            caps |= 0x800  # PARAM_ENCODE_BYTEWISE
        else:
            caps |= 0x1000  # PARAM_ENCODE_C_CAST
        uid2 = list(int(self.cfg.uid).to_bytes(8, "little")) + [self.sysid] + [0] * 9
        return self.enc.autopilot_version_encode(
            caps, self.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0001,
            int(self.cfg.uid), uid2)

    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255

    # --- offboard setpoints
    def _on_set_position_target_local_ned(self, msg, link: str) -> None:
        if not self._target_ok(msg, allow_broadcast=False):
            return
        try:
            sp = parse_local_ned(msg, self.est_pos, self.yaw_rad)
        except RejectedMessage:
            self.counters["rejected_setpoint"] += 1
            raise
        self.setpoint = sp
        self.setpoint_time_s = self.now_s
        self.counters["accepted_setpoint"] += 1

    def _on_set_position_target_global_int(self, msg, link: str) -> None:
        if not self._target_ok(msg, allow_broadcast=False):
            return
        try:
            sp = parse_global_int(msg, self.cfg.origin, self.est_pos, self.yaw_rad)
        except RejectedMessage:
            self.counters["rejected_setpoint"] += 1
            raise
        self.setpoint = sp
        self.setpoint_time_s = self.now_s
        self.counters["accepted_setpoint"] += 1

    # --- modes by message
    def _on_set_mode(self, msg, link: str) -> None:
        if msg.target_system != self.sysid:
            self.counters["wrong_target"] += 1
            return
        if msg.base_mode & 1:
            self.request_custom_mode(int(msg.custom_mode), 0.0, link)

    def request_custom_mode(self, main_or_number: int, sub: float, link: str) -> int:
        raise NotImplementedError

    # --- parameters
    def _param_value(self, name: str):
        return self.enc.param_value_encode(name.encode(), self.params.encode(name),
                                           self.params.wire_type(name), len(self.params),
                                           self.params.index_of(name))

    def _on_param_request_list(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        for name in self.params.names():
            self.send(self._param_value(name), link)

    @staticmethod
    def _param_id(msg) -> str:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return pid.split("\x00", 1)[0]

    def _on_param_request_read(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        name = self.params.name_at(msg.param_index) if msg.param_index >= 0 else self._param_id(msg)
        if name is None or name not in self.params:
            self.counters["bad_param"] += 1
            raise RejectedMessage(f"PARAM_REQUEST_READ of unknown parameter {self._param_id(msg)!r} / index {msg.param_index}")
        self.send(self._param_value(name), link)

    def _on_param_set(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        name = self._param_id(msg)
        if name not in self.params:
            self.counters["bad_param"] += 1
            raise RejectedMessage(f"PARAM_SET of unknown parameter {name!r}")
        try:
            value = self.params.decode(name, msg.param_value, msg.param_type)
            self.params.set(name, value)
            self.on_param_changed(name)
        except ParamError as exc:
            self.counters["bad_param"] += 1
            self.statustext(SEV_WARNING, f"Param {name} rejected")
            self.send(self._param_value(name), link)  # the unchanged value
            raise RejectedMessage(str(exc)) from exc
        self.send(self._param_value(name))  # PX4 broadcasts a changed value on every link

    def on_param_changed(self, name: str) -> None:
        pass

    # --- missions (empty lists)
    def _on_mission_request_list(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        self.send(self.enc.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                getattr(msg, "mission_type", 0)), link)

    def _on_mission_clear_all(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        self.send(self.enc.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                              getattr(msg, "mission_type", 0)), link)

    def _on_mission_count(self, msg, link: str) -> None:
        if not self._target_ok(msg):
            return
        result = 0 if msg.count == 0 else 3  # ACCEPTED for an empty upload, else UNSUPPORTED
        self.send(self.enc.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                              getattr(msg, "mission_type", 0)), link)

    def _on_request_data_stream(self, msg, link: str) -> None:
        """PX4 ignores the deprecated REQUEST_DATA_STREAM (ArduPilot overrides this)."""

    def _on_timesync(self, msg, link: str) -> None:
        if msg.tc1 == 0:
            self.send(self.enc.timesync_encode(int(self.now_s * 1e9), msg.ts1), link)

    def _on_ping(self, msg, link: str) -> None:
        if msg.target_system == 0:
            self.send(self.enc.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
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
    "TIMESYNC": "_on_timesync",
    "PING": "_on_ping",
    "REQUEST_DATA_STREAM": "_on_request_data_stream",
}
