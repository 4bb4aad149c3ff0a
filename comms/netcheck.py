"""Validators for network addresses shared by every package's configs and CLIs: ports, zenoh
endpoints (``tcp/127.0.0.1:7447``), ``HOST:PORT`` pairs. Each raises ``ConfigError`` (a
``ValueError``) whose message names the bad value; ``port_arg`` / ``hostport_arg`` are argparse
``type=`` callables (argparse turns their error into a one-line usage error, exit 2)."""

from __future__ import annotations

import argparse
import re

from .errors import ConfigError

__all__ = ["check_port", "check_endpoint", "split_hostport", "port_arg", "listen_port_arg", "port_offset_arg", "check_port_offset", "hostport_arg", "ENDPOINT_PROTOCOLS"]

ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z-]+)/(?P<addr>[^#?]+)(?P<meta>[#?].*)?$")


def check_port(value, what: str = "port", allow_zero: bool = True) -> int:
    """``value`` as an int in 0..65535 (1..65535 without ``allow_zero``), else ConfigError."""
    if isinstance(value, bool):
        raise ConfigError(f"{what} must be an integer in 0..65535, got {value!r}")
    try:
        port = int(value)
        if isinstance(value, float) and port != value:
            raise ValueError
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be an integer in 0..65535, got {value!r}") from None
    lo = 0 if allow_zero else 1
    if not lo <= port <= 65535:
        raise ConfigError(f"{what} {port} outside {lo}..65535")
    return port


def split_hostport(text: str, what: str | None = None) -> tuple[str, int]:
    """``"HOST:PORT"`` / ``"[v6]:PORT"`` -> (host, port); ConfigError naming ``text`` otherwise."""
    label = what or f"address {text!r}"
    if not isinstance(text, str) or ":" not in text:
        raise ConfigError(f"{label}: expected HOST:PORT")
    host, _, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not host or any(c.isspace() for c in host):
        raise ConfigError(f"{label}: expected HOST:PORT")
    return host, check_port(port, f"{label}: port")


def check_endpoint(endpoint: str) -> str:
    """A zenoh endpoint ``proto/host:port`` with a known protocol and a port in 0..65535
    (``unixsock-stream/PATH`` has no port)."""
    m = _ENDPOINT_RE.match(endpoint) if isinstance(endpoint, str) else None
    if m is None or m.group("proto") not in ENDPOINT_PROTOCOLS:
        raise ConfigError(f"bad zenoh endpoint {endpoint!r}: expected e.g. tcp/127.0.0.1:7447")
    if m.group("proto") != "unixsock-stream":
        split_hostport(m.group("addr"), f"zenoh endpoint {endpoint!r}")
    return endpoint


def _arg(fn):
    def parse(text: str):
        try:
            return fn(text)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = fn.__name__
    return parse


port_arg = _arg(lambda s: check_port(s, "port"))
"""argparse type: a port 0..65535 (0 = any free port)."""
listen_port_arg = _arg(lambda s: check_port(s, "port", allow_zero=False))
"""argparse type: a fixed port 1..65535 (others must find it)."""
MAX_PORT_OFFSET = 45000


def check_port_offset(value) -> int:
    """An offset added to the PX4 SITL port families (14540..18570 + N): 0..45000 keeps them valid."""
    try:
        off = int(value)
    except (TypeError, ValueError):
        raise ConfigError(f"port offset must be an integer, got {value!r}") from None
    if not 0 <= off <= MAX_PORT_OFFSET:
        raise ConfigError(f"port offset {off} outside 0..{MAX_PORT_OFFSET} (ports up to 18570 + N + offset must stay <= 65535)")
    return off


port_offset_arg = _arg(check_port_offset)
"""argparse type: a port offset 0..45000."""
hostport_arg = _arg(split_hostport)
"""argparse type: HOST:PORT -> (host, port)."""
