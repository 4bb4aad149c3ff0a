"""The thin pymavlink adapter: URL -> mavutil connection with the project dialect, recv/send.

URL forms (the contract of ``--connect``): ``udpin://H:P`` (listen; PX4 SITL API link),
``udpout://H:P`` (send to H:P), ``tcp://H:P`` (ArduPilot SITL 5760 + 10 i) and
``serial:///dev/ttyX:BAUD``. Messages are sent as system ``sysid`` component 191.
"""
from __future__ import annotations

import logging
import re
import select
import sys
import time
from typing import Any

from comms.mavlink import MavDecoder

from .errors import AgentConfigError, LinkError
from .link import COMPANION_COMPID

__all__ = ["MavConnection", "parse_url"]

log = logging.getLogger(__name__)
_URL_RE = re.compile(r"^(udpin|udpout|tcp)://([^:/]+):(\d{1,5})$")
_SERIAL_RE = re.compile(r"^serial://(/[^:]+)(?::(\d+))?$")
_READ_BYTES = 65536


def parse_url(url: str) -> tuple[str, int]:
    """(pymavlink device string, baud) of a --connect URL; AgentConfigError when malformed."""
    m = _URL_RE.match(url)
    if m:
        scheme, host, port = m.group(1), m.group(2), int(m.group(3))
        if not 1 <= port <= 65535:
            raise AgentConfigError(f"--connect {url}: port {port} out of range")
        return f"{scheme}:{host}:{port}", 0
    m = _SERIAL_RE.match(url)
    if m:
        return m.group(1), int(m.group(2) or 57600)
    raise AgentConfigError(f"--connect {url!r}: expected udpin://H:P, udpout://H:P, tcp://H:P or serial:///dev/ttyX:BAUD")


def _use_dialect() -> None:
    """Make pymavlink's ``dialect=`` lookup find our generated module (comms.dialect)."""
    # local imports here and in MavConnection: pymavlink's mavutil and the generated dialect
    # cost about a second to import; the agent's CLI and tests load without them
    import pymavlink.dialects.v10 as v10
    import pymavlink.dialects.v20 as v20
    from comms.dialect import DIALECT_NAME, load_mavlink
    mod = load_mavlink()
    for pkg in (v10, v20):
        sys.modules.setdefault(f"{pkg.__name__}.{DIALECT_NAME}", mod)
        setattr(pkg, DIALECT_NAME, mod)


class MavConnection:
    """recv(timeout) -> decoded messages; send(messages). Never raises on a send failure.

    mavutil only moves bytes (it knows the URL schemes, the UDP peer, TCP reconnects); the bytes
    are parsed by comms' ``MavDecoder``: one datagram at a time on UDP, as a stream on TCP and
    serial. ``decoder.stats`` counts what was bad.
    """

    def __init__(self, url: str, sysid: int, max_batch: int = 2000):
        device, baud = parse_url(url)
        _use_dialect()
        from comms.dialect import DIALECT_NAME
        from pymavlink import mavutil
        self.url = url
        self.max_batch = max_batch
        self.send_errors = 0
        self.decoder = MavDecoder(stream=not device.startswith(("udpin:", "udpout:")))
        try:
            kw: dict[str, Any] = dict(source_system=sysid, source_component=COMPANION_COMPID,
                                      dialect=DIALECT_NAME, robust_parsing=True)
            if baud:
                kw["baud"] = baud
            if device.startswith("tcp:"):
                # bounded: ~1.5 s to connect at start; a reconnect later blocks the loop as long
                kw.update(autoreconnect=True, retries=3, reconnect_delay=0.5)
            self.conn = mavutil.mavlink_connection(device, **kw)
        except Exception as exc:
            raise LinkError(f"--connect {url}: {exc}") from exc
        try:
            self._fd = self.conn.fd if self.conn.fd is not None else self.conn.port.fileno()
        except Exception:
            self._fd = None

    def recv(self, timeout_s: float) -> list[Any]:
        if self._fd is not None:
            try:
                select.select([self._fd], [], [], max(0.0, timeout_s))
            except (OSError, ValueError):
                time.sleep(timeout_s)
        else:
            time.sleep(timeout_s)
        out: list[Any] = []
        for _ in range(self.max_batch):  # bounded in reads too: a garbage flood yields no messages
            if len(out) >= self.max_batch:
                break
            try:
                data = self.conn.recv(_READ_BYTES)  # one datagram on UDP; what is there on streams
            except (OSError, ConnectionError) as exc:
                log.warning("%s: receive failed: %s", self.url, exc)
                break
            if not data:
                break
            out += self.decoder.decode(data)
        return out

    def send(self, msgs: list[Any]) -> None:
        for m in msgs:
            try:
                self.conn.mav.send(m)
            except (OSError, ConnectionError) as exc:
                self.send_errors += 1
                if self.send_errors == 1 or self.send_errors % 1000 == 0:
                    log.warning("%s: send failed (%d so far): %s", self.url, self.send_errors, exc)

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass
