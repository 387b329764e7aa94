"""The planner's geofence: the grid plus a margin, as a MAV_MISSION_TYPE_FENCE inclusion polygon.

`grid_fence` gives the four corners of the square that holds every cell of the grid (each cell
centre plus half a cell), widened by `margin_m` on each side, as
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION items (param1 = 4, the vertex count; frame
MAV_FRAME_GLOBAL, lat / lon in degrees * 1e7), counter-clockwise from the corner beyond cell
(0, 0) (the south-west one at heading 0); the square turns with the grid's heading.
`mission.protocol.upload_mission(..., mission_type=MAV_MISSION_TYPE_FENCE)` sends them.
"""

from __future__ import annotations

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geo import GeoOrigin, to_e7
from mission.items import MissionItem
from twin.geodesy import grid_to_enu


def grid_fence_enu(
    grid_size: int, cell_size_m: float, margin_m: float, heading_deg: float = 0.0
) -> list[tuple[float, float]]:
    """The fence's corners (east_m, north_m) about cell (0, 0)'s centre, the grid turned by
    `heading_deg` (its +y axis clockwise from north)."""
    low = -cell_size_m / 2.0 - margin_m
    high = (grid_size - 1) * cell_size_m + cell_size_m / 2.0 + margin_m
    return [
        grid_to_enu(x_m, y_m, heading_deg)
        for x_m, y_m in ((low, low), (high, low), (high, high), (low, high))
    ]


def _convex_hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The convex hull, counter-clockwise (Andrew's monotone chain); collinear points dropped."""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts

    def cross(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    upper: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def grid_fence(
    grid_size: int,
    cell_size_m: float,
    origin: GeoOrigin,
    margin_m: float,
    home: tuple[float, float] | None = None,
) -> list[MissionItem]:
    """The inclusion polygon around the grid, widened by `margin_m`, as fence items numbered from 0.

    With `home` (lat_deg, lon_deg) outside that square, the polygon is the convex hull of the square
    and a `margin_m` square about home: a ferry leg from home to the start cell stays inside, and a
    vehicle armed at home is not outside its own fence (ArduCopter refuses to arm there).
    """
    if margin_m < 0.0:
        raise ValueError(f"the fence margin must be 0 or more m, got {margin_m:g}")
    corners = grid_fence_enu(grid_size, cell_size_m, margin_m, origin.heading_deg)
    if home is not None:
        east_m, north_m, _ = pymap3d.geodetic2enu(
            home[0], home[1], origin.alt_amsl_m, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
        )
        about_home = [
            (float(east_m) + dx * margin_m, float(north_m) + dy * margin_m)
            for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
        corners = _convex_hull(corners + about_home)
    items = []
    for seq, (east_m, north_m) in enumerate(corners):
        lat_deg, lon_deg, _ = pymap3d.enu2geodetic(
            east_m, north_m, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
        )
        items.append(
            MissionItem(
                seq=seq,
                frame=mavlink.MAV_FRAME_GLOBAL,
                command=mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                current=0,
                autocontinue=1,
                param1=float(len(corners)),
                param2=0.0,
                param3=0.0,
                param4=0.0,
                x=to_e7(float(lat_deg)),
                y=to_e7(float(lon_deg)),
                z=0.0,
            )
        )
    return items
