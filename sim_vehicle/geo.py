"""The field frame <-> geodetic, and each vehicle's own local frame about its EKF origin.

The world (field, gas sensor, physics, fence) lives in the field frame: x east, y north, z up in
metres, the exact WGS84 tangent plane (ENU, ``comms.geodesy``) about :class:`GeoOrigin`. What a
vehicle *reports* in local coordinates (LOCAL_POSITION_NED, HOME_POSITION x/y/z) and what it
*takes* in local coordinates (SET_POSITION_TARGET_LOCAL_NED) is about its own EKF origin
(:class:`EkfFrame`), as on a real PX4 or ArduPilot, through the flight stack's own projection
(``comms.geodesy.PX4_PROJECTION`` / ``ARDUPILOT_PROJECTION``), so an agent that knows the
vehicle's GPS_GLOBAL_ORIGIN maps its local frame into any mission frame exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from comms.geodesy import (ARDUPILOT_PROJECTION, PX4_PROJECTION, TANGENT_PLANE, Geodetic,
                           LocalFrameTransform, LocalProjection, enu_to_geodetic, geodetic_to_enu)

__all__ = ["GeoOrigin", "EkfFrame", "projection_for", "quantized"]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


def projection_for(autopilot_type: int) -> LocalProjection:
    """The local projection of the flight stack a personality imitates (HEARTBEAT autopilot)."""
    return {MAV_AUTOPILOT_PX4: PX4_PROJECTION,
            MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT_PROJECTION}.get(int(autopilot_type), TANGENT_PLANE)

_NED_OF_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # its own inverse


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the field frame's origin (x = 0, y = 0, z = 0 on the ground)."""

    lat_deg: float
    """Latitude of the origin (degrees, WGS84)."""
    lon_deg: float
    """Longitude of the origin (degrees, WGS84)."""
    alt_m: float
    """Ground altitude at the origin (m AMSL)."""

    @property
    def geodetic(self) -> Geodetic:
        return Geodetic(float(self.lat_deg), float(self.lon_deg), float(self.alt_m))

    def to_geodetic(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of a field point (exact WGS84 ENU)."""
        lat, lon, alt = enu_to_geodetic(np.array([x_m, y_m, z_m], dtype=float), self.geodetic)
        return float(lat), float(lon), float(alt)

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(x east, y north, z up) metres of a geodetic point in the field frame."""
        e, n, u = geodetic_to_enu(lat_deg, lon_deg, alt_m, self.geodetic)
        return float(e), float(n), float(u)


def quantized(g: Geodetic) -> Geodetic:
    """``g`` as GPS_GLOBAL_ORIGIN carries it (1e-7 degree, millimetre): the vehicle's local frame
    is about exactly the origin it reports."""
    return Geodetic.from_mavlink_int(int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)),
                                     int(round(g.alt_m * 1e3)))


class EkfFrame:
    """One vehicle's local frame (x east, y north, z up about its EKF origin) <-> the field frame.

    ``origin_m`` None: the local frame *is* the field frame (every vehicle shares the field origin,
    the simulator's behaviour before per-vehicle origins; GPS_GLOBAL_ORIGIN reports the field
    origin and the local frame is its exact tangent plane). Otherwise the EKF origin is the
    ground point ``origin_m`` (x, y in the field frame), quantized as GPS_GLOBAL_ORIGIN carries it,
    and local coordinates go through ``projection``, the flight stack's own.
    """

    def __init__(self, field: GeoOrigin, origin_m: tuple[float, float] | None,
                 projection: LocalProjection = TANGENT_PLANE):
        self.field = field
        self.shared = origin_m is None
        if origin_m is None:
            self.origin = quantized(field.geodetic)
            self._t = None
        else:
            self.origin = quantized(Geodetic(*field.to_geodetic(float(origin_m[0]), float(origin_m[1]), 0.0)))
            self._t = LocalFrameTransform(field.geodetic, self.origin, projection)
        self.projection = TANGENT_PLANE if origin_m is None else projection

    def local_pos(self, field_enu_m) -> np.ndarray:
        """Local (x east, y north, z up) of a field-frame position (3,)."""
        p = np.asarray(field_enu_m, dtype=float)
        if self._t is None:
            return p.copy()
        return _NED_OF_ENU @ self._t.position_to_vehicle(p)

    def field_pos(self, local_enu_m) -> np.ndarray:
        """Field-frame position (3,) of a local position; NaN components stay NaN."""
        p = np.asarray(local_enu_m, dtype=float)
        if self._t is None:
            return p.copy()
        nan = ~np.isfinite(p)
        out = self._t.position_to_mission(_NED_OF_ENU @ np.where(nan, 0.0, p))
        return np.where(nan, np.nan, out)

    def local_vel(self, field_vel_m_s, at_field_m) -> np.ndarray:
        """Local velocity (x east, y north, z up) of a field-frame velocity at a field position."""
        v = np.asarray(field_vel_m_s, dtype=float)
        if self._t is None:
            return v.copy()
        at_ned = self._t.position_to_vehicle(np.asarray(at_field_m, dtype=float))
        return _NED_OF_ENU @ self._t.velocity_to_vehicle(v, at_ned)

    def field_vel(self, local_vel_m_s, at_field_m) -> np.ndarray:
        """Field-frame velocity of a local velocity (x east, y north, z up) at a field position;
        NaN components (axes without a target) stay NaN."""
        v = np.asarray(local_vel_m_s, dtype=float)
        if self._t is None:
            return v.copy()
        nan = ~np.isfinite(v)
        at_ned = self._t.position_to_vehicle(np.asarray(at_field_m, dtype=float))
        out = self._t.velocity_to_mission(_NED_OF_ENU @ np.where(nan, 0.0, v), at_ned)
        return np.where(nan, np.nan, out)
