"""experiments.diagnose: the team-map views used to explain the comparison."""
from dataclasses import replace

import numpy as np
import pytest

from experiments.diagnose import main, map_views
from experiments.harness import MissionConfig, run_mission
from experiments.fields import resolve_field
from onboard.core import D2ocConfig


def test_views_of_a_short_lawnmower_mission():
    sc = resolve_field("plumes").scenario
    cfg = replace(D2ocConfig(), t_op_s=60 * 0.2)
    r = run_mission(MissionConfig(method="lawnmower", steps=60, evaluate=False, d2oc=cfg), sc)
    assert r.sample_sets is not None and len(r.sample_sets) == 5
    v = map_views(r.sample_sets, cfg)
    pts, w = v["fused"]
    assert len(pts) <= cfg.n_samples and abs(w.sum() - 1.0) < 1e-9
    mp, mw = v["measured"]
    measured = sum(int((s.n_obs > 0).sum()) for s in r.sample_sets)
    assert len(mp) == measured > 0 and np.all(mw >= 0)
    # each agent has read only its own strip after 12 s: most of its map is still the prior
    assert all(0.5 < x <= 1.0 for x in v["unmeasured_share"])


def test_cli_prints_the_table_and_rejects_a_method_without_sample_sets(capsys):
    assert main(["--field", "plumes", "--method", "d2oc", "--steps", "20"]) == 0
    out = capsys.readouterr().out
    row = [ln for ln in out.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert len(row) == 1 and len(row[0].split("|")) == 6
    with pytest.raises(SystemExit):
        main(["--method", "lawnmower-gp", "--steps", "5"])
    assert "keeps no D²OC sample sets" in capsys.readouterr().err


def test_pooled_gp_reports_a_gp_map_of_the_same_flights_and_leaves_the_registry_clean(capsys):
    from experiments.team import method_names
    before = method_names()
    assert main(["--field", "plumes", "--method", "random", "--steps", "30", "--pooled-gp"]) == 0
    out = capsys.readouterr().out
    row = [ln for ln in out.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert len(row) == 1 and len(row[0].split("|")) == 7
    assert float(row[0].split("|")[5]) > 0
    assert method_names() == before
