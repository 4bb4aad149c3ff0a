"""The recorder: the .tlog of a live GCS link replays with pymavlink's mavutil to the same
per-vehicle (and per-type) message counts the monitor received; the Zenoh log round-trips."""
from __future__ import annotations

import time
from collections import Counter

import pytest

from gs_helpers import GCS_IN, GCS_OUT, start_sim, stop_proc, wait_for

pytestmark = pytest.mark.timeout(60)


def test_tlog_replays_with_pymavlink_to_same_counts(tmp_path):
    from groundstation.gcs_link import GcsLink, GcsLinkConfig
    from groundstation.recorder import TlogWriter, read_tlog
    from groundstation.state import SwarmState

    off = 10
    sim = start_sim(3, 4.0, offset=off)
    state = SwarmState()
    tlog = TlogWriter(tmp_path / "mavlink.tlog")
    link = GcsLink(GcsLinkConfig(port=GCS_OUT + off, gcs_in_base=GCS_IN + off), state, on_raw=tlog.write).start()
    try:
        assert wait_for(lambda: len(state.vehicles) == 3, 15), "vehicles not heard"
        time.sleep(1.5)
        link.send_action("hold", 0)      # our own COMMAND_LONGs go into the tlog too
        assert wait_for(lambda: all(v.last_ack for v in state.vehicles.values()), 10)
        time.sleep(0.5)
    finally:
        link.close()
        tlog.close()
        stop_proc(sim)
    live = {s: Counter(v.counts) for s, v in state.vehicles.items()}
    replayed: dict[int, Counter] = {}
    for t, m in read_tlog(tmp_path / "mavlink.tlog"):
        replayed.setdefault(m.get_srcSystem(), Counter())[m.get_type()] += 1
        assert t > 1.6e9       # record timestamps are Unix epoch seconds
    for s in (1, 2, 3):
        # the vehicle's own component only: that is what state counts per vehicle
        assert replayed[s] == live[s], f"vehicle {s}: replay {replayed[s]} != live {live[s]}"
        assert live[s]["HEARTBEAT"] >= 3 and live[s]["COMMAND_ACK"] >= 1
    assert replayed[255]["COMMAND_LONG"] >= 3 and replayed[255]["HEARTBEAT"] >= 1
    assert sum(replayed[255].values()) == link.stats["sent"]


def test_tlog_format_is_what_mavutil_expects(tmp_path):
    """Hand-made records (8-byte big-endian µs + raw message) read back with plain mavutil."""
    from pymavlink import mavutil

    from comms.dialect import load_mavlink
    from groundstation.recorder import TlogWriter

    mav = load_mavlink()
    enc = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    w = TlogWriter(tmp_path / "x.tlog")
    t0 = 1_700_000_000.0
    for k in range(5):
        w.write(mav.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(enc), t0 + k)
    w.close()
    raw = (tmp_path / "x.tlog").read_bytes()
    assert int.from_bytes(raw[:8], "big") == int(t0 * 1e6)
    conn = mavutil.mavlink_connection(str(tmp_path / "x.tlog"))
    got = []
    while (m := conn.recv_match(type="HEARTBEAT")) is not None:
        got.append((m.get_srcSystem(), round(m._timestamp, 3)))
    conn.close()
    assert got == [(7, t0 + k) for k in range(5)]


def test_zenoh_log_round_trip_and_truncation(tmp_path):
    from groundstation.errors import RecordingError
    from groundstation.recorder import ZenohLogWriter, read_zenoh_log

    w = ZenohLogWriter(tmp_path / "z.log")
    recs = [("d2oc/sim/agent/1/status", b"abc", 10.0), ("@alive:d2oc/sim/alive/agent/1", b"\x01", 10.5),
            ("d2oc/sim/agent/2/samples", bytes(range(256)) * 10, 11.25)]
    for k, p, t in recs:
        w.write(k, p, t)
    w.close()
    back = [(r.key, r.payload, r.t_wall_s) for r in read_zenoh_log(tmp_path / "z.log")]
    assert back == recs
    data = (tmp_path / "z.log").read_bytes()
    (tmp_path / "cut.log").write_bytes(data[:-100])       # a crash mid-record
    assert [r.key for r in read_zenoh_log(tmp_path / "cut.log")] == [k for k, _, _ in recs[:2]]
    (tmp_path / "bad.log").write_bytes(b"not a log")
    with pytest.raises(RecordingError, match="bad magic"):
        list(read_zenoh_log(tmp_path / "bad.log"))
