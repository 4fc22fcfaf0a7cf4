import math

import pytest

from sitl_plant.geodetic import (
    EARTH_RADIUS_M,
    GeodeticOrigin,
    lat_lon_alt_from_ned,
    ned_from_lat_lon_alt,
)

ZURICH = GeodeticOrigin(lat_deg=47.397743, lon_deg=8.545594, alt_m=489.4)


def test_that_a_degree_of_latitude_is_an_arc_of_px4s_earth_radius_north():
    lat, lon, alt = lat_lon_alt_from_ned(ZURICH, EARTH_RADIUS_M * math.pi / 180.0, 0.0, 0.0)
    assert lat == pytest.approx(ZURICH.lat_deg + 1.0, abs=1e-12)
    assert (lon, alt) == (ZURICH.lon_deg, ZURICH.alt_m)


def test_that_east_is_scaled_by_the_cosine_of_the_origins_latitude_and_down_is_minus_altitude():
    east_m = 1000.0
    _, lon, alt = lat_lon_alt_from_ned(ZURICH, 0.0, east_m, -12.5)
    coslat = math.cos(math.radians(ZURICH.lat_deg))
    assert math.radians(lon - ZURICH.lon_deg) * EARTH_RADIUS_M * coslat == pytest.approx(east_m)
    assert alt == pytest.approx(ZURICH.alt_m + 12.5)


@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (250.0, -1300.0, -40.0), (-4000.0, 3500.0, 2.0)])
def test_that_ned_from_lat_lon_alt_inverts_lat_lon_alt_from_ned(ned):
    back = ned_from_lat_lon_alt(ZURICH, *lat_lon_alt_from_ned(ZURICH, *ned))
    assert back == pytest.approx(ned, abs=1e-6)
