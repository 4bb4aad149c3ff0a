"""The flight sequence as an explicit, pure state machine over a ``VehicleLink``.

wait vehicle (heartbeat + healthy position) -> setup (streams, parameters) -> fence (upload the
survey polygon plus a margin as the autopilot's geofence, read it back, verify, enable it; see
onboard/fence.py; skipped with --no-fence) -> [ArduPilot: GUIDED] -> arm -> take off -> pre-stream setpoints -> OFFBOARD / GUIDED -> mission (D²OC loop) -> end
action (land / rtl / hold) -> landing -> disarm -> done.

Safety phases: ``paused`` (the vehicle left OFFBOARD/GUIDED by failsafe or pilot: no setpoints
until the operator's RESUME), ``held`` (operator HOLD), ``link_lost`` (the agent's own watchdog:
no heartbeat/position for ``link_timeout_s`` of wall time; after the link returns the sequence
waits in ``paused`` for RESUME; a vehicle that came back restarted (its clock went back, or it
was armed and is now disarmed on the ground) is set up again on RESUME: setup, arm, take off,
then the mission continues from its step count). No silent hangs: ``paused``, ``held`` and ``link_lost`` keep a
deadline (``pause_timeout_s`` of wall time without an operator command), and a vehicle that
lands and disarms while paused or held ends the run: both end in ``aborted`` (exit code 3).
``update`` is fed the agent's wall time; sequence timeouts run on vehicle time. Every transition
is logged, kept in ``transitions`` and sent as STATUSTEXT.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import Enum

from comms import CommandCode, FlightState
from comms.dialect import GAS_FOOTPRINT_ID, load_mavlink
from comms.geodesy import Geodetic
from comms.mavlink.enums import MAV_SEVERITY_INFO, MAV_SEVERITY_NOTICE, MAV_SEVERITY_WARNING

from .fence import (FENCE_ACTIONS, FenceUpload, FenceUploadConfig, FenceWatch, e7_to_local_polygon,
                    fence_params, local_polygon_to_e7)
from .link import VehicleLink

__all__ = ["Phase", "FlightConfig", "FlightOutput", "Transition", "FlightSequence",
           "STREAM_RATES_HZ", "flight_state_of", "stream_name"]

log = logging.getLogger(__name__)
mavlink = load_mavlink()

MAV_CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
MAV_CMD_COMPONENT_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
SEV_WARNING, SEV_NOTICE, SEV_INFO = MAV_SEVERITY_WARNING, MAV_SEVERITY_NOTICE, MAV_SEVERITY_INFO

STREAM_RATES_HZ = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): hz for name, hz in (
    ("LOCAL_POSITION_NED", 20.0), ("SYSTEM_TIME", 2.0), ("EXTENDED_SYS_STATE", 2.0),
    ("SYS_STATUS", 1.0), ("HOME_POSITION", 0.5), ("GLOBAL_POSITION_INT", 2.0), ("GPS_RAW_INT", 1.0),
    ("ATTITUDE", -1.0), ("VFR_HUD", -1.0))}
"""Streams the agent asks for on its own link (message id -> Hz; -1 = off): LOCAL_POSITION_NED,
SYSTEM_TIME, EXTENDED_SYS_STATE, SYS_STATUS, HOME_POSITION, GLOBAL_POSITION_INT, GPS_RAW_INT;
ATTITUDE and VFR_HUD are switched off (the agent does not use them). GAS_FOOTPRINT is added at
1/Δt only when the footprint sensor adapter is selected (``FlightConfig.sensor_streams_hz``)."""


def stream_name(msg_id: int) -> str:
    cls = mavlink.mavlink_map.get(int(msg_id))
    return cls.msgname if cls is not None else f"message {msg_id}"


def _result_name(result: int) -> str:
    if result == -1:
        return "no answer"
    e = mavlink.enums.get("MAV_RESULT", {}).get(int(result))
    return e.name if e is not None else f"MAV_RESULT {result}"


class Phase(str, Enum):
    WAIT_VEHICLE = "wait_vehicle"
    SETUP = "setup"
    FENCE = "fence"
    SET_GUIDED = "set_guided"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    PRESTREAM = "prestream"
    ENTER_OFFBOARD = "enter_offboard"
    MISSION = "mission"
    PAUSED = "paused"
    HELD = "held"
    LINK_LOST = "link_lost"
    END_ACTION = "end_action"
    LANDING = "landing"
    DISARMING = "disarming"
    DRY_RUN = "dry_run"
    DONE = "done"
    FAILED = "failed"
    ABORTED = "aborted"
    """Ended early, cleanly: the vehicle landed and disarmed while the agent was paused/held (a
    pilot's or failsafe's RTL or LAND), the pause deadline passed without an operator, the link
    stayed lost, or --require-sensor brought the vehicle home."""


_AIRBORNE_ACTIVE = {Phase.TAKEOFF, Phase.PRESTREAM, Phase.ENTER_OFFBOARD, Phase.MISSION,
                    Phase.PAUSED, Phase.HELD}
_SENSOR_GUARDED = {Phase.TAKEOFF, Phase.PRESTREAM, Phase.ENTER_OFFBOARD, Phase.MISSION}
_RESUMABLE_AFTER_LINK = {Phase.SET_GUIDED, Phase.ARMING, Phase.TAKEOFF, Phase.PRESTREAM,
                         Phase.ENTER_OFFBOARD, Phase.MISSION, Phase.PAUSED, Phase.HELD}


@dataclass(frozen=True)
class FlightConfig:
    """The flight sequence's parameters (vehicle-time timeouts unless named wall)."""

    takeoff_alt_m: float = 10.0
    """Mission altitude above home (m)."""
    end_action: str = "land"
    """What to do after the last step: 'land', 'rtl' or 'hold'."""
    dry_run: bool = False
    """Compute and log setpoints without arming or sending them."""
    dt_s: float = 0.2
    """Δt of the mission (GAS_FOOTPRINT is requested at 1/Δt)."""
    retry_s: float = 2.0
    """Vehicle time between attempts of a refused arm / mode change / takeoff."""
    arm_timeout_s: float = 120.0
    """Give up arming after this long (ArduPilot's EKF needs ~40 s after boot)."""
    takeoff_timeout_s: float = 90.0
    """Give up when the mission altitude is not reached within this long."""
    prestream_s: float = 1.0
    """Stream setpoints this long before asking for OFFBOARD."""
    offboard_timeout_s: float = 15.0
    """Wait this long for the vehicle to report OFFBOARD/GUIDED, then pause."""
    land_timeout_s: float = 240.0
    """Landing (or RTL) must end on the ground within this long."""
    disarm_wait_s: float = 3.0
    """On the ground, let the vehicle auto-disarm this long before sending a disarm."""
    stream_rerequest_wall_s: float = 3.0
    """Ask for the streams again when no position arrived within this long (wall)."""
    sensor_streams_hz: tuple[tuple[int, float], ...] = ((GAS_FOOTPRINT_ID, 5.0),)
    """Streams the sensor adapter needs (message id, Hz): GAS_FOOTPRINT at 1/Δt for the footprint
    adapter, none for a line or replay sensor. A stream the vehicle refuses is not asked again."""
    require_sensor: bool = False
    """Do not arm without gas readings; return home (RTL) when they stop in flight."""
    sensor_wait_s: float = 30.0
    """With require_sensor: wait this long before arming for the first readings, then fail."""
    pause_timeout_s: float = 180.0
    """Paused / held / link lost this long (wall) without any operator command: end the run."""
    arm_block_wait_s: float = 30.0
    """While the agent's arming gate names a problem (the mission frame, onboard.framing), wait
    this long (vehicle time) in ``arming``, then fail with that problem."""
    fence_vertices_e7: tuple[tuple[int, int], ...] = ()
    """The geofence polygon as (lat, lon) degE7 (from the mission file, margin included)."""
    fence_local_m: tuple[tuple[float, float], ...] = ()
    """Without ``fence_vertices_e7``: the geofence polygon in the vehicle's local frame (x east,
    y north, m), placed on the globe through the vehicle's HOME_POSITION. Both empty: no fence."""
    fence_action: str = "hold"
    """What the autopilot does at the fence: hold (PX4 Hold / ArduPilot Brake), rtl or land."""
    fence_attempts: int = 3
    """Whole upload attempts before the sequence fails (a refused fence type fails at once)."""
    fence_upload: FenceUploadConfig = FenceUploadConfig()
    """Retry timing of one fence transfer (wall time)."""
    home_wait_s: float = 10.0
    """Vehicle time to wait for a HOME_POSITION with lat/lon before the fence phase fails."""

    def __post_init__(self) -> None:
        if self.fence_action not in FENCE_ACTIONS:
            raise ValueError(f"fence_action must be one of {', '.join(FENCE_ACTIONS)}, got {self.fence_action!r}")
        if self.fence_attempts < 1:
            raise ValueError(f"fence_attempts must be >= 1, got {self.fence_attempts}")
        for poly in (self.fence_vertices_e7, self.fence_local_m):
            if poly and len(poly) < 3:
                raise ValueError(f"a fence polygon needs >= 3 vertices, got {len(poly)}")
        if self.end_action not in ("land", "rtl", "hold"):
            raise ValueError(f"end_action must be land, rtl or hold, got {self.end_action!r}")
        if not (0.5 <= self.takeoff_alt_m <= 120.0):
            raise ValueError(f"takeoff_alt_m must be in 0.5..120 m, got {self.takeoff_alt_m}")
        if not (self.pause_timeout_s > 0 and math.isfinite(self.pause_timeout_s)):
            raise ValueError(f"pause_timeout_s must be > 0 and finite, got {self.pause_timeout_s}")
        if not self.sensor_wait_s >= 0:
            raise ValueError(f"sensor_wait_s must be >= 0, got {self.sensor_wait_s}")
        for msg_id, hz in self.sensor_streams_hz:
            if not (isinstance(msg_id, int) and hz > 0):
                raise ValueError(f"sensor_streams_hz entries are (message id, Hz > 0), got {(msg_id, hz)}")


@dataclass(frozen=True)
class FlightOutput:
    phase: Phase
    stream_setpoints: bool
    """Send velocity setpoints now (the mission command in MISSION, hover elsewhere)."""
    run_mission: bool
    """Run D²OC steps now (MISSION, DRY_RUN)."""


@dataclass(frozen=True)
class Transition:
    vehicle_time_s: float
    wall_s: float
    old: str
    new: str
    reason: str


def flight_state_of(phase: Phase, on_ground: bool) -> FlightState:
    """The coarse FlightState an agent reports on the wire."""
    return {
        Phase.WAIT_VEHICLE: FlightState.ON_GROUND, Phase.SETUP: FlightState.ON_GROUND,
        Phase.FENCE: FlightState.ON_GROUND,
        Phase.SET_GUIDED: FlightState.ON_GROUND, Phase.ARMING: FlightState.ON_GROUND,
        Phase.TAKEOFF: FlightState.TAKING_OFF, Phase.PRESTREAM: FlightState.TAKING_OFF,
        Phase.ENTER_OFFBOARD: FlightState.TAKING_OFF, Phase.MISSION: FlightState.OFFBOARD,
        Phase.PAUSED: FlightState.FAILSAFE, Phase.HELD: FlightState.HOLD,
        Phase.LINK_LOST: FlightState.FAILSAFE, Phase.END_ACTION: FlightState.LANDING,
        Phase.LANDING: FlightState.LANDING, Phase.DISARMING: FlightState.LANDED,
        Phase.DRY_RUN: FlightState.ON_GROUND,
        Phase.DONE: FlightState.LANDED if on_ground else FlightState.HOLD,
        Phase.FAILED: FlightState.FAILSAFE,
        Phase.ABORTED: FlightState.LANDED if on_ground else FlightState.FAILSAFE,
    }[phase]


class FlightSequence:
    """Drives one vehicle through the mission; see the module docstring."""

    def __init__(self, cfg: FlightConfig, link: VehicleLink):
        self.cfg = cfg
        self.link = link
        self.phase = Phase.WAIT_VEHICLE
        self.transitions: list[Transition] = []
        self.reason = "starting"
        self.end_action = cfg.end_action
        self._operator: list[CommandCode] = []
        self._entered_t = -1.0
        self._entered_wall = -math.inf
        self._last_try_t = -math.inf
        self._streams_requested_wall = -math.inf
        self._before_link_loss = Phase.WAIT_VEHICLE
        self._t_at_link_loss = -1.0
        self._armed_at_link_loss = False
        self.vehicle_restarts = 0
        """Times the vehicle came back from a link loss restarted (clock back, or down and disarmed)."""
        self._setup_again = False
        self._on_ground_since_t = -1.0
        self._takeoff_attempts = 0
        self.setpoint_timeout_s: float | None = None
        self.mode_at_pause = ""
        self._stream_cmds: dict[int, object] = {}
        self.refused_streams: dict[int, str] = {}
        """Streams the vehicle refused (message id -> MAV_RESULT name): logged once, not asked again."""
        self._last_operator_wall = -math.inf
        self._abort_reason = ""
        self._sensor_ok = True
        self._home_warned = False
        self._sensor_wait_logged = False
        self._armed_while_waiting = False
        self._arm_block: str | None = None
        self._arm_block_logged = False
        self._fence_job: FenceUpload | None = None
        self._fence_stage = ""
        self._fence_tries = 0
        self._fence_param_list: list[tuple[str, float]] = []
        self.fence_watch = FenceWatch(link.cfg.sysid)
        """Fence events (capped by the fence, setpoints outside it), each logged once."""
        self.fence_verified = False
        """The vehicle holds our fence, read back and enabled."""

    # ------------------------------------------------------------------ fence I/O
    @property
    def _home_geo(self) -> tuple[Geodetic, tuple[float, float]] | None:
        """The vehicle's home: its lat/lon/alt and its local (east, north), from the link."""
        st = self.link.state
        if st.home_geo is None or st.home_m is None:
            return None
        return st.home_geo, (st.home_m[0], st.home_m[1])

    def feed(self, msg, wall_s: float) -> None:
        """Every message from the vehicle (after ``link.feed``): the fence transfer, the fence
        watch and HOME_POSITION's geodetic position."""
        if msg.get_srcSystem() != self.link.cfg.sysid:
            return
        kind = msg.get_type()
        if kind == "HOME_POSITION":  # parsed by the link (link.feed runs first)
            home = self._home_geo
            if home is not None and self._fence_job is not None and self.fence_watch.poly_local_m is None:
                self.fence_watch.poly_local_m = e7_to_local_polygon(self._fence_job.vertices, *home)
        elif kind in ("STATUSTEXT", "SYS_STATUS"):
            self.fence_watch.feed(msg)
        elif self._fence_job is not None and kind.startswith("MISSION_"):
            self._fence_job.feed(msg, wall_s)

    def poll(self, wall_s: float) -> list:
        """Messages of the fence transfer to send now."""
        return self._fence_job.poll(wall_s) if self._fence_job is not None else []

    def fence_estimates(self) -> tuple[tuple[str, float], ...]:
        """Named status figures: fence events so far, and 1 while the vehicle is capped."""
        if not (self.fence_verified or self.fence_watch.events):
            return ()
        return (("fence_events", float(len(self.fence_watch.events))),
                ("fence_capped", 1.0 if self.fence_watch.capped else 0.0))

    def _report_fence_events(self) -> None:
        for text in self.fence_watch.take():
            log.warning("sysid %d: FENCE: %s", self.link.cfg.sysid, text)
            self.link.statustext(SEV_WARNING, f"D2OC fence: {text}")

    # ------------------------------------------------------------------ inputs
    def operator(self, code: CommandCode) -> None:
        """Queue an operator command (handled at the next ``update``)."""
        self._operator.append(CommandCode(int(code)))

    @property
    def finished(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED, Phase.ABORTED)

    @property
    def home_up_m(self) -> float:
        """Height of home in the vehicle's local frame (m, up): the altitude reference. Without a
        HOME_POSITION the local origin is used, with one warning."""
        home = self.link.state.home_m
        if home is not None and math.isfinite(home[2]):
            return float(home[2])
        if not self._home_warned and self.phase not in (Phase.WAIT_VEHICLE, Phase.SETUP, Phase.DRY_RUN):
            self._home_warned = True
            log.warning("sysid %d: no HOME_POSITION from the vehicle: holding altitude above its local "
                        "origin instead of above home", self.link.cfg.sysid)
        return 0.0

    @property
    def alt_target_m(self) -> float:
        """Mission altitude in the vehicle's local frame (m, up): home + takeoff_alt_m."""
        return self.home_up_m + self.cfg.takeoff_alt_m

    @property
    def altitude_above_home_m(self) -> float:
        return self.link.state.altitude_m - self.home_up_m

    # ------------------------------------------------------------------ helpers
    @property
    def _t(self) -> float:
        return self.link.state.vehicle_time_s

    def _go(self, new: Phase, reason: str, wall_s: float, warn: bool = False) -> None:
        old = self.phase
        if new == old:
            return
        self.phase = new
        self.reason = reason
        self._entered_t = self._t
        self._entered_wall = wall_s
        if new in (Phase.PAUSED, Phase.HELD):
            self._armed_while_waiting = self.link.state.armed
        self._last_try_t = -math.inf
        self.transitions.append(Transition(self._t, wall_s, old.value, new.value, reason))
        (log.warning if warn else log.info)("sysid %d: %s -> %s (%s)", self.link.cfg.sysid,
                                            old.value, new.value, reason)
        self.link.statustext(SEV_WARNING if warn else SEV_INFO, f"D2OC {new.value}: {reason}")

    def _elapsed(self) -> float:
        return self._t - self._entered_t

    def _deadline_passed(self, wall_s: float) -> bool:
        """The pause deadline: pause_timeout_s of wall time since the phase began or since the
        last operator command, whichever is later (a command shows the operator is reachable)."""
        return wall_s - max(self._entered_wall, self._last_operator_wall) >= self.cfg.pause_timeout_s

    def _finish(self, reason: str, wall_s: float) -> None:
        """The end of a landing or hold: done, or aborted when an abort brought the vehicle home."""
        if self._abort_reason:
            self._go(Phase.ABORTED, f"{self._abort_reason} ({reason})", wall_s, warn=True)
        else:
            self._go(Phase.DONE, reason, wall_s)

    def _ended_while_waiting(self, wall_s: float) -> bool:
        """Paused / held: end when the vehicle is down and disarmed, or at the deadline."""
        st = self.link.state
        self._armed_while_waiting |= st.armed
        if self._armed_while_waiting and st.on_ground and not st.armed:
            self._go(Phase.ABORTED, f"vehicle landed and disarmed while {self.phase.value} "
                                    f"(mode {st.mode}): ending the run", wall_s, warn=True)
            return True
        if self._deadline_passed(wall_s):
            self._go(Phase.ABORTED, f"{self.phase.value} for {self.cfg.pause_timeout_s:.0f} s without an "
                                    "operator command: ending the run (the vehicle stays in "
                                    f"{st.mode})", wall_s, warn=True)
            return True
        return False

    def _due(self) -> bool:
        """True once per ``retry_s`` of vehicle time (first call in a phase: at once)."""
        if self._t - self._last_try_t >= self.cfg.retry_s:
            self._last_try_t = self._t
            return True
        return False

    def _set_mode(self, mode: str, wall_s: float) -> None:
        st = self.link.state
        self.link.command(MAV_CMD_DO_SET_MODE, st.stack.do_set_mode_params(mode), wall_s)

    def _in_mode(self, mode: str) -> bool:
        return self.link.state.mode == mode

    def _output(self) -> FlightOutput:
        p = self.phase
        stream = p in (Phase.PRESTREAM, Phase.ENTER_OFFBOARD, Phase.MISSION)
        return FlightOutput(p, stream, p in (Phase.MISSION, Phase.DRY_RUN))

    def _request_streams(self, wall_s: float) -> None:
        rates = dict(STREAM_RATES_HZ)
        rates.update(dict(self.cfg.sensor_streams_hz))
        for msg_id, hz in rates.items():
            if msg_id not in self.refused_streams:
                self._stream_cmds[msg_id] = self.link.request_interval(msg_id, hz, wall_s)
        self._streams_requested_wall = wall_s

    def _check_stream_acks(self) -> None:
        """A stream the vehicle refuses is logged once, naming it, and never asked for again."""
        for msg_id, c in list(self._stream_cmds.items()):
            if not c.done:
                continue
            del self._stream_cmds[msg_id]
            if c.accepted or c.result == -1:  # unanswered: asked again with the next round
                continue
            name = _result_name(c.result)
            self.refused_streams[msg_id] = name
            log.warning("sysid %d: vehicle %d refused stream %s (id %d): %s; not asking again",
                        self.link.cfg.sysid, self.link.cfg.sysid, stream_name(msg_id), msg_id, name)

    # ------------------------------------------------------------------ the machine
    def update(self, wall_s: float, mission_done: bool = False, sensor_ok: bool = True,
               arm_block: str | None = None) -> FlightOutput:
        """Advance the sequence; returns what the agent may do until the next call.

        ``sensor_ok``: gas readings arrived recently (the agent's watchdog); only used with
        ``require_sensor``. ``arm_block``: why the vehicle must not arm now (one line, e.g. its
        mission frame is missing or implausible), None when it may."""
        st = self.link.state
        self._sensor_ok = sensor_ok
        self._arm_block = arm_block
        if self._stream_cmds:
            self._check_stream_acks()
        if self.finished:
            self._operator.clear()
            return self._output()
        if self._operator:
            self._last_operator_wall = wall_s
        link_ok = self.link.link_ok(wall_s)
        if self.phase == Phase.LINK_LOST:
            self._operator_during_outage()
            if self._deadline_passed(wall_s):
                self._go(Phase.ABORTED, f"vehicle link lost for {self.cfg.pause_timeout_s:.0f} s: ending the run",
                         wall_s, warn=True)
            elif link_ok:
                prev = self._before_link_loss
                restarted = self._came_back_restarted()
                if restarted and prev in _RESUMABLE_AFTER_LINK:
                    self.vehicle_restarts += 1
                    self._setup_again = True
                    self._go(Phase.PAUSED, f"link back: waiting for RESUME ({restarted}; RESUME sets it up, "
                                           "arms and takes off again, then continues the mission)", wall_s, warn=True)
                elif prev in _RESUMABLE_AFTER_LINK:
                    self._go(Phase.PAUSED, "link back: waiting for RESUME", wall_s, warn=True)
                else:
                    self._go(prev, "link back", wall_s)
            return self._output()
        if self.phase not in (Phase.WAIT_VEHICLE, Phase.DRY_RUN) and not link_ok:
            self._before_link_loss = self.phase
            self._t_at_link_loss, self._armed_at_link_loss = self._t, st.armed
            self._go(Phase.LINK_LOST, "vehicle link lost: stop", wall_s, warn=True)
            return self._output()
        self._handle_operator(wall_s)
        if self.finished:
            return self._output()
        if self.cfg.require_sensor and not sensor_ok and self.phase in _SENSOR_GUARDED:
            self.end_action = "rtl"
            self._abort_reason = "gas readings stopped in flight (--require-sensor): returned home"
            self._go(Phase.END_ACTION, "no gas readings: returning home (--require-sensor)", wall_s, warn=True)
        handler = getattr(self, "_" + self.phase.value)
        handler(wall_s, mission_done)
        self._report_fence_events()
        return self._output()

    def _operator_during_outage(self) -> None:
        for code in self._operator:
            log.warning("sysid %d: operator %s ignored while the vehicle link is down",
                        self.link.cfg.sysid, code.name)
        self._operator.clear()

    def _handle_operator(self, wall_s: float) -> None:
        cmds, self._operator = self._operator, []
        for code in cmds:
            p = self.phase
            if code in (CommandCode.LAND, CommandCode.RTL, CommandCode.STOP_MISSION):
                action = {CommandCode.LAND: "land", CommandCode.RTL: "rtl",
                          CommandCode.STOP_MISSION: "hold"}[code]
                if p in _AIRBORNE_ACTIVE:
                    self.end_action = action
                    self._go(Phase.END_ACTION, f"operator {code.name}", wall_s)
                elif p in (Phase.WAIT_VEHICLE, Phase.SETUP, Phase.SET_GUIDED, Phase.ARMING,
                           Phase.DRY_RUN):
                    self._go(Phase.DONE, f"operator {code.name} before takeoff", wall_s)
                elif p == Phase.END_ACTION and action != "hold":
                    self.end_action = action
                    self._last_try_t = -math.inf
            elif code == CommandCode.HOLD:
                if p in (Phase.TAKEOFF, Phase.PRESTREAM, Phase.ENTER_OFFBOARD, Phase.MISSION, Phase.PAUSED):
                    self._set_mode(self.link.state.stack.hold_mode, wall_s)
                    self._go(Phase.HELD, "operator HOLD", wall_s)
            elif code == CommandCode.RESUME:
                if p in (Phase.PAUSED, Phase.HELD):
                    self._resume(wall_s)
            self._log_ignored(code, p)

    def _log_ignored(self, code: CommandCode, before: Phase) -> None:
        if self.phase == before:
            log.info("sysid %d: operator %s in phase %s: nothing to do", self.link.cfg.sysid,
                     code.name, before.value)

    def _came_back_restarted(self) -> str:
        """Why the vehicle that is back after a link loss looks restarted ('' if it does not)."""
        st = self.link.state
        if self._t + 1.0 < self._t_at_link_loss:
            return f"vehicle restarted: its clock went from {self._t_at_link_loss:.1f} to {self._t:.1f} s"
        if self._armed_at_link_loss and not st.armed and st.on_ground:
            return "vehicle back disarmed on the ground"
        return ""

    def _resume(self, wall_s: float) -> None:
        st = self.link.state
        if self._setup_again and not (st.armed and not st.on_ground):
            # a restarted vehicle knows nothing of this agent: streams and parameters again, then
            # arm and take off; the mission keeps its step count, map and samples
            self._setup_again = False
            self._go(Phase.SETUP, "operator RESUME (restarted vehicle: setup, arm, take off, then the mission)",
                     wall_s)
            self._request_streams(wall_s)
            self._start_setup(wall_s)
            return
        self._setup_again = False
        if st.armed and not st.on_ground:
            self._go(Phase.PRESTREAM, "operator RESUME", wall_s)
        elif st.stack.guided_before_arm:
            self._go(Phase.SET_GUIDED, "operator RESUME (on the ground)", wall_s)
        else:
            self._go(Phase.ARMING, "operator RESUME (on the ground)", wall_s)

    # --- phases -----------------------------------------------------------------------------
    def _wait_vehicle(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if st.heartbeat_seen and st.stack is None:
            self._go(Phase.FAILED, f"unsupported autopilot {st.autopilot}", wall_s, warn=True)
            return
        if not st.heartbeat_seen:
            return
        first = self._streams_requested_wall == -math.inf
        if first or (wall_s - self._streams_requested_wall >= self.cfg.stream_rerequest_wall_s
                     and not self.link.link_ok(wall_s)):
            self._request_streams(wall_s)
        if self.link.link_ok(wall_s) and st.vehicle_time_s >= 0 and st.gps_healthy is not False:
            if self.cfg.dry_run:
                self._go(Phase.DRY_RUN, "vehicle ready; dry run, not arming", wall_s)
            else:
                self._go(Phase.SETUP, f"{st.stack.name} vehicle ready", wall_s)
                self._start_setup(wall_s)

    def _start_setup(self, wall_s: float) -> None:
        st = self.link.state
        stack = st.stack
        if stack.takeoff_alt_param:
            self.link.set_param(stack.takeoff_alt_param, self.cfg.takeoff_alt_m, wall_s)
        self.link.read_param(stack.setpoint_timeout_param, wall_s)

    def _setup(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        stack = st.stack
        names = [stack.setpoint_timeout_param] + ([stack.takeoff_alt_param] if stack.takeoff_alt_param else [])
        if any(self.link.param_pending(n) for n in names):
            return
        self.setpoint_timeout_s = self.link.params.get(stack.setpoint_timeout_param,
                                                       stack.default_setpoint_timeout_s)
        if st.armed and not st.on_ground:
            self._go(Phase.PRESTREAM, "already airborne: joining the mission (no fence upload in flight)", wall_s)
        elif self.cfg.fence_vertices_e7 or self.cfg.fence_local_m:
            self._fence_stage, self._fence_tries, self._fence_job = "home", 0, None
            self._go(Phase.FENCE, "parameters read: uploading the geofence", wall_s)
        else:
            self._after_fence("parameters read", wall_s)

    def _after_fence(self, reason: str, wall_s: float) -> None:
        if self.link.state.stack.guided_before_arm:
            self._go(Phase.SET_GUIDED, reason, wall_s)
        else:
            self._go(Phase.ARMING, reason, wall_s)

    def _fence(self, wall_s: float, mission_done: bool) -> None:
        """home -> upload (+ readback, verify) -> [ArduPilot: read FENCE_TYPE] -> params -> on."""
        st = self.link.state
        stage = self._fence_stage
        if stage == "home":
            if self.cfg.fence_vertices_e7:
                self._start_fence_upload(list(self.cfg.fence_vertices_e7), wall_s)
            elif (home := self._home_geo) is not None:
                geo, home_xy = home
                self._start_fence_upload(local_polygon_to_e7(self.cfg.fence_local_m, geo, home_xy), wall_s)
            elif self._elapsed() > self.cfg.home_wait_s:
                self._go(Phase.FAILED, "no HOME_POSITION with lat/lon from the vehicle: cannot place the geofence "
                                       "(--no-fence flies without one, benches only)", wall_s, warn=True)
            elif self._due():
                self.link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, [float(mavlink.MAVLINK_MSG_ID_HOME_POSITION)], wall_s)
            return
        if stage == "upload":
            job = self._fence_job
            if job.state == "failed":
                final = "MAV_MISSION_UNSUPPORTED" in job.error or self._fence_tries >= self.cfg.fence_attempts
                if final:
                    self._go(Phase.FAILED, f"geofence upload failed: {job.error}", wall_s, warn=True)
                else:
                    log.warning("sysid %d: geofence attempt %d failed (%s): trying again", self.link.cfg.sysid,
                                self._fence_tries, job.error)
                    self._start_fence_upload(job.vertices, wall_s)
            elif job.state == "done":
                self._fence_stage = "read"
                for name, _ in fence_params(st.stack.name, self.cfg.fence_action, None):
                    self.link.read_param(name, wall_s)
            return
        if stage == "read":  # read the fence parameters first: set only those that differ
            names = [n for n, _ in fence_params(st.stack.name, self.cfg.fence_action, None)]
            if any(self.link.param_pending(n) for n in names):
                return
            failed = [n for n in names if self.link.param_failed(n)]
            if failed:
                self._go(Phase.FAILED, f"geofence: vehicle did not answer PARAM_REQUEST_READ {', '.join(failed)}",
                         wall_s, warn=True)
                return
            self._set_fence_params(self.link.params.get("FENCE_TYPE"), wall_s)
            return
        names = [n for n, _ in self._fence_param_list]
        if any(self.link.param_pending(n) for n in names):
            return
        failed = [n for n in names if self.link.param_failed(n)]
        if failed:
            self._go(Phase.FAILED, f"geofence: vehicle did not take {', '.join(failed)} "
                                   f"(PARAM_SET not read back)", wall_s, warn=True)
            return
        self.fence_verified = True
        settings = " ".join(f"{n}={v:g}" for n, v in self._fence_param_list)
        self._after_fence(f"geofence of {len(self._fence_job.vertices)} vertices uploaded, read back and "
                          f"enabled ({settings})", wall_s)

    def _start_fence_upload(self, vertices_e7: list[tuple[int, int]], wall_s: float) -> None:
        st = self.link.state
        self._fence_tries += 1
        self._fence_stage = "upload"
        self._fence_job = FenceUpload(self.cfg.fence_upload, self.link.cfg.sysid, st.autopilot_compid,
                                      vertices_e7, wall_s)
        if (home := self._home_geo) is not None:
            self.fence_watch.poly_local_m = e7_to_local_polygon(vertices_e7, *home)

    def _set_fence_params(self, fence_type_now: float | None, wall_s: float) -> None:
        self._fence_stage = "params"
        self._fence_param_list = fence_params(self.link.state.stack.name, self.cfg.fence_action, fence_type_now)
        for name, value in self._fence_param_list:
            if self.link.params.get(name) != value:
                self.link.set_param(name, value, wall_s, is_int=True)

    def _set_guided(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if self._in_mode(st.stack.offboard_mode):
            self._go(Phase.ARMING, "in GUIDED", wall_s)
        elif self._elapsed() > self.cfg.arm_timeout_s:
            self._go(Phase.FAILED, "vehicle refused GUIDED", wall_s, warn=True)
        elif self._due():
            self._set_mode(st.stack.offboard_mode, wall_s)

    def _arming(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if self.cfg.require_sensor and not self._sensor_ok and not st.armed:
            if self._elapsed() > self.cfg.sensor_wait_s:
                self._go(Phase.FAILED, f"no gas readings after {self.cfg.sensor_wait_s:.0f} s: not arming "
                                       "(--require-sensor)", wall_s, warn=True)
            elif not self._sensor_wait_logged:
                self._sensor_wait_logged = True
                log.warning("sysid %d: no gas readings yet: waiting up to %.0f s before arming (--require-sensor)",
                            self.link.cfg.sysid, self.cfg.sensor_wait_s)
            return
        if self._arm_block and not st.armed:
            if self._elapsed() > self.cfg.arm_block_wait_s:
                self._go(Phase.FAILED, f"not arming: {self._arm_block}", wall_s, warn=True)
            elif not self._arm_block_logged:
                self._arm_block_logged = True
                log.warning("sysid %d: not arming yet (waiting up to %.0f s): %s", self.link.cfg.sysid,
                            self.cfg.arm_block_wait_s, self._arm_block)
                self.link.statustext(SEV_WARNING, f"D2OC not arming: {self._arm_block}")
            return
        if st.armed:
            self._takeoff_attempts = 0
            self._go(Phase.TAKEOFF, "armed", wall_s)
            self._send_takeoff(wall_s)
        elif st.stack.guided_before_arm and not self._in_mode(st.stack.offboard_mode):
            self._go(Phase.SET_GUIDED, f"left GUIDED ({st.mode}) before arming", wall_s, warn=True)
        elif self._elapsed() > self.cfg.arm_timeout_s:
            self._go(Phase.FAILED, "arming refused until timeout", wall_s, warn=True)
        elif self._due():
            self.link.command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0, 0, 0, 0, 0, 0], wall_s)

    def _send_takeoff(self, wall_s: float) -> None:
        self._takeoff_attempts += 1
        self._last_try_t = self._t
        self.link.command(MAV_CMD_NAV_TAKEOFF, self.link.state.stack.takeoff_params(self.cfg.takeoff_alt_m),
                          wall_s)

    def _takeoff_target_m(self) -> float:
        st = self.link.state
        alt = self.cfg.takeoff_alt_m
        if st.stack.takeoff_alt_param:
            alt = min(alt, self.link.params.get(st.stack.takeoff_alt_param, alt))
        return alt

    def _takeoff(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if not st.armed:
            if self._takeoff_attempts >= 3:
                self._go(Phase.FAILED, "disarmed during takeoff three times", wall_s, warn=True)
            else:
                self._go(Phase.ARMING, "disarmed before takeoff", wall_s, warn=True)
            return
        alt = self.altitude_above_home_m
        if alt >= self._takeoff_target_m() - 0.5:
            self._go(Phase.PRESTREAM, f"at {alt:.1f} m above home", wall_s)
            return
        if alt > 1.0 and abs(st.vel_m_s[2]) < 0.1 and self._elapsed() > 5.0:
            # the vehicle's own takeoff ended lower (e.g. its takeoff parameter could not be set):
            # the altitude loop of the setpoints climbs the rest
            self._go(Phase.PRESTREAM, f"takeoff ended at {alt:.1f} m above home", wall_s)
            return
        if self._elapsed() > self.cfg.takeoff_timeout_s:
            self._go(Phase.FAILED, "takeoff did not reach altitude", wall_s, warn=True)
            return
        c = self.link.command_status(MAV_CMD_NAV_TAKEOFF)
        refused = c is not None and c.done and not c.accepted
        if refused and st.on_ground and self._due():
            self._send_takeoff(wall_s)

    def _prestream(self, wall_s: float, mission_done: bool) -> None:
        if self._elapsed() >= self.cfg.prestream_s:
            st = self.link.state
            if self._in_mode(st.stack.offboard_mode):
                self._go(Phase.MISSION, f"already in {st.stack.offboard_mode.upper()}", wall_s)
            else:
                self._go(Phase.ENTER_OFFBOARD, "setpoints streaming", wall_s)
                self._set_mode(st.stack.offboard_mode, wall_s)
                self._last_try_t = self._t

    def _enter_offboard(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if self._in_mode(st.stack.offboard_mode):
            self._go(Phase.MISSION, f"vehicle in {st.stack.offboard_mode.upper()}", wall_s)
        elif self._elapsed() > self.cfg.offboard_timeout_s:
            self._go(Phase.PAUSED, f"vehicle stays in {st.mode}", wall_s, warn=True)
        elif self._due():
            self._set_mode(st.stack.offboard_mode, wall_s)

    def _mission(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if not self._in_mode(st.stack.offboard_mode):
            self.mode_at_pause = st.mode
            self._go(Phase.PAUSED, f"vehicle left {st.stack.offboard_mode.upper()} ({st.mode})",
                     wall_s, warn=True)
        elif mission_done:
            self._go(Phase.END_ACTION, f"mission complete: {self.end_action}", wall_s)

    def _paused(self, wall_s: float, mission_done: bool) -> None:
        if self._ended_while_waiting(wall_s):
            return
        if mission_done:
            self._go(Phase.END_ACTION, f"mission complete: {self.end_action}", wall_s)

    def _held(self, wall_s: float, mission_done: bool) -> None:
        self._ended_while_waiting(wall_s)

    def _end_action(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        mode = st.stack.end_mode(self.end_action)
        if st.on_ground and not st.armed:
            self._finish("on the ground, disarmed", wall_s)
        elif self._in_mode(mode) or (self.end_action != "hold" and st.on_ground):
            if self.end_action == "hold":
                self._finish(f"holding ({mode})", wall_s)
            else:
                self._go(Phase.LANDING, f"vehicle in {mode.upper()}", wall_s)
        elif self._elapsed() > self.cfg.offboard_timeout_s * 2:
            self._go(Phase.FAILED, f"vehicle refused {mode.upper()}", wall_s, warn=True)
        elif self._due():
            self._set_mode(mode, wall_s)

    def _landing(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if st.on_ground:
            self._on_ground_since_t = self._t
            self._go(Phase.DISARMING, "landed", wall_s)
        elif self._elapsed() > self.cfg.land_timeout_s:
            self._go(Phase.FAILED, "landing did not end on the ground", wall_s, warn=True)

    def _disarming(self, wall_s: float, mission_done: bool) -> None:
        st = self.link.state
        if not st.armed:
            self._finish("disarmed", wall_s)
        elif self._elapsed() > self.cfg.disarm_wait_s and self._due():
            self.link.command(MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0, 0, 0, 0, 0, 0], wall_s)
        elif self._elapsed() > self.cfg.land_timeout_s:
            self._go(Phase.FAILED, "vehicle did not disarm", wall_s, warn=True)

    def _dry_run(self, wall_s: float, mission_done: bool) -> None:
        if mission_done:
            self._go(Phase.DONE, "dry run complete", wall_s)

    def _done(self, wall_s: float, mission_done: bool) -> None:
        pass

    def _failed(self, wall_s: float, mission_done: bool) -> None:
        pass

    def _aborted(self, wall_s: float, mission_done: bool) -> None:
        pass
