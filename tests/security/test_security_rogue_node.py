"""A rogue node on the radio network, mid mission, over real UDP: signed mode holds, unsigned does not.

Real processes: ``python -m sim_vehicle --n 2`` and ``python -m onboard --sysid 1`` (both with
``--signing-key`` in the signed case, neither in the unsigned one) and the rogue
(tests/security/rogue_node.py, its own process and socket, no key). Once the agent is in its
mission, the rogue floods the agent's port with unsigned HEARTBEATs claiming PX4 AUTO.LOITER,
disarmed, and both of vehicle 1's ports with unsigned NAV_LAND / DO_SET_MODE (and a GCS
HEARTBEAT, so a vehicle that learns its peer from any sender would turn to it).

Signed: the agent never leaves its mission (no ``paused`` in its log or its run folder), the
vehicle stays armed in OFFBOARD and airborne (the sim's own state, through its control port), and
the vehicle's GCS stream keeps arriving, verified, at the ground station's port (its peer address
was not taken over). Unsigned: the same attack pauses the agent or lands the vehicle.

Ports: signed 55540-41 / 55580-81 / 55550 / 59570-71, control 55599; unsigned 56540-41 /
56580-81 / 56550 / 60570-71, control 56599.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from comms.dialect import load_mavlink
from comms.security import LinkSigning
from polling import wait_for
from security_fixtures import keydir  # noqa: F401 (pytest fixture)
from sim_vehicle.control import control_request

pytestmark = pytest.mark.timeout(150)
ROOT = Path(__file__).resolve().parents[2]
ROGUE = Path(__file__).resolve().with_name("rogue_node.py")
M = load_mavlink()
PX4_MAIN_OFFBOARD = 6
ATTACK_S = 8.0
SPEEDUP = 1.0  # real time: a sim that falls behind on the shared cores trips OFFBOARD loss by itself
LINK_TIMEOUT_S = 5.0  # the agent's watchdog, wall s: a stall of the loaded test machine is not the attack
OFFBOARD_LOSS_S = 5.0  # the vehicle's COM_OF_LOSS_T (sim s), for the same reason
PORTS = {True: dict(api_out=55540, api_in=55580, gcs_out=55550, gcs_in=59570, control=55599),
         False: dict(api_out=56540, api_in=56580, gcs_out=56550, gcs_in=60570, control=56599)}


class GcsPortMonitor:
    """Binds the ground station's port and records vehicle 1's HEARTBEATs (verified ones only when keyed)."""

    def __init__(self, port: int, key: bytes | None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.signing = LinkSigning(key, "test-gcs") if key else None
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.heartbeats: list[tuple[float, int, bool, bool]] = []  # (wall s, custom_mode, armed, signed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            if self.signing is not None:
                data = self.signing.gate(data)
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:
                msgs = []
            for m in msgs:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                    buf = bytes(m.get_msgbuf())
                    signed = buf[0] == 0xFD and bool(buf[2] & 1)
                    self.heartbeats.append((time.monotonic(), int(m.custom_mode), bool(m.base_mode & 128), signed))

    def verified_between(self, t0: float, t1: float) -> list[tuple[float, int, bool, bool]]:
        return [h for h in self.heartbeats if t0 <= h[0] <= t1 and (self.signing is None or h[3])]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def _vehicle(control_port: int, sysid: int = 1) -> dict | None:
    try:
        st = control_request(control_port, {"op": "status"}, timeout_s=1.0)
    except TimeoutError:
        return None
    return next((v for v in st.get("vehicles", []) if v["sysid"] == sysid), None)


def _loosen_offboard_loss(p: dict, key: bytes | None) -> None:
    """COM_OF_LOSS_T 1 s -> 5 s of sim time on vehicle 1, so a stall of the shared test machine does
    not trip PX4's OFFBOARD-loss failsafe by itself. Sent (signed when keyed) on the API link from
    the agent's own address, before the agent binds it: the link's peer is the agent's anyway."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", p["api_out"]))
    sock.settimeout(0.2)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=191)
    signing = LinkSigning(key, "test-setup") if key else None
    if signing is not None:
        signing.attach(mav, 5)
    parser = M.MAVLink(None)
    frame = M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", OFFBOARD_LOSS_S, 9).pack(mav)
    try:
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            sock.sendto(frame, ("127.0.0.1", p["api_in"]))
            try:
                data, _ = sock.recvfrom(65536)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(signing.gate(data) if signing else data) or []:
                if m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T" \
                        and abs(m.param_value - OFFBOARD_LOSS_S) < 1e-3:
                    return
        raise AssertionError("the vehicle did not take COM_OF_LOSS_T")
    finally:
        sock.close()


def _stop(proc: subprocess.Popen | None, sig=signal.SIGTERM, wait_s: float = 15.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def _fly_and_attack(signed: bool, key_file: Path, tmp_path: Path) -> dict:
    """Run the scenario; return what was observed (the caller asserts)."""
    p = PORTS[signed]
    key_args = ["--signing-key", str(key_file)] if signed else []
    sim_log, agent_log = tmp_path / "sim.log", tmp_path / "agent.log"
    sim = agent = rogue = None
    monitor = GcsPortMonitor(p["gcs_out"], key_file.read_bytes() if signed else None)
    try:
        with sim_log.open("w") as f:
            sim = subprocess.Popen(
                [sys.executable, "-m", "sim_vehicle", "--n", "2", "--speedup", str(SPEEDUP), "--duration-s", "900",
                 "--api-out-base", str(p["api_out"]), "--api-in-base", str(p["api_in"]),
                 "--gcs-out", str(p["gcs_out"]), "--gcs-in-base", str(p["gcs_in"]), "--tcp-base", "0",
                 "--control-port", str(p["control"]), "--log-level", "INFO", *key_args],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=f)
        assert wait_for(lambda: _vehicle(p["control"]) is not None, 20.0), sim_log.read_text()[-2000:]
        _loosen_offboard_loss(p, key_file.read_bytes() if signed else None)
        with agent_log.open("w") as f:
            agent = subprocess.Popen(
                [sys.executable, "-m", "onboard", "--sysid", "1", "--agents", "1", "--no-zenoh", "--no-ai",
                 "--estimator", "samples", "--connect", f"udpin://127.0.0.1:{p['api_out']}", "--steps", "3000", "--takeoff-alt", "3",
                 "--link-timeout-s", str(LINK_TIMEOUT_S), "--out", str(tmp_path / "agent1"), "--log-level", "INFO", *key_args],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=f)

        def in_mission() -> bool:
            v = _vehicle(p["control"])
            return ("-> mission" in agent_log.read_text() and v is not None and v["mode"] == "OFFBOARD"
                    and v["armed"] and v["pos_m"][2] > 2.0)
        assert wait_for(in_mission, 75.0, poll_s=0.2), agent_log.read_text()[-3000:]
        time.sleep(1.0)  # some mission steps before the attack
        t0 = time.monotonic()
        rogue = subprocess.Popen(
            [sys.executable, str(ROGUE), "--sysid", "1", "--agent-port", str(p["api_out"]),
             "--vehicle-port", str(p["api_in"]), "--vehicle-port", str(p["gcs_in"]),
             "--rate-hz", "50", "--duration-s", str(ATTACK_S)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        samples = []
        while rogue.poll() is None and time.monotonic() - t0 < ATTACK_S + 10:
            v = _vehicle(p["control"])
            if v is not None:
                samples.append(v)
            time.sleep(0.2)
        out, err = rogue.communicate(timeout=10)
        assert rogue.returncode == 0, err[-2000:]
        sent = json.loads(out.strip().splitlines()[-1])
        time.sleep(1.0)  # let the last forged frames land
        t1 = time.monotonic()
        final = _vehicle(p["control"])
        _stop(agent)
        summary_path = tmp_path / "agent1" / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
        return {"sent": sent, "samples": samples, "final": final, "agent_log": agent_log.read_text(),
                "sim_events": [line for line in sim_log.read_text().splitlines()
                               if "dropped MAVLink" not in line and ("sysid 1" in line or "behind" in line)][-30:],
                "summary": summary, "gcs_heartbeats": monitor.verified_between(t0, t1),
                "attack_window_s": t1 - t0, "t_end": t1}
    finally:
        monitor.close()
        if rogue is not None and rogue.poll() is None:
            rogue.kill()
            rogue.wait(timeout=5)
        _stop(agent)
        if sim is not None and sim.poll() is None:
            try:
                control_request(p["control"], {"op": "stop"}, timeout_s=1.0)
            except (TimeoutError, OSError):
                pass
            _stop(sim, wait_s=10.0)


def _phases(summary: dict | None) -> list[str]:
    return [t["new"] for t in (summary or {}).get("transitions", [])]


def test_signed_mode_holds_against_a_rogue_node_mid_mission(keydir, tmp_path):
    r = _fly_and_attack(True, keydir / "mavlink.key", tmp_path)
    assert r["sent"]["to_agent"] > 100 and r["sent"]["to_vehicle"] > 500, r["sent"]
    log = r["agent_log"]
    assert "-> paused" not in log, "the agent left its mission:\n" + "\n".join(
        [line for line in log.splitlines() if "->" in line] + ["sim:"] + r["sim_events"])[-4000:]
    assert r["summary"] is not None, "the agent must write its run folder"
    assert "paused" not in _phases(r["summary"]), _phases(r["summary"])
    assert _phases(r["summary"])[-1] == "mission", _phases(r["summary"])
    assert len(r["samples"]) >= 10, "the sim's control port must answer during the attack"
    for v in r["samples"] + [r["final"]]:
        assert v["mode"] == "OFFBOARD" and v["armed"] and not v["landed"] and v["pos_m"][2] > 2.0, v
    # the vehicle's GCS stream kept coming to the ground station's port, signed (no peer takeover)
    hb = r["gcs_heartbeats"]  # 1 Hz of sim time; a taken-over link would stop within the first second
    assert len(hb) >= 3 and r["t_end"] - hb[-1][0] < 3.0, (len(hb), r["attack_window_s"])
    assert all((c >> 16) & 0xFF == PX4_MAIN_OFFBOARD and armed for _, c, armed, _ in hb), hb[-5:]
    assert r["summary"]["counters"]["link"].get("unsigned_ignored", 0) > 0, r["summary"]["counters"]["link"]


def test_the_same_attack_works_without_signing(keydir, tmp_path):
    r = _fly_and_attack(False, keydir / "mavlink.key", tmp_path)
    paused = "-> paused" in r["agent_log"] or "paused" in _phases(r["summary"])
    left_offboard = any(v["mode"] != "OFFBOARD" for v in r["samples"] + [r["final"]] if v)
    landed = any(v["mode"] == "LAND" or v["landed"] for v in r["samples"] + [r["final"]] if v)
    assert paused or landed, (paused, left_offboard, landed, r["final"])
    assert paused and left_offboard, "both halves of the attack must work on an unsigned link"
