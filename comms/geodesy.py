"""WGS84 geodesy for the mission frame: geodetic <-> ECEF <-> local ENU, and vehicle frames.

Pure numpy, no I/O. Conventions (DESIGN.md §5, §7):

- geodetic: latitude / longitude in degrees (WGS84), altitude in metres above the ellipsoid
  *or* AMSL; the functions here do not care which, as long as one mission uses one datum for
  every altitude (MAVLink's GPS_GLOBAL_ORIGIN, HOME_POSITION and GLOBAL_POSITION_INT all report
  AMSL, and so does the mission file). Over a survey area the geoid height is constant to
  centimetres, so a common AMSL datum gives the same local geometry as ellipsoidal heights.
- the mission frame: ENU about a geodetic origin (x east, y north, z up, metres), exact on the
  ellipsoid (no flat-earth approximation).
- a vehicle's local frame: NED about its EKF origin (GPS_GLOBAL_ORIGIN). How the autopilot maps
  its local north/east to latitude/longitude is a property of the flight stack, kept as data
  (:class:`LocalProjection`): PX4 uses an azimuthal equidistant projection on a 6371 km sphere,
  ArduPilot a scaled flat earth (1e-7 deg = 0.011131884502145034 m, longitude scaled by the
  cosine of the latitude), and :data:`TANGENT_PLANE` is the exact ellipsoidal NED. Within 1 km
  of the EKF origin they differ by < 0.6 % of the distance horizontally; the vertical is the
  altitude difference for the two autopilots and the tangent-plane "down" for the exact model.

:class:`LocalFrameTransform` maps positions and velocities between a vehicle's local NED frame
and the mission ENU frame, both ways.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["WGS84_A_M", "WGS84_F", "WGS84_E2", "GeodesyError", "Geodetic", "geodetic_to_ecef",
           "ecef_to_geodetic", "ecef_to_enu_rotation", "geodetic_to_enu", "enu_to_geodetic",
           "ecef_to_enu", "enu_to_ecef", "LocalProjection", "TANGENT_PLANE", "PX4_PROJECTION",
           "ARDUPILOT_PROJECTION", "LocalFrameTransform", "horizontal_distance_m"]

WGS84_A_M = 6378137.0
"""WGS84 semi-major axis (m)."""
WGS84_F = 1.0 / 298.257223563
"""WGS84 flattening."""
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared."""
_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared

PX4_EARTH_RADIUS_M = 6371000.0
"""PX4's CONSTANTS_RADIUS_OF_EARTH (its map projection is on this sphere)."""
ARDUPILOT_LATLON_TO_M = 0.011131884502145034
"""ArduPilot's LOCATION_SCALING_FACTOR: metres per 1e-7 degree (sphere of 6378100 m)."""


class GeodesyError(ConfigError):
    """A geodetic value is out of its domain (latitude beyond ±90°, non-finite, ...)."""


@dataclass(frozen=True)
class Geodetic:
    """One geodetic point (WGS84)."""

    lat_deg: float
    """Latitude in degrees, -90..90."""
    lon_deg: float
    """Longitude in degrees, -180..180."""
    alt_m: float = 0.0
    """Altitude in metres (AMSL throughout this project, see the module docstring)."""

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GeodesyError(f"{name} must be a finite number, got {v!r}")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise GeodesyError(f"lat_deg must be in -90..90, got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise GeodesyError(f"lon_deg must be in -180..180, got {self.lon_deg}")
        if not -1.0e4 <= self.alt_m <= 1.0e5:
            raise GeodesyError(f"alt_m must be in -10000..100000 m, got {self.alt_m}")

    @classmethod
    def from_mavlink_int(cls, lat_e7: int, lon_e7: int, alt_mm: int) -> "Geodetic":
        """From MAVLink integers (GPS_GLOBAL_ORIGIN, HOME_POSITION, GLOBAL_POSITION_INT):
        degrees × 1e7 and millimetres."""
        return cls(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)

    def ecef_m(self) -> np.ndarray:
        return geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_m)


# ---------------------------------------------------------------------- ellipsoid
def geodetic_to_ecef(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """ECEF (x, y, z) metres of geodetic points; broadcasts, result has a trailing axis of 3."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    h = np.asarray(alt_m, dtype=float)
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)  # prime-vertical radius of curvature
    return np.stack([(n + h) * cl * np.cos(lon), (n + h) * cl * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + h) * sl], axis=-1)


def ecef_to_geodetic(ecef_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, alt_m) of ECEF points (..., 3).

    Bowring's formula from the parametric latitude, iterated three times: the round-trip error
    is < 1e-8 m for altitudes -500 m .. 50 km at every latitude (tests/comms/test_geodesy.py).
    """
    p = np.asarray(ecef_m, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    lon = np.arctan2(y, x)
    r = np.hypot(x, y)
    beta = np.arctan2(z * WGS84_A_M, r * WGS84_B_M)  # parametric latitude, first guess
    lat = np.arctan2(z + _EP2 * WGS84_B_M * np.sin(beta) ** 3, r - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3)
    for _ in range(3):
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
        lat = np.arctan2(z + _EP2 * WGS84_B_M * np.sin(beta) ** 3,
                         r - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3)
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    # numerically stable height at every latitude (poles included)
    h = r * cl + z * sl - WGS84_A_M * WGS84_A_M / n
    return np.degrees(lat), np.degrees(lon), h


def ecef_to_enu_rotation(lat_deg: float, lon_deg: float) -> np.ndarray:
    """3×3 rotation taking ECEF vectors into the ENU axes at (lat, lon) (rows: east, north, up)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-so, co, 0.0],
                     [-sl * co, -sl * so, cl],
                     [cl * co, cl * so, sl]])


def ecef_to_enu(ecef_m, origin: Geodetic) -> np.ndarray:
    """ENU (x east, y north, z up) metres about ``origin`` of ECEF points (..., 3)."""
    d = np.asarray(ecef_m, dtype=float) - origin.ecef_m()
    return d @ ecef_to_enu_rotation(origin.lat_deg, origin.lon_deg).T


def enu_to_ecef(enu_m, origin: Geodetic) -> np.ndarray:
    """ECEF points of ENU points (..., 3) about ``origin``."""
    return np.asarray(enu_m, dtype=float) @ ecef_to_enu_rotation(origin.lat_deg, origin.lon_deg) + origin.ecef_m()


def geodetic_to_enu(lat_deg, lon_deg, alt_m, origin: Geodetic) -> np.ndarray:
    """ENU metres about ``origin`` of geodetic points (broadcast; trailing axis of 3)."""
    return ecef_to_enu(geodetic_to_ecef(lat_deg, lon_deg, alt_m), origin)


def enu_to_geodetic(enu_m, origin: Geodetic) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, alt_m) of ENU points (..., 3) about ``origin``."""
    return ecef_to_geodetic(enu_to_ecef(enu_m, origin))


def horizontal_distance_m(a: Geodetic, b: Geodetic) -> float:
    """Horizontal distance between two points: the east/north norm of b in a's ENU frame."""
    e, n, _ = geodetic_to_enu(b.lat_deg, b.lon_deg, b.alt_m, a)
    return float(math.hypot(e, n))


# ---------------------------------------------------------------------- vehicle local frames
@dataclass(frozen=True)
class LocalProjection:
    """How a flight stack maps its local NED metres about its EKF origin to geodetic and back.

    ``kind``: ``"tangent"`` (exact ellipsoidal NED), ``"px4"`` (PX4 MapProjection: azimuthal
    equidistant on a 6371 km sphere, altitude = origin altitude − down), ``"ardupilot"``
    (ArduPilot Location::offset / get_distance_NE, altitude = origin altitude − down).
    """

    kind: str
    """One of tangent, px4, ardupilot."""

    def __post_init__(self) -> None:
        if self.kind not in ("tangent", "px4", "ardupilot"):
            raise GeodesyError(f"unknown local projection {self.kind!r} (tangent, px4, ardupilot)")

    def to_geodetic(self, origin: Geodetic, ned_m) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of the local NED point ``ned_m`` (3,)."""
        n, e, d = (float(v) for v in ned_m)
        if self.kind == "tangent":
            lat, lon, alt = enu_to_geodetic(np.array([e, n, -d]), origin)
            return float(lat), float(lon), float(alt)
        if self.kind == "px4":
            lat, lon = _px4_reproject(origin, n, e)
        else:
            lat, lon = _ardupilot_offset(origin, n, e)
        return lat, lon, origin.alt_m - d

    def to_local(self, origin: Geodetic, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """Local NED (3,) of a geodetic point."""
        if self.kind == "tangent":
            e, n, u = geodetic_to_enu(lat_deg, lon_deg, alt_m, origin)
            return np.array([n, e, -u], dtype=float)
        if self.kind == "px4":
            n, e = _px4_project(origin, lat_deg, lon_deg)
        else:
            n, e = _ardupilot_distance_ne(origin, lat_deg, lon_deg)
        return np.array([n, e, origin.alt_m - alt_m], dtype=float)


TANGENT_PLANE = LocalProjection("tangent")
PX4_PROJECTION = LocalProjection("px4")
ARDUPILOT_PROJECTION = LocalProjection("ardupilot")


def _px4_project(o: Geodetic, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    rl, ro = math.radians(o.lat_deg), math.radians(o.lon_deg)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    cdl = math.cos(lon - ro)
    arg = max(-1.0, min(1.0, math.sin(rl) * sl + math.cos(rl) * cl * cdl))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 0.0 else 1.0
    north = k * (math.cos(rl) * sl - math.sin(rl) * cl * cdl) * PX4_EARTH_RADIUS_M
    east = k * cl * math.sin(lon - ro) * PX4_EARTH_RADIUS_M
    return north, east


def _px4_reproject(o: Geodetic, north_m: float, east_m: float) -> tuple[float, float]:
    rl, ro = math.radians(o.lat_deg), math.radians(o.lon_deg)
    xr, yr = north_m / PX4_EARTH_RADIUS_M, east_m / PX4_EARTH_RADIUS_M
    c = math.hypot(xr, yr)
    if c == 0.0:
        return o.lat_deg, o.lon_deg
    sc, cc = math.sin(c), math.cos(c)
    lat = math.asin(cc * math.sin(rl) + xr * sc * math.cos(rl) / c)
    lon = ro + math.atan2(yr * sc, c * math.cos(rl) * cc - xr * math.sin(rl) * sc)
    return math.degrees(lat), math.degrees(lon)


def _ap_lon_scale(lat_deg: float) -> float:
    return max(math.cos(math.radians(lat_deg)), 0.01)


def _ardupilot_offset(o: Geodetic, north_m: float, east_m: float) -> tuple[float, float]:
    dlat_e7 = north_m / ARDUPILOT_LATLON_TO_M
    dlon_e7 = east_m / ARDUPILOT_LATLON_TO_M / _ap_lon_scale(o.lat_deg + 0.5 * dlat_e7 * 1e-7)
    return o.lat_deg + dlat_e7 * 1e-7, o.lon_deg + dlon_e7 * 1e-7


def _ardupilot_distance_ne(o: Geodetic, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    dlat_e7 = (lat_deg - o.lat_deg) * 1e7
    dlon_e7 = ((lon_deg - o.lon_deg + 180.0) % 360.0 - 180.0) * 1e7
    north = dlat_e7 * ARDUPILOT_LATLON_TO_M
    east = dlon_e7 * ARDUPILOT_LATLON_TO_M * _ap_lon_scale(0.5 * (lat_deg + o.lat_deg))
    return north, east


@dataclass(frozen=True)
class LocalFrameTransform:
    """A vehicle's local NED frame (about its EKF origin) <-> the mission ENU frame.

    Positions go exactly through geodetic coordinates with the vehicle's own projection.
    Velocities are rotated between the NED axes at a point (the vehicle's position when given,
    else its EKF origin) and the mission ENU axes: that is the exact derivative map for a
    velocity measured in the local-vertical frame at that point (GPS/EKF velocities are). If
    the point is omitted, the rotation error is the angle between the two verticals, ≤ 1.6e-4 rad
    per km from the EKF origin (< 1 mm/s at 5 m/s within 1 km).
    """

    mission_origin: Geodetic
    """Origin of the mission ENU frame."""
    ekf_origin: Geodetic
    """The vehicle's EKF origin (GPS_GLOBAL_ORIGIN)."""
    projection: LocalProjection = TANGENT_PLANE
    """How the vehicle's stack maps local NED to geodetic."""

    def _r_mission(self) -> np.ndarray:
        return ecef_to_enu_rotation(self.mission_origin.lat_deg, self.mission_origin.lon_deg)

    def position_to_mission(self, ned_m) -> np.ndarray:
        """Mission ENU (x east, y north, z up) of a local NED position (3,)."""
        lat, lon, alt = self.projection.to_geodetic(self.ekf_origin, ned_m)
        return np.asarray(geodetic_to_enu(lat, lon, alt, self.mission_origin), dtype=float)

    def position_to_vehicle(self, enu_m) -> np.ndarray:
        """Local NED of a mission ENU position (3,)."""
        lat, lon, alt = enu_to_geodetic(np.asarray(enu_m, dtype=float), self.mission_origin)
        return self.projection.to_local(self.ekf_origin, float(lat), float(lon), float(alt))

    def rotation_ned_to_mission(self, at_ned_m=None) -> np.ndarray:
        """3×3 rotation from NED axes at local position ``at_ned_m`` (default: the EKF origin) to
        the mission ENU axes."""
        if at_ned_m is None:
            lat, lon = self.ekf_origin.lat_deg, self.ekf_origin.lon_deg
        else:
            lat, lon, _ = self.projection.to_geodetic(self.ekf_origin, at_ned_m)
        r_local = ecef_to_enu_rotation(lat, lon)  # ECEF -> ENU at the point
        ned_from_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        return self._r_mission() @ r_local.T @ ned_from_enu  # NED at point -> mission ENU

    def velocity_to_mission(self, v_ned_m_s, at_ned_m=None) -> np.ndarray:
        """Mission ENU velocity (3,) of a NED velocity measured at local position ``at_ned_m``."""
        return self.rotation_ned_to_mission(at_ned_m) @ np.asarray(v_ned_m_s, dtype=float)

    def velocity_to_vehicle(self, v_enu_m_s, at_ned_m=None) -> np.ndarray:
        """NED velocity (3,) at local position ``at_ned_m`` of a mission ENU velocity."""
        return self.rotation_ned_to_mission(at_ned_m).T @ np.asarray(v_enu_m_s, dtype=float)
