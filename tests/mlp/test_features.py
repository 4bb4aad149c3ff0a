import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from onboard.mlp import FEATURE_NAMES, N_FEATURES, FeatureError, sample_features


def test_shape_dtype_and_ranges(prior_set, cfg):
    f = sample_features(prior_set, np.array([100.0, 50.0]), 12.0, cfg)
    assert f.shape == (300, N_FEATURES) == (300, len(FEATURE_NAMES))
    assert f.dtype == np.float32
    col = {n: f[:, i] for i, n in enumerate(FEATURE_NAMES)}
    assert np.all(np.abs(col["x_n"]) <= 1) and np.all(np.abs(col["y_n"]) <= 1)
    assert np.allclose(col["ax_n"], 0.0) and np.allclose(col["ay_n"], -0.5)
    assert np.all((col["d_agent"] >= 0) & (col["d_agent"] <= 3))
    assert np.all(col["measured"] == 0) and np.all(col["log_n"] == 0) and np.all(col["prior"] == 1)
    assert np.allclose(col["age"], 12.0 / 120.0)   # never visited: time since the mission start
    assert np.all((col["nb_meas"] >= 0) & (col["nb_meas"] <= 1))
    assert np.all((col["d_k"] > 0) & (col["d_k"] <= 5))
    assert np.all(np.abs(f) < 10)


def test_values_follow_the_documented_scaling(prior_set, cfg):
    s = replace(prior_set, n_obs=np.where(np.arange(300) < 10, 4, 0),
                mu=np.full(300, 3.0), last_visit_s=np.where(np.arange(300) < 10, 100.0, -1.0))
    f = sample_features(s, np.array([0.0, 0.0]), 700.0, cfg)
    j = FEATURE_NAMES.index
    assert np.isclose(f[0, j("log_n")], np.log1p(4) / 5)
    assert f[0, j("measured")] == 1 and f[20, j("measured")] == 0
    assert np.isclose(f[0, j("mu_s")], np.arcsinh(3.0) / 4)
    assert np.isclose(f[0, j("age")], 600.0 / 120.0)  # clipped at 600 s
    d = np.hypot(*s.pos_m[5]) / cfg.sense_radius_m / 10
    assert np.isclose(f[5, j("d_agent")], min(d, 3.0), atol=1e-6)


def test_bad_agent_position_is_a_clear_error(prior_set, cfg):
    with pytest.raises(FeatureError, match="finite"):
        sample_features(prior_set, np.array([np.nan, 0.0]), 0.0, cfg)


def test_import_does_not_load_torch():
    code = "import sys, onboard.mlp; assert 'torch' not in sys.modules; print('ok')"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr
