"""No silent hangs: a pilot's RTL mid-mission ends the run once the vehicle has landed and
disarmed; a pause with no operator ends at its deadline. In memory (Agent.run on the simulator
core: exit code and run folder) and once over real UDP against sim_vehicle."""
from __future__ import annotations

import json
import time

import pytest

from memsim import MemWorld
from onboard.agent import EXIT_ABORTED
from onboard.flight import Phase
from sensor_world import run_agent
from sim_vehicle.modes import FlightMode

pytestmark = pytest.mark.timeout(240)


def _force_at_step(k: int, mode: FlightMode):
    done = []

    def hook(conn):
        a = conn.w.agents[conn.i]
        if not done and a.mission.k >= k:
            done.append(conn.w.core.now_s)
            conn.w.core.vehicles[conn.i].force_mode(mode)
    return hook, done


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_pilot_rtl_mid_mission_ends_cleanly_after_landing_and_disarm(tmp_path, autopilot):
    out = tmp_path / "run"
    w = MemWorld(n=1, autopilot=autopilot, transport=False,
                 agent_kw=dict(steps=2000, n_agents=1, out_dir=out, pause_timeout_s=3600.0))
    hook, forced = _force_at_step(20, FlightMode.RTL)
    code, _ = run_agent(w, max_s=400, hook=hook)
    a, v = w.agents[0], w.vehicle()
    assert forced, "the mission never reached step 20"
    assert code == EXIT_ABORTED and a.flight.phase == Phase.ABORTED
    assert not v.armed and v.landed and v.mode == FlightMode.RTL
    assert "landed and disarmed while paused" in a.flight.reason
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit"]["code"] == EXIT_ABORTED and summary["exit"]["phase"] == "aborted"
    assert (out / "maps.npz").is_file() and (out / "trajectories.npz").is_file()
    phases = [t["new"] for t in summary["transitions"]]
    assert phases[-2:] == ["paused", "aborted"]
    # from the pause on the agent commanded nothing: no setpoint, no mode change
    t_pause = next(t["vehicle_time_s"] for t in summary["transitions"] if t["new"] == "paused")
    late = [m for t, m in w.sent_by_agent[0] if t > t_pause + 0.3
            and m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG")
            and not (m.get_type() == "COMMAND_LONG" and m.command == 511)]
    assert late == []


def test_pause_without_an_operator_ends_at_the_deadline(tmp_path):
    out = tmp_path / "run"
    w = MemWorld(n=1, transport=False, agent_kw=dict(steps=2000, n_agents=1, out_dir=out, pause_timeout_s=8.0))
    hook, forced = _force_at_step(10, FlightMode.HOLD)
    code, _ = run_agent(w, max_s=200, hook=hook)
    a = w.agents[0]
    assert forced and code == EXIT_ABORTED
    assert "paused for 8 s without an operator command" in a.flight.reason
    t_pause = next(t.wall_s for t in a.flight.transitions if t.new == "paused")
    t_end = a.flight.transitions[-1].wall_s
    assert 8.0 <= t_end - t_pause <= 8.5
    assert w.vehicle().armed and w.vehicle().mode == FlightMode.HOLD  # the agent left it hovering in Hold
    assert json.loads((out / "summary.json").read_text())["exit"]["code"] == EXIT_ABORTED
    assert (out / "maps.npz").is_file() and (out / "trajectories.npz").is_file()


class _Everything(set):
    """A drop_in set that holds every message type: the vehicle's link goes silent."""

    def __contains__(self, item) -> bool:
        return True


def test_link_lost_without_an_operator_ends_at_the_deadline_with_a_run_folder(tmp_path):
    out = tmp_path / "run"
    w = MemWorld(n=1, transport=False, agent_kw=dict(steps=2000, n_agents=1, out_dir=out, pause_timeout_s=8.0))
    cut = []

    def hook(conn):
        if not cut and conn.w.agents[0].mission.k >= 10:
            cut.append(conn.w.core.now_s)
            conn.drop_in = _Everything()   # nothing more from the vehicle, for good
    code, _ = run_agent(w, max_s=200, hook=hook)
    a = w.agents[0]
    assert cut and code == EXIT_ABORTED and a.flight.phase == Phase.ABORTED
    assert "vehicle link lost for 8 s" in a.flight.reason
    t_lost = next(t.wall_s for t in a.flight.transitions if t.new == "link_lost")
    assert 8.0 <= a.flight.transitions[-1].wall_s - t_lost <= 8.5
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit"]["code"] == EXIT_ABORTED and summary["exit"]["phase"] == "aborted"
    assert [t["new"] for t in summary["transitions"]][-2:] == ["link_lost", "aborted"]
    assert (out / "maps.npz").is_file() and (out / "trajectories.npz").is_file()


def test_an_operator_command_during_the_pause_restarts_the_deadline(tmp_path):
    from comms import CommandCode
    w = MemWorld(n=1, transport=False, agent_kw=dict(steps=2000, n_agents=1, pause_timeout_s=8.0))
    sent = []

    def hook(conn):
        a = conn.w.agents[0]
        if a.mission.k >= 10 and not sent:
            conn.w.core.vehicles[0].force_mode(FlightMode.HOLD)
            sent.append(conn.w.core.now_s)
        elif sent and len(sent) == 1 and conn.w.core.now_s >= sent[0] + 6.0:
            a.operator(CommandCode.HOLD, "pytest")  # the operator is reachable: the deadline restarts
            sent.append(conn.w.core.now_s)
    code, _ = run_agent(w, max_s=200, hook=hook)
    a = w.agents[0]
    assert code == EXIT_ABORTED and len(sent) == 2
    assert a.flight.transitions[-1].wall_s - sent[1] >= 8.0 - 0.05


@pytest.mark.timeout(300)
def test_rtl_takeover_over_real_udp_ends_with_exit_3_and_a_run_folder(procs, tmp_path):
    from onboard_helpers import agent_args, control, read_summary, sim_args, wait_for
    procs.start("sim", sim_args(1, 10.0))
    out = tmp_path / "agent1"
    agent = procs.start("agent1", agent_args(1, None, out, "--steps", "3000", "--agents", "1",
                                             "--pause-timeout-s", "600", agents=1))
    wait_for(lambda: "-> mission" in procs.log("agent1"), 150, "the agent in mission")
    time.sleep(2.0)  # ~20 s of mission at 10x
    control({"op": "force_mode", "sysid": 1, "mode": "RTL"})
    rc = wait_for(lambda: agent.poll(), 200, "the agent to exit after the RTL landing")
    s = read_summary(out)
    assert rc == EXIT_ABORTED and s["exit"]["phase"] == "aborted", procs.log("agent1")[-3000:]
    assert "landed and disarmed while paused" in s["exit"]["reason"]
    assert [t["new"] for t in s["transitions"]][-2:] == ["paused", "aborted"]
    assert s["steps_done"] > 10 and (out / "maps.npz").is_file()
