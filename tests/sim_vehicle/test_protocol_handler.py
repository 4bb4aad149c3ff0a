"""The message handler acts only on what it declares: run every kind of message it answers
through a view of the vehicle that exposes the ``ProtocolTarget`` names and nothing else."""
from __future__ import annotations

import inspect
import math

import pytest

from comms.dialect import load_mavlink
from sim_vehicle.config import VehicleConfig
from sim_vehicle.protocol import ProtocolTarget
from sim_vehicle.simcore import SimConfig, SimCore
from sim_vehicle.telemetry import BUILDERS, TelemetrySource
from sim_vehicle.world import load_scenario

m = load_mavlink()
SCEN = load_scenario()


def _declared(*protocols) -> set[str]:
    names: set[str] = set()
    for proto in protocols:
        for klass in proto.__mro__:
            if klass is object or klass.__module__ == "typing":
                continue
            names |= set(getattr(klass, "__annotations__", {}))
            names |= {n for n, _ in inspect.getmembers(klass) if not n.startswith("__")}
    return names - {"_is_protocol", "_is_runtime_protocol"}


class DeclaredOnly:
    """The vehicle seen through its declared interface: any other attribute is an error."""

    def __init__(self, vehicle, names: set[str]) -> None:
        object.__setattr__(self, "_v", vehicle)
        object.__setattr__(self, "_names", names)

    def __getattr__(self, name):
        if name not in self._names:
            raise AssertionError(f"the handler used undeclared vehicle attribute {name!r}")
        return getattr(self._v, name)

    def __setattr__(self, name, value):
        if name not in self._names:
            raise AssertionError(f"the handler set undeclared vehicle attribute {name!r}")
        setattr(self._v, name, value)


def _src(msg):
    msg._header = m.MAVLink_header(msg.id, srcSystem=245, srcComponent=190)
    return msg


def _messages(sysid: int):
    def cmd(c, *p):
        return m.MAVLink_command_long_message(sysid, 1, c, 0, *(list(p) + [0.0] * (7 - len(p))))
    yield cmd(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    yield cmd(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_SYS_STATUS, 200000)
    yield cmd(m.MAV_CMD_GET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_SYS_STATUS)
    for name in BUILDERS:
        yield cmd(m.MAV_CMD_REQUEST_MESSAGE, getattr(m, f"MAVLINK_MSG_ID_{name}"))
    yield cmd(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    yield cmd(m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    yield cmd(m.MAV_CMD_GET_HOME_POSITION)
    yield cmd(m.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    yield cmd(31999)  # unknown: UNSUPPORTED
    yield m.MAVLink_command_int_message(sysid, 1, 6, m.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    yield m.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 1, 0x0DC7, 0, 0, 0, 1, 0, 0,
                                                          0, 0, 0, 0, 0)
    yield m.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 1, 0x0DC7, 0, 0, 0, math.nan,
                                                          0, 0, 0, 0, 0, 0, 0)  # rejected
    yield m.MAVLink_set_position_target_global_int_message(0, sysid, 1, 6, 0x0DC7, 0, 0, 0, 1, 0, 0,
                                                           0, 0, 0, 0, 0)
    yield m.MAVLink_set_mode_message(sysid, 1, 0)
    yield m.MAVLink_param_request_list_message(sysid, 1)
    yield m.MAVLink_param_request_read_message(sysid, 1, b"", 0)
    yield m.MAVLink_param_request_read_message(sysid, 1, b"NO_SUCH_PARAM", -1)
    yield m.MAVLink_param_set_message(sysid, 1, b"NO_SUCH_PARAM", 1.0, m.MAV_PARAM_TYPE_REAL32)
    yield m.MAVLink_mission_request_list_message(sysid, 1, 0)
    yield m.MAVLink_mission_clear_all_message(sysid, 1, 0)
    yield m.MAVLink_mission_count_message(sysid, 1, 0, 0)
    yield m.MAVLink_mission_count_message(sysid, 1, 3, 0)
    yield m.MAVLink_request_data_stream_message(sysid, 1, 0, 4, 1)
    yield m.MAVLink_timesync_message(0, 123)
    yield m.MAVLink_ping_message(1, 2, 0, 0)
    yield m.MAVLink_command_long_message(sysid + 7, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                         0, 0, 0)  # wrong target


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_handler_touches_only_declared_vehicle_state(autopilot):
    cfg = VehicleConfig(sysid=1, start_pos_m=tuple(SCEN.start_positions_m[0]),
                        fence_extent_m=SCEN.field.extent, uid=100)
    sim = SimCore(SimConfig(autopilot=autopilot), SCEN.field, [cfg])
    vehicle = sim.vehicles[0]
    sim.run_for(1.5)  # ArduPilot says "Ready" after 1 s
    vehicle.take()
    handler = vehicle.protocol
    extra = {"guided_holding"} if autopilot == "ardupilot" else set()
    handler.vehicle = DeclaredOnly(vehicle, _declared(ProtocolTarget, TelemetrySource) | extra)
    rx0 = vehicle.counters["rx"]
    kinds = set()
    for msg in _messages(vehicle.sysid):
        kinds.add(msg.get_type())
        handler.handle(_src(msg), "api")
    out = vehicle.take()
    assert vehicle.counters["rx"] - rx0 == sum(1 for _ in _messages(vehicle.sysid))
    acks = [o.msg for o in out if o.msg.get_type() == "COMMAND_ACK"]
    assert any(a.result == m.MAV_RESULT_UNSUPPORTED and a.command == 31999 for a in acks)
    assert vehicle.counters["wrong_target"] >= 1 and vehicle.counters["bad_param"] >= 2
    assert vehicle.counters["accepted_setpoint"] >= 1 and vehicle.counters["rejected_setpoint"] >= 1
    got = {o.msg.get_type() for o in out}
    assert {"COMMAND_ACK", "PARAM_VALUE", "MISSION_COUNT", "MISSION_ACK", "TIMESYNC", "PING",
            "AUTOPILOT_VERSION", "MESSAGE_INTERVAL", "HOME_POSITION"} <= got
    assert set(handler.rejected_by_kind) >= {"PARAM_REQUEST_READ", "PARAM_SET"}
