"""The ferry leg: from the vehicle's home to the start cell L_i when a scenario's `geo` block puts
the grid elsewhere. It is flown before slot 1 and not charged in G; its length is `ferry_m`."""

from __future__ import annotations

import math

import pymap3d

MAX_FERRY_M = 2000.0  # default --max-ferry-m: further than this is more likely a wrong origin than a plan


class FerryTooFar(ValueError):
    """The start cell is further from the vehicle's home than the flight may ferry (a user error)."""


def ferry_distance_m(home_lat_deg: float, home_lon_deg: float, lat_deg: float, lon_deg: float) -> float:
    """The horizontal distance from the home to a position, on the home's tangent plane."""
    east_m, north_m, _ = pymap3d.geodetic2enu(lat_deg, lon_deg, 0.0, home_lat_deg, home_lon_deg, 0.0)
    return math.hypot(float(east_m), float(north_m))


def check_ferry(ferry_m: float, max_ferry_m: float, start: tuple[int, int]) -> None:
    """Refuse a ferry longer than `max_ferry_m`, before the vehicle is armed."""
    if ferry_m > max_ferry_m:
        raise FerryTooFar(
            f"--max-ferry-m: the start cell {list(start)} is {ferry_m:.0f} m from the vehicle's home, "
            f"more than {max_ferry_m:g} m (check the scenario's geo origin, or raise --max-ferry-m)"
        )
