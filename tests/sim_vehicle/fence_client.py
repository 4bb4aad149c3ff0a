"""A scripted agent for the fence tests (run as a process): upload a fence with the agent's own
state machine (onboard.fence.FenceUpload) over real UDP, take off, then stream 5 m/s east
towards the fence's edge until killed.

    python fence_client.py LISTEN_PORT VEHICLE_PORT px4|ardupilot

Prints one line per stage (FENCE ok ..., STREAMING); exits 3 on a failed stage.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from comms.geodesy import Geodetic  # noqa: E402
from mavclient import MavClient, mavlink, velocity_setpoint  # noqa: E402
from onboard.fence import FenceUpload, FenceUploadConfig, local_polygon_to_e7  # noqa: E402

SQUARE_M = [(-5.0, -5.0), (55.0, -5.0), (55.0, 55.0), (-5.0, 55.0)]
"""The fence in the vehicle's local frame (x east, y north): 40 m east of the start (15, 15)."""


def fail(what: str) -> None:
    print(f"FAILED {what}", flush=True)
    sys.exit(3)


def main() -> None:
    listen, vehicle, autopilot = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    c = MavClient(listen, vehicle, sysid=1, compid=191)
    if c.match("HEARTBEAT", 10, sysid=1) is None:
        fail("no heartbeat")
    for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME):
        c.command(1, 511, msg_id, 50000)
    c.send(mavlink.MAVLink_command_long_message(1, 1, 512, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
    home = c.match("HOME_POSITION", 5)
    if home is None:
        fail("no HOME_POSITION")
    ref = Geodetic.from_mavlink_int(home.latitude, home.longitude, home.altitude)
    verts = local_polygon_to_e7(SQUARE_M, ref, (home.y, home.x))
    up = FenceUpload(FenceUploadConfig(retry_s=0.5, attempts=6, timeout_s=20.0), 1, 1, verts, time.monotonic())
    while not up.finished:
        for m in up.poll(time.monotonic()):
            c.send(m)
        m = c.recv(0.05)
        if m is not None:
            up.feed(m, time.monotonic())
    if up.state != "done":
        fail(f"fence: {up.error}")
    print(f"FENCE ok {len(up.readback)} vertices read back", flush=True)
    if autopilot == "ardupilot":
        c.command(1, 176, 1, 4)  # GUIDED
    t_end = time.monotonic() + 30.0  # ArduPilot refuses until its EKF uses GPS
    while (ack := c.command(1, 400, 1)) is None or ack.result != 0:
        if time.monotonic() > t_end:
            fail("arm")
        time.sleep(0.3)
    if autopilot == "ardupilot":
        c.command(1, 22, 0, 0, 0, 0, 0, 0, 5.0)
    else:
        c.command(1, 22, *([math.nan] * 7))
    if c.match("LOCAL_POSITION_NED", 30, cond=lambda m: m.z < -2.0) is None:
        fail("takeoff")
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        c.send(velocity_setpoint(1, 0.0, 0.0, 0.0))
        c.drain(0.05)
    if autopilot == "px4":
        c.command(1, 176, 1, 6, 0)  # OFFBOARD
    print("STREAMING", flush=True)
    while True:  # until SIGKILL
        c.send(velocity_setpoint(1, 0.0, 5.0, 0.0))
        c.drain(0.05)


if __name__ == "__main__":
    main()
