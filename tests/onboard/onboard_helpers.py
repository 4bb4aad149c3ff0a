"""Fixtures for the onboard tests: real processes (zenoh seed, sim_vehicle, onboard agents) on
loopback with fixed test ports, each bounded in time and killed in teardown.

Ports (issue 6): MAVLink API 34540+ (agents listen) / 34580+ (vehicles listen), GCS 34550 /
38570+, control channel 34599, Zenoh TCP 17500-17599 (one port per test).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from polling import wait_or_fail

sys.path.insert(0, str(Path(__file__).resolve().parent))

REPO = Path(__file__).resolve().parents[2]
API_OUT, API_IN, GCS_OUT, GCS_IN, CONTROL = 34540, 34580, 34550, 38570, 34599


class Procs:
    """Started processes, killed (TERM, then KILL) at teardown."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                             env=env, start_new_session=True)
        self.procs.append((name, p))
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for _, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 8.0
        for _, p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.fixture
def procs(tmp_path):
    pr = Procs(tmp_path)
    try:
        yield pr
    finally:
        pr.stop_all()


def sim_args(n: int, speedup: float, *extra: str) -> list[str]:
    return ["-m", "sim_vehicle", "--n", str(n), "--speedup", str(speedup), "--api-out-base", str(API_OUT),
            "--api-in-base", str(API_IN), "--gcs-out", str(GCS_OUT), "--gcs-in-base", str(GCS_IN),
            "--control-port", str(CONTROL), "--duration-s", "3000", *extra]


def agent_args(sysid: int, zenoh_port: int | None, out: Path, *extra: str, agents: int = 2) -> list[str]:
    a = ["-m", "onboard", "--sysid", str(sysid), "--agents", str(agents),
         "--connect", f"udpin://127.0.0.1:{API_OUT + sysid - 1}", "--out", str(out), "--no-ai",
         "--estimator", "samples"]
    if zenoh_port is None:
        a.append("--no-zenoh")
    else:
        a += ["--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}"]
    return a + list(extra)


def control(req: dict, timeout_s: float = 2.0) -> dict:
    from sim_vehicle.control import control_request
    last = None
    for _ in range(3):
        try:
            return control_request(CONTROL, req, timeout_s=timeout_s)
        except TimeoutError as exc:
            last = exc
    raise last


def wait_for(cond, timeout_s: float, what: str = "condition"):
    """Wait for ``cond``; fail the test naming ``what`` on timeout."""
    return wait_or_fail(cond, timeout_s, what)


def vehicle_status(sysid: int) -> dict | None:
    try:
        st = control({"op": "status"})
    except TimeoutError:
        return None
    for v in st.get("vehicles", []):
        if v["sysid"] == sysid:
            return dict(v, sim_time_s=st["sim_time_s"])
    return None


class Operator:
    """The test's ground-station side on zenoh: sends operator commands, records agent status."""

    def __init__(self, zenoh_port: int):
        from comms import DecodeLimits, Inbox, Keys, ZenohConfig, ZenohTransport
        self.keys = Keys("sim")
        self.net = ZenohTransport(ZenohConfig(listen_endpoints=("tcp/127.0.0.1:0",),
                                              connect_endpoints=(f"tcp/127.0.0.1:{zenoh_port}",)),
                                  name="test-operator")
        self.inbox = Inbox(DecodeLimits(), self.keys)
        self.status: dict[int, list] = {}
        self._lock = threading.Lock()
        self.seq = 0
        self.net.subscribe(self.keys.all_status(), self._on_status)

    def _on_status(self, key, payload):
        msg = self.inbox.receive(key, payload)
        if msg is not None:
            with self._lock:
                self.status.setdefault(msg.sender_sysid, []).append(msg)

    def latest(self, sysid: int):
        with self._lock:
            s = self.status.get(sysid)
            return s[-1] if s else None

    def send(self, code, target: int) -> None:
        from comms import OperatorCommandMsg, encode_command
        self.seq += 1
        msg = OperatorCommandMsg(sender_sysid=250, seq=self.seq, sim_time_s=0.0, command=code,
                                 target_sysid=target, issuer="pytest")
        self.net.put(self.keys.cmd(target), encode_command(msg))

    def close(self):
        self.net.close()


@pytest.fixture
def operator_factory():
    made = []

    def make(port: int) -> Operator:
        op = Operator(port)
        made.append(op)
        return op
    try:
        yield make
    finally:
        for op in made:
            op.close()


def read_summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def phases(summary: dict) -> list[str]:
    return [t["new"] for t in summary["transitions"]]


def set_vehicle_param(sysid: int, name: str, value: float, timeout_s: float = 5.0) -> float:
    """PARAM_SET over the vehicle's GCS link (as a ground station would); returns the echoed value."""
    import socket

    from comms.dialect import load_mavlink
    mavlink = load_mavlink()
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = mavlink.MAVLink(None)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", GCS_OUT))
        s.settimeout(0.2)
        end = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_send:
                msg = mavlink.MAVLink_param_set_message(sysid, 1, name.encode(), float(value),
                                                        mavlink.MAV_PARAM_TYPE_REAL32)
                s.sendto(msg.pack(mav), ("127.0.0.1", GCS_IN + sysid - 1))
                next_send = time.monotonic() + 0.5
            try:
                data, _ = s.recvfrom(65536)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == sysid:
                    pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                    if pid.rstrip("\x00") == name and abs(m.param_value - value) < 1e-4:
                        return m.param_value
    raise AssertionError(f"vehicle {sysid} did not confirm {name} = {value}")
