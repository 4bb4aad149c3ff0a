"""comms.netcheck: the shared port / endpoint / HOST:PORT validators (every message names the value)."""
from __future__ import annotations

import argparse

import pytest

from comms.errors import ConfigError
from comms.netcheck import check_endpoint, check_port, check_port_offset, listen_port_arg, port_arg, split_hostport


@pytest.mark.parametrize("v", [0, 1, 7447, 65535, "8080"])
def test_ports_in_range(v):
    assert check_port(v) == int(v)


@pytest.mark.parametrize("v", [-1, 65536, 99999, "abc", 1.5, True, None])
def test_ports_out_of_range_or_wrong_type(v):
    with pytest.raises(ConfigError, match=str(v) if v not in (None, True) else "must be an integer"):
        check_port(v)


def test_zero_port_only_where_any_port_is_meant():
    assert port_arg("0") == 0
    with pytest.raises(argparse.ArgumentTypeError, match="port 0 outside 1..65535"):
        listen_port_arg("0")


@pytest.mark.parametrize("ep", ["tcp/127.0.0.1:7447", "tls/[::1]:0", "udp/10.0.0.1:7447#iface=eth0",
                                "tcp/localhost:65535", "unixsock-stream//tmp/z.sock"])
def test_good_endpoints(ep):
    assert check_endpoint(ep) == ep


@pytest.mark.parametrize("ep, text", [("tcp/127.0.0.1:99999", "99999"), ("tcp/127.0.0.1:-1", "-1"),
                                      ("tcp/127.0.0.1:abc", "abc"), ("tcp/127.0.0.1", "HOST:PORT"),
                                      ("127.0.0.1:7447", "bad zenoh endpoint"), ("foo/1.2.3.4:5", "foo/"),
                                      ("tcp/:7447", "HOST:PORT")])
def test_bad_endpoints(ep, text):
    with pytest.raises(ConfigError, match=text) as exc:
        check_endpoint(ep)
    assert ep in str(exc.value)


def test_hostport_and_offset():
    assert split_hostport("127.0.0.1:14540") == ("127.0.0.1", 14540)
    assert split_hostport("[::1]:5") == ("::1", 5)
    for bad in ("nocolon", "h:99999", ":80"):
        with pytest.raises(ConfigError, match="address"):
            split_hostport(bad)
    assert check_port_offset("30000") == 30000
    with pytest.raises(ConfigError, match="60000"):
        check_port_offset(60000)
