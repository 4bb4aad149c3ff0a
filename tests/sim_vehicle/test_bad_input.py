"""Hostile and broken input over real UDP: counted, logged, rejected; nothing moves, nothing dies."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from mavclient import API_IN, API_OUT, MavClient, mavlink, nan_params, velocity_setpoint

pytestmark = pytest.mark.timeout(90)
OFFSET = 300


@pytest.fixture
def hovering(sim_factory):
    """Vehicle 1 hovering at 2.5 m in OFFBOARD on zero-velocity setpoints; vehicle 2 on the ground."""
    # speedup 3: the storm is sent from this process (GIL shared with the in-process server), and
    # keep-alive setpoints must still arrive within COM_OF_LOSS_T = 1 s of sim time
    st = sim_factory(2, OFFSET, "--speedup", "3")
    c = MavClient(API_OUT + OFFSET, API_IN + OFFSET)
    try:
        assert c.command(1, 400, 1).result == 0
        assert c.command(1, 22, *nan_params()).result == 0
        assert c.match("EXTENDED_SYS_STATE", 10, cond=lambda m: m.landed_state == 2) is not None
        c.match("HEARTBEAT", 10, cond=lambda m: m.custom_mode == (4 << 16) | (3 << 24))  # Hold
        for _ in range(5):
            c.send(velocity_setpoint(1, 0.0, 0.0, 0.0))
            c.drain(0.02)
        assert c.command(1, 176, 1, 6, 0).result == 0
        yield st, c
    finally:
        c.close()


def keep_alive(c: MavClient) -> None:
    c.send(velocity_setpoint(1, 0.0, 0.0, 0.0))


def truth(st, i=0):
    return st.call(lambda s: s.core.vehicles[i].truth_pos.copy())


def test_rejected_setpoints_and_commands_move_nothing(hovering, caplog):
    st, c = hovering
    caplog.set_level(logging.WARNING, logger="sim_vehicle")
    p0 = truth(st)
    before = st.call(lambda s: dict(s.core.vehicles[0].counters))
    bad = [
        velocity_setpoint(1, math.nan, 0.0, 0.0),
        velocity_setpoint(1, 0.0, math.inf, 0.0),
        velocity_setpoint(1, 0.0, 0.0, -math.inf),
        velocity_setpoint(1, 1e9, 0.0, 0.0),
        velocity_setpoint(1, 3e38, -3e38, 0.0),
        mavlink.MAVLink_set_position_target_local_ned_message(  # position NaN
            0, 1, 1, 1, 0x0DF8, math.nan, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_set_position_target_local_ned_message(  # position 1e7 m away
            0, 1, 1, 1, 0x0DF8, 1e7, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_set_position_target_local_ned_message(  # unsupported frame (GLOBAL)
            0, 1, 1, 0, 0x0DC7, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_set_position_target_local_ned_message(  # acceleration only
            0, 1, 1, 1, 0x0C3F, 0, 0, 0, 0, 0, 0, 5.0, 0, 0, 0, 0),
    ]
    wrong_target = [velocity_setpoint(2, 4.0, 4.0, 0.0), velocity_setpoint(0, 4.0, 4.0, 0.0),
                    mavlink.MAVLink_set_position_target_local_ned_message(
                        0, 1, 42, 1, 0x0DC7, 0, 0, 0, 4.0, 4.0, 0, 0, 0, 0, 0, 0)]
    for _ in range(3):
        for m in bad + wrong_target:
            c.send(m)
            keep_alive(c)
            c.drain(0.005)
    # wrong target sysid / component on commands: ignored, no ACK
    keep_alive(c)
    assert c.command(7, 400, 0, timeout_s=0.04) is None
    keep_alive(c)
    assert c.command(1, 400, 0, target_comp=99, timeout_s=0.04) is None
    # unknown commands: UNSUPPORTED
    for cmd in (31000, 42424, 1):
        keep_alive(c)
        assert c.command(1, cmd, 1, 2, 3).result == mavlink.MAV_RESULT_UNSUPPORTED
    # NaN / garbage params on known commands are refused, not crashed on
    keep_alive(c)
    assert c.command(1, 176, math.nan, math.nan, math.nan).result != 0
    keep_alive(c)
    assert c.command(1, 511, math.inf, 1000).result != 0
    keep_alive(c)
    assert c.command(1, 400, 7.5).result != 0  # neither arm nor disarm
    for _ in range(10):
        keep_alive(c)
        c.drain(0.02)
    after = st.call(lambda s: dict(s.core.vehicles[0].counters))
    assert after["rejected_setpoint"] - before["rejected_setpoint"] == 3 * len(bad)
    assert after["wrong_target"] - before["wrong_target"] >= 3 * len(wrong_target) + 2
    assert after["unknown_command"] - before["unknown_command"] == 3
    assert st.call(lambda s: s.core.vehicles[0].mode.name) == "OFFBOARD" and st.call(lambda s: s.core.vehicles[0].armed)
    p1 = truth(st)
    assert np.linalg.norm(p1 - p0) < 0.3
    assert any("rejected SET_POSITION_TARGET_LOCAL_NED" in r.getMessage() for r in caplog.records)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    # vehicle 2 never left the ground
    assert truth(st, 1)[2] == 0.0


def test_garbage_truncated_wrong_crc_and_random_blast(hovering, caplog):
    st, c = hovering
    caplog.set_level(logging.ERROR)
    rng = np.random.default_rng(1234)
    good = velocity_setpoint(1, 3.0, 3.0, 0.0).pack(mavlink.MAVLink(None, 245, 190))
    # classic breakages, each flying 3 m/s if it were accepted
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    bad_payload = bytearray(good)
    bad_payload[20] ^= 0x10
    samples = [b"\x00\x01garbage\xff", good[:7], good[:-3], bytes(bad_crc), bytes(bad_payload),
               b"\xfd" + bytes(300), b"\xfe\x09" + bytes(5)]
    stats0 = st.call(lambda s: s.status()["vehicles"][0]["links"]["api"])
    t_sim0 = st.call(lambda s: s.core.now_s)
    p0 = truth(st)
    for s in samples:
        c.send_raw(s)
        keep_alive(c)
    # a few thousand random packets: pure noise, MAVLink-looking headers, bit-flipped real packets
    n_blast = 3000
    for k in range(n_blast):
        kind = k % 3
        if kind == 0:
            pkt = rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8).tobytes()
        elif kind == 1:
            body = rng.integers(0, 256, rng.integers(8, 280)).astype(np.uint8).tobytes()
            pkt = bytes([0xFD if rng.random() < 0.5 else 0xFE]) + body
        else:
            pkt = bytearray(good)
            for _ in range(int(rng.integers(1, 4))):
                pkt[int(rng.integers(1, len(pkt)))] ^= 1 << int(rng.integers(0, 8))
            pkt = bytes(pkt)
        c.send_raw(pkt)
        if k % 25 == 0:
            keep_alive(c)
            c.drain(0.002)
    for _ in range(15):
        keep_alive(c)
        c.drain(0.02)
    stats1 = st.call(lambda s: s.status()["vehicles"][0]["links"]["api"])
    rejected = (stats1["bad_data"] - stats0["bad_data"]) + (stats1["truncated"] - stats0["truncated"])
    received = stats1["rx_datagrams"] - stats0["rx_datagrams"]
    valid = stats1["rx_messages"] - stats0["rx_messages"]
    # UDP may drop some of the storm in the kernel; everything that arrived and was not a valid
    # message was counted as rejected
    assert received >= n_blast // 2
    assert rejected >= received - valid
    assert stats1["decoder_errors"] == stats0["decoder_errors"]
    # still alive: the clock advanced, telemetry flows, the vehicle is where it was, still OFFBOARD
    assert st.call(lambda s: s.core.now_s) > t_sim0 + 1.0
    mode = st.call(lambda s: s.core.vehicles[0].mode.name)
    assert mode == "OFFBOARD", (mode, c.texts()[-5:])
    hb = None
    for _ in range(40):
        keep_alive(c)
        hb = c.match("HEARTBEAT", 0.1, cond=lambda m: m.custom_mode == 6 << 16)
        if hb is not None:
            break
    assert hb is not None
    p1 = truth(st)
    assert np.linalg.norm(p1[:2] - p0[:2]) < 0.5 and abs(p1[2] - p0[2]) < 0.3
    assert c.command(1, 512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
