"""The agent's mission frame, wired: one object the agent asks for positions, setpoints and the
arming gate, whether or not a mission origin is known.

With a mission origin (``--mission-origin LAT,LON,ALT`` or the mission file's origin, see
:func:`frame_settings_from_mission`) every vehicle message goes into a :class:`MissionFrame`
(``onboard.frame``); the agent asks for GPS_GLOBAL_ORIGIN (MAV_CMD_REQUEST_MESSAGE 49) and
HOME_POSITION (242) until it has them, does not arm while ``MissionFrame.check()`` names a
problem, reads positions and velocities in the mission frame (x east, y north about the mission
origin; z stays the vehicle's own, the altitude loop holds height above its home) and turns its
mission-frame setpoints back into the vehicle's local frame.

Without one the vehicle's local frame is the mission frame, as before, with one WARNING: maps of
several vehicles are only consistent when they all share one EKF origin.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from comms.geodesy import Geodetic, GeodesyError
from comms.missionfile import Mission

from .errors import AgentConfigError
from .frame import REQUEST_HOME, REQUEST_ORIGIN, FrameCheck, FrameConfig, MissionFrame
from .link import VehicleLink

__all__ = ["FrameSettings", "Framing", "frame_settings", "frame_settings_from_mission", "parse_mission_origin",
           "MAV_CMD_REQUEST_MESSAGE"]

log = logging.getLogger(__name__)

MAV_CMD_REQUEST_MESSAGE = 512
LOCAL_FRAME_WARNING = ("no mission origin (--mission-origin or a mission file): the vehicle's local "
                       "frame is the mission frame; the team's maps are only consistent if every "
                       "vehicle shares one EKF origin")


@dataclass(frozen=True)
class FrameSettings:
    """Where the mission frame is and how strict its checks are (part of ``AgentConfig``)."""

    origin: Geodetic
    """The mission origin: the mission ENU frame (x east, y north, z up) is about this point."""
    area_m: tuple[tuple[float, float], ...] | None = None
    """Survey polygon in the mission frame (m); None: the agent's ``domain_m`` box."""
    max_distance_from_area_m: float = 1000.0
    """Refuse to arm a vehicle farther than this from the area (m)."""
    position_tolerance_m: float = 5.0
    """Largest disagreement between the local position (converted) and GLOBAL_POSITION_INT (m)."""
    request_period_s: float = 1.0
    """Ask for GPS_GLOBAL_ORIGIN / HOME_POSITION this often (wall s) until they arrive."""

    def __post_init__(self) -> None:
        if not isinstance(self.origin, Geodetic):
            raise AgentConfigError(f"mission origin must be a Geodetic, got {self.origin!r}")
        for name in ("max_distance_from_area_m", "position_tolerance_m", "request_period_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise AgentConfigError(f"frame setting {name} must be a positive number, got {v!r}")
        if self.area_m is not None and len(self.area_m) < 3:
            raise AgentConfigError(f"mission area needs >= 3 vertices, got {len(self.area_m)}")


def parse_mission_origin(text: str) -> Geodetic:
    """``LAT,LON,ALT`` (degrees, degrees, metres AMSL) -> Geodetic; one-line AgentConfigError."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise AgentConfigError(f"--mission-origin wants LAT,LON,ALT (degrees, degrees, m AMSL), got {text!r}")
    try:
        return Geodetic(*(float(p) for p in parts))
    except ValueError as exc:  # GeodesyError is a ValueError too
        raise AgentConfigError(f"--mission-origin {text!r}: {exc}") from None


def frame_settings_from_mission(mission: Mission, origin: Geodetic | None = None) -> FrameSettings:
    """The frame settings of a loaded mission file (``comms.missionfile.Mission``): its origin
    (or ``origin``, e.g. a ``--mission-origin`` override) and its survey polygon."""
    o = origin if origin is not None else mission.origin
    area = mission.area.vertices_m
    if origin is not None and origin != mission.origin:
        # the polygon is stored about the file's origin: re-express it about the override
        from comms.geodesy import enu_to_geodetic, geodetic_to_enu
        pts = np.array([[x, y, 0.0] for x, y in area], dtype=float)
        lat, lon, alt = enu_to_geodetic(pts, mission.origin)
        enu = geodetic_to_enu(lat, lon, alt, o)
        area = tuple((float(e), float(n)) for e, n, _ in enu)
    return FrameSettings(origin=o, area_m=tuple((float(x), float(y)) for x, y in area))


def frame_settings(mission: Mission | None, origin_flag: str | None) -> FrameSettings | None:
    """The agent's frame settings from a mission file and/or ``--mission-origin`` (the flag wins
    over the file's origin); None when neither gives an origin (the vehicle's local frame)."""
    origin = parse_mission_origin(origin_flag) if origin_flag is not None else None
    if mission is not None:
        return frame_settings_from_mission(mission, origin)
    return None if origin is None else FrameSettings(origin=origin)


def _box(domain_m) -> tuple[tuple[float, float], ...]:
    x0, x1, y0, y1 = (float(v) for v in domain_m)
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


class Framing:
    """One vehicle's positions, velocities and setpoints in the mission frame, and its arming gate."""

    def __init__(self, settings: FrameSettings | None, sysid: int, domain_m, link: VehicleLink):
        self.settings = settings
        self.sysid = sysid
        self.link = link
        self.frame: MissionFrame | None = None
        self._next_request_s = -math.inf
        self._period_s = settings.request_period_s if settings else 1.0
        self._requests: dict[str, object] = {}
        self._now_s = 0.0
        self._checked_s = -math.inf
        self._block: str | None = None
        self._refusal_logged: set[str] = set()
        self._last_check: FrameCheck | None = None
        self._ok_logged = False
        self.counters = {"origin_requests": 0, "home_requests": 0, "conversion_errors": 0}
        if settings is None:
            log.warning("agent %d: %s", sysid, LOCAL_FRAME_WARNING)
            return
        area = settings.area_m if settings.area_m is not None else _box(domain_m)
        self.frame = MissionFrame(FrameConfig(
            sysid=sysid, mission_origin=settings.origin, area_m=area,
            max_distance_from_area_m=settings.max_distance_from_area_m,
            position_tolerance_m=settings.position_tolerance_m))
        link.listeners.append(self.frame.feed)
        log.info("agent %d: mission frame about (%.7f, %.7f, %.2f m AMSL); waiting for the vehicle's "
                 "GPS_GLOBAL_ORIGIN", sysid, settings.origin.lat_deg, settings.origin.lon_deg,
                 settings.origin.alt_m)

    @property
    def active(self) -> bool:
        """A mission origin is set: positions and setpoints are converted."""
        return self.frame is not None

    # ------------------------------------------------------------------ per tick
    def poll(self, now_s: float) -> None:
        """Ask for the vehicle's reference until it has arrived (wall clock, never blocks)."""
        self._now_s = now_s
        f = self.frame
        if f is None or not self.link.state.heartbeat_seen or now_s < self._next_request_s:
            return
        need_origin = not f.has_origin
        need_home = self.link.state.home_m is None
        if not (need_origin or need_home):
            return
        self._log_refusals()
        self._next_request_s = now_s + self._period_s
        self._period_s = min(2.0 * self._period_s, 8.0)  # back off: 1, 2, 4, 8, 8 ... s
        if need_origin:
            self.counters["origin_requests"] += 1
            self._requests["GPS_GLOBAL_ORIGIN"] = self.link.command(MAV_CMD_REQUEST_MESSAGE, REQUEST_ORIGIN, now_s)
        if need_home:
            self.counters["home_requests"] += 1
            self._requests["HOME_POSITION"] = self.link.command(MAV_CMD_REQUEST_MESSAGE, REQUEST_HOME, now_s)

    def _log_refusals(self) -> None:
        """A refused request is logged once, naming the message (it is still asked again)."""
        for name, c in self._requests.items():
            if c.done and not c.accepted and name not in self._refusal_logged:
                self._refusal_logged.add(name)
                what = "no answer" if c.result == -1 else f"MAV_RESULT {c.result}"
                log.warning("agent %d: vehicle did not give %s on MAV_CMD_REQUEST_MESSAGE (%s); asking "
                            "again every %.0f s at most", self.sysid, name, what, 8.0)

    def arm_block(self) -> str | None:
        """Why the vehicle must not arm now (one line), or None. The check runs at most every
        0.1 s of wall time (as given to ``poll``), every 1 s once the vehicle is armed."""
        if self.frame is None:
            return None
        period = 1.0 if self.link.state.armed else 0.1
        if self._now_s - self._checked_s < period:
            return self._block
        self._checked_s = self._now_s
        self._block = self._check()
        return self._block

    def _check(self) -> str | None:
        c = self.frame.check()
        if (not c.ok and self._last_check is not None and self._last_check.ok and self.frame.has_origin
                and set(c.waiting_for) <= {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"} and c.waiting_for):
            return None  # only the two position messages out of step for now: the last verdict holds
        self._last_check = c
        if c.ok and not self._ok_logged:
            self._ok_logged = True
            o, p = c.ekf_origin_mission_m, c.position_mission_m
            log.info("agent %d: mission frame ok: EKF origin at x %.2f y %.2f m, vehicle at x %.2f "
                     "y %.2f m of the mission frame (%.1f m %s the area; GLOBAL_POSITION_INT agrees "
                     "to %.2f m)", self.sysid, o[0], o[1], p[0], p[1], abs(c.distance_to_area_m),
                     "inside" if c.distance_to_area_m <= 0 else "outside", c.global_error_m)
        return c.problem

    # ------------------------------------------------------------------ conversions
    def _ready(self) -> bool:
        return self.frame is not None and self.frame.transform is not None

    def position(self, pos_local_m: np.ndarray) -> np.ndarray:
        """Mission-frame x, y and the vehicle's own z of a local position (x east, y north, z up).
        Before the frame is known: NaN x, y (nothing is placed or merged in a wrong frame)."""
        if self.frame is None:
            return np.array(pos_local_m, dtype=float)
        if not self._ready():
            return np.array([math.nan, math.nan, float(pos_local_m[2])])
        try:
            m = self.frame.to_mission_position(pos_local_m)
        except (GeodesyError, ValueError):
            self.counters["conversion_errors"] += 1
            return np.array([math.nan, math.nan, float(pos_local_m[2])])
        return np.array([m[0], m[1], float(pos_local_m[2])])

    def velocity(self, vel_local_m_s: np.ndarray, pos_local_m: np.ndarray) -> np.ndarray:
        """Mission-frame horizontal velocity and the vehicle's own vertical rate."""
        if self.frame is None or not self._ready():
            return np.array(vel_local_m_s, dtype=float)
        v = self.frame.to_mission_velocity(vel_local_m_s, pos_local_m)
        return np.array([v[0], v[1], float(vel_local_m_s[2])])

    def setpoint(self, vel_mission_m_s: np.ndarray, pos_local_m: np.ndarray) -> np.ndarray:
        """Local velocity setpoint of a mission-frame horizontal command and a local climb rate."""
        v = np.asarray(vel_mission_m_s, dtype=float)
        if self.frame is None or not self._ready():
            return v
        return self.frame.to_local_setpoint(v[:2], float(v[2]), pos_local_m)

    # ------------------------------------------------------------------ records
    def status_estimates(self) -> tuple[tuple[str, float], ...]:
        """Figures for the status message: frame_ok, and where the EKF origin is (mission m)."""
        if self.frame is None:
            return ()
        c = self._last_check
        out: tuple[tuple[str, float], ...] = (("frame_ok", 1.0 if c is not None and c.ok else 0.0),)
        if c is not None and c.ekf_origin_mission_m is not None:
            out += (("ekf_origin_x_m", float(c.ekf_origin_mission_m[0])),
                    ("ekf_origin_y_m", float(c.ekf_origin_mission_m[1])))
        return out

    def summary(self) -> dict:
        """The run folder's record of the frame."""
        if self.frame is None:
            return {"mode": "vehicle_local", "warning": LOCAL_FRAME_WARNING}
        c = self._last_check
        o = self.settings.origin
        e = self.frame.ekf_origin
        return {"mode": "mission", "mission_origin": [o.lat_deg, o.lon_deg, o.alt_m],
                "ekf_origin": None if e is None else [e.lat_deg, e.lon_deg, e.alt_m],
                "ekf_origin_mission_m": None if c is None else c.ekf_origin_mission_m,
                "last_check": None if c is None else {"ok": c.ok, "problem": c.problem},
                "counters": dict(self.counters, **self.frame.counters)}
