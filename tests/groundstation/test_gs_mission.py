"""The one-command mission with the real programs (comms seed, sim_vehicle, 2 x onboard, the
monitor), short and slow enough for CI: a link outage and a killed agent are injected; the
mission still completes, every vehicle ends on the ground, every process is gone, and the team run
folder, recordings and report say what happened."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from pymavlink import mavutil

pytestmark = pytest.mark.timeout(150)


def test_short_mission_with_faults_completes_and_reports(tmp_path):
    out = tmp_path / "mission"
    r = subprocess.run([sys.executable, "-m", "groundstation", "mission", "--n", "2", "--speedup", "3",
                        "--steps", "150", "--no-ai", "--out", str(out), "--port-offset", "30000",
                        "--zenoh-port", "17620", "--http-port", "18094", "--kill-agent", "2@12",
                        "--link-outage", "1@4+2", "--timeout-s", "120"],
                       capture_output=True, text=True, timeout=140)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "[mission] report:" in r.stdout and "agents up" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    texts = [e["text"] for e in s["events"]]
    assert any("agent 2 killed" in t for t in texts), texts
    assert any("vehicle 1 link outage" in t for t in texts), texts
    assert any("LAND sent by the ground station" in t for t in texts), texts   # agent 2's vehicle
    assert any("every vehicle on the ground" in t for t in texts), texts
    assert s["extras"]["agents"]["agent1"]["exit_code"] == 0
    assert s["extras"]["agents"]["agent1"]["steps_done"] == 150
    assert set(s["extras"]["vehicles"]) == {"1", "2"}
    assert all(v["landed"] == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND for v in s["extras"]["vehicles"].values())
    # baseline: the prior's exact W2 on the final 2 m grid. 150 steps (30 s) with agent 2 lost at
    # 12 s move the team map little from the prior (measured 38.2 m against the prior's 35.4 m,
    # +8 %): the team map must stay within 25 % of it (an emptied or collapsed map is far outside)
    from sim_vehicle.world import load_scenario
    from sim_vehicle.world.metrics import grid_measure, w2
    sc = load_scenario()
    prior_w2 = w2(sc.prior.points_m, sc.prior.weights, grid_measure(sc.field, 2.0))
    assert s["w2_prior"] == pytest.approx(prior_w2, rel=1e-6)
    assert s["w2_map_final"] is not None and abs(s["w2_map_final"] - prior_w2) <= 0.25 * prior_w2, \
        (s["w2_map_final"], prior_w2)
    assert len(s["series"]["t_s"]) >= 2 and s["timings"]["speedup_held"] > 1.0
    md = (out / "report.md").read_text()
    assert "agent 2: [launcher] fault: agent killed" in md and "Fault injection" in md
    assert (out / "figures" / "w2.png").is_file() and (out / "mavlink.tlog").stat().st_size > 10_000
    assert (out / "agents" / "agent1" / "summary.json").is_file()
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps and "17620" not in ps, "a mission process outlived the launcher"
