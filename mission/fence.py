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


def grid_fence(grid_size: int, cell_size_m: float, origin: GeoOrigin, margin_m: float) -> list[MissionItem]:
    """The inclusion polygon around the grid, widened by `margin_m`, as fence items numbered from 0."""
    if margin_m < 0.0:
        raise ValueError(f"the fence margin must be 0 or more m, got {margin_m:g}")
    corners = grid_fence_enu(grid_size, cell_size_m, margin_m, origin.heading_deg)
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
