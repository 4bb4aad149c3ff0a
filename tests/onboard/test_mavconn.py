"""The pymavlink adapter on a real loopback UDP socket: several messages per datagram (as PX4 and
sim_vehicle pack them) all come out of one recv; the agent's messages go back to the sender."""
from __future__ import annotations

import socket
import time

from comms.dialect import load_mavlink
from onboard.mavconn import MavConnection

mavlink = load_mavlink()
PORT = 34570  # inside the onboard tests' MAVLink range


def test_every_message_of_a_multi_message_datagram_is_received_and_replies_reach_the_sender():
    conn = MavConnection(f"udpin://127.0.0.1:{PORT}", sysid=2)
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        veh.bind(("127.0.0.1", 0))
        veh.settimeout(2.0)
        enc = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        msgs = [mavlink.MAVLink_local_position_ned_message(1000 + k, k, 0, 0, 0, 0, 0) for k in range(7)]
        veh.sendto(b"".join(m.pack(enc) for m in msgs), ("127.0.0.1", PORT))
        got = []
        end = time.monotonic() + 3.0
        while len(got) < 7 and time.monotonic() < end:
            got += conn.recv(0.05)
        assert [m.time_boot_ms for m in got] == [1000 + k for k in range(7)]
        conn.send([mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)])
        data, _ = veh.recvfrom(4096)
        hb = mavlink.MAVLink(None).parse_buffer(data)[0]
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (2, 191, 18)
        veh.sendto(b"\xfd\x09garbage\x00\x01", ("127.0.0.1", PORT))  # never raises
        conn.recv(0.05)
    finally:
        veh.close()
        conn.close()
