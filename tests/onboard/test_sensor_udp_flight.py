"""Over real UDP: sim_vehicle, an agent process with --require-sensor reading a fake line-protocol
methane sensor process (its own clock, an unknown offset, running at the simulator's speed-up).
The agent arms only once readings flow, flies on them, and returns home when the sensor dies:
exit 3, run folder with the sensor counters."""
from __future__ import annotations

import socket
import time

import pytest

from onboard.agent import EXIT_ABORTED
from onboard_helpers import agent_args, read_summary, sim_args, wait_for

pytestmark = pytest.mark.timeout(300)

SPEEDUP = 10.0
SENSOR = r"""
import socket, sys, time
port, speedup = int(sys.argv[1]), float(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.monotonic()
while True:
    t = 777.0 + (time.monotonic() - t0) * speedup      # the sensor's own clock
    body = f"CH4,{t:.3f},2.400,31.5"
    cs = 0
    for ch in body.encode():
        cs ^= ch
    s.sendto(f"${body}*{cs:02X}\r\n".encode(), ("127.0.0.1", port))
    time.sleep(0.02)
"""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_require_sensor_over_udp_arms_on_readings_and_returns_home_when_the_sensor_dies(procs, tmp_path):
    port = _free_udp_port()
    procs.start("sim", sim_args(1, SPEEDUP))
    out = tmp_path / "agent1"
    agent = procs.start("agent1", agent_args(
        1, None, out, "--steps", "3000", "--agents", "1", "--require-sensor", "--sensor", f"udp://127.0.0.1:{port}",
        "--sensor-time", "sensor", "--sensor-background", "1.9", "--sensor-scale", "1e-4",
        "--no-readings-warn-s", "5", "--require-sensor-wait-s", "150", agents=1))
    wait_for(lambda: "waiting up to 150 s before arming" in procs.log("agent1"), 60, "the agent waiting for readings")
    assert "-> takeoff" not in procs.log("agent1")
    sensor = procs.start("sensor", ["-c", SENSOR, str(port), str(SPEEDUP)])
    wait_for(lambda: "-> mission" in procs.log("agent1"), 120, "the agent in mission on the sensor's readings")
    time.sleep(2.0)  # ~20 s of mission
    sensor.kill()
    rc = wait_for(lambda: agent.poll(), 200, "the agent to exit after returning home")
    log = procs.log("agent1")
    assert rc == EXIT_ABORTED, log[-3000:]
    s = read_summary(out)
    assert "gas readings stopped in flight (--require-sensor): returned home" in s["exit"]["reason"]
    ph = [t["new"] for t in s["transitions"]]
    assert ph[ph.index("mission") + 1] == "end_action" and ph[-1] == "aborted"
    sen = s["sensor"]
    assert sen["kind"] == "udp" and sen["placed"] > 50 and sen["bad_lines"] == {} and sen["refused_streams"] == {}
    t_arming = next(t["vehicle_time_s"] for t in s["transitions"] if t["new"] == "arming")
    # the sensor clock (777 s at its start, shortly after the agent began waiting) vs vehicle time;
    # loose: the simulator runs a little under its 10x under load while the fake sensor's clock
    # runs at exactly 10x wall, so the offset drifts by up to ~0.5 s per wall second
    assert abs(sen["clock_offset_s"] - (t_arming - 777.0)) < 10.0
    assert "NO GAS READINGS" in log
