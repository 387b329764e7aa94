"""Grid cells to geodetic positions and back, around a geodetic origin (docs/mavlink.md, "Grid cell
to geodetic").

Cell (i, j) has its centre `cell_size_m * i` metres east and `cell_size_m * j` metres north of the
origin, on the local East-North-Up tangent plane. MAVLink carries latitude and longitude as integer
degrees * 1e7 (`to_e7`), so a position survives the link within half a 1e-7 degree step: 5.6 mm
north, 4.6 mm east at CMAC.
"""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d

E7 = 10_000_000  # MAVLink's integer degrees: deg * 1e7


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic point that cell (0, 0) is centred on; defaults to ArduPilot SITL's home, CMAC."""

    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_amsl_m: float = 584.0


CMAC = GeoOrigin()


def to_e7(deg: float) -> int:
    """Degrees as MAVLink's integer degrees * 1e7, rounded to the nearest step."""
    return round(deg * E7)


def from_e7(deg_e7: int) -> float:
    """MAVLink's integer degrees * 1e7 as degrees."""
    return deg_e7 / E7


def cell_to_enu(cell: tuple[int, int], cell_size_m: float) -> tuple[float, float]:
    """(east_m, north_m) of the centre of `cell` from the origin."""
    i, j = cell
    return cell_size_m * i, cell_size_m * j


def enu_to_geodetic(east_m: float, north_m: float, origin: GeoOrigin = CMAC) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the point `east_m` east and `north_m` north of the origin."""
    lat_deg, lon_deg, _ = pymap3d.enu2geodetic(
        east_m, north_m, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
    )
    return float(lat_deg), float(lon_deg)


def cell_to_geodetic(
    cell: tuple[int, int], cell_size_m: float, origin: GeoOrigin = CMAC
) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the centre of `cell`."""
    return enu_to_geodetic(*cell_to_enu(cell, cell_size_m), origin)


def geodetic_to_enu(lat_deg: float, lon_deg: float, origin: GeoOrigin = CMAC) -> tuple[float, float]:
    """(east_m, north_m) of a position from the origin, taken at the origin's altitude.

    The planner flies a constant height above the origin, so the position's own altitude is not
    needed: over a 1 km grid it moves east and north by well under a millimetre.
    """
    east_m, north_m, _ = pymap3d.geodetic2enu(
        lat_deg, lon_deg, origin.alt_amsl_m, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
    )
    return float(east_m), float(north_m)


def geodetic_to_cell(
    lat_deg: float, lon_deg: float, cell_size_m: float, origin: GeoOrigin, grid_size: int
) -> tuple[int, int]:
    """The grid cell whose centre is nearest to the position; ValueError when that is off the grid."""
    east_m, north_m = geodetic_to_enu(lat_deg, lon_deg, origin)
    cell = (round(east_m / cell_size_m), round(north_m / cell_size_m))
    if not all(0 <= k < grid_size for k in cell):
        raise ValueError(
            f"position ({lat_deg:.7f}, {lon_deg:.7f}) is {east_m:.1f} m east and "
            f"{north_m:.1f} m north of the origin, outside the {grid_size} x {grid_size} "
            f"grid of {cell_size_m:g} m cells"
        )
    return cell
