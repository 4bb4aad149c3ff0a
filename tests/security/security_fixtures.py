"""Shared fixtures of the security tests (one key directory per session).

Not a conftest.py on purpose: other test folders do ``from conftest import ...``, and a second
conftest module on the path can shadow theirs when folders are collected together. Test modules
here import the fixtures by name: ``from security_fixtures import keydir``.
"""

from __future__ import annotations

import pytest

from comms.security.keygen import init_keys


@pytest.fixture(scope="session")
def keydir(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    init_keys(d, (1, 2, 3, 4, 5))
    return d


@pytest.fixture(scope="session")
def other_ca_keydir(tmp_path_factory):
    d = tmp_path_factory.mktemp("otherkeys")
    init_keys(d, (1, 2), ca_name="someone else's CA")
    return d


def start_keyed_sim(keydir, api_out: int, api_in: int, gcs_out: int, gcs_in: int, speedup: float):
    """One signed sim_vehicle vehicle in-process on the given ports (caller stops it)."""
    from sim_vehicle.cli import build_parser, config_from_args
    from sim_vehicle.runner import ServerThread
    args = build_parser().parse_args(["--n", "1", "--api-out-base", str(api_out), "--api-in-base", str(api_in),
                                      "--gcs-out", str(gcs_out), "--gcs-in-base", str(gcs_in), "--tcp-base", "0",
                                      "--speedup", str(speedup), "--signing-key", str(keydir / "mavlink.key")])
    cfg, field = config_from_args(args)
    return ServerThread(cfg, field).start()
