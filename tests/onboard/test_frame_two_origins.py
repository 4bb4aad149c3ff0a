"""Issue 16, "what it must show": two vehicles whose EKF origins are 40 m apart map one plume.

In process (tests/onboard/memsim.py: the simulator's pure core and two Agents with the sample
exchange on, every MAVLink message packed and parsed as on the wire, virtual time):

- with the mission frame (each agent maps its vehicle's local frame through GPS_GLOBAL_ORIGIN),
  the merged team map scores the same W2 as with one shared EKF origin, within the run-to-run
  spread;
- with the old behaviour forced (no mission origin: the vehicle's local frame is the mission
  frame), the same flight gives a measurably wrong map, so this test fails on the code before
  the mission frame was wired.

Plus one real-UDP check: ``python -m onboard --mission-origin`` against ``python -m sim_vehicle
--ekf-origin spawn`` asks for GPS_GLOBAL_ORIGIN and flies and records in the mission frame.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from comms.geodesy import Geodetic
from onboard.framing import FrameSettings
from runfolder.teammap import team_map
from sim_vehicle.geo import GeoOrigin
from sim_vehicle.world.metrics import grid_measure, w2

from memsim import MemWorld
from onboard_helpers import API_IN, API_OUT, GCS_IN, GCS_OUT, agent_args, read_summary

FIELD = GeoOrigin(47.397742, 8.545594, 488.0)  # sim_vehicle's default field origin
MISSION_ORIGIN = FIELD.geodetic  # the mission frame about the field origin: comparable to the truth
STEPS = 100
# Both vehicles start 12 m apart (in exchange range) on the plume's western edge, where a short
# mission already measures a lot; the team map is scored against the field's truth. EKF origins:
# vehicle 1 at its start point (PX4 SITL's rule), vehicle 2 32 m east and 24 m north of that:
# 40 m apart. SHARED is the same flight with one EKF origin for both.
S1, S2 = (55.0, 110.0), (67.0, 110.0)
APART = [dict(start_pos_m=S1, ekf_origin_m=S1), dict(start_pos_m=S2, ekf_origin_m=(S1[0] + 32.0, S1[1] + 24.0))]
SHARED = [dict(start_pos_m=S1, ekf_origin_m=S1), dict(start_pos_m=S2, ekf_origin_m=S1)]

W2_SPREAD_M = 0.8
"""Run-to-run spread of the team map's W2 for this flight with one shared EKF origin, measured over
seeds 0..3 (the simulator's sensor noise and the agent seed): W2 = 33.92, 33.16, 33.31, 33.24 m,
max − min = 0.76 m. The mission frame with origins 40 m apart must land within it of the shared run. (Same seed, the two runs fly the same trajectories up to the float32 LOCAL_POSITION_NED:
measured equal to ~1e-5 m.)"""
WRONG_BY_M = 10.0
"""The old local-frame behaviour is worse by more than this: measured +29.4 m (63.33 against
33.92 m, seed 0), far outside the spread."""


def fly(vehicle_kw, mission_frame: bool, seed: int = 0, fence: bool = True) -> tuple[float, MemWorld]:
    fs = FrameSettings(origin=MISSION_ORIGIN) if mission_frame else None
    w = MemWorld(n=2, sim_args=("--seed", str(seed)), vehicle_kw=vehicle_kw,
                 agent_kw=dict(steps=STEPS, n_agents=2, seed=seed, mission_frame=fs, fence=fence))
    assert w.run_until(lambda: all(a.mission.done for a in w.agents), 200.0), \
        [a.flight.phase.value for a in w.agents]
    merged = [a.mission.counters["merged_sets"] for a in w.agents]
    assert min(merged) >= 5, merged  # the exchange was on and merged sets
    pts, wt = team_map([a.mission.map() for a in w.agents])
    return w2(pts, wt, grid_measure(w.field)), w


@pytest.mark.slow
@pytest.mark.timeout(1200)  # three 2-vehicle flights in virtual time: ~1 min each on a loaded 2-core box
def test_two_ekf_origins_40_m_apart_map_like_one_shared_origin():
    w2_shared, ws = fly(SHARED, mission_frame=True)
    w2_apart, wa = fly(APART, mission_frame=True)
    # every agent knows where it is in the mission frame (= the field frame here): to the cm, plus
    # how far the vehicle moved since its last LOCAL_POSITION_NED (the agent asks for 20 Hz)
    for a, v in zip(wa.agents, wa.core.vehicles):
        lag_m = float(np.linalg.norm(v.est_vel[:2])) / 20.0
        assert float(np.linalg.norm(a._pos_m[:2] - v.est_pos[:2])) <= lag_m + 0.01, (a._pos_m, v.est_pos, lag_m)
    origins = [a.framing.frame.check().ekf_origin_mission_m for a in wa.agents]
    assert math.dist(origins[0][:2], origins[1][:2]) == pytest.approx(40.0, abs=0.05)
    assert abs(w2_apart - w2_shared) <= W2_SPREAD_M, (w2_apart, w2_shared)
    # the old behaviour, forced: each vehicle's local frame taken as the mission frame, and no
    # autopilot fence (with one, the domain box placed in vehicle 2's local frame leaves it outside
    # its own fence, and the vehicle refuses to arm: the fence catches the wrong frame too)
    w2_local, wl = fly(APART, mission_frame=False, fence=False)
    assert w2_local - w2_shared > WRONG_BY_M, (w2_local, w2_shared)


def test_no_mission_origin_keeps_the_local_frame_and_warns(caplog):
    caplog.set_level("WARNING")
    w = MemWorld(n=1, transport=False, sim_args=("--start", "line"), vehicle_kw=[dict(ekf_origin_m=(15.0, 15.0))],
                 agent_kw=dict(steps=5, n_agents=1))
    assert "only consistent if every vehicle shares one EKF origin" in caplog.text
    assert w.run_until(lambda: w.agents[0].flight.phase.value == "mission", 60.0)
    a = w.agents[0]
    np.testing.assert_allclose(a._pos_m, a.link.state.pos_m)  # unconverted, as before
    assert not [m for _, m in w.sent_by_agent[0] if m.get_type() == "COMMAND_LONG" and m.command == 512
                and m.param1 == 49]


def test_far_vehicle_is_refused_before_arming_with_one_line():
    far = FrameSettings(origin=Geodetic(47.42, 8.545594, 488.0))  # the area is ~2.5 km north
    w = MemWorld(n=1, transport=False, sim_args=("--start", "line"), vehicle_kw=[dict(ekf_origin_m=(15.0, 15.0))],
                 agent_kw=dict(steps=5, n_agents=1, mission_frame=far))
    a = w.agents[0]
    assert w.run_until(lambda: a.flight.finished, 120.0)
    assert a.flight.phase.value == "failed" and not w.vehicle(0).armed
    assert "not arming" in a.flight.reason and "from the survey area" in a.flight.reason, a.flight.reason
    assert not [m for _, m in w.sent_by_agent[0] if m.get_type() == "COMMAND_LONG" and m.command == 400]


@pytest.mark.timeout(400)
def test_real_udp_agent_gets_gps_global_origin_and_flies_in_the_mission_frame(procs, tmp_path):
    # own ports (the fixtures' + 211) and no control channel: a concurrent test's simulator on the
    # shared test ports must not answer this agent
    api_out, api_in = API_OUT + 211, API_IN + 211
    procs.start("sim", ["-m", "sim_vehicle", "--n", "1", "--speedup", "10", "--start", "line",
                        "--ekf-origin", "spawn", "--api-out-base", str(api_out), "--api-in-base", str(api_in),
                        "--gcs-out", str(GCS_OUT + 211), "--gcs-in-base", str(GCS_IN + 211),
                        "--duration-s", "3000"])
    out = tmp_path / "agent1"
    o = MISSION_ORIGIN
    agent = procs.start("agent1", agent_args(1, None, out, "--steps", "60", "--mission-origin",
                                             f"{o.lat_deg},{o.lon_deg},{o.alt_m}",
                                             "--connect", f"udpin://127.0.0.1:{api_out}", agents=1))
    assert agent.wait(300) == 0, procs.log("agent1")[-3000:]
    log = procs.log("agent1")
    assert "mission frame ok: EKF origin at x " in log, log[-3000:]
    s = read_summary(out)
    mf = s["extras"]["mission_frame"]
    assert mf["mode"] == "mission" and mf["last_check"]["ok"], mf
    assert mf["counters"]["origins"] >= 1
    # the vehicle's EKF origin is its spawn point (15, 15) of the field frame (= the mission frame)
    np.testing.assert_allclose(mf["ekf_origin_mission_m"][:2], [15.0, 15.0], atol=0.02)
    lat, lon, _ = FIELD.to_geodetic(15.0, 15.0, 0.0)
    np.testing.assert_allclose(mf["ekf_origin"][:2], [lat, lon], atol=2e-7)
    from runfolder import read_run
    traj = read_run(out).trajectories[1]
    # the trajectory is in the mission frame: it starts at the spawn (15, 15), not at the
    # vehicle's local (0, 0)
    np.testing.assert_allclose(traj[0], [15.0, 15.0], atol=2.0)
    assert s["steps_done"] == 60
