import json

import numpy as np
import pytest

from onboard.mlp import (N_FEATURES, MeanVarWeights, WeightsFileError, default_weights_path,
                         load_weights, save_weights)


def _weights(rng):
    h = 64
    return MeanVarWeights(layers={"w0": rng.normal(size=(h, N_FEATURES)), "b0": rng.normal(size=h),
                                  "w1": rng.normal(size=(h, h)), "b1": rng.normal(size=h),
                                  "w2": rng.normal(size=(2, h)), "b2": rng.normal(size=2)},
                          out_scale=10.0, meta={"train_command": "test"})


def test_round_trip(tmp_path):
    w = _weights(np.random.default_rng(0))
    p = tmp_path / "w.npz"
    save_weights(p, w)
    r = load_weights(p)
    for k, v in w.layers.items():
        assert np.allclose(r.layers[k], v.astype(np.float32))
    assert r.out_scale == 10.0 and r.meta["train_command"] == "test" and r.meta["version"] == 1


def test_shipped_weights_load_and_record_their_training():
    w = load_weights(default_weights_path())
    assert w.meta["train_command"].startswith("python -m onboard.mlp.train_meanvar")
    assert w.meta["heldout"]["all"]["rmse_mu_mlp"] < w.meta["heldout"]["all"]["rmse_mu_emp"]
    assert default_weights_path().stat().st_size < 200_000


def test_missing_file(tmp_path):
    with pytest.raises(WeightsFileError, match="not found"):
        load_weights(tmp_path / "nope.npz")


def test_corrupt_file(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"this is not a zip file at all")
    with pytest.raises(WeightsFileError, match="not a readable"):
        load_weights(p)


def test_mismatched_features_and_shapes(tmp_path):
    w = _weights(np.random.default_rng(1))
    p = tmp_path / "w.npz"
    save_weights(p, w)
    with np.load(p) as z:
        d = {k: z[k] for k in z.files}
    meta = json.loads(str(d["meta"][()]))
    meta["feature_names"] = meta["feature_names"][:-1]
    np.savez(p, **{**d, "meta": np.array(json.dumps(meta))})
    with pytest.raises(WeightsFileError, match="trained on features"):
        load_weights(p)
    meta["feature_names"] = json.loads(str(d["meta"][()]))["feature_names"]
    np.savez(p, **{**d, "meta": np.array(json.dumps(meta)), "w0": d["w0"][:, :5]})
    with pytest.raises(WeightsFileError, match="layer w0"):
        load_weights(p)
    meta["version"] = 99
    np.savez(p, **{**d, "meta": np.array(json.dumps(meta))})
    with pytest.raises(WeightsFileError, match="version"):
        load_weights(p)
    assert issubclass(WeightsFileError, ValueError)


def test_shipped_kernel_view_weights_say_how_they_were_made():
    from onboard.mlp import default_kernel_weights_path
    w = load_weights(default_kernel_weights_path())
    assert w.meta["view"] == "kernel" and w.meta["methods"] == ["d2oc-kernel", "d2oc-ai-kernel"]
    assert w.meta["train_command"].startswith("python -m experiments.train_meanvar --view kernel")
    assert not set(w.meta["train_field_seeds"]) & set(w.meta["heldout_field_seeds"])
    assert default_kernel_weights_path().stat().st_size < 200_000
