"""Test hooks from outside the process: a tiny JSON-over-UDP control channel (loopback).

Each datagram is one JSON object ``{"op": ..., ...}``; the reply (to the sender) is
``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``. Ops:

- ``status``: sim time, sim/wall ratio, per-vehicle mode/armed/position/counters
- ``drop_link``: ``sysid``, ``link`` (api|gcs|all), ``duration_s`` (sim time)
- ``force_mode``: ``sysid``, ``mode`` (HOLD, LAND, RTL, POSCTL, ...)
- ``force_failsafe``: ``sysid``, ``kind`` (offboard_loss, battery_low, battery_critical, battery_emergency)
- ``prearm_fail``: ``sysid``, ``reason`` (string, or null to clear)
- ``stop``: stop the simulator
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
from typing import Any

log = logging.getLogger(__name__)
MAX_REQUEST_BYTES = 4096


def dispatch(server, req: Any) -> dict[str, Any]:
    """Run one control request against a SimServer; never raises."""
    if not isinstance(req, dict) or not isinstance(req.get("op"), str):
        return {"ok": False, "error": "request must be a JSON object with a string 'op'"}
    op = req["op"]
    try:
        if op == "status":
            return {"ok": True, **server.status()}
        if op == "drop_link":
            server.drop_link(int(req["sysid"]), str(req.get("link", "api")), float(req["duration_s"]))
        elif op == "force_mode":
            server.force_mode(int(req["sysid"]), str(req["mode"]))
        elif op == "force_failsafe":
            server.force_failsafe(int(req["sysid"]), str(req["kind"]))
        elif op == "prearm_fail":
            reason = req.get("reason")
            server.set_prearm_failure(int(req["sysid"]), None if reason is None else str(reason))
        elif op == "stop":
            server.stop()
        else:
            return {"ok": False, "error": f"unknown op {op!r}"}
    except KeyError as exc:
        return {"ok": False, "error": f"{op}: missing field {exc.args[0]!r}"}
    except (TypeError, ValueError) as exc:
        return {"ok": False, "error": f"{op}: {exc}"}
    except Exception as exc:  # a bug must not kill the channel
        log.exception("control op %s failed", op)
        return {"ok": False, "error": f"{op}: internal error {exc.__class__.__name__}"}
    return {"ok": True}


class _ControlProtocol(asyncio.DatagramProtocol):
    def __init__(self, server):
        self.server = server
        self.transport = None

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        if len(data) > MAX_REQUEST_BYTES:
            reply = {"ok": False, "error": "request too large"}
        else:
            try:
                req = json.loads(data.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                reply = {"ok": False, "error": f"bad JSON: {exc}"}
            else:
                reply = dispatch(self.server, req)
        self.transport.sendto(json.dumps(reply).encode(), addr)


async def start_control_channel(server, host: str, port: int):
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(lambda: _ControlProtocol(server),
                                                       local_addr=(host, port))
    log.info("control channel on udp %s:%d", host, port)
    return transport


def control_request(port: int, req: dict[str, Any], host: str = "127.0.0.1",
                    timeout_s: float = 2.0) -> dict[str, Any]:
    """Client side (blocking): send one request, return the reply; raises TimeoutError."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(json.dumps(req).encode(), (host, port))
        try:
            data, _ = s.recvfrom(1 << 20)
        except socket.timeout as exc:
            raise TimeoutError(f"no reply from sim_vehicle control port {host}:{port}") from exc
    return json.loads(data.decode())
