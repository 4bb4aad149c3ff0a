"""ZenohConfig validation and ZenohTransport behaviour without peers / with a busy port (17400-17429)."""

from __future__ import annotations

import socket
import time

import pytest

from comms.errors import ConfigError, TransportError
from comms.schema import AgentStatusMsg, encode
from comms.session import ZenohConfig, ZenohTransport, open_seed
from comms_netutil import free_port, wait_for

pytestmark = pytest.mark.timeout(60)


def test_config_validation_and_zenoh_json():
    cfg = ZenohConfig()
    d = cfg.to_zenoh_dict()
    assert d["mode"] == "peer"
    assert d["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert d["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert d["scouting"]["multicast"]["enabled"] is False and d["scouting"]["gossip"]["enabled"] is True
    assert d["transport"]["link"]["tx"]["lease"] == 2000
    cfg.to_zenoh_config()  # zenoh accepts it
    field = ZenohConfig.from_dict({"multicast_scouting": True, "multicast_interface": "lo", "connect_endpoints": [],
                                   "listen_endpoints": ["tcp/127.0.0.1:0"], "link_lease_ms": 3000, "swarm": "field-1"})
    field.to_zenoh_config()
    assert field.connect_endpoints == () and field.keys.prefix == "d2oc/field-1/"
    ZenohConfig(mode="router").to_zenoh_config()
    ZenohConfig(mode="client", listen_endpoints=()).to_zenoh_config()
    with pytest.raises(ConfigError, match="unknown zenoh config keys"):
        ZenohConfig.from_dict({"multicast": True})
    for bad in (dict(mode="mesh"), dict(listen_endpoints="tcp/127.0.0.1:1"), dict(connect_endpoints=("localhost:7447",)),
                dict(link_lease_ms=10), dict(swarm="a/b"), dict(publish_queue_len=0), dict(congestion_control="x")):
        with pytest.raises(ValueError):
            ZenohConfig(**bad)


def test_agent_starts_and_publishes_with_no_peer_reachable_then_meshes_when_the_seed_appears():
    seed_port = free_port(17400, 17429)
    cfg = lambda: ZenohConfig(swarm="lonely", listen_endpoints=(f"tcp/127.0.0.1:{free_port(17400, 17429)}",),
                              connect_endpoints=(f"tcp/127.0.0.1:{seed_port}",), publish_queue_len=16)
    t0 = time.monotonic()
    a = ZenohTransport(cfg(), "a")
    b = ZenohTransport(cfg(), "b")
    try:
        assert time.monotonic() - t0 < 10.0 and a.is_open
        t1 = time.monotonic()
        for i in range(1, 501):  # nobody listens: puts return at once, nothing raises
            a.put(a.keys.status(1), encode(AgentStatusMsg(1, i, 0.0, (0.0, 0.0))))
        assert time.monotonic() - t1 < 1.0
        got = []
        b.subscribe(b.keys.all_status(), lambda k, p: got.append(p), history=False)
        with open_seed(f"tcp/127.0.0.1:{seed_port}"):
            # zenoh retries the seed in the background; once up, a and b mesh through it
            ok = wait_for(lambda: (a.put(a.keys.status(1), encode(AgentStatusMsg(1, 10_000 + len(got), 0.0, (0.0, 0.0)))),
                                   bool(got))[1], 15.0, poll_s=0.2)
            assert ok, "peers did not mesh after the seed appeared"
    finally:
        a.close()
        b.close()


def test_busy_listen_port_opens_later_in_the_background():
    port = free_port(17400, 17429)
    blocker = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    blocker.bind(("127.0.0.1", port))
    blocker.listen()
    cfg = ZenohConfig(swarm="busy", listen_endpoints=(f"tcp/127.0.0.1:{port}",), connect_endpoints=(),
                      open_retry_s=0.3)
    tr = ZenohTransport(cfg, "busy")
    try:
        assert not tr.is_open
        got = []
        tr.subscribe(tr.keys.all_status(), lambda k, p: got.append(p), history=False)  # declared once open
        tr.put(tr.keys.status(1), b"queued-before-open")
        blocker.close()
        assert tr.wait_open(10.0)
        assert wait_for(lambda: got == [b"queued-before-open"], 5.0), got
        assert tr.stats()["open_attempts"] >= 2
    finally:
        blocker.close()
        tr.close()
    with pytest.raises(TransportError):
        tr.put(tr.keys.status(1), b"x")


def test_publish_queue_drops_oldest_and_counts():
    cfg = ZenohConfig(swarm="q", listen_endpoints=(f"tcp/127.0.0.1:{free_port(17400, 17429)}",),
                      connect_endpoints=(), publish_queue_len=4)
    tr = ZenohTransport(cfg, "q")
    try:
        # hold the worker: the session is open, so stall it by filling faster than it drains is racy;
        # instead check the bookkeeping through a transport whose session is not yet attached
        tr._session, session = None, tr._session
        for i in range(10):
            tr.put(tr.keys.status(1), bytes([i]))
        s = tr.stats()
        assert s["queue_len"] == 4 and s["dropped_queue"] == 6 and s["queued"] == 10
        assert [p for _, p in tr._queue] == [bytes([i]) for i in range(6, 10)]  # the newest survive
        tr._session = session
    finally:
        tr.close()


def test_peers_survive_a_seed_restart_and_a_late_joiner_meshes_after_it():
    seed_port = free_port(17400, 17429)
    ep = f"tcp/127.0.0.1:{seed_port}"

    def mk(name):
        return ZenohTransport(ZenohConfig(swarm="restart", connect_endpoints=(ep,),
                                          listen_endpoints=(f"tcp/127.0.0.1:{free_port(17400, 17429)}",)), name)

    got = {"a": [], "b": [], "c": []}
    seed = open_seed(ep)
    a, b = mk("a"), mk("b")
    c = None
    try:
        b.subscribe("restart/**", lambda k, p: got["b"].append(p), history=False)
        assert wait_for(lambda: (a.put("restart/x", b"1"), bool(got["b"]))[1], 8.0, poll_s=0.2)
        seed.close()  # the launcher's seed goes away: the direct a-b link stays
        n = len(got["b"])
        assert wait_for(lambda: (a.put("restart/x", b"2"), len(got["b"]) > n)[1], 5.0, poll_s=0.2)
        seed = open_seed(ep)  # ... and comes back; a and b reconnect to it in the background
        time.sleep(3.0)
        c = mk("c")  # a newcomer learns a and b through the restarted seed
        c.subscribe("restart/**", lambda k, p: got["c"].append((k, p)), history=False)
        assert wait_for(lambda: (a.put("restart/a", b"a"), b.put("restart/b", b"b"),
                                 {k for k, _ in got["c"]} >= {"restart/a", "restart/b"})[2], 10.0, poll_s=0.2), got["c"]
    finally:
        for t in (a, b, c):
            if t is not None:
                t.close()
        seed.close()


def test_shared_cli_flags_build_the_config():
    import argparse

    from comms.session import add_zenoh_args, config_from_args

    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    assert config_from_args(p.parse_args([])) == ZenohConfig()
    args = p.parse_args(["--zenoh-connect", "tcp/10.0.0.1:7447", "--zenoh-connect", "tcp/10.0.0.2:7447",
                         "--zenoh-listen", "tcp/10.0.0.5:0", "--zenoh-multicast", "--zenoh-lease-ms", "3000",
                         "--swarm", "field"])
    cfg = config_from_args(args)
    assert cfg.connect_endpoints == ("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447")
    assert cfg.listen_endpoints == ("tcp/10.0.0.5:0",) and cfg.multicast_scouting and cfg.link_lease_ms == 3000
    assert cfg.swarm == "field"
    assert config_from_args(p.parse_args(["--zenoh-connect", "none"])).connect_endpoints == ()
    assert config_from_args(p.parse_args([]), history=False).history is False
    with pytest.raises(ConfigError):
        config_from_args(p.parse_args([]), bogus=1)
    bare = argparse.ArgumentParser()
    add_zenoh_args(bare, prefix="")
    assert config_from_args(bare.parse_args(["--connect", "tcp/127.0.0.1:1"]), prefix="").connect_endpoints == \
        ("tcp/127.0.0.1:1",)
