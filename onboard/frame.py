"""The agent's mission frame: its vehicle's local NED frame mapped into the mission ENU frame.

A real PX4 or ArduPilot reports LOCAL_POSITION_NED about its own EKF origin (where it first had
GPS), so five drones started from five spots have five local frames (DESIGN.md §5, "Frames on
real vehicles"). :class:`MissionFrame` is fed every MAVLink message of its vehicle (pure: no
socket, no clock) and keeps the vehicle's reference, GPS_GLOBAL_ORIGIN (which the agent can ask
for with MAV_CMD_REQUEST_MESSAGE 512, param1 = 49: :data:`REQUEST_ORIGIN`), plus HOME_POSITION,
GLOBAL_POSITION_INT and LOCAL_POSITION_NED as checks. From them it builds the transform
(``comms.geodesy.LocalFrameTransform``, with the flight stack's own local projection) and
:meth:`MissionFrame.check` says, before arming, whether the vehicle may fly this mission:

- its reference is there (an origin of 0°, 0° counts as missing);
- the local position converted to geodetic agrees with GLOBAL_POSITION_INT, and HOME_POSITION's
  local x, y, z agree with its latitude/longitude/altitude (within tolerances);
- its position is not implausibly far from the survey polygon.

Frames of the vectors here: "local" vectors are in the link's convention (``VehicleState``:
x east, y north, z up, about the EKF origin), "mission" vectors are mission ENU (x east,
y north, z up, about the mission origin). Samples, setpoints on the wire, exchanged sets and
status are in the mission frame; only the vehicle link speaks local.

Wired into the agent by ``onboard.framing.Framing`` (docs/ONBOARD.md "Mission frame"): it feeds
every accepted message to ``feed``, asks for the origin with MAV_CMD_REQUEST_MESSAGE until
``has_origin``, keeps the flight sequence from arming while ``check().problem`` is set, reads
horizontal positions/velocities through ``to_mission_position`` / ``to_mission_velocity``
(altitude stays in the vehicle's own frame) and sends setpoints through ``to_local_setpoint``.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from comms.geodesy import (ARDUPILOT_PROJECTION, PX4_PROJECTION, TANGENT_PLANE, Geodetic,
                           GeodesyError, LocalFrameTransform, LocalProjection, geodetic_to_enu)
from comms.missionfile import Mission
from comms.polygon import distance_to_polygon_m

from .errors import OnboardError

__all__ = ["MissionFrame", "FrameConfig", "FrameCheck", "MissionFrameError", "REQUEST_ORIGIN",
           "REQUEST_HOME", "projection_for_autopilot"]

log = logging.getLogger(__name__)

REQUEST_ORIGIN = [49.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
"""MAV_CMD_REQUEST_MESSAGE (512) params asking for GPS_GLOBAL_ORIGIN (id 49)."""
REQUEST_HOME = [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
"""MAV_CMD_REQUEST_MESSAGE (512) params asking for HOME_POSITION (id 242)."""
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
_NED_OF_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # its own inverse


class MissionFrameError(OnboardError, ValueError):
    """The vehicle's reference is missing or inconsistent, or the vehicle is implausibly far
    from the survey area: it must not arm for this mission. The message is one line."""


def projection_for_autopilot(autopilot: int) -> LocalProjection:
    """The local projection of a flight stack (HEARTBEAT autopilot id); exact ENU otherwise."""
    return {MAV_AUTOPILOT_PX4: PX4_PROJECTION, MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT_PROJECTION}.get(
        int(autopilot), TANGENT_PLANE)


@dataclass(frozen=True)
class FrameConfig:
    """What the agent knows about the mission frame and how strict the checks are."""

    sysid: int
    """System id of the vehicle (messages of other systems are ignored)."""
    mission_origin: Geodetic
    """The mission file's origin: the mission ENU frame is about this point."""
    area_m: tuple[tuple[float, float], ...]
    """Survey polygon in the mission frame (x east, y north) in metres, >= 3 vertices."""
    max_distance_from_area_m: float = 1000.0
    """Refuse a vehicle whose position is farther than this from the polygon (m)."""
    position_tolerance_m: float = 5.0
    """Largest horizontal disagreement between the local position (converted) and
    GLOBAL_POSITION_INT, and within HOME_POSITION (m)."""
    altitude_tolerance_m: float = 5.0
    """Largest vertical disagreement for the same checks (m)."""
    max_time_skew_s: float = 0.5
    """LOCAL_POSITION_NED and GLOBAL_POSITION_INT are compared only if their time_boot_ms are
    at most this far apart (the gap is bridged with the local velocity)."""
    projection: LocalProjection | None = None
    """The vehicle's local projection; None: chosen from the HEARTBEAT autopilot id."""

    @classmethod
    def from_mission(cls, mission: Mission, sysid: int, **checks) -> "FrameConfig":
        """The frame of vehicle ``sysid`` for a loaded mission file (``checks``: the tolerances)."""
        return cls(sysid=sysid, mission_origin=mission.origin, area_m=mission.area.vertices_m, **checks)

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise MissionFrameError(f"frame: sysid must be in 1..255, got {self.sysid}")
        if len(self.area_m) < 3:
            raise MissionFrameError(f"frame: the survey polygon needs >= 3 vertices, got {len(self.area_m)}")
        for name in ("max_distance_from_area_m", "position_tolerance_m", "altitude_tolerance_m",
                     "max_time_skew_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise MissionFrameError(f"frame: {name} must be a positive number, got {v!r}")


@dataclass(frozen=True)
class FrameCheck:
    """The verdict of :meth:`MissionFrame.check`: fly when ``ok``."""

    ok: bool
    """Every check passed."""
    problem: str | None
    """One line saying why not (None when ok)."""
    waiting_for: tuple[str, ...] = ()
    """Messages not received yet, or not yet simultaneous: the check is incomplete rather than
    failed, so a caller may keep requesting them until its own deadline."""
    ekf_origin_mission_m: tuple[float, float, float] | None = None
    """Where the vehicle's EKF origin lies in the mission frame (x, y, z m)."""
    position_mission_m: tuple[float, float, float] | None = None
    """The vehicle's position in the mission frame."""
    global_error_m: float | None = None
    """Horizontal disagreement between the local position and GLOBAL_POSITION_INT (m)."""
    home_error_m: float | None = None
    """Horizontal disagreement inside HOME_POSITION (m); None when not checked."""
    distance_to_area_m: float | None = None
    """Signed distance from the polygon boundary (negative inside) in metres."""


@dataclass
class _Latest:
    origin: Any = None
    home: Any = None
    global_pos: Any = None
    local_pos: Any = None
    autopilot: int | None = None
    counts: dict = field(default_factory=lambda: {"origins": 0, "origin_changes": 0, "bad": 0})


class MissionFrame:
    """One vehicle's local frame <-> the mission frame. Feed it messages; ask ``check()``."""

    def __init__(self, cfg: FrameConfig):
        self.cfg = cfg
        self._area = np.asarray(cfg.area_m, dtype=float)
        self._seen = _Latest()
        self.transform: LocalFrameTransform | None = None
        """The current transform (None until GPS_GLOBAL_ORIGIN and the stack are known)."""

    # ------------------------------------------------------------------ input
    def feed(self, msg) -> None:
        """Keep what matters from one received message (never raises on odd content)."""
        if msg.get_srcSystem() != self.cfg.sysid:
            return
        kind = msg.get_type()
        s = self._seen
        try:
            if kind == "HEARTBEAT":
                if msg.autopilot != 8 and msg.type not in (6, 18, 26, 27, 30):  # the autopilot itself
                    if s.autopilot != int(msg.autopilot):
                        s.autopilot = int(msg.autopilot)
                        self._rebuild()
            elif kind == "GPS_GLOBAL_ORIGIN":
                self._on_origin(msg)
            elif kind == "HOME_POSITION":
                s.home = msg
            elif kind == "GLOBAL_POSITION_INT":
                s.global_pos = msg
            elif kind == "LOCAL_POSITION_NED":
                s.local_pos = msg
        except (GeodesyError, TypeError, ValueError, AttributeError) as exc:
            s.counts["bad"] += 1
            log.warning("sysid %d: ignoring %s: %s", self.cfg.sysid, kind, exc)

    def _on_origin(self, msg) -> None:
        s = self._seen
        if msg.latitude == 0 and msg.longitude == 0:
            return  # "not set" as some stacks send it
        g = Geodetic.from_mavlink_int(msg.latitude, msg.longitude, msg.altitude)
        old = s.origin
        s.origin = g
        s.counts["origins"] += 1
        if old is not None and old != g:
            s.counts["origin_changes"] += 1
            s.local_pos = s.global_pos = s.home = None  # relative to the old origin: wait for fresh ones
            log.warning("sysid %d: EKF origin moved from (%.7f, %.7f, %.2f) to (%.7f, %.7f, %.2f): "
                        "local positions are re-referenced", self.cfg.sysid, old.lat_deg, old.lon_deg,
                        old.alt_m, g.lat_deg, g.lon_deg, g.alt_m)
        if old != g:
            self._rebuild()

    def _rebuild(self) -> None:
        s = self._seen
        if s.origin is None or (s.autopilot is None and self.cfg.projection is None):
            return
        proj = self.cfg.projection or projection_for_autopilot(s.autopilot)
        self.transform = LocalFrameTransform(self.cfg.mission_origin, s.origin, proj)
        off = self.transform.position_to_mission([0.0, 0.0, 0.0])
        log.info("sysid %d: EKF origin (%.7f, %.7f, %.2f m) is at x %.2f y %.2f z %.2f m of the "
                 "mission frame (%s projection)", self.cfg.sysid, s.origin.lat_deg, s.origin.lon_deg,
                 s.origin.alt_m, *off, proj.kind)

    @property
    def has_origin(self) -> bool:
        return self._seen.origin is not None

    @property
    def ekf_origin(self) -> Geodetic | None:
        return self._seen.origin

    @property
    def counters(self) -> dict:
        return dict(self._seen.counts)

    # ------------------------------------------------------------------ conversions
    def _t(self) -> LocalFrameTransform:
        if self.transform is None:
            raise MissionFrameError(f"sysid {self.cfg.sysid}: no mission frame yet "
                                    "(no GPS_GLOBAL_ORIGIN or no HEARTBEAT from the vehicle)")
        return self.transform

    def to_mission_position(self, local_enu_m) -> np.ndarray:
        """Mission ENU position (3,) of a local position in the link's x east/y north/z up."""
        return self._t().position_to_mission(_NED_OF_ENU @ np.asarray(local_enu_m, dtype=float))

    def to_local_position(self, mission_m) -> np.ndarray:
        """Local (x east, y north, z up about the EKF origin) of a mission ENU position (3,)."""
        return _NED_OF_ENU @ self._t().position_to_vehicle(mission_m)

    def to_mission_velocity(self, local_enu_m_s, at_local_enu_m=None) -> np.ndarray:
        """Mission ENU velocity (3,) of a local velocity measured at local position ``at``."""
        at = None if at_local_enu_m is None else _NED_OF_ENU @ np.asarray(at_local_enu_m, dtype=float)
        return self._t().velocity_to_mission(_NED_OF_ENU @ np.asarray(local_enu_m_s, dtype=float), at)

    def to_local_velocity(self, mission_m_s, at_local_enu_m=None) -> np.ndarray:
        """Local velocity (x east, y north, z up) (3,) of a mission-frame velocity setpoint."""
        at = None if at_local_enu_m is None else _NED_OF_ENU @ np.asarray(at_local_enu_m, dtype=float)
        return _NED_OF_ENU @ self._t().velocity_to_vehicle(np.asarray(mission_m_s, dtype=float), at)

    def to_local_setpoint(self, mission_xy_m_s, up_local_m_s: float, at_local_enu_m=None) -> np.ndarray:
        """Local velocity (x east, y north, z up) (3,) whose horizontal part in the mission frame
        is ``mission_xy_m_s`` and whose vertical part in the vehicle's own frame is
        ``up_local_m_s``: D²OC commands the horizontal motion in the mission frame while the
        altitude loop holds height in the vehicle's frame (above its home / EKF origin, not
        above the mission origin, whose ground may lie metres higher or lower). Exact."""
        at = None if at_local_enu_m is None else _NED_OF_ENU @ np.asarray(at_local_enu_m, dtype=float)
        a = self._t().rotation_ned_to_mission(at) @ _NED_OF_ENU  # local ENU -> mission ENU
        vxy = np.asarray(mission_xy_m_s, dtype=float).reshape(2)
        ab = np.linalg.solve(a[:2, :2], vxy - a[:2, 2] * float(up_local_m_s))
        return np.array([ab[0], ab[1], float(up_local_m_s)])

    # ------------------------------------------------------------------ checks
    def check(self) -> FrameCheck:
        """May this vehicle fly the mission? Waiting, refused (``problem``) or ok."""
        s, cfg, sid = self._seen, self.cfg, self.cfg.sysid
        need = [("GPS_GLOBAL_ORIGIN", s.origin), ("LOCAL_POSITION_NED", s.local_pos),
                ("GLOBAL_POSITION_INT", s.global_pos)]
        if cfg.projection is None:
            need.insert(0, ("HEARTBEAT", s.autopilot))
        waiting = tuple(name for name, m in need if m is None)
        if waiting:
            what = ("its reference GPS_GLOBAL_ORIGIN (MAV_CMD_REQUEST_MESSAGE 49 unanswered)"
                    if "GPS_GLOBAL_ORIGIN" in waiting else " and ".join(waiting))
            return FrameCheck(False, f"sysid {sid}: no mission frame: the vehicle has not sent {what}",
                              waiting_for=waiting)
        t = self._t()
        origin_m = tuple(float(v) for v in t.position_to_mission([0.0, 0.0, 0.0]))
        lp, gp = s.local_pos, s.global_pos
        skew_s = (gp.time_boot_ms - lp.time_boot_ms) / 1000.0
        if abs(skew_s) > cfg.max_time_skew_s:
            return FrameCheck(False, f"sysid {sid}: LOCAL_POSITION_NED and GLOBAL_POSITION_INT are "
                                     f"{abs(skew_s):.2f} s apart (limit {cfg.max_time_skew_s:g} s)",
                              waiting_for=("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
                              ekf_origin_mission_m=origin_m)
        ned = np.array([lp.x, lp.y, lp.z], float) + skew_s * np.array([lp.vx, lp.vy, lp.vz], float)
        pos = t.position_to_mission(ned)
        g = Geodetic.from_mavlink_int(gp.lat, gp.lon, gp.alt)
        gpos = geodetic_to_enu(g.lat_deg, g.lon_deg, g.alt_m, cfg.mission_origin)
        err_h = float(np.hypot(*(pos[:2] - gpos[:2])))
        err_v = float(abs(pos[2] - gpos[2]))
        dist = float(distance_to_polygon_m(self._area, pos[:2])[0])
        pos_t = tuple(float(v) for v in pos)
        common = dict(ekf_origin_mission_m=origin_m, position_mission_m=pos_t, global_error_m=err_h,
                      distance_to_area_m=dist)
        if err_h > cfg.position_tolerance_m or err_v > cfg.altitude_tolerance_m:
            return FrameCheck(False, f"sysid {sid}: local position and GLOBAL_POSITION_INT disagree by "
                                     f"{err_h:.1f} m horizontally, {err_v:.1f} m vertically (limits "
                                     f"{cfg.position_tolerance_m:g} / {cfg.altitude_tolerance_m:g} m): "
                                     "the EKF origin does not match the vehicle's own geodetic position",
                              **common)
        home_err = None
        if s.home is not None:
            h = s.home
            if (h.x, h.y, h.z) != (0.0, 0.0, 0.0):  # all zero: the stack did not fill them in
                hp = t.position_to_mission([h.x, h.y, h.z])
                hg = Geodetic.from_mavlink_int(h.latitude, h.longitude, h.altitude)
                hgp = geodetic_to_enu(hg.lat_deg, hg.lon_deg, hg.alt_m, cfg.mission_origin)
                home_err = float(np.hypot(*(hp[:2] - hgp[:2])))
                if home_err > cfg.position_tolerance_m or abs(hp[2] - hgp[2]) > cfg.altitude_tolerance_m:
                    return FrameCheck(False, f"sysid {sid}: HOME_POSITION's local x, y, z and its latitude/"
                                             f"longitude disagree by {home_err:.1f} m (limit "
                                             f"{cfg.position_tolerance_m:g} m)", home_error_m=home_err, **common)
        common["home_error_m"] = home_err
        if dist > cfg.max_distance_from_area_m:
            return FrameCheck(False, f"sysid {sid}: the vehicle is {dist:.0f} m from the survey area "
                                     f"(limit {cfg.max_distance_from_area_m:g} m): wrong mission file, "
                                     f"wrong vehicle or a bad GPS fix", **common)
        return FrameCheck(True, None, **common)

    def require(self) -> FrameCheck:
        """:meth:`check`, raising :class:`MissionFrameError` with its one line unless ok."""
        c = self.check()
        if not c.ok:
            raise MissionFrameError(c.problem)
        return c
