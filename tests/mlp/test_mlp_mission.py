"""The AI method inside the in-process harness: registered, deterministic, losses recorded."""
import numpy as np
import pytest

from experiments.harness import MissionConfig, run_mission
from experiments.team import method_names
from experiments.ai_methods import generated_scenario
from experiments.train_meanvar import main as train_main


@pytest.fixture(scope="module")
def scenario():
    return generated_scenario(3)


def _run(sc, seed):
    return run_mission(MissionConfig(method="d2oc-ai", seed=seed, steps=25, evaluate=False), sc)


def test_methods_registered():
    assert {"d2oc-ai", "d2oc-meanvar", "d2oc-adaptive"} <= set(method_names())


def test_mission_is_deterministic_under_a_seed(scenario):
    a, b = _run(scenario, 4), _run(scenario, 4)
    assert np.array_equal(a.trajectories_m, b.trajectories_m)
    for (pa, wa), (pb, wb) in zip(a.maps, b.maps):
        assert np.array_equal(pa, pb) and np.array_equal(wa, wb)
    la, lb = a.extras["mlp_loss"], b.extras["mlp_loss"]
    assert la == lb and len(la["agent1"]) == 2      # updates at steps 10 and 20
    c = _run(scenario, 5)
    assert not np.array_equal(a.trajectories_m, c.trajectories_m)


def test_unknown_adaptive_option_is_rejected(scenario):
    with pytest.raises(ValueError, match="unknown adaptive option"):
        run_mission(MissionConfig(method="d2oc-ai", steps=1, evaluate=False,
                                  options={"adaptive": {"tau_s": 3}}), scenario)


def test_train_cli_rejects_bad_arguments(tmp_path, capsys):
    assert train_main(["--out", str(tmp_path / "w.npz"), "--missions", "0"]) == 2
    assert "error:" in capsys.readouterr().err
    assert train_main(["--out", str(tmp_path / "w.npz"), "--seed0", "5000"]) == 2
    assert not (tmp_path / "w.npz").exists()


def test_train_cli_on_the_kernel_view_writes_what_it_trained_on(tmp_path):
    """``--view kernel``: rows from the kernel drive's points (``KernelD2ocPolicy.drive_view``) in
    d2oc-kernel / d2oc-ai-kernel missions; the weights file says so."""
    from onboard.mlp import load_weights
    from experiments.train_meanvar import collect
    d = collect(5001, 20, 20, False, 1.0, view="kernel")
    assert d["x"].shape == (5 * 300, d["x"].shape[1]) and len(d["y"]) == 1500  # 5 agents x N_s
    assert (d["n_obs"] == 0).any() and (d["n_obs"] > 0).any()  # unread points and read ones
    out = tmp_path / "k.npz"
    assert train_main(["--out", str(out), "--view", "kernel", "--missions", "1", "--eval-missions", "1",
                       "--steps", "20", "--snap-every", "20", "--epochs", "1", "--workers", "1"]) == 0
    meta = load_weights(out).meta
    assert meta["view"] == "kernel" and meta["methods"] == ["d2oc-kernel", "d2oc-ai-kernel"]
