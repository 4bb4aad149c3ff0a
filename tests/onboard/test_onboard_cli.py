"""The CLI rejects bad input with one clear line and a non-zero exit (no traceback, no sockets)."""
from __future__ import annotations

from pathlib import Path

import pytest

from onboard.cli import main
from onboard.config import AgentConfig, default_connect_url, default_prior_path
from onboard.errors import AgentConfigError
from onboard.mavconn import parse_url


@pytest.mark.parametrize("argv, needle", [
    (["--sysid", "0"], "--sysid must be in 1..255"),
    (["--sysid", "7", "--agents", "5"], "exceeds --agents"),
    (["--sysid", "1", "--connect", "udp://x"], "--connect 'udp://x'"),
    (["--sysid", "1", "--prior", "/nonexistent/p.npz"], "no such file"),
    (["--sysid", "1", "--domain", "0", "0", "0", "10"], "--domain"),
    (["--sysid", "1", "--takeoff-alt", "500"], "--takeoff-alt"),
    (["--sysid", "1", "--zenoh-connect", "nonsense"], "zenoh"),
    (["--sysid", "x"], "invalid int value"),
])
def test_bad_input_gives_one_line_and_nonzero_exit(argv, needle, capsys):
    try:
        code = main(argv + ["--no-ai"])
    except SystemExit as exc:  # argparse errors
        code = exc.code
    err = capsys.readouterr().err
    assert code != 0
    assert needle in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if line.startswith("onboard: error")]) == 1


def test_url_forms_and_defaults():
    assert parse_url("udpin://127.0.0.1:14540") == ("udpin:127.0.0.1:14540", 0)
    assert parse_url("udpout://10.0.0.2:14550") == ("udpout:10.0.0.2:14550", 0)
    assert parse_url("tcp://127.0.0.1:5760") == ("tcp:127.0.0.1:5760", 0)
    assert parse_url("serial:///dev/ttyACM0:921600") == ("/dev/ttyACM0", 921600)
    assert default_connect_url(3) == "udpin://127.0.0.1:14542"
    assert default_prior_path().name == "landfill_prior.npz"
    with pytest.raises(AgentConfigError):
        AgentConfig(sysid=1, connect_url="udpin://h:99999", prior_path=default_prior_path())


def test_estimator_flag_and_no_ai_choose_the_method_and_its_models():
    """--estimator x --no-ai: d2oc-ai (MeanVar + AdaptiveStd), d2oc, d2oc-ai-kernel (AdaptiveStd on
    the kernel drive, in units of its bound), d2oc-kernel (no MLP)."""
    from onboard.agent import _policy
    from onboard.config import AgentConfig
    from onboard.estimators import KERNEL_SIGMA_MAX, make_estimator
    from onboard.kernel_policy import KernelD2ocPolicy
    from onboard.mlp import AiEstimator
    from onboard.policy import D2ocPolicy

    got = {}
    for estimator in ("samples", "kernel"):
        for no_ai in (False, True):
            est, method = make_estimator(no_ai, None, 4, 2, estimator)
            pol = _policy(AgentConfig(sysid=2, connect_url="udpin://127.0.0.1:14540", prior_path=Path("p.npz"),
                                      estimator=estimator), est, method)
            got[(estimator, no_ai)] = method
            if estimator == "kernel":
                assert isinstance(pol, KernelD2ocPolicy)
                assert (pol.virtual is est) == (not no_ai)
            else:
                assert isinstance(pol, D2ocPolicy) and pol.estimator is est
            if method in ("d2oc-ai", "d2oc-ai-kernel"):
                assert isinstance(est, AiEstimator) and est.std_net is not None
                assert (est.meanvar is None) == (method == "d2oc-ai-kernel")   # MeanVar off on the kernel map
            if method == "d2oc-ai-kernel":
                assert est.adaptive.sigma_max == KERNEL_SIGMA_MAX
    # switched on, the kernel drive's MeanVar comes from the weights trained on its points
    from onboard.estimators import kernel_virtual
    assert kernel_virtual(4, 2, meanvar=True).meanvar.meta["view"] == "kernel"
    assert got == {("samples", False): "d2oc-ai", ("samples", True): "d2oc",
                   ("kernel", False): "d2oc-ai-kernel", ("kernel", True): "d2oc-kernel"}


def test_the_kernel_map_is_every_harness_default_and_a_method_must_match_its_map():
    """Session 12: the kernel map is the default of onboard, the mission, experiments run and
    vehicles; the paper's sample map is --estimator samples. The config and the method cannot
    disagree (an agent told 'kernel' cannot fly d2oc's sample map, nor the reverse)."""
    from comms.argtypes import DEFAULT_ESTIMATOR
    from experiments.cli import run_parser
    from experiments.vehicles import VehiclesConfig, build_parser as vehicles_parser
    from groundstation.launch.argv import agent_argv
    from groundstation.launch.config import MissionConfig
    from onboard.agent import _policy
    from onboard.cli import build_parser
    from onboard.core import EmpiricalEstimator
    from onboard.estimators import make_estimator

    assert DEFAULT_ESTIMATOR == "kernel"
    assert build_parser().parse_args(["--sysid", "1"]).estimator == "kernel"
    assert run_parser().parse_args([]).estimator == "kernel"
    assert vehicles_parser().parse_args([]).estimator == "kernel"
    assert VehiclesConfig().estimator == "kernel" and MissionConfig().estimator == "kernel"
    assert make_estimator(False, None, 0, 1)[1] == "d2oc-ai-kernel"
    argv = agent_argv("py", MissionConfig(n=2), 1, "/p.npz", Path("/o"), [], [])
    assert argv[argv.index("--estimator") + 1] == "kernel"    # the launcher always says which map
    argv = agent_argv("py", MissionConfig(n=2, estimator="samples"), 1, "/p.npz", Path("/o"), [], [])
    assert argv[argv.index("--estimator") + 1] == "samples"
    kw = dict(sysid=1, connect_url="udpin://127.0.0.1:14540", prior_path=Path("p.npz"))
    with pytest.raises(AgentConfigError, match="does not fly the kernel map"):
        _policy(AgentConfig(**kw), EmpiricalEstimator(), "d2oc")
    with pytest.raises(AgentConfigError, match="does not fly the samples map"):
        _policy(AgentConfig(**kw, estimator="samples"), EmpiricalEstimator(), "d2oc-kernel")
