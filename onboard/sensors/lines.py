"""A point or open-path methane sensor speaking a simple ASCII line protocol, over UDP or serial.

One reading per line (``\\n`` or ``\\r\\n``), ASCII, at most 128 bytes; blank lines and lines
starting with ``#`` are ignored:

    <t_s>,<value>                       plain form, e.g.  1234.567,2.31
    $CH4,<t_s>,<value>[,...]*HH         NMEA-like form; HH = hex XOR of the bytes between $ and *
                                        (checksum optional: $CH4,1234.567,2.31 is accepted)

``t_s`` is the time of the measurement in seconds (vehicle time or the sensor's own clock, see
``SensorConfig.time_base``), ``value`` the reading (e.g. ppm; calibrated by ``value_scale`` and
``background``). Extra fields after the value in the NMEA form (path length, quality, ...) are
ignored. A bad line is counted by kind and the first of each kind logged; it is never fatal.
"""
from __future__ import annotations

import errno
import logging
import math
import os
import socket
import termios
import time
import tty
from collections import deque
from typing import Callable

import numpy as np

from .base import BadLines, SensorFrame
from .config import SensorConfig

__all__ = ["LineError", "parse_line", "UdpLineSource", "SerialLineSource", "LineSensorAdapter",
           "MAX_LINE_BYTES"]

log = logging.getLogger(__name__)

MAX_LINE_BYTES = 128
REORDER_WINDOW_S = 1.0
"""Datagrams may arrive out of order: a stamp up to this much older than the newest is kept."""
RESTART_JUMP_S = 10.0
"""A stamp this much older than the newest means the sensor restarted its clock."""
_TALKERS = ("$CH4", "$GAS")


class LineError(ValueError):
    """A line that is not a reading; ``kind`` names the rule it broke (counted per kind)."""

    def __init__(self, kind: str, detail: str = ""):
        super().__init__(f"{kind}: {detail}" if detail else kind)
        self.kind = kind
        self.detail = detail


def parse_line(raw: bytes) -> tuple[float, float] | None:
    """(t_s, value) of one line; None for blank / comment lines; LineError for bad ones."""
    if len(raw) > MAX_LINE_BYTES:
        raise LineError("too_long", f"{len(raw)} bytes > {MAX_LINE_BYTES}")
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise LineError("not_ascii") from None
    if not text or text.startswith("#"):
        return None
    if text.startswith("$"):
        body, star, cs = text[1:].partition("*")
        if star:
            want = 0
            for ch in body.encode("ascii"):
                want ^= ch
            try:
                got = int(cs, 16)
            except ValueError:
                raise LineError("checksum", f"{cs!r} is not hex") from None
            if got != want:
                raise LineError("checksum", f"{got:02X} != {want:02X}")
        fields = body.split(",")
        if "$" + fields[0] not in _TALKERS:
            raise LineError("talker", f"${fields[0]} (expected one of {', '.join(_TALKERS)})")
        fields = fields[1:3] if len(fields) >= 3 else []
    else:
        fields = text.split(",")
    if len(fields) != 2:
        raise LineError("fields", "expected t_s,value")
    try:
        t_s, value = float(fields[0]), float(fields[1])
    except ValueError:
        raise LineError("number", "t_s or value is not a number") from None
    if not (math.isfinite(t_s) and math.isfinite(value)) or t_s < 0:
        raise LineError("not_finite", "t_s must be finite and >= 0, value finite")
    return t_s, value


class UdpLineSource:
    """Datagrams on a bound UDP socket (one or more lines each); non-blocking."""

    def __init__(self, host: str, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # no SO_REUSEADDR: the port is ours alone
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            from ..errors import AgentConfigError
            raise AgentConfigError(f"--sensor udp://{host}:{port}: cannot listen ({exc})") from exc
        self.sock.setblocking(False)
        self.name = f"udp://{host}:{self.port}"

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def read_lines(self, limit: int = 512) -> list[bytes]:
        out: list[bytes] = []
        while len(out) < limit:
            try:
                data = self.sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                log.warning("sensor %s: receive failed: %s", self.name, exc)
                break
            out.extend(data.splitlines())
        return out

    def close(self) -> None:
        self.sock.close()


_BAUDS = {b: getattr(termios, f"B{b}") for b in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200,
                                                  230400) if hasattr(termios, f"B{b}")}


class SerialLineSource:
    """A tty (serial port or pty) read with ``os.read`` in raw, non-blocking mode (no pyserial).

    The device is reopened every ``reopen_s`` (wall) after it fails (unplugged, pty closed)."""

    def __init__(self, path: str, baud: int = 0, clock: Callable[[], float] = time.monotonic,
                 reopen_s: float = 2.0):
        if baud and baud not in _BAUDS:
            from ..errors import AgentConfigError
            raise AgentConfigError(f"--sensor serial {path}: baud {baud} not one of {sorted(_BAUDS)}")
        self.path, self.baud = path, baud
        self.name = f"serial://{path}" + (f":{baud}" if baud else "")
        self.clock, self.reopen_s = clock, reopen_s
        self.fd: int | None = None
        self._buf = b""
        self._next_open = -math.inf
        self._open(first=True)

    def _open(self, first: bool = False) -> None:
        self._next_open = self.clock() + self.reopen_s
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            if first:
                from ..errors import AgentConfigError
                raise AgentConfigError(f"--sensor {self.name}: cannot open ({exc.strerror})") from exc
            return
        if os.isatty(fd):
            tty.setraw(fd)
            if self.baud:
                attrs = termios.tcgetattr(fd)
                attrs[4] = attrs[5] = _BAUDS[self.baud]
                termios.tcsetattr(fd, termios.TCSANOW, attrs)
        self.fd = fd
        if not first:
            log.warning("sensor %s: reopened", self.name)

    def read_lines(self, limit: int = 512) -> list[bytes]:
        if self.fd is None:
            if self.clock() >= self._next_open:
                self._open()
            if self.fd is None:
                return []
        chunks = []
        for _ in range(16):
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno == errno.EAGAIN:
                    break
                log.warning("sensor %s: read failed (%s): reopening every %.0f s", self.name,
                            exc.strerror, self.reopen_s)
                self._fail()
                break
            if not data:  # EOF: the other end went away
                self._fail()
                break
            chunks.append(data)
        buf = self._buf + b"".join(chunks)
        *lines, self._buf = buf.split(b"\n")
        if len(self._buf) > 4 * MAX_LINE_BYTES:  # garbage without newlines: keep the buffer bounded
            lines.append(self._buf)
            self._buf = b""
        return lines[:limit]

    def _fail(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass
        self.fd = None
        self._buf = b""
        self._next_open = self.clock() + self.reopen_s

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class LineSensorAdapter:
    """Readings from a line source, stamped by the sensor, mapped to vehicle time."""

    placement = "interpolate"

    def __init__(self, source, cfg: SensorConfig, sysid: int, offset_window: int = 200):
        self.source = source
        self.cfg = cfg
        self.kind = cfg.parsed.kind
        self.bad = BadLines(source.name, sysid)
        self._offsets: deque[float] = deque(maxlen=offset_window)
        self._last_stamp = -math.inf
        self.lines = 0

    def stream_requests(self) -> dict[int, float]:
        return {}

    @property
    def clock_offset_s(self) -> float | None:
        """Sensor time -> vehicle time offset (time_base ``sensor``): min over recent arrivals."""
        return float(min(self._offsets)) if self._offsets else None

    def read(self, vehicle_time_s: float) -> list[SensorFrame]:
        out = []
        for raw in self.source.read_lines():
            try:
                r = parse_line(raw.rstrip(b"\r"))
            except LineError as exc:
                self.bad.bad(exc.kind, raw, exc.detail)
                continue
            if r is None:
                continue
            t_stamp, value = r
            if t_stamp == self._last_stamp:
                self.bad.bad("duplicate", raw)
                continue
            if t_stamp < self._last_stamp - REORDER_WINDOW_S:
                if t_stamp + RESTART_JUMP_S < self._last_stamp:  # the sensor restarted its clock
                    log.warning("sensor %s: stamps went back from %.3f to %.3f s: clock restarted",
                                self.source.name, self._last_stamp, t_stamp)
                    self._offsets.clear()
                    self._last_stamp = -math.inf
                else:
                    self.bad.bad("time_back", raw, f"{t_stamp:.3f} after {self._last_stamp:.3f}")
                    continue
            self._last_stamp = max(self._last_stamp, t_stamp)
            if self.cfg.time_base == "sensor":
                if vehicle_time_s < 0:
                    self.bad.bad("before_vehicle_time", raw)
                    continue
                self._offsets.append(vehicle_time_s - t_stamp)
                t_s = t_stamp + min(self._offsets)
            else:
                t_s = t_stamp
            self.lines += 1
            v = max(0.0, self.cfg.value_scale * (value - self.cfg.background))
            out.append(SensorFrame(t_s, np.array([v]), np.zeros((1, 2))))
        return out

    def close(self) -> None:
        self.source.close()
