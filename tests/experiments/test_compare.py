"""The benchmark fields and ``python -m experiments compare`` end to end (pool and Ray)."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import fields as F
from experiments.compare import CompareError, main
from sim_vehicle.world import WorldError
from sim_vehicle.world.metrics import grid_measure, lloyd_floor, w2

pytestmark = pytest.mark.timeout(240)

NAMES = ["plumes", "ring", "weak", "compact"]


@pytest.mark.parametrize("name", NAMES)
def test_benchmark_field_is_deterministic_biased_and_has_sources(name):
    a, _ = F._BUILDERS[name]()
    b, src = F._BUILDERS[name]()
    assert np.array_equal(a.field.density, b.field.density)
    assert np.array_equal(a.prior.points_m, b.prior.points_m)
    assert a.prior.points_m.shape == (300, 2)
    g = grid_measure(a.field, 4.0)
    floor = lloyd_floor(a.field, 300, 4.0).w2_m
    assert w2(a.prior.points_m, a.prior.weights, g) > max(10.0, 3 * floor)  # the prior is wrong
    bf = F.build_field(name)
    assert len(bf.sources_m) >= 1 and a.field.contains(bf.sources_m).all()
    assert F.sources_found(g.points_m, g.masses, bf) == len(bf.sources_m)  # the truth finds all
    uni = np.stack(np.meshgrid(np.arange(2, 200, 4.0), np.arange(2, 200, 4.0)), -1).reshape(-1, 2)
    assert F.sources_found(uni, np.ones(len(uni)), bf) == 0  # spreading mass evenly finds none


def test_field_files_round_trip_and_prior_made_when_missing(tmp_path):
    bf = F.build_field("ring")
    p = F.save_benchmark(tmp_path / "myring.npz", bf)
    got = F.resolve_field(str(p))
    assert got.name == "myring"
    assert np.allclose(got.scenario.field.density, bf.scenario.field.density)
    assert np.allclose(got.scenario.prior.points_m, bf.scenario.prior.points_m)
    assert np.allclose(got.sources_m, bf.sources_m)
    (tmp_path / "myring_prior.npz").unlink()
    F._from_path.cache_clear()
    made = F.resolve_field(str(p))
    assert made.scenario.prior.points_m.shape == (300, 2)
    g = grid_measure(made.scenario.field, 4.0)
    assert w2(made.scenario.prior.points_m, made.scenario.prior.weights, g) > 5.0  # biased, not the truth
    F._from_path.cache_clear()
    again = F.resolve_field(str(p))
    assert np.array_equal(again.scenario.prior.points_m, made.scenario.prior.points_m)  # deterministic


def test_bad_field_specs_raise_clear_errors(tmp_path):
    with pytest.raises(F.FieldSpecError, match="nosuch"):
        F.resolve_field("nosuch")
    with pytest.raises(F.FieldSpecError, match="no such file"):
        F.resolve_field(str(tmp_path / "missing.npz"))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(WorldError):
        F.resolve_field(str(bad))


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_compare_end_to_end_over_the_process_pool(tmp_path):
    fpath = F.save_benchmark(tmp_path / "ring2.npz", F.build_field("ring"))
    out = tmp_path / "cmp"
    rc = main(["--fields", "compact", str(fpath), "--methods", "random", "lawnmower", "--seeds", "2",
               "--steps", "20", "--eval-every", "10", "--final-cell", "4", "--workers", "2", "--agents", "2",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    rows = _rows(out / "results.csv")
    assert len(rows) == 8 and not any(r["error"] for r in rows)
    assert {(r["field"], r["method"], r["seed"]) for r in rows} == {
        (f, m, s) for f in ("compact", "ring2") for m in ("random", "lawnmower") for s in ("0", "1")}
    for r in rows:
        assert 0 < float(r["w2_map_final"]) < 200 and float(r["ms_per_agent_step"]) > 0
        assert int(r["n_sources"]) == (1 if r["field"] == "compact" else 8)
        # one 300-sample set (~30.6 kB) per agent per second over the in-memory exchange
        assert 20_000 < float(r["bytes_per_agent_s"]) < 40_000
    table = (out / "table.md").read_text()
    assert "| compact | random | 2 |" in table and "| ring2 | lawnmower | 2 |" in table
    assert (out / "w2_vs_time.png").stat().st_size > 5000
    assert (out / "final_w2.png").stat().st_size > 5000
    assert (out / "final_maps_compact.png").is_file() and (out / "final_maps_ring2.png").is_file()
    series = [json.loads(x) for x in (out / "series.jsonl").read_text().splitlines()]
    assert len(series) == 8 and all(len(s["w2_map_series"]) == 3 for s in series)
    # joining folders reproduces the table
    joined = tmp_path / "joined"
    assert main(["--tabulate", str(out), "--out", str(joined)]) == 0
    assert len(_rows(joined / "results.csv")) == 8
    assert "| compact | random | 2 |" in (joined / "table.md").read_text()


def test_win_counts_count_lower_w2_per_seed_over_the_seeds_both_ran():
    from experiments.compare import win_counts
    w2 = {("f", "d2oc-kernel"): [1.0, 5.0, 2.0], ("f", "lawnmower-gp"): [2.0, 4.0, 3.0],
          ("f", "d2oc-known"): [0.5, 0.5]}
    rows = [dict(field=f, method=m, seed=s, w2_map_final=v, error="")
            for (f, m), vals in w2.items() for s, v in enumerate(vals)]
    rows.append(dict(field="f", method="lawnmower-gp", seed=3, w2_map_final=None, error="boom"))
    lines = win_counts(rows, ["f"], ["d2oc-kernel", "lawnmower-gp", "d2oc-known"])
    body = [x for x in lines if x.startswith("| f |")]
    # d2oc-known (given the truth) is a reference, not a contender: only d2oc-kernel gets a row
    assert body == ["| f | d2oc-kernel |  | 2/3 | 0/2 |"]
    assert win_counts(rows, ["f"], ["lawnmower-gp"]) == []


def test_compare_runs_are_deterministic_in_process(tmp_path):
    args = ["--fields", "compact", "--methods", "lloyd", "--seeds", "1", "--steps", "20", "--agents", "2",
            "--eval-every", "10", "--final-cell", "4", "--workers", "1", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    ra, rb = _rows(tmp_path / "a" / "results.csv"), _rows(tmp_path / "b" / "results.csv")
    assert ra[0]["w2_map_final"] == rb[0]["w2_map_final"]


def test_cli_rejects_a_bad_method_with_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "experiments", "compare", "--methods", "nope",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "unknown method 'nope'" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()  # nothing written before the arguments are checked


def test_bad_arguments_are_rejected_before_any_run(tmp_path):
    from experiments.compare import CompareError
    with pytest.raises(F.FieldSpecError, match="nowhere"):
        main(["--fields", "nowhere", "--out", str(tmp_path / "o")])
    with pytest.raises(CompareError, match="unknown method"):
        main(["--methods", "d2oc", "bogus", "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit) as e:
        main(["--seeds", "0", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    with pytest.raises(CompareError, match="no results.csv"):
        main(["--tabulate", str(tmp_path), "--out", str(tmp_path / "t")])
    assert not (tmp_path / "o").exists()


def test_compare_on_a_local_ray_instance(tmp_path):
    # "local", not "auto": a private instance, so a concurrent test run's instance is never joined
    from testdeps import require_module
    require_module("ray", "the compare sweep on Ray")  # a test dependency: missing = fail, not skip
    out = tmp_path / "ray"
    rc = main(["--fields", "compact", "--methods", "random", "lloyd", "--seeds", "1", "--steps", "20", "--agents", "2",
               "--eval-every", "10", "--final-cell", "4", "--workers", "2", "--ray", "local",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    rows = _rows(out / "results.csv")
    assert len(rows) == 2 and not any(r["error"] for r in rows)
    assert {r["method"] for r in rows} == {"random", "lloyd"}


def test_robustness_cases_change_one_thing_each():
    base = F.resolve_field("plumes")
    specs = F.robustness_specs(["plumes"])
    assert specs[0] == "plumes" and len(specs) == 1 + len(F.ROBUSTNESS_CASES)
    got = {s: F.resolve_field(s) for s in specs}
    assert got["plumes@noise=0.5"].sensor.noise_rel == 0.5
    assert got["plumes@scale=10"].sensor.field_scale == 10.0
    for s in ("plumes@noise=0.5", "plumes@scale=10", "plumes@scale=0.1", "plumes@prior=biased"):
        assert np.array_equal(got.get(s, F.resolve_field(s)).scenario.prior.points_m, base.scenario.prior.points_m)
    fld = base.scenario.field
    for kind in ("uniform", "near", "empty"):
        bf = got[f"plumes@prior={kind}"]
        assert bf.name == f"plumes@prior={kind}" and bf.sensor == base.sensor
        assert np.array_equal(bf.scenario.field.density, fld.density)
        assert bf.scenario.prior.points_m.shape == (300, 2)
    near = got["plumes@prior=near"].scenario.prior.points_m
    keep = base.sources_m[:2]  # the first half of the 4 sources
    dmin = np.sqrt(((near[:, None] - keep[None]) ** 2).sum(-1)).min(axis=1)
    assert dmin.max() <= 25.0 + 3.0  # every point near one of them (3 m: a cell's jitter)
    far = np.sqrt(((near[:, None] - base.sources_m[2:][None]) ** 2).sum(-1)).min(axis=1)
    assert far.min() > 20.0        # none near the other two
    empty = got["plumes@prior=empty"].scenario.prior.points_m
    vals = fld.value_at(empty)
    assert np.all(vals < 0.05 * np.asarray(fld.density).max())  # where the truth is (near) empty
    uni = got["plumes@prior=uniform"].scenario.prior.points_m
    assert abs(uni[:, 0].mean() - 100.0) < 10.0 and abs(uni[:, 1].mean() - 100.0) < 10.0
    for bad in ("plumes@prior=nope", "plumes@noise=-1", "plumes@scale=0", "plumes@wind=3", "plumes@noise"):
        with pytest.raises(F.FieldSpecError):
            F.resolve_field(bad)


def test_case_table_pivots_w2_over_floor_per_case():
    from experiments.compare import case_table
    rows = [dict(field=f, method="m", seed=s, w2_map_final=v, w2_floor=fl, error="")
            for f, fl, vals in (("a", 2.0, [4.0, 6.0]), ("a@noise=0.5", 2.0, [8.0]), ("c", 0.01, [1.01]))
            for s, v in enumerate(vals)]
    lines = case_table(rows, ["a", "a@noise=0.5", "c"], ["m"])
    assert lines[3] == "| case | a m | c m |"
    assert "| as is | 2.50 (2) | 1.00 m (1) |" in lines
    assert "| noise=0.5 | 4.00 (1) | – |" in lines
    assert case_table(rows, ["a", "c"], ["m"]) == []  # no cases: no table


def test_options_reach_every_mission_and_bad_json_is_one_line(tmp_path, capsys):
    """--options is each mission's MissionConfig.options: a kernel option changes the flight
    (and the table says which options ran); malformed JSON stops before any run."""
    args = ["--fields", "compact", "--methods", "d2oc-kernel", "--seeds", "1", "--steps", "40", "--agents", "2",
            "--eval-every", "40", "--final-cell", "4", "--workers", "1", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--options", '{"kernel": {"explore_weight": 0.0}}']) == 0
    ra, rb = _rows(tmp_path / "a" / "results.csv"), _rows(tmp_path / "b" / "results.csv")
    assert ra[0]["w2_map_final"] != rb[0]["w2_map_final"]
    assert '"explore_weight": 0.0' in (tmp_path / "b" / "table.md").read_text()
    capsys.readouterr()
    for bad in ("{not json", "[1, 2]"):
        with pytest.raises(SystemExit) as e:
            main(args + ["--out", str(tmp_path / "c"), "--options", bad])
        assert e.value.code == 2
        assert "--options" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_d2oc_fields_reach_every_mission_and_bad_ones_are_one_line(tmp_path):
    """--d2oc sets D2ocConfig fields of every mission (N_s here changes the flight, and the table
    says what ran); an unknown field, a wrong type or an invalid value stops before any run."""
    args = ["--fields", "compact", "--methods", "d2oc", "--seeds", "1", "--steps", "40", "--agents", "2",
            "--eval-every", "40", "--final-cell", "4", "--workers", "1", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--d2oc", '{"n_samples": 120, "merge_thin_excess": true}']) == 0
    ra, rb = _rows(tmp_path / "a" / "results.csv"), _rows(tmp_path / "b" / "results.csv")
    assert ra[0]["w2_map_final"] != rb[0]["w2_map_final"] and not rb[0]["error"]
    assert '"merge_thin_excess": true' in (tmp_path / "b" / "table.md").read_text()
    for bad, says in (('{"n_sample": 120}', "no D2ocConfig field n_sample"),
                      ('{"merge_thin_excess": 1}', "must be of type bool"),
                      ('{"n_samples": 2.5}', "must be of type int"),
                      ('{"n_samples": -3}', "n_samples must be positive")):
        with pytest.raises(CompareError, match=says):
            main(args + ["--out", str(tmp_path / "c"), "--d2oc", bad])
    assert not (tmp_path / "c").exists()
