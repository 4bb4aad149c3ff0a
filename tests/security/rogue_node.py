"""A rogue node on the MAVLink network (run as its own process by the security tests).

    python tests/security/rogue_node.py --sysid 1 --agent-port 55540 --vehicle-port 55580 \
        --vehicle-port 59570 --duration-s 6 --rate-hz 50

It holds no key: everything it sends is unsigned MAVLink 2, from its own UDP socket.

- to every ``--agent-port`` (where an onboard agent listens for its vehicle): HEARTBEATs that
  claim to be vehicle ``--sysid`` (component 1, PX4) in AUTO.LOITER (Hold), disarmed, standby;
- to every ``--vehicle-port`` (where the vehicle listens): a GCS HEARTBEAT (so a vehicle that
  learns its peer from the first sender would start talking to us), COMMAND_LONG NAV_LAND and
  DO_SET_MODE AUTO.LOITER, each sent once as a GCS (255/190) and once as the vehicle's own
  companion (sysid/191).

On exit it writes one JSON line with what it sent to stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from comms.dialect import load_mavlink  # noqa: E402

M = load_mavlink()
PX4_AUTOPILOT = 12
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_STATE_STANDBY = 3
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
PX4_MAIN_AUTO, PX4_SUB_LOITER = 4, 3
PX4_HOLD_CUSTOM_MODE = (PX4_MAIN_AUTO << 16) | (PX4_SUB_LOITER << 24)
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176


def frames(sysid: int) -> tuple[list[bytes], list[bytes]]:
    """(to the agent, to the vehicle): unsigned frames, packed once."""
    as_vehicle = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    as_gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
    as_companion = M.MAVLink(None, srcSystem=sysid, srcComponent=191)
    hold_hb = M.MAVLink_heartbeat_message(MAV_TYPE_QUADROTOR, PX4_AUTOPILOT, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                          PX4_HOLD_CUSTOM_MODE, MAV_STATE_STANDBY, 3)
    to_agent = [hold_hb.pack(as_vehicle)]
    to_vehicle = [M.MAVLink_heartbeat_message(MAV_TYPE_GCS, 8, 0, 0, 4, 3).pack(as_gcs)]
    for mav in (as_gcs, as_companion):
        to_vehicle.append(M.MAVLink_command_long_message(sysid, 1, MAV_CMD_NAV_LAND, 0, 0, 0, 0, math.nan,
                                                         math.nan, math.nan, math.nan).pack(mav))
        to_vehicle.append(M.MAVLink_command_long_message(sysid, 1, MAV_CMD_DO_SET_MODE, 0, 1.0,
                                                         float(PX4_MAIN_AUTO), float(PX4_SUB_LOITER),
                                                         0, 0, 0, 0).pack(mav))
    return to_agent, to_vehicle


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rogue_node")
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--agent-port", type=int, action="append", default=[])
    p.add_argument("--vehicle-port", type=int, action="append", default=[])
    p.add_argument("--rate-hz", type=float, default=50.0, help="bursts per second to every target")
    p.add_argument("--duration-s", type=float, default=5.0)
    args = p.parse_args(argv)
    to_agent, to_vehicle = frames(args.sysid)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((args.host, 0))
    sent = {"to_agent": 0, "to_vehicle": 0, "errors": 0}
    period = 1.0 / args.rate_hz
    end = time.monotonic() + args.duration_s
    nxt = time.monotonic()
    while time.monotonic() < end:
        for port in args.agent_port:
            for f in to_agent:
                try:
                    sock.sendto(f, (args.host, port))
                    sent["to_agent"] += 1
                except OSError:
                    sent["errors"] += 1
        for port in args.vehicle_port:
            for f in to_vehicle:
                try:
                    sock.sendto(f, (args.host, port))
                    sent["to_vehicle"] += 1
                except OSError:
                    sent["errors"] += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    sock.close()
    sys.stdout.write(json.dumps(sent) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
