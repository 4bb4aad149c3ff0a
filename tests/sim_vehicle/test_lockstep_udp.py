"""Lockstep over real UDP (docs/SIM_VEHICLE.md, "Lockstep"): scripted pymavlink answerers play
the agents of vehicles 1 and 2 of a 3-vehicle sim.

- the clock advances exactly one period per round of answers and never past an unanswered one;
- a silent vehicle is detached after the grace and its offboard-loss failsafe then acts in sim time;
- a vehicle with only a MAVSDK client (which never answers) does not block the clock;
- two runs with the same seed and the same scripted answers give byte-identical telemetry.
"""

from __future__ import annotations

import hashlib
import logging
import math
import socket
import threading
import time

import pytest

from mavclient import API_IN, API_OUT, MavClient, mavlink, velocity_setpoint
from polling import wait_or_fail

pytestmark = pytest.mark.timeout(150)
OFFSET = 760
LOCKSTEP = ("--lockstep", "--lockstep-expect", "2", "--lockstep-start-timeout-s", "30")


def client(offset: int, index: int) -> MavClient:
    return MavClient(API_OUT + offset + index, API_IN + offset + index)


def answer(c: MavClient, ms: int) -> None:
    c.send(mavlink.MAVLink_system_time_message(0, ms))


def next_marker(c: MavClient, sysid: int, after_ms: int, timeout_s: float = 10.0) -> int:
    """time_boot_ms of the next end-of-period marker later than ``after_ms`` (re-sends skipped)."""
    m = c.match("SYSTEM_TIME", timeout_s, sysid=sysid, cond=lambda m: m.time_boot_ms > after_ms)
    assert m is not None, f"vehicle {sysid}: no marker after T={after_ms} ms within {timeout_s} s"
    return m.time_boot_ms


class Answerer(threading.Thread):
    """A scripted agent for one vehicle: on each new marker T it sends what ``script(self, T_ms)``
    returns, then answers T. From ``silent_from_ms`` (until ``resume_at_ms``) and from
    ``stop_at_ms`` on it neither answers nor sends. Records
    LOCAL_POSITION_NED and GAS_FOOTPRINT payloads received after its first answer."""

    def __init__(self, offset: int, index: int, script=None, silent_from_ms: float = math.inf,
                 stop_at_ms: float = math.inf, max_wall_s: float = 90.0, resume_at_ms: float = math.inf):
        super().__init__(daemon=True, name=f"answerer-{index + 1}")
        self.c = client(offset, index)
        self.sysid = index + 1
        self.script = script or (lambda a, ms: [])
        self.silent_from_ms = silent_from_ms
        self.resume_at_ms = resume_at_ms
        self.stop_at_ms = stop_at_ms
        self.max_wall_s = max_wall_s
        self.last_ms = -1
        self.answers = 0
        self.stream: list[tuple[str, bytes]] = []
        self.modes: list[tuple[int, int]] = []
        self.strays = 0
        self.done = threading.Event()
        self._halt = threading.Event()

    def run(self) -> None:
        end = time.monotonic() + self.max_wall_s
        try:
            while not self._halt.is_set() and time.monotonic() < end:
                for m in self._read(0.05):
                    if m.get_srcSystem() != self.sysid:
                        continue
                    kind = m.get_type()
                    if kind in ("LOCAL_POSITION_NED", "GAS_FOOTPRINT") and self.answers:
                        self.stream.append((kind, bytes(m.get_payload())))
                    if kind != "SYSTEM_TIME":
                        continue
                    ms = m.time_boot_ms
                    if ms >= self.stop_at_ms:
                        self.done.set()
                    if self.silent_from_ms <= ms < self.resume_at_ms or ms >= self.stop_at_ms:
                        continue
                    if ms > self.last_ms:
                        self.last_ms = ms
                        for out in self.script(self, ms):
                            self.c.send(out)
                    answer(self.c, ms)
                    self.answers += 1
        finally:
            self.done.set()

    def _read(self, timeout_s: float) -> list:
        """Messages of one datagram from this vehicle's own socket (a stray datagram from another
        process on the loopback is ignored)."""
        sock = self.c.sock
        sock.settimeout(timeout_s)
        try:
            data, addr = sock.recvfrom(65536)
        except (socket.timeout, OSError):
            return []
        if tuple(addr[:2]) != self.c.vehicle:
            self.strays += 1
            return []
        return self.c.dec.decode(data)

    def halt(self) -> None:
        self._halt.set()
        self.join(5.0)
        self.c.close()

    def digest(self) -> str:
        h = hashlib.sha256()
        for kind, payload in self.stream:
            h.update(kind.encode() + len(payload).to_bytes(2, "little") + payload)
        return h.hexdigest()


def fly_script(a: Answerer, ms: int) -> list:
    """Arm at 0.2 s, take off at 0.4 s, stream a velocity setpoint from 2 s, OFFBOARD at 3 s."""
    out = []
    if ms == 200:
        out.append(mavlink.MAVLink_command_long_message(a.sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    if ms == 400:
        out.append(mavlink.MAVLink_command_long_message(a.sysid, 1, 22, 0, 0, 0, 0, math.nan, math.nan,
                                                        math.nan, math.nan))
    if ms >= 2000:
        out.append(velocity_setpoint(a.sysid, 1.0 + 0.25 * a.sysid, 0.5, 0.0))
    if ms == 3000:
        out.append(mavlink.MAVLink_command_long_message(a.sysid, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    return out


def lockstep_status(st) -> dict:
    return st.call(lambda s: s.status())


def test_one_period_per_answer_never_past_an_unanswered_period(sim_factory):
    st = sim_factory(3, OFFSET, *LOCKSTEP, "--lockstep-grace-s", "20")
    c1, c2 = client(OFFSET, 0), client(OFFSET, 1)
    try:
        assert next_marker(c1, 1, -1) == 0 and next_marker(c2, 2, -1) == 0
        # one vehicle attached of the 2 expected: the clock holds at T = 0 (re-sending the marker)
        answer(c1, 0)
        time.sleep(0.6)
        s = lockstep_status(st)
        assert s["sim_time_s"] == 0.0 and not s["lockstep"]["started"]
        assert s["lockstep"]["attached"] == [1] and s["lockstep"]["resends"] >= 1
        answer(c2, 0)
        t_ms = 0
        for k in range(1, 8):
            m1, m2 = next_marker(c1, 1, t_ms), next_marker(c2, 2, t_ms)
            assert m1 == m2 == t_ms + 200, "the clock skipped a period"
            t_ms = m1
            # not answered yet: the clock stays at T_k (longer than a re-send interval)
            time.sleep(0.3 if k < 3 else 0.05)
            assert lockstep_status(st)["sim_time_s"] == pytest.approx(t_ms / 1000.0)
            answer(c1 if k % 2 else c2, t_ms)  # only one of the two attached vehicles answered
            time.sleep(0.3 if k < 3 else 0.05)
            assert lockstep_status(st)["sim_time_s"] == pytest.approx(t_ms / 1000.0)
            answer(c2 if k % 2 else c1, t_ms)
        assert next_marker(c1, 1, t_ms) == t_ms + 200
        s = lockstep_status(st)
        assert s["sim_time_s"] == pytest.approx(t_ms / 1000.0 + 0.2)
        ls = s["lockstep"]
        assert ls["attached"] == [1, 2] and ls["detaches"] == 0 and ls["waits"] >= 7
        assert ls["waiting_for"] == [1, 2]
    finally:
        c1.close()
        c2.close()


def test_silent_vehicle_is_detached_and_its_failsafe_acts_in_sim_time(sim_factory, caplog):
    caplog.set_level(logging.INFO, logger="sim_vehicle.lockstep_task")
    st = sim_factory(3, OFFSET + 10, *LOCKSTEP, "--lockstep-grace-s", "1.0")
    a1 = Answerer(OFFSET + 10, 0, fly_script, stop_at_ms=12000)
    a2 = Answerer(OFFSET + 10, 1, fly_script, silent_from_ms=6000, resume_at_ms=9000)
    for a in (a1, a2):
        a.start()
    try:
        wall0 = time.monotonic()
        assert a1.done.wait(60), "vehicle 1's agent never saw T = 12 s"
        wall = time.monotonic() - wall0
        s = lockstep_status(st)
        v1, v2 = s["vehicles"][0], s["vehicles"][1]
        assert v1["mode"] == "OFFBOARD" and v1["armed"]
        # vehicle 2's last setpoint acted at T = 5.8 s; COM_OF_LOSS_T = 1 s of SIM time later it
        # left OFFBOARD (COM_OBL_RC_ACT 5 = Hold), however long the wall-clock grace took
        assert v2["mode"] == "HOLD" and v2["armed"]
        assert 6.8 <= v2["mode_since_s"] <= 6.9, v2["mode_since_s"]
        assert s["sim_time_s"] >= 12.0
        assert wall < 1.0 + 30.0  # the grace once, then the clock went on (a generous CI bound)
        # vehicle 2's agent came back at T = 9 s: re-attached; vehicle 1's agent stopped at 12 s:
        # detached after the grace, and the clock goes on with vehicle 2 alone
        wait_or_fail(lambda: lockstep_status(st)["lockstep"]["detaches"] == 2, 20, "vehicle 1 detached")
        ls = lockstep_status(st)["lockstep"]
        assert ls["attached"] == [2] and ls["reattaches"] == 1 and ls["attaches"] == 2
        t = lockstep_status(st)["sim_time_s"]
        wait_or_fail(lambda: lockstep_status(st)["sim_time_s"] >= t + 2.0, 20, "the clock with vehicle 2 alone")
        records = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "sim_vehicle.lockstep_task"]
        assert any(lv == logging.WARNING and "sysid 2 detached" in m for lv, m in records), records
        assert any(lv == logging.WARNING and "sysid 1 detached" in m for lv, m in records), records
        assert any(lv == logging.INFO and "sysid 2 reattached" in m for lv, m in records), records
        assert any(lv == logging.INFO and "sysid 1 attached" in m for lv, m in records), records
    finally:
        a1.halt()
        a2.halt()


def test_mavsdk_only_vehicle_does_not_block_the_clock(sim_factory):
    from testdeps import require_module
    require_module("mavsdk", "MAVSDK conformance")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    off = OFFSET + 20
    st = sim_factory(3, off, *LOCKSTEP, "--lockstep-grace-s", "5")
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    a1 = Answerer(off, 0, stop_at_ms=math.inf)
    a2 = Answerer(off, 1, stop_at_ms=math.inf)
    try:
        assert int(m.add_any_connection(f"udpin://0.0.0.0:{API_OUT + off + 2}")) == 0
        for a in (a1, a2):
            a.start()
        system = m.first_autopilot(15.0)
        assert system is not None and system.get_system_id() == 3
        tel = Telemetry(system)
        pos = wait_or_fail(lambda: (p := tel.position()) and p.latitude_deg == p.latitude_deg and p, 10, "position")
        assert 47.39 < pos.latitude_deg < 47.41
        assert Param(system).get_param_int("MAV_SYS_ID") == 3
        t0 = lockstep_status(st)["sim_time_s"]
        wait_or_fail(lambda: lockstep_status(st)["sim_time_s"] >= t0 + 10.0, 30, "10 s of sim time")
        ls = lockstep_status(st)["lockstep"]
        assert ls["attached"] == [1, 2] and ls["detaches"] == 0
        assert a1.answers > 50 and a2.answers > 50
    finally:
        m.destroy()
        a1.halt()
        a2.halt()


def run_scripted(sim_factory, offset: int) -> tuple:
    st = sim_factory(3, offset, *LOCKSTEP, "--lockstep-grace-s", "10", "--seed", "11",
                     "--gps-noise-m", "0.5")
    a1 = Answerer(offset, 0, fly_script, stop_at_ms=8000)
    a2 = Answerer(offset, 1, fly_script, stop_at_ms=8000)
    for a in (a1, a2):
        a.start()
    try:
        assert a1.done.wait(60) and a2.done.wait(60)
        pos = st.call(lambda s: s.core.vehicles[0].truth_pos.copy())
        assert pos[2] > 2.0  # it really flew the script
        time.sleep(0.2)  # the last period's datagrams
        n_fp = sum(1 for k, _ in a1.stream if k == "GAS_FOOTPRINT")
        assert n_fp >= 30 and len(a1.stream) > 100
        st.stop()
        return (a1.digest(), len(a1.stream), a2.digest(), len(a2.stream), float(pos[0]),
                lockstep_status_counts(a1, a2))
    finally:
        a1.halt()
        a2.halt()


def lockstep_status_counts(*answerers) -> tuple:
    return tuple(a.last_ms for a in answerers)


def test_same_seed_same_answers_byte_identical_telemetry(sim_factory):
    first = run_scripted(sim_factory, OFFSET + 30)
    second = run_scripted(sim_factory, OFFSET + 40)
    assert first == second


def test_lockstep_process_status_over_the_control_channel():
    import subprocess
    import sys

    from mavclient import GCS_IN, GCS_OUT
    from sim_vehicle.control import control_request

    off = OFFSET + 50
    ctl = GCS_IN + off + 9
    args = ["--lockstep", "--lockstep-expect", "1", "--n", "2", "--control-port", str(ctl), "--tcp-base", "0",
            "--api-out-base", str(API_OUT + off), "--api-in-base", str(API_IN + off),
            "--gcs-out", str(GCS_OUT + off), "--gcs-in-base", str(GCS_IN + off), "--log-level", "INFO"]
    c = client(off, 0)
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        t_ms = next_marker(c, 1, -1, timeout_s=30)
        assert t_ms == 0
        for _ in range(5):
            answer(c, t_ms)
            t_ms = next_marker(c, 1, t_ms)
        st = control_request(ctl, {"op": "status"}, timeout_s=2.0)
        assert st["ok"] and st["sim_time_s"] == pytest.approx(1.0)
        ls = st["lockstep"]
        assert ls["on"] and ls["started"] and ls["attached"] == [1] and ls["waiting_for"] == [1]
        assert ls["period_s"] == 0.2 and ls["detaches"] == 0 and ls["periods"] == 5
        assert control_request(ctl, {"op": "stop"})["ok"]
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0
        assert "lockstep: vehicle sysid 1 attached" in err
        assert "clock starts with 1 of 1 expected vehicles attached [1]" in err
        assert "lockstep: held" in err and "5 periods" in err
    finally:
        c.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
