"""The dialect module is generated from d2oc.xml and GAS_FOOTPRINT round-trips over MAVLink 2."""

import numpy as np
import pytest

from comms.dialect import (
    GAS_FOOTPRINT_ID,
    GAS_FOOTPRINT_MAX_POINTS,
    FootprintAssembler,
    footprint_messages,
    load_mavlink,
)
from comms.dialect import regenerate


def test_committed_module_matches_xml():
    assert regenerate.MODULE_PATH.read_text() == regenerate.generate_source()


def test_message_id_and_payload_fit():
    m = load_mavlink()
    assert m.MAVLINK_MSG_ID_GAS_FOOTPRINT == GAS_FOOTPRINT_ID
    msg = footprint_messages(m, 0, 0, np.zeros((GAS_FOOTPRINT_MAX_POINTS, 2)), np.zeros(18), 10.0)[0]
    payload = len(msg.pack(m.MAVLink(None, 1, 1))) - 12  # MAVLink 2 header 10 + CRC 2
    assert payload <= 255
    # common.xml messages are still there
    assert m.MAVLINK_MSG_ID_HEARTBEAT == 0 and m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED == 84


@pytest.mark.parametrize("k", [0, 1, 18, 19, 55])
def test_frame_round_trip_split_over_messages(k):
    m = load_mavlink()
    rng = np.random.default_rng(k)
    off = rng.uniform(-10, 10, size=(k, 2))
    val = rng.uniform(0, 1e-4, size=k)
    msgs = footprint_messages(m, 5_000_000, 7, off, val, 10.0)
    assert len(msgs) == max(1, -(-k // 18))
    tx = m.MAVLink(None, srcSystem=4, srcComponent=1)
    rx = m.MAVLink(None)
    parsed = rx.parse_buffer(b"".join(x.pack(tx) for x in msgs))
    asm = FootprintAssembler()
    frames = [f for f in (asm.add(p) for p in parsed) if f is not None]
    assert len(frames) == 1
    f = frames[0]
    assert f.sysid == 4 and f.frame_seq == 7 and f.time_usec == 5_000_000
    np.testing.assert_allclose(f.offsets_m, off, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(f.values, val, rtol=1e-6, atol=1e-12)


def test_assembler_drops_incomplete_frame_and_rejects_bad_chunk():
    m = load_mavlink()
    off = np.zeros((30, 2))
    first = footprint_messages(m, 1, 1, off, np.ones(30), 10.0)
    second = footprint_messages(m, 2, 2, off[:5], np.ones(5), 10.0)
    tx = m.MAVLink(None, srcSystem=2, srcComponent=1)
    rx = m.MAVLink(None)
    parsed = rx.parse_buffer(first[0].pack(tx) + second[0].pack(tx))
    asm = FootprintAssembler()
    assert asm.add(parsed[0]) is None
    done = asm.add(parsed[1])
    assert done is not None and done.frame_seq == 2 and asm.dropped_frames == 1
    bad = m.MAVLink_gas_footprint_message(0, 3, 3, 1, 5, 2, 1, 10.0, [0.0] * 18, [0.0] * 18, [0.0] * 18)
    bad = rx.parse_buffer(bad.pack(tx))[0]
    assert asm.add(bad) is None and asm.rejected == 1
