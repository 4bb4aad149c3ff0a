"""The line-protocol gas sensor reader: the line format, a fake sensor process over UDP on a
free loopback port, a pty standing in for the serial port, and bad lines (counted per kind,
logged once per kind, never fatal)."""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from onboard.sensors import (LineError, LineSensorAdapter, SensorConfig, SerialLineSource, UdpLineSource,
                             parse_line)

pytestmark = pytest.mark.timeout(60)


def _nmea(body: str) -> bytes:
    cs = 0
    for ch in body.encode():
        cs ^= ch
    return f"${body}*{cs:02X}\r\n".encode()


def test_line_forms_and_rules():
    assert parse_line(b"12.5,2.25") == (12.5, 2.25)
    assert parse_line(_nmea("CH4,12.5,2.25,30.0,OK").rstrip()) == (12.5, 2.25)  # extra fields ignored
    assert parse_line(b"$CH4,12.5,2.25") == (12.5, 2.25)                          # checksum optional
    assert parse_line(b"  ") is None and parse_line(b"# sensor v1.2") is None
    for raw, kind in [(b"$CH4,12.5,2.25*00", "checksum"), (b"$XYZ,1,2", "talker"), (b"1,2,3", "fields"),
                      (b"a,b", "number"), (b"nan,1", "not_finite"), (b"-1,2", "not_finite"),
                      (b"1," + b"9" * 200, "too_long"), (b"\xff\xfe,1", "not_ascii"), (b"12.5", "fields")]:
        with pytest.raises(LineError) as exc:
            parse_line(raw)
        assert exc.value.kind == kind, raw


def _collect(adapter, n: int, timeout_s: float, vt=lambda: 100.0):
    got, end = [], time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < end:
        got.extend(adapter.read(vt()))
        time.sleep(0.005)
    return got


SENDER = r"""
import socket, sys, time
port, n = int(sys.argv[1]), int(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
def nmea(body):
    cs = 0
    for ch in body.encode():
        cs ^= ch
    return f"${body}*{cs:02X}\r\n".encode()
s.sendto(b"hello sensor\n", ("127.0.0.1", port))            # a bad line first: counted, not fatal
for i in range(n):
    t = 50.0 + 0.1 * i
    line = nmea(f"CH4,{t:.3f},{2.0 + i:.3f},25.0") if i % 2 else f"{t:.3f},{2.0 + i:.3f}\n".encode()
    s.sendto(line, ("127.0.0.1", port))
    time.sleep(0.02)
s.sendto(b"51.0,1.0\n54.0,2.0\n53.5,3.0\n54.0,4.0\n", ("127.0.0.1", port))  # one datagram: stale,
                                                            # fresh, reordered (kept), duplicate
"""


def test_udp_reader_against_a_fake_sensor_process():
    src = UdpLineSource("127.0.0.1", 0)
    cfg = SensorConfig(url=f"udp://127.0.0.1:{src.port}", background=1.5, value_scale=2.0)
    ad = LineSensorAdapter(src, cfg, sysid=1)
    n = 30
    proc = subprocess.Popen([sys.executable, "-c", SENDER, str(src.port), str(n)])
    try:
        got = _collect(ad, n + 2, 20.0)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        ad.close()
    assert proc.returncode == 0
    assert len(got) == n + 2
    ts = np.array([f.t_s for f in got])
    vals = np.array([f.values[0] for f in got])
    assert np.allclose(ts[:n], 50.0 + 0.1 * np.arange(n), atol=1e-9)   # stamps kept (vehicle time base)
    assert np.allclose(vals[:n], 2.0 * ((2.0 + np.arange(n)) - 1.5))     # calibrated
    assert list(ts[n:]) == [54.0, 53.5]                                 # the fresh and the reordered one
    assert all(f.offsets_m.shape == (1, 2) and not f.offsets_m.any() for f in got)
    assert ad.bad.counts == {"fields": 1, "time_back": 1, "duplicate": 1}


def test_serial_reader_on_a_pty_with_split_writes_and_bad_lines(caplog):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    cfg = SensorConfig(url=f"serial://{path}:9600")
    ad = LineSensorAdapter(SerialLineSource(path, 9600), cfg, sysid=2)
    caplog.set_level(logging.WARNING, logger="onboard.sensors")
    try:
        os.write(master, b"10.0,1.5\r\n$CH4,10.1,")           # a line split over two writes
        first = _collect(ad, 1, 5.0)
        os.write(master, b"1.75*" + b"00\r\n")                # bad checksum
        os.write(master, _nmea("CH4,10.2,1.80"))
        os.write(master, b"$CH4,10.3,1.9*00\r\n")             # bad checksum again: counted, not logged
        os.write(master, b"garbage\r\n" + _nmea("CH4,10.4,2.0"))
        rest = _collect(ad, 2, 5.0)
    finally:
        os.close(master)
        os.close(slave)
    for _ in range(5):
        ad.read(100.0)                                        # the other end is gone: no raise
    ad.close()
    assert [(f.t_s, f.values[0]) for f in first + rest] == [(10.0, 1.5), (10.2, 1.8), (10.4, 2.0)]
    assert ad.bad.counts == {"checksum": 2, "fields": 1}
    warnings = [r.getMessage() for r in caplog.records if "bad line" in r.getMessage()]
    assert len(warnings) == 2 and any("(checksum" in w for w in warnings) and any("(fields" in w for w in warnings)


def test_bad_serial_path_and_udp_port_are_one_line_config_errors():
    from onboard.errors import AgentConfigError
    with pytest.raises(AgentConfigError, match="cannot open"):
        SerialLineSource("/dev/does-not-exist-ttyX")
    a = UdpLineSource("127.0.0.1", 0)
    try:
        with pytest.raises(AgentConfigError, match="cannot listen"):
            UdpLineSource("127.0.0.1", a.port)  # a second listener on the sensor port is refused
    finally:
        a.close()
