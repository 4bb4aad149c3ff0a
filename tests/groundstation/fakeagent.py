"""Test stand-ins for the onboard agents: a MAVLink pilot on each vehicle's API link (arm, take
off, OFFBOARD velocity circles) plus a Zenoh publisher of status / sample sets per agent.

Not the D2OC agent: it flies circles and publishes a map that drifts from the prior towards the
truth, so the monitor has real MAVLink and real Zenoh traffic to show and score.
"""
from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np

from comms import (AgentStatusMsg, CommandCode, DecodeLimits, FlightState, Inbox, Keys,
                   SampleSetMsg, encode_sample_set, encode_status)
from comms.dialect import load_mavlink

mavlink = load_mavlink()


class FakeAgent:
    """Agent ``sysid`` driving vehicle ``sysid`` through UDP (listen api_out, send api_in)."""

    def __init__(self, sysid: int, api_out_port: int, api_in_port: int, net=None, keys: Keys | None = None,
                 prior=None, field=None, radius_m: float = 8.0, omega_rad_s: float = 0.4,
                 steps_total: int = 600):
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", api_out_port))
        self.sock.settimeout(0.01)
        self.vehicle = ("127.0.0.1", api_in_port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=191)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.net, self.keys = net, keys
        self.prior, self.field = prior, field
        self.radius_m, self.omega = radius_m, omega_rad_s
        self.steps_total = steps_total
        self.pos = None            # x east, y north, z up (estimate from LOCAL_POSITION_NED)
        self.sim_t = 0.0
        self.custom_mode = 0
        self.armed = False
        self.stopped = threading.Event()   # operator LAND / HOLD / RTL: stop commanding
        self.commands: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"fake-agent-{sysid}", daemon=True)
        self._seq = {"samples": 0, "status": 0}
        if net is not None:
            self.inbox = Inbox(DecodeLimits(), keys)
            self._subs = [net.subscribe(keys.cmd(sysid), self._on_cmd, history=False),
                          net.subscribe(keys.cmd(0), self._on_cmd, history=False)]
            self._token = net.declare_token(keys.alive(sysid, "agent"))

    def _on_cmd(self, key: str, payload: bytes) -> None:
        msg = self.inbox.receive(key, payload)
        if msg is not None:
            self.commands.append(int(msg.command))
            if msg.command in (CommandCode.HOLD, CommandCode.LAND, CommandCode.RTL, CommandCode.STOP_MISSION):
                self.stopped.set()

    def start(self) -> "FakeAgent":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(3.0)
        if self.net is not None:
            for s in self._subs:
                s.close()
            self._token.close()
        self.sock.close()

    # ------------------------------------------------------------------ MAVLink
    def _send(self, msg) -> None:
        try:
            self.sock.sendto(msg.pack(self.mav), self.vehicle)
        except OSError:
            pass

    def _command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._send(mavlink.MAVLink_command_long_message(self.sysid, 1, cmd, 0, *p))

    def _read(self) -> bool:
        try:
            data, _ = self.sock.recvfrom(65536)
        except (socket.timeout, OSError):
            return False
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception:
            msgs = []
        self.parser.buf = bytearray()
        self.parser.buf_index = 0
        for m in msgs:
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                self.pos = (m.y, m.x, -m.z)
                self.sim_t = m.time_boot_ms / 1000.0
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.custom_mode = m.custom_mode
                self.armed = bool(m.base_mode & 128)
        return True

    def _run(self) -> None:
        phase, t_next_cmd, t_last_sp, t_pub_status, t_pub_samples = "arm", 0.0, 0.0, -1.0, -1.0
        t0_sim = None
        while not self._stop.is_set():
            for _ in range(50):
                if not self._read():
                    break
            now = time.monotonic()
            main = (self.custom_mode >> 16) & 0xFF
            if self.pos is not None and not self.stopped.is_set():
                if now - t_last_sp >= 0.04:      # 25 Hz wall of velocity setpoints
                    t_last_sp = now
                    if t0_sim is None:
                        t0_sim = self.sim_t
                    a = self.omega * (self.sim_t - t0_sim) + self.sysid
                    ve, vn = -self.radius_m * self.omega * math.sin(a), self.radius_m * self.omega * math.cos(a)
                    self._send(mavlink.MAVLink_set_position_target_local_ned_message(
                        int(self.sim_t * 1000), self.sysid, 1, 1, 0x0DC7, 0, 0, 0, vn, ve, 0.0,
                        0, 0, 0, 0, 0))
                if now >= t_next_cmd:
                    t_next_cmd = now + 0.5
                    if not self.armed:
                        self._command(400, 1.0)
                    elif phase == "arm":
                        self._command(22, *([math.nan] * 7))
                        phase = "takeoff"
                    elif self.pos[2] > 2.0 and main != 6:   # (re-)enter OFFBOARD, also after a failsafe
                        self._command(176, 1.0, 6.0, 0.0)
            if self.net is not None and self.pos is not None:
                if self.sim_t - t_pub_status >= 0.5:
                    t_pub_status = self.sim_t
                    self._publish_status()
                if self.prior is not None and self.sim_t - t_pub_samples >= 1.0:
                    t_pub_samples = self.sim_t
                    self._publish_samples()

    # ------------------------------------------------------------------ Zenoh
    def _state(self) -> FlightState:
        main = (self.custom_mode >> 16) & 0xFF
        if main == 6:
            return FlightState.OFFBOARD
        if main == 4 and (self.custom_mode >> 24) == 6:
            return FlightState.LANDING
        return FlightState.ON_GROUND if not self.armed else FlightState.HOLD

    def _publish_status(self) -> None:
        self._seq["status"] += 1
        step = int(self.sim_t / 0.2)
        msg = AgentStatusMsg(self.sysid, self._seq["status"], self.sim_t, (self.pos[0], self.pos[1]),
                             self.pos[2], (0.0, 0.0), self._state(), min(step, self.steps_total),
                             self.steps_total, 300, 1, 0, 0, 1.0 / (1.0 + 0.05 * step))
        self.net.put(self.keys.status(self.sysid), encode_status(msg))

    def _publish_samples(self) -> None:
        pts = np.asarray(self.prior.points_m, float)
        n = len(pts)
        a = min(1.0, self.sim_t / 60.0)
        gt = self.field.value_at(pts)
        w = (1 - a) * np.asarray(self.prior.weights, float) / np.sum(self.prior.weights) + a * gt / gt.sum()
        w = w / w.sum()
        self._seq["samples"] += 1
        msg = SampleSetMsg(self.sysid, self._seq["samples"], self.sim_t, (self.pos[0], self.pos[1]),
                           pts, np.ones(n), np.ones(n) * 0.1, np.zeros(n), np.ones(n, np.uint32),
                           np.full(n, -1.0), np.zeros(n, np.uint16), w, np.zeros((n, 1)))
        self.net.put(self.keys.samples(self.sysid), encode_sample_set(msg))
