"""The flight sequence and the agent loop against the simulator's pure core, in virtual time
(no sockets): every message is packed and parsed as on the wire (tests/onboard/memsim.py)."""
from __future__ import annotations

import numpy as np
import pytest

from comms import CommandCode
from memsim import MemWorld
from onboard.flight import Phase
from sim_vehicle.modes import FlightMode

pytestmark = pytest.mark.timeout(60)


def _phases(agent):
    return [t.new for t in agent.flight.transitions]


def _setpoints(world, i=0):
    return [(t, m) for t, m in world.sent_by_agent[i] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def _entered(agent, phase):
    return [t.vehicle_time_s for t in agent.flight.transitions if t.new == phase]


def test_px4_sequence_steps_on_vehicle_time_and_streams_only_when_allowed():
    w = MemWorld(n=1, agent_kw=dict(steps=40, n_agents=1))
    a = w.agents[0]
    assert w.run_until(lambda: a.flight.finished, 200)
    assert _phases(a) == ["setup", "fence", "arming", "takeoff", "prestream", "enter_offboard", "mission",
                          "end_action", "landing", "disarming", "done"]
    assert a.flight.phase == Phase.DONE and a.mission.k == 40
    dts = np.diff(a.mission.times_s)
    assert np.allclose(dts, 0.2, atol=0.021)  # one step per Δt of vehicle time
    sps = _setpoints(w)
    t_pre, t_end = _entered(a, "prestream")[0], _entered(a, "end_action")[0]
    assert all(t_pre - 1e-9 <= t <= t_end + 1e-9 for t, _ in sps)
    rate = len(sps) / (t_end - t_pre)
    assert 9.0 <= rate <= 11.0  # 10 Hz of vehicle time (>= 5 Hz)
    assert all(m.type_mask == 0x0DC7 and np.isfinite([m.vx, m.vy, m.vz]).all()
               and np.hypot(m.vx, m.vy) <= 5.0 + 1e-9 for _, m in sps)
    assert not w.vehicle().armed and w.vehicle().landed
    texts = [m.text for _, m in w.sent_by_agent[0] if m.get_type() == "STATUSTEXT"]
    assert len(texts) == len(a.flight.transitions) and texts[-1].startswith("D2OC done")


def test_forced_hold_stops_setpoints_at_once_and_resume_reenters_offboard():
    w = MemWorld(n=1, agent_kw=dict(steps=200, n_agents=1))
    a, v = w.agents[0], w.vehicle()
    assert w.run_until(lambda: a.mission.k >= 20, 120)
    v.force_mode(FlightMode.HOLD)
    t_force = w.core.now_s
    assert w.run_until(lambda: a.flight.phase == Phase.PAUSED, 1.0)
    t_pause = w.core.now_s
    assert t_pause - t_force <= 0.2  # within one step
    n_sp, k_paused = len(_setpoints(w)), a.mission.k
    w.run_until(lambda: False, 10.0)  # 10 s: no setpoint, no step, no OFFBOARD request
    assert len(_setpoints(w)) == n_sp and a.mission.k == k_paused and v.mode == FlightMode.HOLD
    a.operator(CommandCode.RESUME)
    assert w.run_until(lambda: a.flight.phase == Phase.MISSION, 5.0)
    assert v.mode == FlightMode.OFFBOARD
    assert w.run_until(lambda: a.flight.finished, 120) and a.flight.phase == Phase.DONE


def test_link_loss_keeps_the_map_and_needs_link_and_operator():
    w = MemWorld(n=1, agent_kw=dict(steps=120, n_agents=1))
    a = w.agents[0]
    assert w.run_until(lambda: a.mission.k >= 15, 120)
    samples_before = a.mission.samples
    w.link_down[0] = True
    assert w.run_until(lambda: a.flight.phase == Phase.LINK_LOST, 1.6)
    a.operator(CommandCode.RESUME)  # during the outage: ignored
    w.run_until(lambda: False, 2.0)
    w.link_down[0] = False
    assert w.run_until(lambda: a.flight.phase == Phase.PAUSED, 1.0)
    w.run_until(lambda: False, 3.0)
    assert a.flight.phase == Phase.PAUSED and a.mission.samples is samples_before
    a.operator(CommandCode.RESUME)
    assert w.run_until(lambda: a.flight.phase == Phase.MISSION, 5.0)
    assert w.run_until(lambda: a.flight.finished, 120) and a.mission.k == 120


def test_operator_land_ends_the_mission_early():
    w = MemWorld(n=1, agent_kw=dict(steps=500, n_agents=1))
    a = w.agents[0]
    assert w.run_until(lambda: a.mission.k >= 10, 120)
    a.operator(CommandCode.LAND)
    assert w.run_until(lambda: a.flight.finished, 120)
    assert a.flight.phase == Phase.DONE and a.mission.k < 500
    assert "end_action" in _phases(a) and not w.vehicle().armed


def test_dry_run_computes_steps_without_arming_or_setpoints():
    w = MemWorld(n=1, agent_kw=dict(steps=20, n_agents=1, dry_run=True))
    a = w.agents[0]
    assert w.run_until(lambda: a.flight.finished, 30)
    assert _phases(a) == ["dry_run", "done"] and a.mission.k == 20
    assert not _setpoints(w) and not w.vehicle().armed
    assert not [m for _, m in w.sent_by_agent[0] if m.get_type() == "COMMAND_LONG" and m.command in (400, 22, 176)]


def test_ardupilot_sequence_in_guided():
    w = MemWorld(n=1, autopilot="ardupilot", agent_kw=dict(steps=30, n_agents=1, end_action="rtl"))
    a = w.agents[0]
    assert w.run_until(lambda: a.flight.finished, 300)
    assert _phases(a)[:6] == ["setup", "fence", "set_guided", "arming", "takeoff", "prestream"]
    assert "mission" in _phases(a) and a.flight.phase == Phase.DONE and a.mission.k == 30
    assert a.link.state.stack.name == "ardupilot" and not w.vehicle().armed


def test_two_agents_exchange_over_the_memory_bus_within_range():
    w = MemWorld(n=2, agent_kw=dict(steps=60))
    assert w.run_until(lambda: all(a.flight.finished for a in w.agents), 200)
    for a in w.agents:
        assert a.mission.merges and all(m["distance_m"] <= 20.0 for m in a.mission.merges)


def test_takeoff_lower_than_asked_still_reaches_mission_altitude():
    w = MemWorld(n=1, agent_kw=dict(steps=150, n_agents=1))
    a, v = w.agents[0], w.vehicle()
    w.drop_types.add("PARAM_SET")  # the vehicle never gets the agent's MIS_TAKEOFF_ALT (2.5 m default)
    assert w.run_until(lambda: a.flight.phase == Phase.MISSION, 60)
    assert any(t.reason.startswith("takeoff ended at 2.") for t in a.flight.transitions)
    assert w.run_until(lambda: a.link.state.altitude_m > 9.0, 30)  # the setpoints' altitude loop
    assert a.flight.phase == Phase.MISSION


def test_comm_loss_option_drops_received_peer_sets():
    w = MemWorld(n=2, agent_kw=dict(steps=60, comm_loss=0.95))
    assert w.run_until(lambda: all(a.flight.finished for a in w.agents), 200)
    merged = sum(len(a.mission.merges) for a in w.agents)
    published = sum(a.mission.counters["published"] for a in w.agents)
    assert published >= 20 and merged <= 0.3 * published


def test_a_map_pulling_at_the_edge_never_breaches_the_geofence(tmp_path):
    prior = tmp_path / "edge_prior.npz"
    pts = np.column_stack([np.linspace(60, 140, 30), np.full(30, 0.5)])  # all mass on the south edge
    np.savez(prior, points=pts, weights=np.ones(30))
    w = MemWorld(n=1, agent_kw=dict(steps=150, n_agents=1, prior_path=prior))
    a, v = w.agents[0], w.vehicle()
    min_y = []
    assert w.run_until(lambda: a.flight.phase == Phase.MISSION, 60)
    w.run_until(lambda: (min_y.append(v.truth_pos[1]) and False) or a.mission.done, 60)
    assert a.mission.done and v.mode == FlightMode.OFFBOARD and not v.fence_breached
    assert min(min_y) >= 3.5, min(min_y)  # stopped near the 5 m margin (braking planned), not at the edge
    assert a.setpoint_counters["fenced"] > 0 and min(min_y) < 12.0  # it did push toward the edge
