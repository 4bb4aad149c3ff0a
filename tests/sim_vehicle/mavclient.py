"""A small blocking MAVLink-over-UDP client for the tests (pymavlink-generated dialect module)."""

from __future__ import annotations

import math
import socket
import time
from collections import deque

from comms.dialect import load_mavlink

from comms.mavlink import MavDecoder

mavlink = load_mavlink()

# Test port families (DESIGN ports + 10000), shifted by a per-module offset.
API_OUT, API_IN, GCS_OUT, GCS_IN = 24540, 24580, 24550, 28570


class MavClient:
    """Listens on ``listen_port`` (where the vehicle sends) and talks to ``vehicle_port``."""

    def __init__(self, listen_port: int, vehicle_port: int, sysid: int = 245, compid: int = 190):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", listen_port))
        self.sock.settimeout(0.2)
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.dec = MavDecoder(mavlink)
        self.pending: list = []
        self.last_boot_ms: dict[int, int] = {}
        self.seen: deque = deque(maxlen=20000)
        """Every message received so far (most recent last)."""

    def close(self) -> None:
        self.sock.close()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.vehicle)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle)

    def _read(self, timeout_s: float) -> list:
        self.sock.settimeout(max(0.001, timeout_s))
        try:
            data, _ = self.sock.recvfrom(65536)
        except socket.timeout:
            return []
        msgs = self.dec.decode(data)
        self.seen.extend(msgs)
        for m in msgs:
            if hasattr(m, "time_boot_ms"):
                self.last_boot_ms[m.get_srcSystem()] = m.time_boot_ms
        return msgs

    def recv(self, timeout_s: float = 1.0):
        if self.pending:
            return self.pending.pop(0)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msgs = self._read(end - time.monotonic())
            if msgs:
                self.pending.extend(msgs[1:])
                return msgs[0]
        return None

    def match(self, mtype: str | tuple, timeout_s: float = 5.0, cond=None, sysid: int | None = None):
        """The next message of type(s) ``mtype`` (optionally satisfying ``cond``), or None."""
        types = (mtype,) if isinstance(mtype, str) else mtype
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self.recv(end - time.monotonic())
            if m is None:
                continue
            if m.get_type() in types and (sysid is None or m.get_srcSystem() == sysid) and (cond is None or cond(m)):
                return m
        return None

    def drain(self, duration_s: float = 0.05) -> list:
        out = list(self.pending)
        self.pending = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            out.extend(self._read(end - time.monotonic()))
        return out

    def texts(self) -> list[str]:
        return [m.text for m in self.seen if m.get_type() == "STATUSTEXT"]

    def wait_text(self, substring: str, timeout_s: float = 5.0) -> bool:
        """True once a STATUSTEXT containing ``substring`` was received (now or earlier)."""
        if any(substring in t for t in self.texts()):
            return True
        return self.match("STATUSTEXT", timeout_s, cond=lambda m: substring in m.text) is not None

    def command(self, target: int, cmd: int, *params: float, timeout_s: float = 5.0, target_comp: int = 1):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(target, target_comp, cmd, 0, *p))
        return self.match("COMMAND_ACK", timeout_s, cond=lambda m: m.command == cmd)

    def sim_time_s(self, sysid: int, timeout_s: float = 5.0) -> float:
        """The vehicle's latest time_boot_ms seen, in seconds (waits for one if none yet)."""
        if sysid not in self.last_boot_ms:
            self.match(("LOCAL_POSITION_NED", "ATTITUDE", "SYSTEM_TIME"), timeout_s, sysid=sysid)
        return self.last_boot_ms.get(sysid, -1) / 1000.0

    def wait_sim(self, sysid: int, duration_s: float, timeout_s: float = 30.0, on_msg=None) -> None:
        """Consume messages until the vehicle's clock advanced by ``duration_s``."""
        t0 = self.sim_time_s(sysid)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self.recv(0.2)
            if m is not None and on_msg is not None:
                on_msg(m)
            if self.last_boot_ms.get(sysid, 0) / 1000.0 >= t0 + duration_s:
                return
        raise TimeoutError(f"vehicle {sysid} clock did not advance by {duration_s} s")


def velocity_setpoint(target: int, north: float, east: float, down: float, mask: int = 0x0DC7):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, target, 1, 1, mask, 0.0, 0.0, 0.0, north, east, down, 0.0, 0.0, 0.0, 0.0, 0.0)


def nan_params(n: int = 7) -> list[float]:
    return [math.nan] * n
