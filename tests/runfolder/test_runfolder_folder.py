"""The run folder: write/read round trip, typed summary only, clear errors, legacy summaries,
and the import floor of the package."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import runfolder
from runfolder import RunFolderError, RunSummary, SummaryError, read_run, read_summary, write_run


def _maps_traj(rng):
    maps = {2: (rng.normal(size=(30, 2)), rng.random(30)), 1: (rng.normal(size=(10, 2)), rng.random(10))}
    traj = {1: rng.normal(size=(40, 2)), 2: rng.normal(size=(5, 2))}
    return maps, traj


def test_write_then_read_gives_back_the_same_run(tmp_path):
    rng = np.random.default_rng(3)
    maps, traj = _maps_traj(rng)
    s = RunSummary(harness="in-process", seed=3, w2_map_final=9.5, series={"t_s": [0.0], "w2_map": [30.0]})
    d = write_run(tmp_path / "r", s, maps, traj)
    assert (d / "figures").is_dir() and not list(d.glob("*.tmp*"))
    run = read_run(d)
    assert run.summary == s and read_summary(d) == s
    assert list(run.maps) == [1, 2] and list(run.trajectories) == [1, 2]
    for k in (1, 2):
        np.testing.assert_array_equal(run.maps[k][0], maps[k][0])
        np.testing.assert_array_equal(run.maps[k][1], maps[k][1])
        np.testing.assert_array_equal(run.trajectories[k], traj[k])


def test_only_a_typed_summary_is_written(tmp_path):
    with pytest.raises(TypeError, match="RunSummary"):
        write_run(tmp_path / "r", {"method": "d2oc"}, {}, {})
    with pytest.raises(TypeError, match="RunSummary"):
        runfolder.write_summary(tmp_path / "r", {"method": "d2oc"})


def test_malformed_folders_raise_errors_naming_the_file(tmp_path):
    with pytest.raises(RunFolderError, match="not a run folder"):
        read_run(tmp_path / "nope")
    d = tmp_path / "r"
    d.mkdir()
    with pytest.raises(RunFolderError, match="summary.json: missing"):
        read_run(d)
    (d / "summary.json").write_text("{bad")
    with pytest.raises(SummaryError, match="summary.json.*not valid JSON"):
        read_run(d)
    (d / "summary.json").write_text(json.dumps({"schema_version": 99, "harness": "in-process"}))
    with pytest.raises(SummaryError, match="schema_version 99"):
        read_summary(d)
    write_run(d, RunSummary(harness="in-process"), {1: (np.zeros((3, 2)), np.ones(3))}, {})
    np.savez(d / "maps.npz", agent1_points=np.zeros((3, 2)))
    with pytest.raises(RunFolderError, match="agent1 lacks agent1_weights"):
        read_run(d)
    np.savez(d / "maps.npz", agent1_points=np.zeros((3, 2)), agent1_weights=np.ones(4))
    with pytest.raises(RunFolderError, match="maps.npz: agent1 has points"):
        read_run(d)


def test_a_folder_written_before_the_schema_still_reads(tmp_path):
    d = tmp_path / "old"
    write_run(d, RunSummary(harness="onboard"), {1: (np.zeros((3, 2)), np.ones(3))}, {1: np.zeros((2, 2))})
    old = {"program": "onboard", "sysid": 1, "method": "d2oc", "seed": 0, "steps_done": 3,
           "exit": {"code": 0, "reason": "done", "phase": "done"}, "w2_map_final": None}
    (d / "summary.json").write_text(json.dumps(old, indent=2))
    run = read_run(d)
    assert run.summary.harness == "onboard" and run.summary.steps_done == 3
    assert run.summary.exit["reason"] == "done"


_FORBIDDEN = ("onboard", "groundstation", "experiments", "sim_vehicle", "benchmarks")


def test_runs_imports_only_comms_and_third_party_code():
    pkg = Path(runfolder.__file__).parent
    for f in sorted(pkg.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            for n in names:
                assert n.split(".")[0] not in _FORBIDDEN, f"{f.name} imports {n}"
    code = ("import sys, runfolder, runfolder.report; "
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({_FORBIDDEN!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
