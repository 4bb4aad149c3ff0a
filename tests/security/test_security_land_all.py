"""Land-all race: "land all" while agents stream setpoints, 20 runs, signed MAVLink on every hop.

Virtual time, in process: N vehicles of the simulator core (``sim_vehicle.simcore.SimCore``) and N
onboard agents (``onboard.agent.Agent``) stepped together; every MAVLink message is packed,
*signed*, gated by our verifier (``LinkSigning``) and parsed as on the wire. The operator side is
the ground station's own: ``ZenohMonitor.send_command("land", 0)`` on a shared in-memory Zenoh
twin, then the COMMAND_LONG that ``groundstation.gcs_link.command_for("land", PX4)`` builds, sent
to every vehicle's GCS link (the order ``groundstation.monitor`` uses). The command lands at a
random physics tick inside a control step. Pass: no agent sends a setpoint or a mode change later
than one control step (dt) after the command, and every vehicle is in LAND within 1 s of sim time
and stays there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from comms import DecodeLimits, Keys, MemoryBus, MemoryTransport
from comms.dialect import load_mavlink
from comms.security.link import LinkSigning
from groundstation.gcs_link import command_for
from groundstation.state import SwarmState
from groundstation.zenoh_link import ZenohIngest, ZenohMonitor
from onboard.agent import Agent
from onboard.config import AgentConfig
from onboard.core import EmpiricalEstimator
from sim_vehicle.cli import build_parser, config_from_args
from sim_vehicle.modes import FlightMode
from sim_vehicle.simcore import SimCore

pytestmark = pytest.mark.timeout(80)
M = load_mavlink()
KEY = bytes(range(100, 132))
PRIOR = Path(__file__).resolve().parents[2] / "sim_vehicle" / "world" / "data" / "landfill_prior.npz"
N = 3
RUNS = 20
SETPOINT_TYPES = {"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"}


class SignedWorld:
    def __init__(self, n: int, seed: int) -> None:
        args = build_parser().parse_args(["--n", str(n), "--seed", str(seed)])
        scfg, field = config_from_args(args)
        self.core = SimCore(scfg.sim, field, list(scfg.vehicles))
        self.bus = MemoryBus()
        self.agents = [Agent(AgentConfig(sysid=i + 1, connect_url="udpin://127.0.0.1:1", n_agents=n,
                                         steps=400, prior_path=PRIOR, estimator="samples"),
                             EmpiricalEstimator(), "d2oc", MemoryTransport(self.bus)) for i in range(n)]
        for a in self.agents:
            a.link.require_signed_state()  # what onboard --signing-key does on a UDP link
        self.dt_s = self.agents[0].cfg.dt_s
        # each side packs with its own signed encoder and gates what it receives
        self.v_tx = [M.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(n)]
        self.a_tx = [M.MAVLink(None, srcSystem=i + 1, srcComponent=191) for i in range(n)]
        self.v_gate = [LinkSigning(KEY, f"vehicle{i + 1}", own_sysid=i + 1) for i in range(n)]
        self.a_gate = [LinkSigning(KEY, f"agent{i + 1}") for i in range(n)]
        for i in range(n):
            self.v_gate[i].attach(self.v_tx[i], 0)
            self.a_gate[i].attach(self.a_tx[i], 1)
        self.gcs_tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.gcs_sign = LinkSigning(KEY, "gcs")
        self.gcs_sign.attach(self.gcs_tx, 2)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.inbox: list[list] = [[] for _ in range(n)]
        self.sent: list[list] = [[] for _ in range(n)]
        state = SwarmState()
        self.zmon = ZenohMonitor(MemoryTransport(self.bus), ZenohIngest(state, Keys("sim"), DecodeLimits()))

    def _wire(self, buf: bytes, gate: LinkSigning) -> list:
        return self.parser.parse_buffer(gate.gate(buf)) or []

    def step(self) -> None:
        core = self.core
        core.step()
        for i, out in core.take_outgoing():
            if out.link in (None, "api"):
                self.inbox[i].extend(self._wire(out.msg.pack(self.v_tx[i]), self.a_gate[i]))
        now = core.now_s
        for i, ag in enumerate(self.agents):
            msgs, self.inbox[i] = self.inbox[i], []
            for m in ag.tick(now, msgs):
                self.sent[i].append((now, m.get_type(), getattr(m, "command", None)))
                for parsed in self._wire(m.pack(self.a_tx[i]), self.v_gate[i]):
                    core.vehicles[i].handle(parsed, "api", now)

    def land_all(self) -> float:
        """What groundstation.monitor's "land all" does: Zenoh first, then MAVLink to every vehicle."""
        t = self.core.now_s
        self.zmon.send_command("land", 0)
        cmd, params = command_for("land", 12)
        for i, v in enumerate(self.core.vehicles):
            frame = M.MAVLink_command_long_message(i + 1, 1, cmd, 0, *params).pack(self.gcs_tx)
            for parsed in self._wire(frame, self.v_gate[i]):
                v.handle(parsed, "gcs", t)
        return t

    def run_until(self, cond, max_s: float) -> bool:
        end = self.core.now_s + max_s
        while self.core.now_s < end:
            self.step()
            if cond():
                return True
        return False


def _race(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    w = SignedWorld(N, seed)
    k0 = int(rng.integers(1, 4))
    assert w.run_until(lambda: all(a.mission.k >= k0 for a in w.agents), 200.0), "agents never reached the mission"
    assert all(v.mode == FlightMode.OFFBOARD for v in w.core.vehicles)
    ticks_per_step = max(1, int(round(w.dt_s / w.core.dt_s)))
    for _ in range(int(rng.integers(0, ticks_per_step))):  # a random moment inside the control step
        w.step()
    t_cmd = w.land_all()
    landing_by = {}
    end = t_cmd + 1.2
    while w.core.now_s < end:
        w.step()
        for i, v in enumerate(w.core.vehicles):
            if v.mode == FlightMode.LAND:
                landing_by.setdefault(i, w.core.now_s)
            elif i in landing_by:
                landing_by[i] = float("inf")  # it left LAND again: a failure
    late = {}
    for i, sent in enumerate(w.sent):
        after = [(t, typ, c) for t, typ, c in sent if t > t_cmd + w.dt_s + 1e-9
                 and (typ in SETPOINT_TYPES or (typ == "COMMAND_LONG" and c == 176))]
        if after:
            late[i + 1] = after[:3]
    rejected = sum(g.rejected for g in w.v_gate + w.a_gate)
    return {"late": late, "landing_delay_s": {i + 1: landing_by.get(i, float("inf")) - t_cmd for i in range(N)},
            "rejected": rejected, "signed_ok": sum(g.counts().get("signed_ok", 0) for g in w.v_gate)}


def test_land_all_race_20_runs_zero_failures():
    failures = []
    for run in range(RUNS):
        r = _race(1000 + run)
        assert r["signed_ok"] > 0 and r["rejected"] == 0, r  # the genuine flows were all signed and accepted
        if r["late"] or any(d > 1.0 for d in r["landing_delay_s"].values()):
            failures.append((run, r))
    assert not failures, failures


def test_spoofed_unsigned_heartbeats_do_not_keep_a_lost_link_alive():
    """Unsigned HEARTBEATs pass the verifier (as in PX4), so an attacker can fake them: the agent's
    own watchdog needs fresh (signed) position too. Cut the vehicle's stream, keep forged
    heartbeats coming: the agent must declare the link lost and stop commanding."""
    from onboard.flight import Phase

    w = SignedWorld(1, 7)
    a = w.agents[0]
    assert w.run_until(lambda: a.mission.k >= 3, 200.0)
    forger = M.MAVLink(None, srcSystem=1, srcComponent=1)  # no key: what an attacker can send
    mode = w.core.vehicles[0].custom_mode()
    t_cut = w.core.now_s
    timeout_s = a.cfg.link_timeout_s
    end = t_cut + timeout_s + 1.5
    while w.core.now_s < end:
        w.core.step()
        w.core.take_outgoing()  # the genuine stream is lost
        now = w.core.now_s
        hb = M.MAVLink_heartbeat_message(2, 12, 128 | 1 | 8, mode, 4, 3).pack(forger)
        msgs = w._wire(hb, w.a_gate[0])
        assert msgs, "an unsigned HEARTBEAT is let through (allowlist)"
        for m in a.tick(now, msgs):
            w.sent[0].append((now, m.get_type(), getattr(m, "command", None)))
    assert a.flight.phase == Phase.LINK_LOST
    late = [t for t, typ, _ in w.sent[0] if typ in SETPOINT_TYPES and t > t_cut + timeout_s + w.dt_s + 0.05]
    assert not late, f"setpoints after the watchdog should have fired: {late[:3]}"


def test_forged_hold_heartbeats_mid_mission_change_nothing():
    """The issue's reproduction in virtual time: unsigned HEARTBEATs claiming Hold, disarmed,
    next to the genuine signed stream. The agent stays in its mission and keeps stepping."""
    from onboard.flight import Phase

    w = SignedWorld(1, 11)
    a = w.agents[0]
    assert w.run_until(lambda: a.mission.k >= 3, 200.0)
    k0, t0 = a.mission.k, w.core.now_s
    forger = M.MAVLink(None, srcSystem=1, srcComponent=1)  # no key
    hold = (4 << 16) | (3 << 24)  # PX4 AUTO.LOITER
    forged = M.MAVLink_heartbeat_message(2, 12, 1, hold, 3, 3).pack(forger)  # disarmed, standby
    while w.core.now_s < t0 + 10.0:
        w.inbox[0].extend(w._wire(forged, w.a_gate[0]))
        w.step()
    assert a.flight.phase == Phase.MISSION, [t.new for t in a.flight.transitions]
    assert "paused" not in [t.new for t in a.flight.transitions]
    assert a.mission.k - k0 >= int(10.0 / w.dt_s) - 2, (k0, a.mission.k)
    assert a.link.state.armed and a.link.counters["unsigned_ignored"] >= 400
    assert w.core.vehicles[0].mode == FlightMode.OFFBOARD
