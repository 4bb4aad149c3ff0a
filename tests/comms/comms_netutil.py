"""Ports and waiting helpers for the comms tests (Zenoh TCP ports 17400-17499 only)."""

from __future__ import annotations

import socket

from polling import wait_for  # noqa: F401 (re-exported)

# sub-ranges: conformance 17400-17429, multi-process 17430-17469, CLI 17470-17479;
# 17480-17499 are left for manual experiments.
_next: dict[int, int] = {}


def free_port(lo: int, hi: int) -> int:
    """A TCP port in [lo, hi] that binds on 127.0.0.1 right now (cycles through the range)."""
    start = _next.get(lo, lo)
    for i in range(hi - lo + 1):
        port = lo + (start - lo + i) % (hi - lo + 1)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _next[lo] = port + 1 if port < hi else lo
        return port
    raise RuntimeError(f"no free TCP port in {lo}-{hi}")


