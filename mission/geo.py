"""Grid cells to geodetic positions and back, around a geodetic origin (docs/mavlink.md, "Grid cell
to geodetic").

Cell (i, j) has its centre `cell_size_m * i` metres along the grid's +x axis and `cell_size_m * j`
metres along +y from the origin, on the local East-North-Up tangent plane. +y points
`heading_deg` clockwise from true north (default 0: x east, y north); twin/geodesy.py rotates.
MAVLink carries latitude and longitude as integer
degrees * 1e7 (`to_e7`), so a position survives the link within half a 1e-7 degree step: 5.6 mm
north, 4.6 mm east at CMAC.
"""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d

from twin.geodesy import enu_to_grid, grid_to_enu

E7 = 10_000_000  # MAVLink's integer degrees: deg * 1e7


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic point that cell (0, 0) is centred on; defaults to ArduPilot SITL's home, CMAC."""

    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_amsl_m: float = 584.0
    heading_deg: float = 0.0  # direction of the grid's +y axis, clockwise from true north


CMAC = GeoOrigin()


def to_e7(deg: float) -> int:
    """Degrees as MAVLink's integer degrees * 1e7, rounded to the nearest step."""
    return round(deg * E7)


def from_e7(deg_e7: int) -> float:
    """MAVLink's integer degrees * 1e7 as degrees."""
    return deg_e7 / E7


def cell_to_enu(cell: tuple[int, int], cell_size_m: float, heading_deg: float = 0.0) -> tuple[float, float]:
    """(east_m, north_m) of the centre of `cell` from the origin, the grid turned by `heading_deg`."""
    i, j = cell
    return grid_to_enu(cell_size_m * i, cell_size_m * j, heading_deg)


def cell_to_grid_m(cell: tuple[int, int], cell_size_m: float) -> tuple[float, float]:
    """(x_m, y_m) of the centre of `cell` along the grid's axes."""
    return cell_size_m * cell[0], cell_size_m * cell[1]


def cell_to_geodetic(
    cell: tuple[int, int], cell_size_m: float, origin: GeoOrigin = CMAC
) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the centre of `cell`."""
    return grid_m_to_geodetic(*cell_to_grid_m(cell, cell_size_m), origin)


def grid_m_to_geodetic(x_m: float, y_m: float, origin: GeoOrigin = CMAC) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the point `x_m` along the grid's +x and `y_m` along +y from the origin."""
    east_m, north_m = grid_to_enu(x_m, y_m, origin.heading_deg)
    lat_deg, lon_deg, _ = pymap3d.enu2geodetic(
        east_m, north_m, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
    )
    return float(lat_deg), float(lon_deg)


def geodetic_to_enu(lat_deg: float, lon_deg: float, origin: GeoOrigin = CMAC) -> tuple[float, float]:
    """(east_m, north_m) of a position from the origin, taken at the origin's altitude.

    The planner flies a constant height above the origin, so the position's own altitude is not
    needed: over a 1 km grid it moves east and north by well under a millimetre.
    """
    east_m, north_m, _ = pymap3d.geodetic2enu(
        lat_deg, lon_deg, origin.alt_amsl_m, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
    )
    return float(east_m), float(north_m)


def geodetic_to_grid_m(lat_deg: float, lon_deg: float, origin: GeoOrigin = CMAC) -> tuple[float, float]:
    """(x_m, y_m) of a position along the grid's axes from the origin, at the origin's altitude."""
    return enu_to_grid(*geodetic_to_enu(lat_deg, lon_deg, origin), origin.heading_deg)


def geodetic_to_cell(
    lat_deg: float, lon_deg: float, cell_size_m: float, origin: GeoOrigin, grid_size: int
) -> tuple[int, int]:
    """The grid cell whose centre is nearest to the position; ValueError when that is off the grid."""
    x_m, y_m = geodetic_to_grid_m(lat_deg, lon_deg, origin)
    cell = (round(x_m / cell_size_m), round(y_m / cell_size_m))
    if not all(0 <= k < grid_size for k in cell):
        raise ValueError(
            f"position ({lat_deg:.7f}, {lon_deg:.7f}) is {x_m:.1f} m along x and "
            f"{y_m:.1f} m along y from the origin, outside the {grid_size} x {grid_size} "
            f"grid of {cell_size_m:g} m cells"
        )
    return cell
