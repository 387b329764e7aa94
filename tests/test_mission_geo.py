"""mission.geo: grid cells to geodetic positions and back through MAVLink's 1e7 integers."""

import math

import pymap3d
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission.geo import (
    CMAC,
    GeoOrigin,
    cell_to_enu,
    cell_to_geodetic,
    from_e7,
    geodetic_to_cell,
    geodetic_to_enu,
    geodetic_to_grid_m,
    grid_m_to_geodetic,
    to_e7,
)

GRID = [(i, j) for i in range(11) for j in range(11)]
# Half a 1e-7 degree step at CMAC, on the WGS84 ellipsoid: the most rounding to 1e7 can move a point.
_RADIANS_PER_STEP = math.radians(1e-7)
_A_M, _E2 = 6378137.0, 6.69437999014e-3
_SIN2 = math.sin(math.radians(CMAC.lat_deg)) ** 2
MERIDIAN_RADIUS_M = _A_M * (1 - _E2) / (1 - _E2 * _SIN2) ** 1.5
PRIME_RADIUS_M = _A_M / math.sqrt(1 - _E2 * _SIN2)
HALF_STEP_NORTH_M = 0.5 * _RADIANS_PER_STEP * MERIDIAN_RADIUS_M
HALF_STEP_EAST_M = 0.5 * _RADIANS_PER_STEP * PRIME_RADIUS_M * math.cos(math.radians(CMAC.lat_deg))


def test_default_origin_is_ardupilot_sitl_home_cmac():
    assert GeoOrigin() == GeoOrigin(lat_deg=-35.363261, lon_deg=149.165230, alt_amsl_m=584.0)
    assert CMAC == GeoOrigin()


def test_to_e7_rounds_to_the_nearest_step():
    assert to_e7(-35.363261) == -353632610
    assert to_e7(149.16523) == 1491652300
    assert to_e7(1.23456786) == 12345679
    assert to_e7(-1.23456784) == -12345678


@given(st.integers(min_value=-1_800_000_000, max_value=1_800_000_000))
def test_e7_integers_survive_degrees(deg_e7):
    assert to_e7(from_e7(deg_e7)) == deg_e7


def test_cell_origin_is_the_origin():
    assert cell_to_geodetic((0, 0), 100.0, CMAC) == pytest.approx((CMAC.lat_deg, CMAC.lon_deg), abs=1e-12)


def test_cell_centre_is_c_i_east_and_c_j_north():
    assert cell_to_enu((3, 7), 100.0) == (300.0, 700.0)
    lat_deg, lon_deg = cell_to_geodetic((3, 7), 100.0, CMAC)
    east_m, north_m, _ = pymap3d.geodetic2enu(
        lat_deg, lon_deg, CMAC.alt_amsl_m, CMAC.lat_deg, CMAC.lon_deg, CMAC.alt_amsl_m
    )
    assert (east_m, north_m) == pytest.approx((300.0, 700.0), abs=1e-3)


def test_north_raises_latitude_and_east_raises_longitude():
    lat0, lon0 = cell_to_geodetic((0, 0), 100.0)
    lat_n, lon_n = cell_to_geodetic((0, 1), 100.0)
    lat_e, lon_e = cell_to_geodetic((1, 0), 100.0)
    assert lat_n > lat0 and lon_n == pytest.approx(lon0, abs=1e-12)
    assert lon_e > lon0


def test_round_trip_through_e7_stays_within_half_a_step_over_the_paper_grid():
    worst_north_m = worst_east_m = 0.0
    for cell in GRID:
        lat_deg, lon_deg = cell_to_geodetic(cell, 100.0, CMAC)
        east_m, north_m = geodetic_to_enu(from_e7(to_e7(lat_deg)), from_e7(to_e7(lon_deg)), CMAC)
        worst_east_m = max(worst_east_m, abs(east_m - 100.0 * cell[0]))
        worst_north_m = max(worst_north_m, abs(north_m - 100.0 * cell[1]))
    assert worst_north_m <= HALF_STEP_NORTH_M + 1e-4
    assert worst_east_m <= HALF_STEP_EAST_M + 1e-4


def test_half_a_step_at_cmac_is_5_5_mm_north_and_4_5_mm_east():
    assert HALF_STEP_NORTH_M == pytest.approx(0.0055474, abs=1e-7)
    assert HALF_STEP_EAST_M == pytest.approx(0.0045441, abs=1e-7)


def test_every_cell_comes_back_as_itself_through_e7():
    for cell in GRID:
        lat_deg, lon_deg = cell_to_geodetic(cell, 100.0, CMAC)
        assert geodetic_to_cell(from_e7(to_e7(lat_deg)), from_e7(to_e7(lon_deg)), 100.0, CMAC, 11) == cell


def test_position_is_snapped_to_the_nearest_cell():
    lat_deg, lon_deg, _ = pymap3d.enu2geodetic(449.0, 151.0, 0.0, CMAC.lat_deg, CMAC.lon_deg, CMAC.alt_amsl_m)
    assert geodetic_to_cell(lat_deg, lon_deg, 100.0, CMAC, 11) == (4, 2)


def test_position_off_the_grid_is_a_clear_error():
    lat_deg, lon_deg, _ = pymap3d.enu2geodetic(-80.0, 300.0, 0.0, CMAC.lat_deg, CMAC.lon_deg, CMAC.alt_amsl_m)
    with pytest.raises(
        ValueError, match=r"80\.0 m along x.*outside the 11 x 11 grid of 100 m cells"
    ) as error:
        geodetic_to_cell(lat_deg, lon_deg, 100.0, CMAC, 11)
    assert "-80.0 m along x and 300.0 m along y" in str(error.value)


def test_other_origins_work():
    origin = GeoOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0)
    lat_deg, lon_deg = cell_to_geodetic((2, 9), 50.0, origin)
    assert geodetic_to_cell(lat_deg, lon_deg, 50.0, origin, 10) == (2, 9)


def test_grid_m_to_geodetic_inverts_geodetic_to_grid_m_at_any_heading():
    for heading_deg in (0.0, 30.0, 90.0, 200.0):
        origin = GeoOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0, heading_deg=heading_deg)
        for x_m, y_m in ((0.0, 0.0), (1234.5, -67.25), (-300.0, 999.0)):
            lat_deg, lon_deg = grid_m_to_geodetic(x_m, y_m, origin)
            back = geodetic_to_grid_m(lat_deg, lon_deg, origin)
            # within a millimetre: the way back takes the point at the origin's altitude, not the plane's
            assert back == pytest.approx((x_m, y_m), abs=1e-3)
        assert grid_m_to_geodetic(300.0, 200.0, origin) == cell_to_geodetic((3, 2), 100.0, origin)


def test_a_heading_turns_the_grid_clockwise_from_north():
    """Heading 90: +y points east and +x south; the cell centre is where that puts it."""
    origin = GeoOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0, heading_deg=90.0)
    lat_deg, lon_deg = cell_to_geodetic((2, 9), 50.0, origin)
    east_m, north_m = geodetic_to_enu(lat_deg, lon_deg, origin)
    assert (east_m, north_m) == pytest.approx((450.0, -100.0), abs=1e-3)
    assert geodetic_to_grid_m(lat_deg, lon_deg, origin) == pytest.approx((100.0, 450.0), abs=1e-3)
    assert geodetic_to_cell(lat_deg, lon_deg, 50.0, origin, 10) == (2, 9)
