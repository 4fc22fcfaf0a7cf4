"""NED around the vehicle's origin <-> WGS-84, the one place ``sitl_plant`` converts.

A flat-earth projection on PX4's sphere (``CONSTANTS_RADIUS_OF_EARTH``), scaled by the
cosine of the origin's latitude; ``ned_from_lat_lon_alt`` is its exact inverse. Pure
functions of the origin: the vehicle, its GPS and its navigator all convert here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH

V3 = tuple[float, float, float]


@dataclass(frozen=True)
class GeodeticOrigin:
    """Where NED (0, 0, 0) is: WGS-84 ``lat_deg``, ``lon_deg`` and ``alt_m`` AMSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def lat_lon_alt_from_ned(
    origin: GeodeticOrigin, north_m: float, east_m: float, down_m: float
) -> V3:
    """(lat deg, lon deg, alt m AMSL) of the NED point (m) from ``origin``."""
    lat = origin.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    coslat = math.cos(math.radians(origin.lat_deg))
    lon = origin.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * coslat))
    return lat, lon, origin.alt_m - down_m


def ned_from_lat_lon_alt(
    origin: GeodeticOrigin, lat_deg: float, lon_deg: float, alt_m: float
) -> V3:
    """Inverse of ``lat_lon_alt_from_ned``: (north, east, down) in m of a WGS-84 position
    (alt m AMSL)."""
    coslat = math.cos(math.radians(origin.lat_deg))
    north = math.radians(lat_deg - origin.lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - origin.lon_deg) * EARTH_RADIUS_M * coslat
    return north, east, origin.alt_m - alt_m
