"""Local field frame (x east, y north, z up, metres) <-> geodetic, flat-earth around an origin."""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the field frame's origin (x = 0, y = 0, z = 0 on the ground)."""

    lat_deg: float
    """Latitude of the origin (degrees, WGS84)."""
    lon_deg: float
    """Longitude of the origin (degrees, WGS84)."""
    alt_m: float
    """Ground altitude at the origin (m AMSL)."""

    def to_geodetic(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of a local point."""
        lat = self.lat_deg + math.degrees(y_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(x_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_m + z_m

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(x east, y north, z up) metres of a geodetic point."""
        y = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        x = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return x, y, alt_m - self.alt_m
