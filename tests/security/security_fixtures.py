"""Shared fixtures of the security tests (one key directory per session).

Not a conftest.py on purpose: other test folders do ``from conftest import ...``, and a second
conftest module on the path can shadow theirs when folders are collected together. Test modules
here import the fixtures by name: ``from security_fixtures import keydir``.
"""

from __future__ import annotations

import dataclasses

import pytest

from comms.security import FieldSecurity, field_config
from comms.security.keygen import init_keys
from comms.session import ZenohConfig, ZenohTransport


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


def zenoh_cfg(swarm: str, port: int, connect: tuple[int, ...], sec: FieldSecurity | None,
              tls: bool = True) -> ZenohConfig:
    """A loopback Zenoh config listening on ``port`` and connecting to ``connect``; with ``sec``
    the field profile (``tls`` False: its rules on plain TCP endpoints)."""
    base = ZenohConfig(swarm=swarm, listen_endpoints=(f"tcp/127.0.0.1:{port}",),
                       connect_endpoints=tuple(f"tcp/127.0.0.1:{c}" for c in connect), history=False,
                       open_retry_s=0.5, close_timeout_s=3.0)
    if sec is None:
        return base
    cfg = field_config(base, sec)
    return cfg if tls else dataclasses.replace(cfg, listen_endpoints=base.listen_endpoints,
                                               connect_endpoints=base.connect_endpoints)


def open_agent1_and_gcs(keydir, swarm: str, agent_port: int, gcs_port: int, made: list
                        ) -> tuple[ZenohTransport, ZenohTransport]:
    """agent1 (listens ``agent_port``) and gcs (``gcs_port``, connects to agent1), both with the
    field profile, open; each is appended to ``made`` as soon as it exists (the caller closes)."""
    a1 = ZenohTransport(zenoh_cfg(swarm, agent_port, (), FieldSecurity.from_key_dir(keydir, "agent1", "1-5")),
                        "agent1")
    made.append(a1)
    gcs = ZenohTransport(zenoh_cfg(swarm, gcs_port, (agent_port,), FieldSecurity.from_key_dir(keydir, "gcs", "1-5")),
                         "gcs")
    made.append(gcs)
    assert a1.wait_open(5) and gcs.wait_open(5)
    return a1, gcs
