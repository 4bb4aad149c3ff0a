"""A ground station killed mid-mission (SIGKILL) and started again on the same run folder: the
recorder writes a second ``.tlog`` and Zenoh log segment next to the first, neither is torn, and
the joined reading (recorder, replay, report) holds the records of both in time order.

Ports: MAVLink offset 60 (gs_helpers ranges), Zenoh 17660, HTTP 18090.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from gs_helpers import GCS_IN, GCS_OUT, start_sim, stop_proc
from polling import wait_or_fail

pytestmark = pytest.mark.timeout(180)

OFF, ZPORT, HTTP_PORT = 60, 17660, 18090


def _start_gs(out, log_path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "groundstation", "--mavlink-port", str(GCS_OUT + OFF),
         "--gcs-in-base", str(GCS_IN + OFF), "--zenoh-connect", f"tcp/127.0.0.1:{ZPORT}",
         "--http-port", str(HTTP_PORT), "--out", str(out), "--log-level", "INFO"],
        stdout=open(log_path, "ab"), stderr=subprocess.STDOUT)


def _frames(path) -> list[tuple[float, bytes]]:
    """Walk a .tlog record by record (8-byte µs + one MAVLink 2 frame); fail on any torn byte."""
    data, out, off = path.read_bytes(), [], 0
    while off < len(data):
        assert off + 10 <= len(data), f"{path.name}: torn record at byte {off}"
        assert data[off + 8] == 0xFD, f"{path.name}: no MAVLink 2 frame at byte {off + 8}"
        size = 12 + data[off + 9] + (13 if data[off + 10] & 1 else 0)
        assert off + 8 + size <= len(data), f"{path.name}: last record cut ({len(data) - off} of {8 + size} bytes)"
        out.append((int.from_bytes(data[off:off + 8], "big") / 1e6, data[off + 8:off + 8 + size]))
        off += 8 + size
    return out


def _mavlink_ok(frames) -> int:
    """Parse every frame with pymavlink's own parser; return how many decoded (CRC checked)."""
    from comms.dialect import load_mavlink
    mav = load_mavlink()
    parser = mav.MAVLink(None)
    parser.robust_parsing = False
    n = 0
    for _, raw in frames:
        msgs = parser.parse_buffer(raw) or []
        assert len(msgs) == 1 and msgs[0].get_type() != "BAD_DATA", f"frame {raw[:12].hex()} does not decode"
        n += 1
    return n


def test_gs_killed_and_restarted_writes_joined_segments(tmp_path):
    from comms import ZenohConfig, ZenohTransport, open_seed
    from groundstation.recorder import read_tlog, read_tlog_segments, read_zenoh_log, segment_paths
    from groundstation.replay import merged_records

    out, glog = tmp_path / "run", tmp_path / "gs.log"
    sim = start_sim(2, 4.0, offset=OFF)
    seed = net = gs = None
    stop_pub = threading.Event()
    try:
        seed = open_seed(f"tcp/127.0.0.1:{ZPORT}")
        net = ZenohTransport(ZenohConfig(connect_endpoints=(f"tcp/127.0.0.1:{ZPORT}",)), name="pub")
        tick = [0]

        def publish():
            while not stop_pub.wait(0.1):
                tick[0] += 1
                net.put("d2oc/sim/test/tick", tick[0].to_bytes(4, "big"))
        threading.Thread(target=publish, daemon=True).start()

        tl0, tl1 = out / "mavlink.tlog", out / "mavlink.1.tlog"
        gs = _start_gs(out, glog)
        # the first process records heartbeats of both vehicles and some Zenoh ticks
        wait_or_fail(lambda: tl0.is_file() and len(_frames(tl0)) >= 40, 60, "first segment records")
        wait_or_fail(lambda: (out / "zenoh.log").is_file() and sum(1 for _ in read_zenoh_log(out / "zenoh.log")) >= 5,
                     60, "first zenoh segment records")
        time.sleep(0.3)                 # kill it mid-write, not at a flush boundary we chose
        os.kill(gs.pid, signal.SIGKILL)
        gs.wait(10)
        size0 = tl0.stat().st_size
        gs = _start_gs(out, glog)
        wait_or_fail(lambda: tl1.is_file() and len(_frames(tl1)) >= 40, 60, "second segment records")
        wait_or_fail(lambda: (out / "zenoh.1.log").is_file()
                     and sum(1 for _ in read_zenoh_log(out / "zenoh.1.log")) >= 5, 60, "second zenoh segment")
        gs.send_signal(signal.SIGINT)   # a clean end this time: team run folder and report
        gs.wait(60)
        assert gs.returncode == 0, glog.read_text()[-3000:]
    finally:
        stop_pub.set()
        if gs is not None and gs.poll() is None:
            gs.kill()
            gs.wait(10)
        stop_proc(sim)
        if net is not None:
            net.close()
        if seed is not None:
            seed.close()

    assert [p.name for p in segment_paths(out, "mavlink.tlog")] == ["mavlink.tlog", "mavlink.1.tlog"]
    assert [p.name for p in segment_paths(out, "zenoh.log")] == ["zenoh.log", "zenoh.1.log"]
    assert tl0.stat().st_size == size0, "the restarted ground station touched the first segment"
    f0, f1 = _frames(tl0), _frames(tl1)
    # every record whole and decodable, and pymavlink's mavutil reads the same number
    assert _mavlink_ok(f0) == len(f0) and _mavlink_ok(f1) == len(f1)
    assert sum(1 for _ in read_tlog(tl0)) == len(f0) and sum(1 for _ in read_tlog(tl1)) == len(f1)
    assert {raw[5] for _, raw in f0} >= {1, 2} and {raw[5] for _, raw in f1} >= {1, 2}, "both vehicles in both"
    assert max(t for t, _ in f0) < min(t for t, _ in f1), "second segment starts after the crash"

    joined = [t for t, _ in read_tlog_segments(out)]
    assert len(joined) == len(f0) + len(f1) and joined == sorted(joined)
    assert joined[0] == pytest.approx(min(t for t, _ in f0), abs=1e-5)
    assert joined[-1] == pytest.approx(max(t for t, _ in f1), abs=1e-5)
    ticks = [int.from_bytes(r.payload, "big") for s in ("zenoh.log", "zenoh.1.log")
             for r in read_zenoh_log(out / s) if r.key == "d2oc/sim/test/tick"]
    assert ticks == sorted(ticks) and len(ticks) >= 10
    kinds = [(t, k) for t, k, _ in merged_records(out)]
    assert [t for t, _ in kinds] == sorted(t for t, _ in kinds)
    assert sum(k == "mav" for _, k in kinds) == len(joined)

    report = (out / "report.md").read_text()
    assert "## Recordings" in report and "| mavlink.tlog |" in report and "| mavlink.1.tlog |" in report
    assert f"| joined (2 segments) | {len(joined)} |" in report
