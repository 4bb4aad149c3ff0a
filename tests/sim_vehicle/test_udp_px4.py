"""Integration over real UDP (loopback) with the pymavlink-generated dialect: the PX4 contract."""

from __future__ import annotations

import math
import struct

import pytest

from mavclient import API_IN, API_OUT, GCS_IN, GCS_OUT, MavClient, mavlink, nan_params, velocity_setpoint

pytestmark = pytest.mark.timeout(90)
OFFSET = 100
SPEEDUP = "5"  # 1 s of sim (COM_OF_LOSS_T) = 200 ms of wall: survives a loaded machine


@pytest.fixture
def sim2(sim_factory):
    st = sim_factory(2, OFFSET, "--speedup", SPEEDUP)
    clients = [MavClient(API_OUT + OFFSET + i, API_IN + OFFSET + i) for i in range(2)]
    try:
        yield st, clients
    finally:
        for c in clients:
            c.close()


def px4_mode(m) -> tuple[int, int]:
    return (m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF


def test_heartbeat_and_telemetry_per_vehicle(sim2):
    st, clients = sim2
    gcs = MavClient(GCS_OUT + OFFSET, GCS_IN + OFFSET)
    try:
        for i, c in enumerate(clients):
            hb = c.match("HEARTBEAT", 5)
            assert hb is not None and hb.get_srcSystem() == i + 1 and hb.get_srcComponent() == 1
            assert hb.type == 2 and hb.autopilot == 12 and hb.base_mode & 1 and not hb.base_mode & 128
            seen = {m.get_type() for m in c.drain(1.0)}
            for t in ("SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "GPS_RAW_INT",
                      "EXTENDED_SYS_STATE", "HOME_POSITION", "SYSTEM_TIME", "BATTERY_STATUS", "GAS_FOOTPRINT"):
                assert t in seen, t
        # telemetry rates are in sim time: LOCAL_POSITION_NED at 10 Hz of sim time
        c = clients[0]
        c.drain(0.1)
        t0 = c.sim_time_s(1)
        n = [0]
        c.wait_sim(1, 4.0, on_msg=lambda m: n.__setitem__(0, n[0] + (m.get_type() == "LOCAL_POSITION_NED")))
        dt = c.sim_time_s(1) - t0
        assert 8.0 <= n[0] / dt <= 12.5
        # position: east = x, north = y of the scenario's first start position (15, 15)
        lp = c.match("LOCAL_POSITION_NED", 2)
        assert lp.x == pytest.approx(15.0, abs=0.05) and lp.y == pytest.approx(15.0, abs=0.05)
        gp = c.match("GLOBAL_POSITION_INT", 2)
        assert gp.lat > 473977420 and gp.lon > 85455940  # north-east of the origin
        ss = c.match("SYS_STATUS", 2)
        assert ss.onboard_control_sensors_health & 0x20 and ss.battery_remaining == 100
        ext = c.match("EXTENDED_SYS_STATE", 2)
        assert ext.landed_state == 1
        # GCS link: both vehicles share one port, told apart by sysid
        ids = {m.get_srcSystem() for m in gcs.drain(1.5) if m.get_type() == "HEARTBEAT"}
        assert ids == {1, 2}
    finally:
        gcs.close()


def test_arm_takeoff_offboard_failsafe_land(sim2):
    st, clients = sim2
    c = clients[0]
    # 50 Hz position telemetry to time the failsafe finely (SET_MESSAGE_INTERVAL, sim time)
    ack = c.command(1, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000)
    assert ack is not None and ack.result == 0
    # OFFBOARD without setpoints is refused
    ack = c.command(1, 176, 1, 6, 0)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.command(1, 400, 1).result == 0
    ack = c.command(1, 22, *nan_params())
    assert ack.result == 0
    hb = c.match("HEARTBEAT", 5, cond=lambda m: px4_mode(m) == (4, 2))
    assert hb is not None and hb.base_mode & 128
    ext = c.match("EXTENDED_SYS_STATE", 10, cond=lambda m: m.landed_state == 2)
    assert ext is not None
    lp = c.match("LOCAL_POSITION_NED", 2)
    assert lp.z == pytest.approx(-2.5, abs=0.3)  # MIS_TAKEOFF_ALT
    # offboard velocity: 2 m/s north with mask 0x0DC7, then 0x09C7 (with yaw) east
    y0 = lp.x
    for _ in range(5):
        c.send(velocity_setpoint(1, 2.0, 0.0, 0.0))
        c.drain(0.02)
    ack = c.command(1, 176, 1, 6, 0)
    assert ack.result == 0
    t_start = c.sim_time_s(1)
    while c.sim_time_s(1) < t_start + 4.0:
        c.send(velocity_setpoint(1, 2.0, 0.0, 0.0))
        c.drain(0.02)
    lp = c.match("LOCAL_POSITION_NED", 2)
    assert lp.x - y0 > 4.0 and lp.vx == pytest.approx(2.0, abs=0.3) and abs(lp.vy) < 0.3
    x0 = lp.y
    t_start = c.sim_time_s(1)
    while c.sim_time_s(1) < t_start + 3.0:
        t_last = c.sim_time_s(1)
        c.send(velocity_setpoint(1, 0.0, 1.5, 0.0, mask=0x09C7))
        c.drain(0.02)
    lp = c.match("LOCAL_POSITION_NED", 2)
    assert lp.y - x0 > 2.0 and lp.vy > 1.0
    # setpoints stopped: the vehicle leaves OFFBOARD within COM_OF_LOSS_T + 0.2 s of sim time,
    # judged on the vehicle's clock (last accepted setpoint -> mode change) ...
    hb = c.match("HEARTBEAT", 10, cond=lambda m: px4_mode(m) != (6, 0))
    t_fs = c.sim_time_s(1)
    assert hb is not None and px4_mode(hb) == (4, 3)  # Hold (COM_OBL_RC_ACT = 5)
    v_sp, v_mode = st.call(lambda s: (s.core.vehicles[0].setpoint_time_s, s.core.vehicles[0].mode_since_s))
    assert 1.0 <= v_mode - v_sp <= 1.0 + 0.2
    # ... and as the client sees it (its clock reading lags by up to a telemetry period + scheduling)
    assert 0.8 <= t_fs - t_last <= 1.0 + 1.0
    assert any("Offboard lost" in t for t in c.texts())
    # hold: it stops
    c.wait_sim(1, 2.0)
    lp = c.match("LOCAL_POSITION_NED", 2)
    assert math.hypot(lp.vx, lp.vy) < 0.3
    # land and auto-disarm
    assert c.command(1, 21, *nan_params()).result == 0
    ext = c.match("EXTENDED_SYS_STATE", 20, cond=lambda m: m.landed_state == 1)
    assert ext is not None
    hb = c.match("HEARTBEAT", 10, cond=lambda m: not m.base_mode & 128)
    assert hb is not None
    assert any("auto disarm after landing" in t for t in c.texts())


def _param_value(c, name, timeout_s=3.0):
    return c.match("PARAM_VALUE", timeout_s, cond=lambda m: m.param_id == name)


def test_param_protocol(sim2):
    st, clients = sim2
    c = clients[1]
    c.send(mavlink.MAVLink_param_request_read_message(2, 1, b"MIS_TAKEOFF_ALT", -1))
    pv = _param_value(c, "MIS_TAKEOFF_ALT")
    assert pv is not None and pv.param_value == pytest.approx(2.5) and pv.param_type == 9
    c.send(mavlink.MAVLink_param_set_message(2, 1, b"MIS_TAKEOFF_ALT", 6.0, 9))
    pv = _param_value(c, "MIS_TAKEOFF_ALT")
    assert pv.param_value == pytest.approx(6.0)
    # INT32 parameters travel bytewise (PX4)
    c.send(mavlink.MAVLink_param_request_read_message(2, 1, b"MAV_SYS_ID", -1))
    pv = _param_value(c, "MAV_SYS_ID")
    assert pv.param_type == 6 and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 2
    four = struct.unpack("<f", struct.pack("<i", 4))[0]
    c.send(mavlink.MAVLink_param_set_message(2, 1, b"COM_OBL_RC_ACT", four, 6))
    pv = _param_value(c, "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
    assert st.call(lambda s: s.core.vehicles[1].params["COM_OBL_RC_ACT"]) == 4
    # out of range: refused, the old value comes back
    c.send(mavlink.MAVLink_param_set_message(2, 1, b"COM_OF_LOSS_T", 1e9, 9))
    pv = _param_value(c, "COM_OF_LOSS_T")
    assert pv.param_value == pytest.approx(1.0)
    # the whole list
    c.drain(0.1)
    c.send(mavlink.MAVLink_param_request_list_message(2, 1))
    names = set()
    count = None
    for _ in range(200):
        pv = c.match("PARAM_VALUE", 2)
        if pv is None:
            break
        names.add(pv.param_id)
        count = pv.param_count
        if len(names) == count:
            break
    assert count is not None and len(names) == count
    assert {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_XY_VEL_MAX", "BAT1_CAPACITY",
            "MAV_SYS_ID", "COM_LOW_BAT_ACT", "GF_ACTION"} <= names
    # vehicle 1 is untouched
    assert st.call(lambda s: s.core.vehicles[0].params["MIS_TAKEOFF_ALT"]) == 2.5


def test_commands_missions_and_two_vehicles_on_own_ports(sim2):
    st, clients = sim2
    uids = []
    for i, c in enumerate(clients):
        sysid = i + 1
        ack = c.command(sysid, 512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == 0 and ack.target_system == 245
        av = c.match("AUTOPILOT_VERSION", 3)
        assert av.get_srcSystem() == sysid and av.capabilities & 0x800
        uids.append(av.uid)
        ack = c.command(sysid, 31999, 1, 2, 3)  # unknown command
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        ack = c.command(sysid, 400, 1, target_comp=0)  # component 0 accepted
        assert ack.result == 0
        for mission_type in (0, 1, 2):
            c.send(mavlink.MAVLink_mission_request_list_message(sysid, 1, mission_type))
            mc = c.match("MISSION_COUNT", 3, cond=lambda m, t=mission_type: m.mission_type == t)
            assert mc is not None and mc.count == 0
        c.send(mavlink.MAVLink_command_long_message(sysid, 1, 410, 0, 0, 0, 0, 0, 0, 0, 0))
        hp = c.match("HOME_POSITION", 3)
        assert hp is not None
    assert len(set(uids)) == 2 and all(u != 0 for u in uids)
    # both armed via their own ports; vehicle 1 is disarmed again, vehicle 2 stays armed
    # (COM_DISARM_PRFLT off: PX4 would disarm an idle armed vehicle after 10 s of sim time)
    clients[1].send(mavlink.MAVLink_param_set_message(2, 1, b"COM_DISARM_PRFLT", -1.0, 9))
    assert _param_value(clients[1], "COM_DISARM_PRFLT").param_value == -1.0
    assert clients[1].command(2, 400, 1).result == 0
    assert clients[0].command(1, 400, 0).result == 0
    hb2 = clients[1].match("HEARTBEAT", 3, cond=lambda m: m.base_mode & 128)
    hb1 = clients[0].match("HEARTBEAT", 3, cond=lambda m: not m.base_mode & 128)
    assert hb1.get_srcSystem() == 1 and hb2.get_srcSystem() == 2
    # a command for sysid 2 sent to vehicle 1's port is ignored (no ACK)
    clients[0].drain(0.1)
    assert clients[0].command(2, 400, 0, timeout_s=1.0) is None
    assert st.call(lambda s: s.core.vehicles[1].armed) is True
    assert st.call(lambda s: s.core.vehicles[0].counters["wrong_target"]) >= 1


def test_gas_footprint_on_the_wire_split_and_on_gcs(sim_factory):
    from comms.dialect import FootprintAssembler

    off = OFFSET + 50
    sim_factory(1, off, "--speedup", "10", "--sensor-points", "40", "--sensor-on-gcs", "--sensor-radius-m", "8")
    api = MavClient(API_OUT + off, API_IN + off)
    gcs = MavClient(GCS_OUT + off, GCS_IN + off)
    try:
        for c in (api, gcs):
            asm = FootprintAssembler()
            frames = []
            t_end = 50
            while len(frames) < 5 and t_end:
                m = c.match("GAS_FOOTPRINT", 2)
                assert m is not None
                f = asm.add(m)
                if f is not None:
                    frames.append(f)
                t_end -= 1
            assert len(frames) == 5 and asm.rejected == 0
            for f in frames:
                assert f.sysid == 1 and f.offsets_m.shape == (40, 2) and f.radius_m == 8.0
                assert (f.offsets_m ** 2).sum(axis=1).max() <= 64.0 + 1e-3
            # one frame per 0.2 s of sim time
            dts = [(b.time_usec - a.time_usec) / 1e6 for a, b in zip(frames, frames[1:])]
            assert all(abs(dt - 0.2) < 1e-6 or abs(dt - 0.4) < 1e-6 for dt in dts)
    finally:
        api.close()
        gcs.close()


def test_pymavlink_mavutil_with_the_dialect(sim2):
    from comms.dialect import mavutil_connection

    st, clients = sim2
    clients[0].close()  # free vehicle 1's API port for mavutil
    conn = mavutil_connection(f"udpin:127.0.0.1:{API_OUT + OFFSET}", source_system=246, source_component=191)
    try:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == 12
        fp = conn.recv_match(type="GAS_FOOTPRINT", blocking=True, timeout=5)
        assert fp is not None and fp.count == 16 and fp.frame_count == 1
        conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.command == 400 and ack.result == 0
        assert ack.target_system == 246 and ack.target_component == 191
    finally:
        conn.close()
