"""The ground station's picture of the swarm: a pure state model fed with decoded messages.

``SwarmState`` takes pymavlink messages (``on_mavlink``), decoded comms messages
(``on_status`` / ``on_samples`` / ``on_kernel``), presence events (``on_presence``) and command acks,
each with the wall time at which it arrived; it never does I/O and never reads a clock.
``snapshot(now)`` returns the JSON-friendly dict the dashboard draws. One lock guards it (ingest
threads + web server).

The team map is the agents' sample sets (``maps``, averaged by ``runfolder.team_map``) or, in a
kernel mission (``--estimator kernel``: the agents publish kernel statistics, no sample set), the
fusion of every kernel block heard (``kernel_map``: ``groundstation.kernel_map.KernelTeamMap``,
computed with the agents' own reported-map function on the mission's prior).
"""
from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from comms.mavlink import enum_name
from comms.mavlink.enums import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND,
                                 MAV_CMD_NAV_LOITER_UNLIM, MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                 MAV_CMD_NAV_TAKEOFF, MAV_LANDED_STATE_UNDEFINED)

from .errors import KernelGridError
from .kernel_map import KernelTeamMap, TeamKernelMap
from .modes import is_offboard, landed_state_name, mode_name

__all__ = ["StateConfig", "SwarmState", "VehicleState", "AgentState", "Alert"]

log = logging.getLogger(__name__)
SEVERITY_NAMES = tuple(enum_name("MAV_SEVERITY", k) for k in range(8))  # EMERGENCY ... DEBUG
CMD_NAMES = {MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL", MAV_CMD_NAV_LAND: "LAND", MAV_CMD_DO_SET_MODE: "SET_MODE",
             MAV_CMD_NAV_LOITER_UNLIM: "LOITER", MAV_CMD_COMPONENT_ARM_DISARM: "ARM_DISARM",
             MAV_CMD_NAV_TAKEOFF: "TAKEOFF"}


@dataclass(frozen=True)
class StateConfig:
    """What the state model keeps and when it flags a vehicle."""

    stale_after_s: float = 3.0
    """Wall seconds without a HEARTBEAT after which a vehicle is flagged stale (lockstep: and as many
    seconds of the swarm's sim time, so a clock held for the agents flags nobody)."""
    trail_len: int = 400
    """Positions kept per vehicle trail (decimated by ``trail_min_step_m``)."""
    trail_min_step_m: float = 1.0
    """A new trail point only after moving this far (m)."""
    r_c_m: float = 20.0
    """Communication radius drawn as the link graph between vehicles (m)."""
    statustext_keep: int = 8
    """STATUSTEXT lines kept per vehicle."""
    alerts_keep: int = 200
    """Alert log length."""
    coverage_dt_s: float = 0.2
    """Sim-time spacing of the positions kept for the coverage measure (s)."""
    speed_window_s: float = 5.0
    """Wall seconds over which the held speedup (sim s / wall s) is measured."""


@dataclass(frozen=True)
class Alert:
    t_wall_s: float
    sim_time_s: float
    level: str        # "info" | "warning" | "critical"
    source: str       # "vehicle 3", "agent 2", "operator", "monitor"
    text: str


@dataclass
class VehicleState:
    sysid: int
    first_seen_wall_s: float
    last_hb_wall_s: float = -math.inf
    last_hb_sim_s: float = -math.inf
    """The swarm's sim time at that HEARTBEAT (lockstep: stale needs sim time to have run on too)."""
    autopilot: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int = 0
    battery_pct: float = math.nan
    voltage_v: float = math.nan
    pos_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)   # x east, y north, z up
    vel_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    time_boot_s: float = 0.0
    stale: bool = False
    trail: deque = field(default_factory=deque)
    statustext: deque = field(default_factory=deque)
    counts: dict = field(default_factory=dict)
    last_ack: str = ""
    # positions (sim time, x, y) while in OFFBOARD: the mission trajectory
    traj: list = field(default_factory=list)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & 128)

    @property
    def mode(self) -> str:
        return mode_name(self.autopilot, self.base_mode, self.custom_mode)


@dataclass
class AgentState:
    sysid: int
    alive: bool = False
    last_status_wall_s: float = -math.inf
    status: object = None            # latest comms.AgentStatusMsg
    samples_t_s: float = -1.0
    points_m: np.ndarray | None = None
    weights: np.ndarray | None = None
    samples_version: int = 0
    mlp_loss: list = field(default_factory=list)    # (step, loss)
    up_events: int = 0
    down_events: int = 0
    kernel_msgs: int = 0               # kernel-statistics messages taken from this agent
    kernel_t_s: float = -1.0           # vehicle time of the newest one
    no_readings_s: float | None = None  # the agent's gas sensor silent this long (None: readings flow)


class SwarmState:
    """Everything the dashboard shows; thread-safe; fed by the ingest adapters."""

    def __init__(self, cfg: StateConfig = StateConfig(), extent_m=(0.0, 200.0, 0.0, 200.0),
                 kernel: KernelTeamMap | None = None) -> None:
        """``kernel``: the fusion of kernel blocks, built with the mission's prior (None: one with a
        uniform prior, for a monitor that was not told the prior)."""
        self.cfg = cfg
        self.extent_m = tuple(float(v) for v in extent_m)
        self.kernel = kernel if kernel is not None else KernelTeamMap(self.extent_m)
        self.lock = threading.RLock()
        self.vehicles: dict[int, VehicleState] = {}
        self.agents: dict[int, AgentState] = {}
        self.alerts: deque[Alert] = deque(maxlen=cfg.alerts_keep)
        self.events: list[dict] = []     # what happened (for the report): every alert not info-level
        self.sim_time_s = 0.0
        self.series = {"t_s": [], "w2_map": [], "w2_coverage": [], "coverage_progress": []}
        self.w2_agents: dict[int, list] = {}   # sysid -> [(t_s, w2)]
        self.pending_cmds: dict[tuple[int, int], dict] = {}
        self.commands: list[dict] = []
        self.counters = {"mavlink_msgs": 0, "zenoh_msgs": 0, "zenoh_dropped": 0,
                         "kernel_msgs": 0, "kernel_dropped": 0, "kernel_blocks_new": 0}
        """kernel_msgs: kernel-statistics messages taken into the fusion; kernel_dropped: those that
        failed decoding or verification (also in zenoh_dropped) or came on another grid;
        kernel_blocks_new: blocks that advanced an origin's state (an older or repeated one does not)."""
        self._grid_warned: set[int] = set()
        self.frozen = False   # set when the mission is over: no more stale alerts while shutting down
        self.lockstep: bool | None = None
        """The simulator's clock: True lockstep, False real time, None unknown (set by whoever knows)."""
        self._clock_log: deque[tuple[float, float]] = deque()   # (wall s, sim s) when sim time advanced

    # ------------------------------------------------------------------ alerts
    def alert(self, now_s: float, level: str, source: str, text: str) -> None:
        with self.lock:
            a = Alert(now_s, self.sim_time_s, level, source, text)
            self.alerts.append(a)
            if level != "info" or source == "operator":
                self.events.append({"sim_time_s": round(self.sim_time_s, 2), "level": level,
                                    "source": source, "text": text})

    # ------------------------------------------------------------------ MAVLink
    def on_mavlink(self, msg, now_s: float) -> None:
        """Apply one pymavlink message (from any vehicle) received at wall time ``now_s``."""
        sysid = msg.get_srcSystem()
        comp = msg.get_srcComponent()
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or sysid in (0, 255):
            return
        with self.lock:
            self.counters["mavlink_msgs"] += 1
            if comp != 1 and mtype == "HEARTBEAT":
                return        # the onboard agent's heartbeat (component 191) is not the vehicle's
            v = self.vehicles.get(sysid)
            if v is None:
                v = self.vehicles[sysid] = VehicleState(sysid, now_s)
                self.alert(now_s, "info", f"vehicle {sysid}", "vehicle seen")
            v.counts[mtype] = v.counts.get(mtype, 0) + 1
            handler = getattr(self, "_mav_" + mtype, None)
            if handler is not None:
                handler(v, msg, now_s)
            tb = getattr(msg, "time_boot_ms", None)
            if tb is not None and comp == 1:
                v.time_boot_s = tb / 1000.0
                if v.time_boot_s > self.sim_time_s:
                    self.sim_time_s = v.time_boot_s
                    self._log_clock(now_s)

    def _log_clock(self, now_s: float) -> None:
        """Keep a (wall, sim) point at most every 0.1 wall s, over twice the speed window."""
        log_ = self._clock_log
        if not log_ or now_s - log_[-1][0] >= 0.1:
            log_.append((now_s, self.sim_time_s))
        while len(log_) > 2 and now_s - log_[1][0] > self.cfg.speed_window_s:
            log_.popleft()

    def speedup_held(self, now_s: float) -> float | None:
        """Sim seconds per wall second over about the last ``speed_window_s`` of wall time: from
        the last clock point at least that old (else the oldest) to now. A clock that stopped shows
        its stop (the sim time stands, the wall time runs). None before 0.5 wall s of clock points."""
        with self.lock:
            if not self._clock_log:
                return None
            base = self._clock_log[0]
            for p in self._clock_log:
                if now_s - p[0] >= self.cfg.speed_window_s:
                    base = p
            wall = now_s - base[0]
            return (self.sim_time_s - base[1]) / wall if wall >= 0.5 else None

    def _mav_HEARTBEAT(self, v: VehicleState, m, now_s: float) -> None:
        old_mode, old_armed = (v.mode, v.armed) if v.last_hb_wall_s > -math.inf else (None, None)
        v.autopilot, v.base_mode, v.custom_mode = m.autopilot, m.base_mode, m.custom_mode
        v.system_status = m.system_status
        if v.stale:
            v.stale = False
            self.alert(now_s, "info", f"vehicle {v.sysid}", "heartbeat back")
        v.last_hb_wall_s = now_s
        v.last_hb_sim_s = self.sim_time_s
        if old_mode is not None and old_mode != v.mode:
            self.alert(now_s, "info", f"vehicle {v.sysid}", f"mode {old_mode} -> {v.mode}")
        if old_armed is not None and old_armed != v.armed:
            self.alert(now_s, "info", f"vehicle {v.sysid}", "armed" if v.armed else "disarmed")

    def _mav_SYS_STATUS(self, v, m, now_s) -> None:
        v.battery_pct = float(m.battery_remaining) if m.battery_remaining >= 0 else math.nan
        v.voltage_v = m.voltage_battery / 1000.0 if m.voltage_battery != 65535 else math.nan

    def _mav_EXTENDED_SYS_STATE(self, v, m, now_s) -> None:
        if m.landed_state != v.landed_state and v.landed_state != MAV_LANDED_STATE_UNDEFINED:
            self.alert(now_s, "info", f"vehicle {v.sysid}",
                       f"{landed_state_name(v.landed_state)} -> {landed_state_name(m.landed_state)}")
        v.landed_state = m.landed_state

    def _mav_LOCAL_POSITION_NED(self, v, m, now_s) -> None:
        v.pos_m = (float(m.y), float(m.x), float(-m.z))
        v.vel_m_s = (float(m.vy), float(m.vx), float(-m.vz))
        x, y = v.pos_m[0], v.pos_m[1]
        if not v.trail or math.hypot(x - v.trail[-1][0], y - v.trail[-1][1]) >= self.cfg.trail_min_step_m:
            v.trail.append((round(x, 2), round(y, 2)))
            while len(v.trail) > self.cfg.trail_len:
                v.trail.popleft()
        t = m.time_boot_ms / 1000.0
        if is_offboard(v.autopilot, v.custom_mode):
            if not v.traj or t - v.traj[-1][0] >= self.cfg.coverage_dt_s - 1e-6:
                v.traj.append((t, x, y))

    def _mav_STATUSTEXT(self, v, m, now_s) -> None:
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
        text = text.rstrip("\x00")
        sev = int(m.severity)
        v.statustext.append((sev, text))
        while len(v.statustext) > self.cfg.statustext_keep:
            v.statustext.popleft()
        level = "critical" if sev <= 2 else "warning" if sev <= 4 else "info"
        self.alert(now_s, level, f"vehicle {v.sysid}", f"[{SEVERITY_NAMES[min(sev, 7)]}] {text}")

    def _mav_COMMAND_ACK(self, v, m, now_s) -> None:
        res = enum_name("MAV_RESULT", int(m.result)) or str(m.result)
        name = CMD_NAMES.get(int(m.command), str(m.command))
        v.last_ack = f"{name}: {res}"
        pend = self.pending_cmds.pop((v.sysid, int(m.command)), None)
        if pend is not None:
            pend["ack"] = res
            pend["ack_wall_s"] = now_s
            self.alert(now_s, "info" if res == "ACCEPTED" else "warning", f"vehicle {v.sysid}",
                       f"{pend['action']} acknowledged: {res}")

    # ------------------------------------------------------------------ commands
    def on_command_sent(self, action: str, sysid: int, command_id: int, now_s: float) -> None:
        with self.lock:
            rec = {"action": action, "sysid": sysid, "command": command_id,
                   "sim_time_s": round(self.sim_time_s, 2), "sent_wall_s": now_s, "ack": None}
            self.commands.append(rec)
            self.pending_cmds[(sysid, command_id)] = rec

    # ------------------------------------------------------------------ Zenoh
    def _agent(self, sysid: int) -> AgentState:
        a = self.agents.get(sysid)
        if a is None:
            a = self.agents[sysid] = AgentState(sysid)
        return a

    def on_presence(self, sysid: int, alive: bool, now_s: float) -> None:
        with self.lock:
            a = self._agent(sysid)
            if a.alive == alive:
                return
            a.alive = alive
            if alive:
                a.up_events += 1
                self.alert(now_s, "info", f"agent {sysid}", "agent up")
            else:
                a.down_events += 1
                self.alert(now_s, "warning", f"agent {sysid}", "agent down (liveliness lost)")

    def on_status(self, msg, now_s: float) -> None:
        with self.lock:
            self.counters["zenoh_msgs"] += 1
            a = self._agent(msg.sender_sysid)
            a.status = msg
            a.last_status_wall_s = now_s
            silent = getattr(msg, "no_readings_s", None)
            if silent is not None and a.no_readings_s is None:
                self.alert(now_s, "warning", f"agent {msg.sender_sysid}", f"NO GAS READINGS for {silent:.0f} s")
            elif silent is None and a.no_readings_s is not None:
                self.alert(now_s, "info", f"agent {msg.sender_sysid}", "gas readings back")
            a.no_readings_s = silent
            if not math.isnan(msg.mlp_loss):
                if not a.mlp_loss or a.mlp_loss[-1][0] != msg.mission_step:
                    a.mlp_loss.append((int(msg.mission_step), float(msg.mlp_loss)))

    def on_samples(self, msg, now_s: float) -> None:
        with self.lock:
            self.counters["zenoh_msgs"] += 1
            a = self._agent(msg.sender_sysid)
            if msg.sim_time_s < a.samples_t_s:
                return
            a.samples_t_s = float(msg.sim_time_s)
            a.points_m = np.asarray(msg.positions_m, float)
            a.weights = np.asarray(msg.map_weights, float)
            a.samples_version += 1

    def on_kernel(self, msg, now_s: float) -> None:
        """Join a decoded ``comms.KernelStatsMsg`` into the kernel fusion (a message on another grid
        is logged once per sender, counted as dropped, and changes nothing)."""
        with self.lock:
            try:
                advanced = self.kernel.take(msg)
            except KernelGridError as exc:
                self.counters["kernel_dropped"] += 1
                if msg.sender_sysid not in self._grid_warned:
                    self._grid_warned.add(msg.sender_sysid)
                    log.warning("%s: dropped (said once per agent; kernel_dropped counts each one)", exc)
                return
            self.counters["zenoh_msgs"] += 1
            self.counters["kernel_msgs"] += 1
            self.counters["kernel_blocks_new"] += advanced
            a = self._agent(msg.sender_sysid)
            a.kernel_msgs += 1
            a.kernel_t_s = max(a.kernel_t_s, float(msg.sim_time_s))

    def on_zenoh_drop(self, topic: str | None = None) -> None:
        """A payload that failed decoding or verification (``topic``: its key's last chunk)."""
        with self.lock:
            self.counters["zenoh_dropped"] += 1
            if topic == "kernel":
                self.counters["kernel_dropped"] += 1

    # ------------------------------------------------------------------ derived
    def tick(self, now_s: float) -> None:
        """Time-driven checks (stale heartbeats); call a few times a second."""
        with self.lock:
            if self.frozen:
                return
            for v in self.vehicles.values():
                stale = now_s - v.last_hb_wall_s > self.cfg.stale_after_s
                if self.lockstep and stale:    # a held lockstep clock stops every vehicle's telemetry:
                    stale = self.sim_time_s - v.last_hb_sim_s > self.cfg.stale_after_s   # not a lost link
                if stale and not v.stale:
                    v.stale = True
                    self.alert(now_s, "warning", f"vehicle {v.sysid}",
                               f"heartbeat stale (> {self.cfg.stale_after_s:.0f} s)")

    def kernel_map(self, fresh: bool = False) -> TeamKernelMap | None:
        """The fused kernel map of every kernel block heard (None: none heard); recomputed only when
        a block changed it and, unless ``fresh``, at most every ``KernelMapConfig.recompute_every_s``
        of swarm time (``KernelTeamMap.map``)."""
        return self.kernel.map(fresh)

    def maps(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """The agents' last sample sets (sample-map missions; empty in a kernel mission)."""
        with self.lock:
            return {s: (a.points_m, a.weights) for s, a in sorted(self.agents.items())
                    if a.points_m is not None and len(a.points_m) and float(np.sum(a.weights)) > 0}

    def trajectories(self) -> dict[int, np.ndarray]:
        with self.lock:
            return {s: np.asarray([(x, y) for _, x, y in v.traj], float).reshape(-1, 2)
                    for s, v in sorted(self.vehicles.items())}

    def coverage_points(self, max_points: int = 1500) -> np.ndarray:
        with self.lock:
            pts = [(x, y) for v in self.vehicles.values() for _, x, y in v.traj]
        arr = np.asarray(pts, float).reshape(-1, 2)
        if len(arr) > max_points:
            arr = arr[np.linspace(0, len(arr) - 1, max_points).round().astype(int)]
        return arr

    def coverage_progress(self) -> float:
        """Mean fraction of planned D2OC steps done over the agents that report a plan."""
        with self.lock:
            fr = [min(1.0, a.status.mission_step / a.status.steps_total) for a in self.agents.values()
                  if a.status is not None and a.status.steps_total > 0]
        return float(np.mean(fr)) if fr else 0.0

    def add_w2(self, t_s: float, w2_map: float | None, w2_cov: float | None,
               per_agent: dict[int, float]) -> None:
        with self.lock:
            s = self.series
            s["t_s"].append(round(float(t_s), 2))
            s["w2_map"].append(None if w2_map is None else round(float(w2_map), 3))
            s["w2_coverage"].append(None if w2_cov is None else round(float(w2_cov), 3))
            s["coverage_progress"].append(round(self.coverage_progress(), 4))
            for sysid, val in per_agent.items():
                self.w2_agents.setdefault(sysid, []).append((round(float(t_s), 2), round(float(val), 3)))

    def links(self) -> list[tuple[int, int]]:
        with self.lock:
            vs = [(s, v.pos_m) for s, v in sorted(self.vehicles.items())
                  if math.isfinite(v.pos_m[0]) and not v.stale]
        out = []
        for i in range(len(vs)):
            for j in range(i + 1, len(vs)):
                (a, pa), (b, pb) = vs[i], vs[j]
                if math.hypot(pa[0] - pb[0], pa[1] - pb[1]) <= self.cfg.r_c_m:
                    out.append((a, b))
        return out

    # ------------------------------------------------------------------ snapshot
    def snapshot(self, now_s: float, with_samples: bool = True) -> dict:
        """The coalesced state the dashboard draws (JSON-friendly; NaN -> None)."""
        km = self.kernel_map()      # outside the lock: a due recomputation must not hold up ingest
        kernel = None
        if km is not None:
            kernel = {**self.kernel.summary(), "map_t_s": round(km.t_s, 2), "map_version": km.version,
                      "map_origins": list(km.origins)}
            if with_samples:
                kernel["points"] = np.round(km.points_m, 1).tolist()
                kernel["weights"] = np.round(km.weights, 6).tolist()
        with self.lock:
            vehicles = []
            for s, v in sorted(self.vehicles.items()):
                vehicles.append({
                    "sysid": s, "hb_age_s": _num(now_s - v.last_hb_wall_s, 2), "stale": v.stale,
                    "mode": v.mode, "armed": v.armed, "landed": landed_state_name(v.landed_state),
                    "battery_pct": _num(v.battery_pct, 0), "voltage_v": _num(v.voltage_v, 2),
                    "pos_m": [_num(c, 2) for c in v.pos_m], "vel_m_s": [_num(c, 2) for c in v.vel_m_s],
                    "time_boot_s": round(v.time_boot_s, 2),
                    "statustext": [{"severity": sv, "name": SEVERITY_NAMES[min(sv, 7)], "text": t}
                                   for sv, t in v.statustext],
                    "trail": list(v.trail), "last_ack": v.last_ack,
                    "msgs": sum(v.counts.values()),
                })
            agents = []
            for s, a in sorted(self.agents.items()):
                st = a.status
                d = {"sysid": s, "alive": a.alive,
                     "status_age_s": _num(now_s - a.last_status_wall_s, 2),
                     "state": st.flight_state_name if st else "UNKNOWN",
                     "step": st.mission_step if st else 0, "steps_total": st.steps_total if st else 0,
                     "map_size": st.map_size if st else 0, "peers": st.peers_in_range if st else 0,
                     "merges": st.merges if st else 0, "dropped": st.dropped_msgs if st else 0,
                     "mlp_loss": _num(st.mlp_loss, 5) if st else None,
                     "pos_m": [round(st.sender_pos_m[0], 2), round(st.sender_pos_m[1], 2)] if st else None,
                     "samples_version": a.samples_version, "kernel_msgs": a.kernel_msgs,
                     "no_readings_s": _num(a.no_readings_s, 1) if a.no_readings_s is not None else None,
                     "loss_series": a.mlp_loss[-300:]}
                if with_samples and a.points_m is not None:
                    d["samples"] = np.round(a.points_m, 1).tolist()
                    w = a.weights / max(float(a.weights.sum()), 1e-300)
                    d["weights"] = np.round(w, 6).tolist()
                agents.append(d)
            alerts = [{"t_wall_s": round(al.t_wall_s, 3), "sim_time_s": round(al.sim_time_s, 1),
                       "level": al.level, "source": al.source, "text": al.text}
                      for al in list(self.alerts)[-60:]]
            cmds = [{k: rec[k] for k in ("action", "sysid", "sim_time_s", "ack")}
                    for rec in self.commands[-30:]]
            held = self.speedup_held(now_s)
            return {"t_wall_s": now_s, "sim_time_s": round(self.sim_time_s, 2),
                    "speedup_held": None if held is None else round(held, 2), "lockstep": self.lockstep,
                    "extent_m": self.extent_m, "r_c_m": self.cfg.r_c_m,
                    "vehicles": vehicles, "agents": agents, "links": self.links(),
                    "series": {k: list(v) for k, v in self.series.items()},
                    "w2_agents": {str(k): list(v) for k, v in self.w2_agents.items()},
                    "coverage_progress": round(self.coverage_progress(), 4), "kernel_map": kernel,
                    "alerts": alerts, "commands": cmds, "counters": dict(self.counters)}


def _num(v: float, nd: int):
    return None if v is None or not math.isfinite(v) else round(float(v), nd)
