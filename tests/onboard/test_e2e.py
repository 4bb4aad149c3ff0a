"""End to end over real sockets: sim_vehicle + onboard agents (real UDP MAVLink) + a zenoh seed.

Speedup 10 (not 20) because the test machine's two cores are shared: at 20x one second of
vehicle time (PX4's COM_OF_LOSS_T) is 50 ms of wall time, less than a scheduling hiccup under
load; for the same reason the test raises COM_OF_LOSS_T to 2.5 s through the GCS link, as an
operator may (the agent itself never changes it).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from onboard_helpers import (agent_args, phases, read_summary, set_vehicle_param, sim_args, vehicle_status,
                             wait_for)
from scenarios import plume_the_prior_misses

pytestmark = pytest.mark.timeout(150)

R_C = 20.0


def _scenario(tmp_path):
    """A compact plume the prior misses by ~35 m (its samples sit on empty ground south-east of it):
    within 200 s two agents sense the empty prior cluster and find the plume on the way, so the
    maps improve on the prior by a wide margin (in-process: 48 m -> 29 m on seeds 0-2). The shipped
    landfill scenario needs the full 600 s mission for that (its W2 is not monotonic early on)."""
    from sim_vehicle.world import load_scenario
    from sim_vehicle.world.metrics import grid_measure
    path = plume_the_prior_misses(tmp_path, "e2e")
    sc = load_scenario(path)
    return path, path.with_name("e2e_prior.npz"), grid_measure(sc.field, 4.0), sc.prior


def _interp(times, traj, t):
    times = np.asarray(times)
    return np.array([np.interp(t, times, traj[:, 0]), np.interp(t, times, traj[:, 1])])


def test_two_agents_fly_exchange_in_range_land_and_improve_the_map(procs, tmp_path):
    from runfolder import read_run
    from sim_vehicle.world.metrics import w2

    steps = 1000
    procs.start("seed", ["-m", "comms", "seed", "--listen", "tcp/127.0.0.1:17501", "--duration-s", "140"])
    # the simulated sensor's noise is set to what the agent's model of its sensor assumes
    # (D2ocConfig.sensor_noise_rel = 0.15, the in-process harness's sensor)
    field_path, prior_path, truth, prior = _scenario(tmp_path)
    procs.start("sim", sim_args(2, 10, "--sensor-noise-rel", "0.15", "--sensor-noise-mult", "0.1",
                                "--field", str(field_path)))
    wait_for(lambda: vehicle_status(2), 10, what="sim_vehicle up")
    for sysid in (1, 2):
        set_vehicle_param(sysid, "COM_OF_LOSS_T", 2.5)
    agents = {s: procs.start(f"agent{s}", agent_args(s, 17501, tmp_path / f"agent{s}", "--steps", str(steps),
                                                  "--prior", str(prior_path)))
              for s in (1, 2)}
    for s, p in agents.items():
        assert p.wait(120) == 0, procs.log(f"agent{s}")[-3000:]
    for s in (1, 2):
        v = vehicle_status(s)
        assert v["armed"] is False and v["landed"] is True, v
    w2_prior = w2(prior.points_m, prior.weights, truth)
    runs = {s: read_run(tmp_path / f"agent{s}") for s in (1, 2)}
    sums = {s: read_summary(tmp_path / f"agent{s}") for s in (1, 2)}
    for s in (1, 2):
        ph = phases(sums[s])
        for want in ("arming", "takeoff", "enter_offboard", "mission", "landing", "disarming", "done"):
            assert want in ph, (s, ph)
        assert "paused" not in ph and "link_lost" not in ph, ph
        assert sums[s]["flight_stack"] == "px4" and sums[s]["steps_done"] == steps
        traj = runs[s].trajectories[s]
        assert len(traj) == steps
        assert np.linalg.norm(np.diff(traj, axis=0), axis=1).sum() > 30.0  # it moved
        assert sums[s]["counters"]["setpoints"]["non_finite"] == 0
        assert sums[s]["counters"]["mission"]["step_errors"] == 0  # no D2OC step was held
    # exchange only within r_c: the tagged positions, and the peer's own trajectory at that time
    n_merges = 0
    for s, other in ((1, 2), (2, 1)):
        own_t = sums[s]["trajectory_times_s"]
        peer_t = sums[other]["trajectory_times_s"]
        peer_traj = runs[other].trajectories[other]
        for m in sums[s]["merges"]:
            n_merges += 1
            assert m["peer"] == other
            assert m["distance_m"] <= R_C + 1e-9
            d_tag = math.dist(m["own_pos_m"], m["peer_pos_m"])
            assert d_tag <= R_C + 1e-9
            true_peer = _interp(peer_t, peer_traj, m["peer_t_s"])
            assert math.dist(true_peer, m["peer_pos_m"]) < 3.0, (m, true_peer)  # honest tags
            own_then = _interp(own_t, runs[s].trajectories[s], m["t_s"])
            assert math.dist(own_then, m["own_pos_m"]) < 3.0
    assert n_merges > 0
    # never merged while truly farther apart than r_c (+ 1 s of flight of each at 5 m/s)
    t1, t2 = sums[1]["trajectory_times_s"], sums[2]["trajectory_times_s"]
    for m in sums[1]["merges"]:  # never merged while truly farther apart than r_c (+ 1 s of flight)
        d_true = math.dist(_interp(t1, runs[1].trajectories[1], m["t_s"]),
                           _interp(t2, runs[2].trajectories[2], m["t_s"]))
        assert d_true <= R_C + 2 * 5.0, (m, d_true)
    # the maps improve on the prior
    w2_maps = {s: w2(*runs[s].maps[s], truth) for s in (1, 2)}
    print(f"W2 prior {w2_prior:.2f} m, maps {w2_maps}, merges {n_merges}")
    for s in (1, 2):
        assert w2_maps[s] < w2_prior, (s, w2_maps[s], w2_prior)


def test_ardupilot_vehicle_flown_in_guided_with_no_zenoh_seed_reachable(procs, tmp_path):
    procs.start("sim", sim_args(1, 10, "--autopilot", "ardupilot"))
    wait_for(lambda: vehicle_status(1), 10, what="sim_vehicle up")
    out = tmp_path / "agent1"
    # nothing listens on 17598: the agent must start and fly anyway (zenoh retries in the background)
    agent = procs.start("agent1", agent_args(1, 17598, out, "--steps", "100", agents=1))
    assert agent.wait(90) == 0, procs.log("agent1")[-3000:]
    s = read_summary(out)
    ph = phases(s)
    assert s["flight_stack"] == "ardupilot" and s["steps_done"] == 100
    assert ph[:5] == ["setup", "fence", "set_guided", "arming", "takeoff"], ph
    assert "mission" in ph and "enter_offboard" not in ph and ph[-1] == "done", ph
    assert s["counters"]["setpoints"]["sent"] >= 100
    assert s["counters"]["mission"]["step_errors"] == 0
    from runfolder import read_run
    traj = read_run(out).trajectories[1]
    assert np.linalg.norm(np.diff(traj, axis=0), axis=1).sum() > 5.0
    v = vehicle_status(1)
    assert v["armed"] is False and v["landed"] is True, v
