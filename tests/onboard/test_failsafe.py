"""Failsafe behaviour over real sockets: forced out of OFFBOARD, vehicle link outage, SIGTERM."""
from __future__ import annotations

import signal
import time

import pytest

from comms import CommandCode, FlightState
from onboard_helpers import (agent_args, control, phases, read_summary, set_vehicle_param, sim_args,
                      vehicle_status, wait_for)

pytestmark = pytest.mark.timeout(120)


def _in_mission(op, sysid: int, min_step: int):
    s = op.latest(sysid)
    return s is not None and s.flight_state == FlightState.OFFBOARD and s.mission_step >= min_step


def test_forced_out_of_offboard_stops_within_a_step_and_waits_for_resume(procs, tmp_path, operator_factory):
    procs.start("seed", ["-m", "comms", "seed", "--listen", "tcp/127.0.0.1:17502", "--duration-s", "110"])
    procs.start("sim", sim_args(1, 10))
    wait_for(lambda: vehicle_status(1), 10, what="sim_vehicle up")
    set_vehicle_param(1, "COM_OF_LOSS_T", 2.5)
    op = operator_factory(17502)
    out = tmp_path / "agent1"
    agent = procs.start("agent1", agent_args(1, 17502, out, "--steps", "250", agents=1))
    wait_for(lambda: _in_mission(op, 1, 20), 40, what="agent flying its mission")
    assert control({"op": "force_mode", "sysid": 1, "mode": "HOLD"})["ok"]
    forced = vehicle_status(1)
    t_forced, sp_forced = forced["sim_time_s"], forced["counters"]["accepted_setpoint"]
    wait_for(lambda: op.latest(1).flight_state == FlightState.FAILSAFE, 5, what="agent reporting the failsafe")
    time.sleep(1.5)  # 15 s of vehicle time: the agent must neither command nor re-enter OFFBOARD
    v = vehicle_status(1)
    assert v["mode"] == "HOLD", v
    assert v["counters"]["accepted_setpoint"] - sp_forced <= 2, (v["counters"], sp_forced)
    op.send(CommandCode.RESUME, 1)
    wait_for(lambda: vehicle_status(1)["mode"] == "OFFBOARD", 10, what="OFFBOARD again after RESUME")
    assert agent.wait(60) == 0, procs.log("agent1")[-3000:]
    s = read_summary(out)
    ph = phases(s)
    i = ph.index("paused")
    assert ph[i:i + 4] == ["paused", "prestream", "enter_offboard", "mission"], ph
    assert ph[-1] == "done" and s["steps_done"] == 250
    paused_t = s["transitions"][i]["vehicle_time_s"]
    assert paused_t <= t_forced + 0.2 + 0.1, (paused_t, t_forced)  # within one step of Δt = 0.2 s
    assert [c["command"] for c in s["operator_commands"]] == ["RESUME"]


def test_link_outage_holds_and_resumes_only_after_link_and_operator(procs, tmp_path, operator_factory):
    procs.start("seed", ["-m", "comms", "seed", "--listen", "tcp/127.0.0.1:17503", "--duration-s", "110"])
    procs.start("sim", sim_args(1, 5))
    wait_for(lambda: vehicle_status(1), 10, what="sim_vehicle up")
    op = operator_factory(17503)
    out = tmp_path / "agent1"
    agent = procs.start("agent1", agent_args(1, 17503, out, "--steps", "150", agents=1))
    wait_for(lambda: _in_mission(op, 1, 15), 40, what="agent flying its mission")
    step_before = op.latest(1).mission_step
    assert control({"op": "drop_link", "sysid": 1, "link": "api", "duration_s": 12.0})["ok"]  # 2.4 s wall
    wait_for(lambda: op.latest(1).flight_state == FlightState.FAILSAFE, 3, what="agent noticing the outage")
    op.send(CommandCode.RESUME, 1)  # during the outage: must not count
    wait_for(lambda: not vehicle_status(1)["links"]["api"]["down"], 6, what="link back")
    back = vehicle_status(1)
    assert back["mode"] == "HOLD"  # the vehicle's own offboard-loss failsafe
    time.sleep(1.5)
    v = vehicle_status(1)
    assert v["mode"] == "HOLD" and v["counters"]["accepted_setpoint"] == back["counters"]["accepted_setpoint"]
    assert op.latest(1).flight_state == FlightState.FAILSAFE
    op.send(CommandCode.RESUME, 1)
    wait_for(lambda: vehicle_status(1)["mode"] == "OFFBOARD", 10, what="OFFBOARD again after RESUME")
    assert agent.wait(60) == 0, procs.log("agent1")[-3000:]
    s = read_summary(out)
    ph = phases(s)
    i = ph.index("link_lost")
    assert ph[i - 1] == "mission" and ph[i:i + 5] == ["link_lost", "paused", "prestream", "enter_offboard", "mission"], ph
    assert s["steps_done"] == 150 and step_before >= 15  # the map and the step count were kept
    assert ph[-1] == "done"


def test_sigterm_mid_mission_saves_the_run_folder_and_holds(procs, tmp_path):
    from runfolder import read_run
    procs.start("sim", sim_args(1, 10))
    wait_for(lambda: vehicle_status(1), 10, what="sim_vehicle up")
    set_vehicle_param(1, "COM_OF_LOSS_T", 2.5)
    out = tmp_path / "agent1"
    agent = procs.start("agent1", agent_args(1, None, out, "--steps", "3000", agents=1))
    wait_for(lambda: (vehicle_status(1) or {}).get("mode") == "OFFBOARD"
             and vehicle_status(1)["counters"]["accepted_setpoint"] > 60, 40, what="mission under way")
    agent.send_signal(signal.SIGTERM)
    assert agent.wait(15) == 128 + signal.SIGTERM
    run = read_run(out)
    assert run.summary.exit["reason"].startswith("stopped (SIGTERM)")
    assert 10 <= len(run.trajectories[1]) < 3000
    assert len(run.maps[1][0]) > 100
    wait_for(lambda: vehicle_status(1)["mode"] == "HOLD", 3, what="vehicle holding after the agent left")
