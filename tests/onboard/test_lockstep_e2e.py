"""A short networked d2oc-ai mission in lockstep over real processes: ``sim_vehicle --lockstep`` (real
UDP MAVLink), two ``onboard --lockstep`` agents with the MLPs, a Zenoh seed on loopback (explicit
endpoints, multicast scouting off). Every process gets the flags ``groundstation mission`` gives it
(``groundstation.launch.argv``), plus ``--lockstep``. The map must improve on the prior by a stated
margin, and the maps must equal the in-process reference (``experiments.vehicles``, the same
flags in one process) bit for bit."""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from onboard_helpers import read_summary
from scenarios import plume_the_prior_misses

pytestmark = pytest.mark.timeout(900)

ZENOH_PORT = 17511
STEPS = 120
MARGIN = 0.6
"""Team map below MARGIN x the prior's exact W2 (in-process reference: 48.07 m -> 15.43 m)."""
PORT_OFFSET = 21000
"""The launcher's port plan + 21000 (API 35540/35580, GCS 35550/39570, control 35599): ports of
this test alone. With the onboard tests' shared ports (+20000) a first run stalled, most likely as another
test's agent bound the same UDP port meanwhile (udpin binds with SO_REUSEADDR, so the newer socket
takes the datagrams): both agents got no marker for 15 s and the watchdog ended them, exit 3."""


def _scenario(tmp_path: Path) -> Path:
    return plume_the_prior_misses(tmp_path)


def test_networked_lockstep_d2oc_ai_mission_improves_the_map_and_equals_in_process_bit_for_bit(procs, tmp_path):
    from experiments.vehicles import VehiclesConfig, launcher_config, mission_inputs, run_vehicles
    from groundstation.launch.argv import agent_argv, sim_argv
    from runfolder import read_run, team_map
    from sim_vehicle.world import load_scenario
    from sim_vehicle.world.metrics import grid_measure, w2

    field = _scenario(tmp_path)
    ref_cfg = VehiclesConfig(n=2, steps=STEPS, seed=0, field_path=str(field), estimator="samples")
    net = tmp_path / "net"
    mc = launcher_config(ref_cfg)
    import dataclasses
    mc = dataclasses.replace(mc, port_offset=PORT_OFFSET, zenoh_port=ZENOH_PORT, out_dir=net)
    field_path, prior_path = mission_inputs(ref_cfg)
    procs.start("seed", ["-m", "comms", "seed", "--listen", mc.zenoh_endpoint, "--duration-s", "800"])
    procs.start("sim", sim_argv(sys.executable, mc, field_path, [])[1:] + ["--lockstep", "--log-level", "INFO"])
    agents = {s: procs.start(f"agent{s}", agent_argv(sys.executable, mc, s, prior_path, net, [], [])[1:]
                             + ["--lockstep", "--log-level", "INFO"]) for s in (1, 2)}
    for s, p in agents.items():
        assert p.wait(600) == 0, procs.log(f"agent{s}")[-3000:] + procs.log("sim")[-2000:]
    runs = {s: read_run(net / "agents" / f"agent{s}") for s in (1, 2)}
    sums = {s: read_summary(net / "agents" / f"agent{s}") for s in (1, 2)}
    for s, sm in sums.items():
        assert sm["method"] == "d2oc-ai" and sm["steps_done"] == STEPS and sm["exit"]["code"] == 0, sm["exit"]
        ph = [t["new"] for t in sm["transitions"]]
        assert "mission" in ph and "paused" not in ph and "link_lost" not in ph and ph[-1] == "done", ph
        assert sm["counters"]["mission"]["step_errors"] == 0 and sm["mlp_loss"]
        waits = sm["counters"]["exchange_waits"]
        assert waits["rounds"] > 0 and waits["timed_out"] == 0, waits  # every exchange complete, no grace spent
    # no vehicle was detached before its agent had finished (an exiting agent is detached after
    # the simulator's grace: that is the only detach allowed)
    for line in procs.log("sim").splitlines():
        m = re.search(r"vehicle sysid (\d) detached: no answer for T=([\d.]+) s", line)
        if m:
            assert float(m.group(2)) > sums[int(m.group(1))]["trajectory_times_s"][-1] + 2.0, line
    # the map improved on the prior by the stated margin
    sc = load_scenario(field_path, prior_path)
    truth = grid_measure(sc.field, 2.0)
    w2_prior = w2(sc.prior.points_m, sc.prior.weights, truth)
    maps = {s: runs[s].maps[s] for s in (1, 2)}
    w2_team = w2(*team_map(maps), truth)
    print(f"networked lockstep: W2 prior {w2_prior:.2f} m -> team map {w2_team:.2f} m")
    assert w2_team < MARGIN * w2_prior, (w2_team, w2_prior)
    # the in-process reference with the same flags: the same maps, bit for bit
    ref = run_vehicles(ref_cfg, tmp_path / "ref")
    for s in (1, 2):
        p_net, w_net = maps[s]
        p_ref, w_ref = ref.maps[s]
        assert np.array_equal(p_net, p_ref) and np.array_equal(w_net, w_ref), (
            s, float(np.abs(p_net - p_ref).max()) if p_net.shape == p_ref.shape else (p_net.shape, p_ref.shape))
        assert np.array_equal(runs[s].trajectories[s], read_run(tmp_path / "ref" / "agents" / f"agent{s}").trajectories[s])
    ref_sum = {s: json.loads((tmp_path / "ref" / "agents" / f"agent{s}" / "summary.json").read_text()) for s in (1, 2)}
    for s in (1, 2):
        assert sums[s]["trajectory_times_s"] == ref_sum[s]["trajectory_times_s"]
        assert [m["peer_t_s"] for m in sums[s]["merges"]] == [m["peer_t_s"] for m in ref_sum[s]["merges"]]
    assert w2_team == ref.w2_map_final
