"""The field-profile checker refuses every open configuration and names the setting."""

from __future__ import annotations

import dataclasses
import os

import pytest

from comms.security import FieldProfileError, FieldSecurity, check_field_profile, field_config
from comms.session import ZenohConfig
from security_fixtures import keydir  # noqa: F401 (pytest fixtures)


def _good(keydir) -> ZenohConfig:
    base = ZenohConfig(listen_endpoints=("tcp/127.0.0.1:17790",), connect_endpoints=("tcp/127.0.0.1:17791",))
    return field_config(base, FieldSecurity.from_key_dir(keydir, "agent1", "1-5"))


def test_good_field_profile_passes_and_uses_tls(keydir):
    cfg = _good(keydir)
    check_field_profile(cfg)
    d = cfg.to_zenoh_dict()
    assert d["listen"]["endpoints"] == ["tls/127.0.0.1:17790"]
    assert d["transport"]["link"]["tls"]["enable_mtls"] is True
    assert d["access_control"]["default_permission"] == "deny"
    assert d["scouting"]["multicast"]["enabled"] is False


@pytest.mark.parametrize("change, words", [
    (dict(listen_endpoints=("tcp/127.0.0.1:17790",)), "listen_endpoints: tcp/127.0.0.1:17790 is not a tls/"),
    (dict(connect_endpoints=("tcp/10.0.0.1:7447",)), "connect_endpoints"),
    (dict(listen_endpoints=("tcp/0.0.0.0:7447",)), "every interface without TLS"),
    (dict(multicast_scouting=True), "multicast_scouting"),
    (dict(security=None), "no certificates"),
])
def test_open_settings_are_refused_by_name(keydir, change, words):
    cfg = dataclasses.replace(_good(keydir), **change)
    with pytest.raises(FieldProfileError, match=words.replace("/", ".").replace(":", ".")):
        check_field_profile(cfg)


@pytest.mark.parametrize("change, words", [
    (dict(access_control=False), "access_control is off"),
    (dict(default_permission="allow"), "default_permission"),
    (dict(cert_path=""), "cert_path is empty"),
    (dict(key_path="/nonexistent/agent1.key"), "cannot read"),
    (dict(agent_sysids=()), "agent_sysids"),
])
def test_open_security_settings_are_refused(keydir, change, words):
    cfg = _good(keydir)
    cfg = dataclasses.replace(cfg, security=dataclasses.replace(cfg.security, **change))
    with pytest.raises(FieldProfileError, match=words):
        check_field_profile(cfg)


def test_world_readable_private_key_is_refused(keydir, tmp_path):
    bad = tmp_path / "agent1.key"
    bad.write_bytes((keydir / "agent1.key").read_bytes())
    os.chmod(bad, 0o644)
    cfg = _good(keydir)
    cfg = dataclasses.replace(cfg, security=dataclasses.replace(cfg.security, key_path=str(bad)))
    with pytest.raises(FieldProfileError, match="chmod 600"):
        check_field_profile(cfg)


def test_default_config_is_unchanged_and_from_dict_takes_security(keydir):
    d = ZenohConfig().to_zenoh_dict()
    assert "access_control" not in d and "tls" not in d["transport"]["link"]
    sec = FieldSecurity.from_key_dir(keydir, "gcs", "1-2")
    cfg = ZenohConfig.from_dict({"listen_endpoints": ["tls/127.0.0.1:17792"], "connect_endpoints": [],
                                 "security": dataclasses.asdict(sec)})
    assert cfg.security == sec
    check_field_profile(cfg)
    with pytest.raises(FieldProfileError, match="unknown security config keys"):
        ZenohConfig.from_dict({"security": {"cert": "x"}})


def test_cli_helper_refuses_field_without_keys(keydir):
    import argparse

    from comms.security import SecurityError, add_field_args, field_zenoh_config

    p = argparse.ArgumentParser()
    add_field_args(p)
    base = ZenohConfig(listen_endpoints=("tcp/127.0.0.1:17793",), connect_endpoints=())
    assert field_zenoh_config(p.parse_args([]), base, "gcs") is base
    with pytest.raises(SecurityError, match="--keys-dir"):
        field_zenoh_config(p.parse_args(["--field"]), base, "gcs")
    cfg = field_zenoh_config(p.parse_args(["--field", "--keys-dir", str(keydir)]), base, "gcs")
    assert cfg.listen_endpoints == ("tls/127.0.0.1:17793",)
    open_base = dataclasses.replace(base, multicast_scouting=True)
    with pytest.raises(FieldProfileError, match="multicast"):
        field_zenoh_config(p.parse_args(["--field", "--keys-dir", str(keydir)]), open_base, "gcs")


def test_seed_cli_refuses_an_open_field_seed(keydir, capsys):
    from comms.__main__ import main as comms_main

    assert comms_main(["seed", "--listen", "tcp/127.0.0.1:17794", "--field", "--multicast",
                       "--keys-dir", str(keydir)]) == 2
    assert "multicast_scouting is on" in capsys.readouterr().err
    assert comms_main(["seed", "--listen", "tcp/127.0.0.1:17794", "--field"]) == 2
    assert "--keys-dir" in capsys.readouterr().err


def test_open_seed_with_security_listens_on_tls(keydir):
    import time

    from comms.session import ZenohTransport, open_seed

    sec = FieldSecurity.from_key_dir(keydir, "sim", "1-5")
    with open_seed("tcp/127.0.0.1:17795", security=sec) as seed:
        cfg = field_config(ZenohConfig(listen_endpoints=("tcp/127.0.0.1:17796",),
                                       connect_endpoints=("tcp/127.0.0.1:17795",), history=False),
                           FieldSecurity.from_key_dir(keydir, "agent1", "1-5"))
        with ZenohTransport(cfg, "agent1") as tr:
            seed_zid = str(seed.session.info.zid())
            end = time.monotonic() + 5.0
            while time.monotonic() < end and seed_zid not in {str(z) for z in tr.session.info.peers_zid()}:
                time.sleep(0.05)
            assert seed_zid in {str(z) for z in tr.session.info.peers_zid()}, "a tls/ agent must reach the tls seed"


def test_every_listener_defaults_to_loopback():
    from comms.session import DEFAULT_SEED_ENDPOINT
    from groundstation.cli import monitor_parser
    from onboard.config import default_connect_url
    from sim_vehicle.cli import build_parser as sim_parser

    z = ZenohConfig()
    assert all("127.0.0.1" in ep for ep in z.listen_endpoints + z.connect_endpoints) and not z.multicast_scouting
    assert "127.0.0.1" in DEFAULT_SEED_ENDPOINT
    assert sim_parser().parse_args([]).host == "127.0.0.1"
    g = monitor_parser().parse_args([])
    assert g.http_host == "127.0.0.1" and g.mavlink_host == "127.0.0.1" and "127.0.0.1" in g.zenoh_listen
    assert default_connect_url(3).startswith("udpin://127.0.0.1:")
