"""The launcher's pure parts around the loop: progress line and pacing, mission clock, auto-resume
pacing, the per-tick sample read from a SwarmState, and every process's command line."""
from __future__ import annotations

from pathlib import Path

import pytest

from groundstation.errors import ConfigError
from groundstation.launch import (AutoResume, Every, Fault, MissionClock, MissionConfig, Sample, agent_argv,
                                  progress_line, sim_argv)


def test_progress_line_before_and_during_the_mission():
    before = Sample(sim_time_s=3.0)
    assert progress_line(1.25, before, 3000, 5) == (
        "[mission] wall    1.2 s | sim     3.0 s | mission t    0.0 s | steps - | agents up 0/5 | team W2 -")
    during = Sample(sim_time_s=130.0, first_offboard_s=10.0, agents_up=4, steps=(590, 600, 597), w2_team_m=21.456)
    assert progress_line(30.0, during, 3000, 5) == (
        "[mission] wall   30.0 s | sim   130.0 s | mission t  120.0 s | steps 590-600/3000 | agents up 4/5 | "
        "team W2 21.46 m")


def test_every_is_due_first_then_once_per_period():
    e = Every(2.0)
    assert [e.due(t) for t in (0.0, 0.1, 1.9, 2.0, 2.5, 4.1, 4.2)] == [True, False, False, True, False, True, False]


def test_mission_clock_start_end_and_speedup_held():
    c = MissionClock()
    assert not c.observe(100.0, Sample(sim_time_s=5.0))                      # no OFFBOARD yet
    c.mark_end(101.0, 6.0)                                                   # nothing to end before a start
    assert c.mission_wall_s is None and c.speedup_held is None
    assert c.observe(102.0, Sample(sim_time_s=12.0, first_offboard_s=11.5))
    assert not c.observe(103.0, Sample(sim_time_s=18.0, first_offboard_s=11.5))   # once
    assert c.start_sim_s == 11.5    # the vehicles' first OFFBOARD: mission time 0 for faults and events
    c.mark_end(112.0, 72.0)
    c.mark_end(150.0, 300.0)                                                 # the first end counts
    assert c.mission_wall_s == 10.0 and c.speedup_held == pytest.approx(6.0)


def test_sample_mission_time():
    assert Sample(sim_time_s=9.0).mission_time_s is None
    assert Sample(sim_time_s=9.0, first_offboard_s=4.0).mission_time_s == 5.0


def test_auto_resume_paces_per_agent_in_sim_time_and_skips_exited():
    r = AutoResume(every_s=10.0)
    s = lambda t, paused: Sample(sim_time_s=t, paused=paused)
    assert r.due(s(100.0, {2: "AUTO.LOITER", 3: "AUTO.LOITER"}), running={1, 2}) == [(2, "AUTO.LOITER")]
    assert r.due(s(105.0, {2: "AUTO.LOITER"}), running={1, 2}) == []
    assert r.due(s(110.0, {2: "AUTO.LOITER", 1: "POSCTL"}), running={1, 2}) == [(1, "POSCTL"), (2, "AUTO.LOITER")]
    assert r.due(s(200.0, {2: "AUTO.LOITER"}), running={1}) == []          # agent 2's process is gone


def test_sample_state_reads_a_swarm_state():
    from comms import FlightState
    from groundstation.launch import sample_state
    from groundstation.state import AgentState, SwarmState, VehicleState

    class Status:
        def __init__(self, step, total, fs):
            self.mission_step, self.steps_total, self.flight_state = step, total, fs

    st = SwarmState()
    st.sim_time_s = 42.0
    st.vehicles[1] = VehicleState(sysid=1, first_seen_wall_s=0.0, landed_state=2, traj=[(12.0, 0.0, 0.0), (13.0, 1.0, 1.0)])
    st.vehicles[2] = VehicleState(sysid=2, first_seen_wall_s=0.0, landed_state=1, traj=[(11.0, 5.0, 5.0)])
    st.agents[1] = AgentState(sysid=1, alive=True, status=Status(100, 3000, FlightState.FAILSAFE))
    st.agents[2] = AgentState(sysid=2, alive=False, status=Status(3000, 3000, FlightState.FAILSAFE))
    st.series["w2_map"] += [30.0, None]
    s = sample_state(st)
    assert s.sim_time_s == 42.0 and s.first_offboard_s == 11.0 and s.mission_time_s == 31.0
    assert s.landed == {1: 2, 2: 1} and s.agents_up == 1 and s.steps == (100, 3000) and s.w2_team_m == 30.0
    assert set(s.paused) == {1}                     # agent 2 is down and done


def test_process_command_lines_carry_the_config():
    cfg = MissionConfig(n=3, speedup=4.0, port_offset=100, zenoh_port=17000, ai=False, comm_loss=0.2, seed=7)
    sim = sim_argv("py", cfg, "/f.npz", ["--signing-key", "k"])
    assert sim[:3] == ["py", "-m", "sim_vehicle"]
    flags = dict(zip(sim[3::2], sim[4::2]))
    assert flags["--n"] == "3" and flags["--speedup"] == "4.0" and flags["--seed"] == "7"
    assert flags["--api-out-base"] == "14640" and flags["--gcs-out"] == "14650" and flags["--control-port"] == "14699"
    assert sim[-2:] == ["--signing-key", "k"]
    ag = agent_argv("py", cfg, 2, "/p.npz", Path("/out"), [], [])
    assert ag[ag.index("--connect") + 1] == "udpin://127.0.0.1:14641"
    assert ag[ag.index("--out") + 1] == "/out/agents/agent2"
    assert ag[ag.index("--zenoh-connect") + 1] == "tcp/127.0.0.1:17000"
    assert "--no-ai" in ag and ag[ag.index("--comm-loss") + 1] == "0.2"
    assert "--no-ai" not in agent_argv("py", MissionConfig(n=3), 1, "/p.npz", Path("/o"), [], [])


@pytest.mark.parametrize("kw, needle", [
    ({"n": 0}, "--n"),
    ({"comm_loss": 1.0}, "--comm-loss"),
    ({"n": 2, "faults": (Fault("kill_agent", 5, 10.0),)}, "only 1..2 exist"),
])
def test_mission_config_refuses(kw, needle):
    with pytest.raises(ConfigError, match=needle):
        MissionConfig(**kw)
