"""The ArduPilot Copter personality over real UDP (`--autopilot ardupilot`)."""

from __future__ import annotations

import pytest

from comms.mavlink import MavDecoder
from mavclient import API_IN, API_OUT, GCS_IN, GCS_OUT, MavClient, mavlink, velocity_setpoint

pytestmark = pytest.mark.timeout(90)
OFFSET = 400
GUIDED, LAND = 4, 9


def test_ardupilot_guided_flight(sim_factory):
    st = sim_factory(1, OFFSET, "--speedup", "5", "--autopilot", "ardupilot", "--ekf-wait-s", "3")
    c = MavClient(API_OUT + OFFSET, API_IN + OFFSET)
    gcs = MavClient(GCS_OUT + OFFSET, GCS_IN + OFFSET)
    try:
        hb = c.match("HEARTBEAT", 5)
        assert hb.autopilot == 3 and hb.type == 2 and hb.custom_mode == 0  # STABILIZE
        # arming before the EKF uses GPS is refused with a PreArm text
        ack = c.command(1, 400, 1)
        assert ack.result == mavlink.MAV_RESULT_FAILED
        # a new link gets only heartbeats (and the gas payload) until it asks for streams; events
        # may come too: texts, acks, and the one GPS_GLOBAL_ORIGIN when the EKF sets its origin
        # (3 s of sim time, 0.6 s of wall time here: a loaded machine reaches it inside the drain)
        kinds = {m.get_type() for m in c.drain(0.3)}
        assert kinds <= {"HEARTBEAT", "GAS_FOOTPRINT", "STATUSTEXT", "COMMAND_ACK", "GPS_GLOBAL_ORIGIN"}
        assert "HEARTBEAT" in kinds or "GAS_FOOTPRINT" in kinds
        assert c.wait_text("ArduPilot Ready")
        assert c.wait_text("using GPS")
        assert any(t.startswith("PreArm:") for t in c.texts())
        ack = c.command(1, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50000)
        assert ack.result == 0
        assert c.match("LOCAL_POSITION_NED", 2) is not None
        # streams are per link: the GCS link still has heartbeats only
        gkinds = {m.get_type() for m in gcs.drain(0.3)}
        assert "HEARTBEAT" in gkinds and "LOCAL_POSITION_NED" not in gkinds
        # GUIDED, arm, NAV_TAKEOFF param7 = relative altitude
        assert c.command(1, 176, 1, GUIDED).result == 0
        assert c.match("HEARTBEAT", 3, cond=lambda m: m.custom_mode == GUIDED) is not None
        assert c.command(1, 400, 1).result == 0
        assert c.command(1, 22, 0, 0, 0, 0, 0, 0, 6.0).result == 0
        lp = c.match("LOCAL_POSITION_NED", 15, cond=lambda m: m.z < -5.8)
        assert lp is not None
        # velocity setpoints (0x0DC7, LOCAL_NED): 2 m/s north
        t0 = c.sim_time_s(1)
        while c.sim_time_s(1) < t0 + 3.0:
            c.send(velocity_setpoint(1, 2.0, 0.0, 0.0))
            c.drain(0.02)
        lp = c.match("LOCAL_POSITION_NED", 2)
        assert lp.vx == pytest.approx(2.0, abs=0.3)
        # no setpoints: still moving before GUID_TIMEOUT (3 s), stopped after it, still GUIDED
        t_last = c.sim_time_s(1)
        c.wait_sim(1, 2.0)
        assert c.match("LOCAL_POSITION_NED", 1).vx > 1.5
        c.wait_sim(1, 3.0)
        assert abs(c.match("LOCAL_POSITION_NED", 1).vx) < 0.3
        assert c.sim_time_s(1) - t_last >= 5.0
        assert st.call(lambda s: s.core.vehicles[0].custom_mode()) == GUIDED
        # LAND and disarm
        assert c.command(1, 176, 1, LAND).result == 0
        hb = c.match("HEARTBEAT", 20, cond=lambda m: not m.base_mode & 128)
        assert hb is not None and hb.custom_mode == LAND
        # parameters are C-cast (not bytewise) floats
        c.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1))
        pv = c.match("PARAM_VALUE", 3, cond=lambda m: m.param_id == "SYSID_THISMAV")
        assert pv.param_value == 1.0
    finally:
        c.close()
        gcs.close()


def test_ardupilot_tcp_link_one_client(sim_factory):
    import socket
    import time

    tcp_base = 27760 + OFFSET
    st = sim_factory(2, OFFSET + 10, "--speedup", "10", "--autopilot", "ardupilot", "--tcp-base", str(tcp_base))
    port = tcp_base + 10  # vehicle index 1: SITL's 5760 + 10 i scheme
    assert st.cfg.ports.tcp(1) == port
    a = socket.create_connection(("127.0.0.1", port), timeout=5)
    b = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        mav = mavlink.MAVLink(None, 245, 190)
        parser = MavDecoder(mavlink, stream=True)  # a TCP stream: frames may span reads
        a.sendall(mavlink.MAVLink_command_long_message(2, 1, 511, 0, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                                                       100000, 0, 0, 0, 0, 0).pack(mav))
        seen = set()
        end = time.monotonic() + 5
        a.settimeout(0.5)
        while time.monotonic() < end and not {"HEARTBEAT", "COMMAND_ACK", "SYS_STATUS"} <= seen:
            try:
                data = a.recv(65536)
            except socket.timeout:
                continue
            for m in parser.decode(data):
                seen.add(m.get_type())
                assert m.get_srcSystem() == 2
        assert {"HEARTBEAT", "COMMAND_ACK", "SYS_STATUS"} <= seen
        # the second client is refused (closed)
        b.settimeout(3)
        assert b.recv(100) == b""
        # the UDP API link of the same vehicle did not get the stream (per link)
        assert st.call(lambda s: "SYS_STATUS" in s.core.vehicles[1].streams["api"].interval_s) is False
    finally:
        a.close()
        b.close()
