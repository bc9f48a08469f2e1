"""Geo-reference of a nadir scene and boxes that travel between UAVs as GPS corners.

A scene is a north-up orthographic image: pixel `(x, y)` (x east, y south, origin at the top-left
corner of the top-left pixel) lies `x * gsd_m` metres east and `y * gsd_m` metres south of the
origin. Metres become degrees with the WGS84 radii of curvature at the origin's latitude (a local
equirectangular projection): across a 720 m synthetic scene it departs from the ellipsoid by about
0.1 px (the change of the longitude scale with latitude), and it is exactly invertible, so
pixel -> GPS -> pixel round trips are exact to float64 rounding (1e-7 px).

GPS corners must travel as float64: float32 degrees near Houston (longitude -95) move in steps of
7.6e-6 degrees, 0.7 m, which shifts a corner by up to 1.2 px at the synthetic scenes' 0.3 m/px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: WGS84 semi-major axis (m) and first eccentricity squared (NIMA TR8350.2).
WGS84_A_M = 6_378_137.0
WGS84_E2 = 6.694_379_990_14e-3


def _metres_per_degree(lat_deg: float) -> tuple[float, float]:
    """(metres per degree of latitude, metres per degree of longitude) at `lat_deg`."""
    phi = math.radians(lat_deg)
    w = 1.0 - WGS84_E2 * math.sin(phi) ** 2
    meridional_m = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5
    prime_vertical_m = WGS84_A_M / math.sqrt(w)
    return math.radians(1.0) * meridional_m, math.radians(1.0) * prime_vertical_m * math.cos(phi)


@dataclass(frozen=True)
class GeoReference:
    """Where a north-up scene lies: its top-left pixel corner and its ground sample distance."""

    origin_lat_deg: float
    origin_lon_deg: float
    gsd_m: float

    def __post_init__(self) -> None:
        if not -89.0 <= self.origin_lat_deg <= 89.0:
            raise ValueError(f"origin_lat_deg must be in -89..89, got {self.origin_lat_deg}")
        if not -180.0 <= self.origin_lon_deg <= 180.0:
            raise ValueError(f"origin_lon_deg must be in -180..180, got {self.origin_lon_deg}")
        if not self.gsd_m > 0:
            raise ValueError(f"gsd_m must be positive, got {self.gsd_m}")

    def pixel_to_gps(self, x, y):
        """Pixel coordinates (floats or arrays) -> (lat_deg, lon_deg)."""
        m_per_lat, m_per_lon = _metres_per_degree(self.origin_lat_deg)
        lat = self.origin_lat_deg - np.asarray(y, dtype=np.float64) * self.gsd_m / m_per_lat
        lon = self.origin_lon_deg + np.asarray(x, dtype=np.float64) * self.gsd_m / m_per_lon
        return _scalar_or_array(lat), _scalar_or_array(lon)

    def gps_to_pixel(self, lat_deg, lon_deg):
        """(lat_deg, lon_deg) (floats or arrays) -> pixel coordinates (x, y)."""
        m_per_lat, m_per_lon = _metres_per_degree(self.origin_lat_deg)
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        x = (lon - self.origin_lon_deg) * m_per_lon / self.gsd_m
        y = (self.origin_lat_deg - lat) * m_per_lat / self.gsd_m
        return _scalar_or_array(x), _scalar_or_array(y)


def _scalar_or_array(value: np.ndarray):
    return float(value) if value.ndim == 0 else value


@dataclass(frozen=True)
class Box:
    """A half-open pixel rectangle `[x0, x1) x [y0, y1)` in scene coordinates."""

    x0: int
    y0: int
    x1: int
    y1: int

    def __post_init__(self) -> None:
        if self.x1 < self.x0 or self.y1 < self.y0:
            raise ValueError(f"Box corners out of order: {self}")

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    def to_gps(self, geo: GeoReference) -> tuple[tuple[float, float], ...]:
        """The 4 corners as (lat_deg, lon_deg): top-left, top-right, bottom-right, bottom-left."""
        corners_xy = ((self.x0, self.y0), (self.x1, self.y0), (self.x1, self.y1), (self.x0, self.y1))
        return tuple(geo.pixel_to_gps(x, y) for x, y in corners_xy)

    @classmethod
    def from_gps(cls, corners, geo: GeoReference) -> Box:
        """The box spanned by GPS corners `[(lat_deg, lon_deg), ...]`, rounded to whole pixels."""
        lat, lon = np.asarray(corners, dtype=np.float64).reshape(-1, 2).T
        x, y = geo.gps_to_pixel(lat, lon)
        return cls(int(np.rint(x.min())), int(np.rint(y.min())), int(np.rint(x.max())), int(np.rint(y.max())))
