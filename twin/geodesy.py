"""The grid on the map: metres along the grid's axes <-> east/north, and positions to grid metres.

The grid's +y axis points `heading_deg` clockwise from true north and +x 90 degrees clockwise from
it (heading 0: x east, y north). Positions go to the local East-North-Up tangent plane at the
origin (pymap3d), so the scenario's snapping and the ground side's cells agree to the millimetre.
"""

from __future__ import annotations

import math

import pymap3d


def grid_to_enu(x_m: float, y_m: float, heading_deg: float) -> tuple[float, float]:
    """(east_m, north_m) of a point `x_m` along +x and `y_m` along +y of a grid rotated by `heading_deg`."""
    h = math.radians(heading_deg)
    return x_m * math.cos(h) + y_m * math.sin(h), -x_m * math.sin(h) + y_m * math.cos(h)


def enu_to_grid(east_m: float, north_m: float, heading_deg: float) -> tuple[float, float]:
    """(x_m, y_m) along the grid's axes of a point `east_m`, `north_m` from the origin."""
    h = math.radians(heading_deg)
    return east_m * math.cos(h) - north_m * math.sin(h), east_m * math.sin(h) + north_m * math.cos(h)


def geodetic_to_grid_m(
    lat_deg: float,
    lon_deg: float,
    origin_lat_deg: float,
    origin_lon_deg: float,
    alt_amsl_m: float,
    heading_deg: float,
) -> tuple[float, float]:
    """(x_m, y_m) along the grid's axes of a position, both points taken at `alt_amsl_m`."""
    east_m, north_m, _ = pymap3d.geodetic2enu(
        lat_deg, lon_deg, alt_amsl_m, origin_lat_deg, origin_lon_deg, alt_amsl_m
    )
    return enu_to_grid(float(east_m), float(north_m), heading_deg)
