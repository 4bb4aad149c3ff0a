"""``sim_vehicle`` killed mid-mission and started again on the same ports: the agent holds (link
lost, then paused: no setpoints, no arming on its own), and only the operator's RESUME (Zenoh
command, as the ground station sends it) makes it set the restarted vehicle up again, arm, take off
and finish its remaining steps; exit 0 with its run folder. Real processes over UDP.

Zenoh port 17590 (this package's range).
"""
from __future__ import annotations

import os
import signal
import time

import pytest

from comms import CommandCode, FlightState
from onboard_helpers import (agent_args, phases, read_summary, sim_args, vehicle_status,
                             wait_for)

pytestmark = pytest.mark.timeout(300)

ZPORT = 17590
STEPS = 200


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (/proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _in_mission(op, sysid: int, min_step: int):
    s = op.latest(sysid)
    return s is not None and s.flight_state == FlightState.OFFBOARD and s.mission_step >= min_step


def test_sim_restart_holds_then_resumes_on_operator_command(procs, tmp_path, operator_factory):
    procs.start("seed", ["-m", "comms", "seed", "--listen", f"tcp/127.0.0.1:{ZPORT}", "--duration-s", "280"])
    sim = procs.start("sim", sim_args(1, 5))
    wait_for(lambda: vehicle_status(1), 20, what="sim_vehicle up")
    op = operator_factory(ZPORT)
    out = tmp_path / "agent1"
    agent = procs.start("agent1", agent_args(1, ZPORT, out, "--steps", str(STEPS), agents=1,
                                             ) + ["--pause-timeout-s", "240"])
    wait_for(lambda: _in_mission(op, 1, 15), 90, what="agent flying its mission")

    sim.send_signal(signal.SIGKILL)     # the simulator crashes: the vehicle vanishes
    sim.wait(10)
    step_at_crash = op.latest(1).mission_step
    wait_for(lambda: op.latest(1).flight_state == FlightState.FAILSAFE, 20, what="agent reporting link lost")
    wait_for(lambda: "-> link_lost" in procs.log("agent1"), 10, what="link_lost in the agent log")
    cpu0, wall0 = _cpu_s(agent.pid), time.monotonic()
    time.sleep(3.0)
    cpu_share = (_cpu_s(agent.pid) - cpu0) / (time.monotonic() - wall0)
    assert agent.poll() is None, procs.log("agent1")[-3000:]       # held, not crashed
    assert cpu_share < 0.5, f"the agent spins without its vehicle: {cpu_share:.0%} of a core"
    assert op.latest(1).mission_step <= step_at_crash + 1          # and not stepping without a vehicle

    procs.start("sim2", sim_args(1, 5))   # a fresh vehicle: on the ground, disarmed, at its spawn point
    wait_for(lambda: vehicle_status(1), 20, what="sim_vehicle back")
    wait_for(lambda: "link back: waiting for RESUME" in procs.log("agent1"), 30, what="agent seeing the vehicle back")
    time.sleep(2.0)                       # 10 s of vehicle time: the agent must not arm on its own
    v = vehicle_status(1)
    assert not v["armed"] and v["counters"]["accepted_setpoint"] == 0, v
    assert op.latest(1).flight_state == FlightState.FAILSAFE
    assert agent.poll() is None

    op.send(CommandCode.RESUME, 1)
    wait_for(lambda: vehicle_status(1)["armed"], 60, what="the restarted vehicle armed after RESUME")
    wait_for(lambda: vehicle_status(1)["mode"] == "OFFBOARD", 90, what="OFFBOARD again after takeoff")
    rc = wait_for(lambda: agent.poll() is not None, 120, what="the agent to finish") and agent.returncode
    assert rc == 0, procs.log("agent1")[-4000:]
    s = read_summary(out)
    ph = phases(s)
    i = ph.index("link_lost")
    assert ph[i - 1] == "mission" and ph[i + 1] == "paused", ph
    after = ph[i + 2:]
    # RESUME on a restarted vehicle: the setup again (streams, parameters, its lost fence), arm, take off, mission
    assert after[:3] == ["setup", "fence", "arming"] and "takeoff" in after and "mission" in after, ph
    assert ph[-1] == "done" and s["steps_done"] == STEPS, (ph, s["steps_done"])
    assert step_at_crash >= 15 and [c["command"] for c in s["operator_commands"]] == ["RESUME"]
    assert (out / "maps.npz").is_file() and (out / "trajectories.npz").is_file()


def test_a_restart_late_in_a_flight_resumes_on_the_new_clock():
    """The same restart in memory (the agent against the simulator's core), 120 s of vehicle time
    into the flight: the marks the agent stamped in the old vehicle time (last setpoint, status,
    position, step) must not hold back the setpoints on the new clock, which starts near 0. They
    did: after RESUME the restarted vehicle refused OFFBOARD for want of setpoints, and the agent
    paused again ("vehicle stays in hold"); the CI run above flakes the same way when the agent's
    start-up is slow enough to put its crash late in vehicle time."""
    from memsim import MemWorld
    from onboard.flight import Phase
    from sim_vehicle.modes import FlightMode
    w = MemWorld(n=1, transport=False, agent_kw=dict(steps=3000, n_agents=1, pause_timeout_s=3600.0))
    a = w.agents[0]
    assert w.run_until(lambda: a.flight.phase == Phase.MISSION and w.core.now_s > 120.0, 300)
    steps_before = a.mission.k
    w.link_down[0] = True                                  # the simulator crashes
    assert w.run_until(lambda: a.flight.phase == Phase.LINK_LOST, 30)
    w.restart_simulator()
    w.link_down[0] = False
    assert w.run_until(lambda: a.flight.phase == Phase.PAUSED, 30)
    assert a.link.state.clock_restarts == 1 and a.link.state.vehicle_time_s < 30.0
    assert not w.vehicle().armed
    a.operator(CommandCode.RESUME, "pytest")
    assert w.run_until(lambda: w.vehicle().mode == FlightMode.OFFBOARD, 60), (a.flight.phase, w.vehicle().mode)
    assert w.vehicle().counters["accepted_setpoint"] > 0
    assert w.run_until(lambda: a.mission.k >= steps_before + 25, 30), (a.mission.k, steps_before)
    assert a.flight.phase == Phase.MISSION


def test_a_restart_while_the_sensor_is_silent_does_not_claim_the_readings_back(caplog):
    """A vehicle that reboots while its agent warns of no gas readings: silence counts again from
    the new clock, and "gas readings back" waits for a reading."""
    import logging

    from memsim import MemWorld
    w = MemWorld(n=1, transport=False, agent_kw=dict(steps=50, n_agents=1))
    a = w.agents[0]
    a._sensor_warned_t = 40.0                     # warned at vehicle time 40 s; then the reboot
    a.link.state.clock_restarts += 1
    a._vehicle_clock_restarted()
    with caplog.at_level(logging.WARNING, logger="onboard.agent"):
        assert a._watch_sensor(0.5) is False      # no reading yet on the new clock
        assert "gas readings back" not in caplog.text
        warn_s = a.cfg.sensor.no_readings_warn_s
        assert a._watch_sensor(0.5 + warn_s + 1.0) is False
        assert "NO GAS READINGS" in caplog.text   # warned again on the new clock
