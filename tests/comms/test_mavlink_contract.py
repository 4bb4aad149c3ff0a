"""comms.mavlink: the robust decoder (garbage, truncation, CRC, mixed input, counters, reset),
the mode tables (DESIGN.md §5 numbers) and the enum values (pymavlink's, equal to our dialect's)."""
from __future__ import annotations

import pytest

from comms.dialect import load_mavlink
from comms.mavlink import (ArduCopterMode, MavDecoder, Px4AutoSubMode, Px4MainMode, bad_data_reason,
                           enum_name, enums, px4_custom_mode, px4_mode_parts)

mavlink = load_mavlink()
ENC = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)


def _hb() -> bytes:
    return mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(ENC)


def _pos(t_ms: int) -> bytes:
    return mavlink.MAVLink_local_position_ned_message(t_ms, 1.0, 2.0, -3.0, 0, 0, 0).pack(ENC)


def _bad_crc(frame: bytes) -> bytes:
    b = bytearray(frame)
    b[-1] ^= 0xFF
    return bytes(b)


def test_good_datagram_with_several_messages_decodes_all_and_counts_them():
    dec = MavDecoder()
    msgs = dec.decode(_hb() + _pos(10) + _pos(20))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "LOCAL_POSITION_NED", "LOCAL_POSITION_NED"]
    assert [m.time_boot_ms for m in msgs[1:]] == [10, 20]
    st = dec.stats
    assert (st.datagrams, st.messages, st.bad_data, st.truncated, st.errors) == (1, 3, 0, 0, 0)


def test_pure_garbage_yields_nothing_and_is_counted_as_bad_data():
    dec = MavDecoder()
    assert dec.decode(b"\x01\x02garbage without any frame marker") == []
    assert dec.stats.bad_data >= 1 and dec.stats.messages == 0
    assert dec.stats.reasons.get("bad_prefix", 0) >= 1


def test_empty_input_is_not_a_datagram():
    dec = MavDecoder()
    assert dec.decode(b"") == []
    assert dec.stats.datagrams == 0


def test_crc_error_is_counted_and_the_following_good_frame_survives():
    dec = MavDecoder()
    msgs = dec.decode(_bad_crc(_pos(1)) + _pos(2))
    assert [m.time_boot_ms for m in msgs] == [2]
    assert dec.stats.bad_data == 1 and dec.stats.reasons == {"crc": 1}


def test_mixed_garbage_good_bad_good_keeps_exactly_the_good_ones_in_order():
    dec = MavDecoder()
    data = b"\x00\x11junk" + _pos(1) + _bad_crc(_pos(2)) + b"\x22" + _pos(3) + _hb()
    msgs = dec.decode(data)
    assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED", "LOCAL_POSITION_NED", "HEARTBEAT"]
    assert [m.time_boot_ms for m in msgs[:2]] == [1, 3]
    assert dec.stats.messages == 3
    assert dec.stats.bad_data == 3  # leading junk, the bad CRC, the stray byte


def test_truncated_frame_is_counted_and_the_parser_is_reset_for_the_next_datagram():
    dec = MavDecoder()
    cut = _pos(1)[:-5]
    assert dec.decode(_hb() + cut)[0].get_type() == "HEARTBEAT"
    assert dec.stats.truncated == 1
    # without the reset the cut frame would swallow the start of the next datagram
    msgs = dec.decode(_pos(2))
    assert [m.time_boot_ms for m in msgs] == [2]
    assert dec.stats.truncated == 1 and dec.stats.datagrams == 2 and dec.stats.messages == 2


def test_a_corrupt_length_byte_cannot_eat_the_next_datagram():
    dec = MavDecoder()
    bad = bytearray(_pos(1))
    bad[1] = 250  # claims a 250-byte payload
    assert dec.decode(bytes(bad)) == []
    assert [m.time_boot_ms for m in dec.decode(_pos(2))] == [2]


def test_stream_mode_keeps_a_frame_split_across_reads_and_reset_drops_it():
    dec = MavDecoder(stream=True)
    frame = _pos(5)
    assert dec.decode(frame[:7]) == []
    assert [m.time_boot_ms for m in dec.decode(frame[7:])] == [5]
    assert dec.stats.truncated == 0
    assert dec.decode(frame[:7]) == []
    dec.reset()
    assert dec.decode(frame[7:]) == []  # the tail alone is garbage
    assert dec.stats.bad_data >= 1
    assert [m.time_boot_ms for m in dec.decode(_pos(6))] == [6]


def test_unknown_message_id_is_passed_through_and_counted():
    dec = MavDecoder()
    frame = bytearray(_hb())
    frame[7:10] = (60000).to_bytes(3, "little")  # msgid of a MAVLink 2 frame: bytes 7..9
    msgs = dec.decode(bytes(frame) + _pos(4))
    assert [m.get_type() for m in msgs] == ["UNKNOWN_60000", "LOCAL_POSITION_NED"]
    assert (dec.stats.unknown, dec.stats.bad_data, dec.stats.messages) == (1, 0, 2)


def test_a_parser_exception_is_caught_counted_and_the_parser_replaced():
    dec = MavDecoder()

    def boom(_data):
        raise ValueError("parser bug")

    broken = dec.mav
    broken.parse_buffer = boom
    assert dec.decode(_hb()) == []
    assert dec.stats.errors == 1 and dec.stats.reasons == {"ValueError": 1}
    assert dec.mav is not broken
    assert [m.get_type() for m in dec.decode(_hb())] == ["HEARTBEAT"]


def test_the_dialect_message_decodes():
    from comms.dialect import footprint_messages
    import numpy as np

    msgs = footprint_messages(mavlink, 123, 0, np.zeros((3, 2)), np.ones(3), 10.0)
    dec = MavDecoder()
    got = dec.decode(b"".join(m.pack(ENC) for m in msgs))
    assert [m.get_type() for m in got] == ["GAS_FOOTPRINT"] * len(msgs)


@pytest.mark.parametrize("text,key", [("invalid MAVLink CRC in msgID 32", "crc"),
                                      ("unknown MAVLink message ID 60000", "unknown_msgid"),
                                      ("Bad prefix", "bad_prefix"),
                                      ("invalid incompat_flags 0x4", "bad_flags"),
                                      ("something new", "other")])
def test_bad_data_reasons(text, key):
    assert bad_data_reason(text) == key


def test_px4_mode_numbers_are_the_design_table():
    assert [int(m) for m in (Px4MainMode.MANUAL, Px4MainMode.ALTCTL, Px4MainMode.POSCTL,
                             Px4MainMode.AUTO, Px4MainMode.OFFBOARD)] == [1, 2, 3, 4, 6]
    assert [int(s) for s in (Px4AutoSubMode.READY, Px4AutoSubMode.TAKEOFF, Px4AutoSubMode.LOITER,
                             Px4AutoSubMode.MISSION, Px4AutoSubMode.RTL, Px4AutoSubMode.LAND)] == [1, 2, 3, 4, 5, 6]
    cm = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
    assert cm == (4 << 16) | (3 << 24)
    assert px4_mode_parts(cm) == (4, 3)
    assert px4_mode_parts(px4_custom_mode(Px4MainMode.OFFBOARD)) == (6, 0)


def test_ardupilot_mode_numbers_are_the_design_table():
    assert {m.name: int(m) for m in ArduCopterMode if m.name in
            ("STABILIZE", "AUTO", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE")} == {
        "STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}


def test_enum_values_equal_the_project_dialect():
    for name in enums.__all__:
        if name.startswith("MAV_"):
            assert getattr(enums, name) == getattr(mavlink, name), name
    assert (enums.MAV_AUTOPILOT_PX4, enums.MAV_AUTOPILOT_ARDUPILOTMEGA, enums.MAV_TYPE_QUADROTOR) == (12, 3, 2)
    assert enum_name("MAV_LANDED_STATE", enums.MAV_LANDED_STATE_ON_GROUND) == "ON_GROUND"
    assert enum_name("MAV_LANDED_STATE", 99) is None
