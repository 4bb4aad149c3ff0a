"""One rule for --speedup: the launcher refuses exactly what the simulator refuses, with the same
one-line error, because both call ``sim_vehicle.config.check_speedup`` (as does ServerConfig)."""
from __future__ import annotations

import signal

import pytest

# value on the command line, refused?
TABLE = [
    ("1e-9", False), ("0.5", False), ("1", False), ("6", False), ("1000", False),
    ("0", True), ("-0.0", True), ("-3", True), ("1000.001", True), ("1e6", True),
    ("nan", True), ("inf", True), ("-inf", True),
]


def _sim_error(value: str) -> str | None:
    from sim_vehicle.cli import build_parser, config_from_args
    from sim_vehicle.errors import ConfigError
    try:
        config_from_args(build_parser().parse_args([f"--speedup={value}"]))
    except ConfigError as exc:
        return str(exc)
    return None


def _launcher_error(value: str) -> str | None:
    from groundstation.cli import mission_config
    from groundstation.errors import ConfigError
    try:
        mission_config([f"--speedup={value}"])
    except ConfigError as exc:
        return str(exc)
    return None


def _server_config_error(value: str) -> str | None:
    from sim_vehicle.errors import ConfigError
    from sim_vehicle.server import ServerConfig
    from sim_vehicle.simcore import SimConfig
    try:
        ServerConfig(sim=SimConfig(), vehicles=(), speedup=float(value))
    except ConfigError as exc:
        return str(exc)
    return None


@pytest.mark.parametrize("value, refused", TABLE)
def test_launcher_simulator_and_server_config_agree(value, refused):
    sim, launcher, server = _sim_error(value), _launcher_error(value), _server_config_error(value)
    assert (sim is not None) is refused, sim
    assert launcher == sim and server == sim          # same verdict, same words
    if refused:
        assert sim.startswith("--speedup ") and "\n" not in sim


@pytest.mark.parametrize("value", [v for v, refused in TABLE if refused])
def test_both_clis_refuse_with_one_line_and_exit_2(value, capsys):
    import groundstation.cli
    import sim_vehicle.__main__

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc_sim = sim_vehicle.__main__.main([f"--speedup={value}"])
        sim_err = capsys.readouterr().err
        rc_gs = groundstation.cli.main(["mission", f"--speedup={value}"])
        gs_err = capsys.readouterr().err
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    for rc, err, prog in ((rc_sim, sim_err, "sim_vehicle"), (rc_gs, gs_err, "groundstation mission")):
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
        assert lines[0].startswith(f"{prog}: error: --speedup must be")
    assert sim_err.split("error: ", 1)[1] == gs_err.split("error: ", 1)[1]
