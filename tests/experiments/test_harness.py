"""The in-process mission: determinism, range gating, the CLI's errors, and a working mapper."""
import json
import subprocess
import sys

import numpy as np
import pytest

from experiments.harness import MissionConfig, run_mission
from sim_vehicle.world import Prior, Scenario, generate_gmm_field, load_scenario


def _short(method="d2oc", seed=0, steps=120, **kw):
    kw.setdefault("final_cell_m", 4.0)
    return MissionConfig(method=method, steps=steps, seed=seed, eval_every_steps=60, **kw)


def test_same_seed_same_figures():
    sc = load_scenario()
    a = run_mission(_short(seed=4, steps=80), sc)
    b = run_mission(_short(seed=4, steps=80), sc)
    c = run_mission(_short(seed=5, steps=80), sc)
    assert a.w2_map_series == b.w2_map_series and a.w2_map_final == b.w2_map_final
    assert np.array_equal(a.trajectories_m, b.trajectories_m)
    assert a.w2_map_final != c.w2_map_final
    assert a.step_errors == b.step_errors == c.step_errors == 0  # no agent step was held


def test_static_keeps_the_prior_map():
    sc = load_scenario()
    r = run_mission(_short(method="static", steps=60, evaluate=False), sc)
    for pts, w in r.maps:
        assert np.allclose(pts, sc.prior.points_m) and np.allclose(w, sc.prior.weights)


def _split_scenario():
    f = generate_gmm_field([[30, 30], [170, 170]], [np.eye(2) * 60, np.eye(2) * 60], [0.5, 0.5])
    rng = np.random.default_rng(0)
    pts = np.vstack([rng.normal(30, 5, (60, 2)), rng.normal(170, 5, (60, 2))])
    return Scenario("split", f, Prior(np.clip(pts, 0, 200), np.full(120, 1 / 120)),
                    np.array([[30.0, 30.0], [170.0, 170.0]]))


@pytest.mark.parametrize("r_c, crosses", [(20.0, False), (1000.0, True)])
def test_range_gate_decides_whether_samples_cross(r_c, crosses):
    from dataclasses import replace as rp
    from onboard.core import D2ocConfig
    sc = _split_scenario()
    d = rp(D2ocConfig(), comm_radius_m=r_c, n_agents=2)
    r = run_mission(_short(steps=150, n_agents=2, d2oc=d), sc)
    assert np.min(np.hypot(*(r.trajectories_m[0] - r.trajectories_m[1]).T)) > 20.0
    ex = r.extras
    got_foreign = [ex["provenance"]["agent1"].get(2, 0) > 0, ex["provenance"]["agent2"].get(1, 0) > 0]
    foreign_cov = [ex["consumed_by"]["agent1"][1] > 0, ex["consumed_by"]["agent2"][0] > 0]
    if crosses:  # the positive control: the same mission with a huge radius does exchange
        assert all(got_foreign) and all(foreign_cov) and ex["counters"]["peer_sets"] > 0
    else:
        assert not any(got_foreign) and not any(foreign_cov)
        assert ex["counters"]["peer_sets"] == 0 and ex["counters"]["gated_out"] > 0


def test_d2oc_maps_better_than_prior_on_shipped_scenario():
    sc = load_scenario()
    r = run_mission(MissionConfig(method="d2oc", steps=1000, eval_every_steps=0, final_cell_m=4.0), sc)
    assert r.step_errors == 0 and r.extras["counters"]["step_errors"] == 0
    assert r.w2_map_final < r.w2_prior
    assert r.w2_floor < r.w2_map_final


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "experiments", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize("args, needle", [
    (["run", "--method", "nope", "--steps", "5"], "unknown method"),
    (["run", "--steps", "-3"], "must be >= 0"),
    (["bogus"], "unknown subcommand"),
])
def test_cli_bad_arguments_one_line_error(args, needle):
    p = _cli(*args)
    assert p.returncode != 0
    assert needle in p.stderr
    assert "Traceback" not in p.stderr


def test_cli_corrupt_and_mismatched_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"\x00garbage")
    p = _cli("run", "--field", str(bad), "--steps", "5", "--out", str(tmp_path / "o"))
    assert p.returncode != 0 and "not a readable .npz" in p.stderr and "Traceback" not in p.stderr
    prior = tmp_path / "prior.npz"
    np.savez(prior, points=np.array([[900.0, 900.0]]), weights=np.array([1.0]))
    p = _cli("run", "--prior", str(prior), "--steps", "5", "--out", str(tmp_path / "o"))
    assert p.returncode != 0 and "outside the field" in p.stderr and "Traceback" not in p.stderr


def test_cli_run_writes_run_folder(tmp_path):
    out = tmp_path / "run"
    p = _cli("run", "--steps", "40", "--eval-every", "20", "--seed", "2", "--out", str(out),
             "--no-progress")
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    for k in ("w2_map_final", "w2_coverage_final", "w2_floor", "w2_prior", "series"):
        assert k in s
    assert s["w2_floor"] < s["w2_map_final"]
    with np.load(out / "maps.npz") as z:
        assert {"agent1_points", "agent1_weights", "agent5_points"} <= set(z.files)
    with np.load(out / "trajectories.npz") as z:
        assert z["agent3"].shape == (41, 2)
    assert (out / "figures" / "w2.png").stat().st_size > 1000
