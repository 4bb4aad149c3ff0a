"""The MAVLink link state machine and the setpoint check, without sockets."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comms.dialect import footprint_messages, load_mavlink
from onboard.link import VELOCITY_MASK, LinkConfig, VehicleLink
from onboard.setpoint import SetpointLimits, safe_velocity
from onboard.stacks import ARDUPILOT, PX4

mavlink = load_mavlink()
VEH = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
OTHER = mavlink.MAVLink(None, srcSystem=4, srcComponent=1)
PARSER = mavlink.MAVLink(None)


def wire(msg, enc=VEH):
    return PARSER.parse_buffer(msg.pack(enc))[0]


def hb(autopilot=12, custom=0, armed=False, mav_type=2, enc=VEH):
    return wire(mavlink.MAVLink_heartbeat_message(mav_type, autopilot, 1 | (128 if armed else 0), custom, 3, 3), enc)


def lpn(t_ms, x=1.0, y=2.0, z=-3.0):
    return wire(mavlink.MAVLink_local_position_ned_message(t_ms, x, y, z, 0.5, 0.25, -0.1))


@pytest.fixture
def link():
    return VehicleLink(LinkConfig(sysid=3))


def test_heartbeat_selects_the_stack_and_ignores_others(link):
    link.feed(hb(autopilot=8, mav_type=18), 0.0)  # another companion computer
    link.feed(hb(autopilot=3, enc=OTHER), 0.0)    # another system
    assert not link.state.heartbeat_seen and link.counters["foreign"] == 1
    link.feed(hb(autopilot=3, custom=4, armed=True), 0.0)
    assert link.state.stack is ARDUPILOT and link.state.mode == "guided" and link.state.armed
    link.feed(hb(autopilot=12, custom=(6 << 16)), 0.1)
    assert link.state.stack is PX4 and link.state.mode == "offboard"
    link.feed(hb(autopilot=4), 0.2)
    assert link.state.stack is None  # unsupported: the sequence fails on it


def test_position_is_turned_into_east_north_up_and_gives_vehicle_time(link):
    link.feed(lpn(12_300, x=10.0, y=20.0, z=-5.0), 0.0)
    st_ = link.state
    assert np.allclose(st_.pos_m, [20.0, 10.0, 5.0]) and np.allclose(st_.vel_m_s, [0.25, 0.5, 0.1])
    assert st_.vehicle_time_s == pytest.approx(12.3)
    link.feed(wire(mavlink.MAVLink_system_time_message(0, 13_000)), 0.0)
    assert st_.vehicle_time_s == pytest.approx(13.0)
    link.feed(lpn(12_900), 0.0)  # older message: time never runs backwards by a little
    assert st_.vehicle_time_s == pytest.approx(13.0)
    link.feed(wire(mavlink.MAVLink_local_position_ned_message(14_000, math.nan, 0, 0, 0, 0, 0)), 0.0)
    assert st_.vehicle_time_s == pytest.approx(13.0) and np.allclose(st_.pos_m, [2.0, 1.0, 3.0])


def test_watchdog_needs_both_heartbeat_and_position(link):
    link.feed(hb(), 10.0)
    assert not link.link_ok(10.0)  # no position yet
    link.feed(lpn(1000), 10.0)
    assert link.link_ok(11.4)
    assert not link.link_ok(11.6)
    link.feed(lpn(2000), 11.6)
    assert not link.link_ok(11.7)  # heartbeat 1.7 s old
    link.feed(hb(), 11.7)
    assert link.link_ok(11.7)


def test_own_heartbeat_at_one_hertz(link):
    beats = []
    for t in np.arange(0.0, 3.01, 0.1):
        beats += [(t, m) for m in link.poll(float(t)) if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 4
    t0, m = beats[0]
    assert (m.type, m.autopilot) == (18, 8) and t0 == 0.0
    assert np.allclose(np.diff([b[0] for b in beats]), 1.0, atol=0.11)


def test_commands_are_retried_until_acknowledged(link):
    link.feed(hb(), 0.0)
    c = link.command(400, [1.0], 0.0)
    first = [m for m in link.poll(0.0) if m.get_type() == "COMMAND_LONG"]
    assert len(first) == 1 and first[0].command == 400 and first[0].target_component == 1
    again = [m for m in link.poll(0.6) if m.get_type() == "COMMAND_LONG"]
    assert len(again) == 1 and again[0].confirmation == 1
    link.feed(wire(mavlink.MAVLink_command_ack_message(400, 0, 0, 0, 3, 191)), 0.7)
    assert c.accepted
    assert not [m for m in link.poll(2.0) if m.get_type() == "COMMAND_LONG"]
    c2 = link.command(176, [1, 4, 3], 3.0)
    for t in np.arange(3.0, 8.0, 0.1):
        link.poll(float(t))
    assert c2.result == -1  # timed out after its attempts


def test_px4_integer_parameters_are_bytewise(link):
    import struct
    link.feed(hb(), 0.0)
    wire_value = struct.unpack("<f", struct.pack("<i", 5))[0]
    link.feed(wire(mavlink.MAVLink_param_value_message(b"COM_OBL_RC_ACT", wire_value,
                                                       mavlink.MAV_PARAM_TYPE_INT32, 10, 2)), 0.0)
    assert link.params["COM_OBL_RC_ACT"] == 5.0
    link.set_param("MIS_TAKEOFF_ALT", 10.0, 0.0)
    assert link.param_pending("MIS_TAKEOFF_ALT")
    link.feed(wire(mavlink.MAVLink_param_value_message(b"MIS_TAKEOFF_ALT", 10.0,
                                                       mavlink.MAV_PARAM_TYPE_REAL32, 10, 3)), 0.1)
    assert not link.param_pending("MIS_TAKEOFF_ALT") and link.params["MIS_TAKEOFF_ALT"] == 10.0


def test_velocity_setpoint_encoding_and_refusal_of_nan(link):
    link.feed(hb(), 0.0)
    link.setpoint(np.array([1.0, 2.0, 0.5]), 12.345)
    sp = [m for m in link.poll(0.0) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"][0]
    sp = wire(sp, mavlink.MAVLink(None, srcSystem=3, srcComponent=191))
    assert (sp.type_mask, sp.coordinate_frame, sp.target_system, sp.target_component) == (VELOCITY_MASK, 1, 3, 1)
    assert (sp.vx, sp.vy, sp.vz) == (2.0, 1.0, -0.5)  # NED: north, east, down
    assert sp.time_boot_ms == 12345
    with pytest.raises(ValueError):
        link.setpoint(np.array([math.nan, 0.0, 0.0]), 1.0)
    assert not [m for m in link.poll(0.1) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_footprint_frames_split_over_messages_are_reassembled(link):
    offs = np.column_stack([np.linspace(-5, 5, 30), np.linspace(3, -3, 30)])
    vals = np.linspace(1e-5, 3e-5, 30)
    for m in footprint_messages(mavlink, 7_000_000, 42, offs, vals, 10.0):
        link.feed(wire(m), 0.0)
    f = link.take_frame()
    assert f is not None and f.frame_seq == 42 and np.allclose(f.offsets_m, offs, atol=1e-5)
    assert link.state.vehicle_time_s == pytest.approx(7.0) and link.take_frame() is None


def test_stacks_mode_numbers():
    assert PX4.mode_of((4 << 16) | (3 << 24)) == "hold" and PX4.mode_of(6 << 16) == "offboard"
    assert PX4.do_set_mode_params("land")[:3] == [1.0, 4.0, 6.0]
    assert ARDUPILOT.do_set_mode_params("guided")[:2] == [1.0, 4.0] and ARDUPILOT.mode_of(17) == "brake"
    assert ARDUPILOT.takeoff_params(12.0)[6] == 12.0 and math.isnan(PX4.takeoff_params(12.0)[6])


LIM = SetpointLimits(domain_m=(0.0, 200.0, 0.0, 200.0), margin_m=2.0, lookahead_s=1.0, max_speed_m_s=5.0,
                     brake_accel_m_s2=1.0)
num = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(vx=num, vy=num, px=st.floats(-50, 250), py=st.floats(-50, 250), pz=st.floats(-5, 50))
def test_setpoints_are_finite_limited_and_fenced(vx, vy, px, py, pz):
    chk = safe_velocity([vx, vy], [px, py, pz], 10.0, LIM)
    v = chk.vel_m_s
    assert np.all(np.isfinite(v))
    assert math.hypot(v[0], v[1]) <= LIM.max_speed_m_s + 1e-9
    assert -LIM.max_descent_m_s - 1e-9 <= v[2] <= LIM.max_climb_m_s + 1e-9
    if not (math.isfinite(vx) and math.isfinite(vy)):
        assert chk.non_finite  # replaced by zero (the fence may still steer back inside)
        if 2.0 <= px <= 198.0 and 2.0 <= py <= 198.0:
            assert v[0] == 0.0 and v[1] == 0.0
    for i, p in enumerate((px, py)):
        stop = p + np.sign(v[i]) * v[i] ** 2 / (2 * LIM.brake_accel_m_s2)
        if 2.0 <= p <= 198.0:  # inside: can always brake before the margin
            assert 2.0 - 1e-6 <= stop <= 198.0 + 1e-6
        elif p > 198.0:  # outside: never heads further out
            assert v[i] <= 1e-9
        else:
            assert v[i] >= -1e-9


def test_sequence_fails_on_an_unsupported_autopilot_and_never_commands(link):
    from onboard.flight import FlightConfig, FlightSequence, Phase
    seq = FlightSequence(FlightConfig(), link)
    link.feed(hb(autopilot=4), 0.0)  # MAV_AUTOPILOT_OPENPILOT
    link.feed(lpn(1000), 0.0)
    out = seq.update(0.0)
    assert out.phase == Phase.FAILED and not out.stream_setpoints and not out.run_mission
    sent = [m.get_type() for m in link.poll(0.0)]
    assert "COMMAND_LONG" not in sent and "STATUSTEXT" in sent
