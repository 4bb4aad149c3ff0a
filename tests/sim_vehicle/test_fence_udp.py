"""The fence against the simulator over real UDP: a scripted agent process (fence_client.py, the
agent's own FenceUpload) uploads it, a ground station on the GCS link reads it back, and the
agent, SIGKILLed while it flies towards the edge, leaves a vehicle that stops inside the fence."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavclient import API_IN, API_OUT, GCS_IN, GCS_OUT, MavClient, mavlink
from sim_vehicle.fence import polygon_field_m, signed_distance_m

pytestmark = pytest.mark.timeout(120)
CLIENT = Path(__file__).resolve().parent / "fence_client.py"
FENCE = mavlink.MAV_MISSION_TYPE_FENCE


def _start_client(offset: int, autopilot: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(CLIENT), str(API_OUT + offset), str(API_IN + offset), autopilot],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))


def _wait_line(proc: subprocess.Popen, word: str, timeout_s: float) -> list[str]:
    lines, end = [], time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.strip())
        if line.startswith(word) or line.startswith("FAILED"):
            break
    assert lines and lines[-1].startswith(word), lines
    return lines


def _download(gcs: MavClient) -> list:
    gcs.send(mavlink.MAVLink_mission_request_list_message(1, 1, FENCE))
    n = gcs.match("MISSION_COUNT", 3, cond=lambda m: m.mission_type == FENCE).count
    items = []
    for seq in range(n):
        gcs.send(mavlink.MAVLink_mission_request_int_message(1, 1, seq, FENCE))
        items.append(gcs.match("MISSION_ITEM_INT", 3, cond=lambda m, s=seq: m.seq == s))
    gcs.send(mavlink.MAVLink_mission_ack_message(1, 1, mavlink.MAV_MISSION_ACCEPTED, FENCE))
    return items


@pytest.mark.parametrize("autopilot, kill_x_m, offset", [("px4", 41.0, 610), ("ardupilot", 37.0, 620)])
def test_fence_uploaded_read_back_and_a_killed_agent_stops_at_it(sim_factory, autopilot, kill_x_m, offset):
    st = sim_factory(1, offset, "--speedup", "3", "--autopilot", autopilot, "--ekf-wait-s", "2")
    gcs = MavClient(GCS_OUT + offset, GCS_IN + offset)
    proc = _start_client(offset, autopilot)
    try:
        _wait_line(proc, "FENCE ok", 60)
        # uploaded on the API link, read back on the GCS link: the same degE7 vertices
        stored = st.call(lambda s: [(v.lat_e7, v.lon_e7) for v in s.core.vehicles[0].geofence.vertices])
        items = _download(gcs)
        assert len(stored) == 4 and [(i.x, i.y) for i in items] == stored
        assert all(i.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION for i in items)
        poly = st.call(lambda s: polygon_field_m(s.core.vehicles[0].geofence.vertices, s.core.vehicles[0].cfg.origin))
        _wait_line(proc, "STREAMING", 60)
        end = time.monotonic() + 40
        while st.call(lambda s: float(s.core.vehicles[0].truth_pos[0])) < kill_x_m:
            assert time.monotonic() < end, "the vehicle never flew towards the edge"
            assert proc.poll() is None
            time.sleep(0.01)
        # the agent dies at full speed, 14 m (PX4, before its predictive fence acts) or 18 m
        # (ArduPilot, which keeps the last setpoint for GUID_TIMEOUT = 3 s: 15 m) before the edge
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        speed = st.call(lambda s: float(np.hypot(*s.core.vehicles[0].truth_vel[:2])))
        assert speed > 4.0
        worst, t_end = -np.inf, time.monotonic() + 8.0  # 24 s of sim time at 3x
        while time.monotonic() < t_end:
            p = st.call(lambda s: s.core.vehicles[0].truth_pos.copy())
            worst = max(worst, signed_distance_m(poly, p))
            time.sleep(0.01)
        vel = st.call(lambda s: s.core.vehicles[0].truth_vel.copy())
        assert worst < 0.0, f"{autopilot}: left the fence by {worst:.2f} m"
        assert np.hypot(*vel[:2]) < 0.3  # it stopped
        assert st.call(lambda s: s.core.vehicles[0].armed)  # and hovers there, armed, for the pilot
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)
        if proc.stdout:
            proc.stdout.close()
        gcs.close()
