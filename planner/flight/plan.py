"""Where the grid lies on the map, and the mission a planned episode becomes (`planner plan` and
mission-mode flights)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pymap3d

from mission.geo import CMAC, GeoOrigin, cell_to_enu, cell_to_geodetic
from mission.geojson import line, point, write_geojson
from mission.items import build_mission
from mission.qgc_plan import write_plan
from mission.wpl import write_wpl
from twin.geodesy import grid_to_enu
from twin.model import Model


def grid_origin(scenario, home: GeoOrigin | None = None) -> GeoOrigin:
    """Where cell (0, 0) is centred: the scenario's `geo` origin when it has one, else so that the
    start cell L_i sits on the vehicle's `home` (default CMAC)."""
    home = home or CMAC
    if scenario.geo is not None:
        lat_deg, lon_deg = scenario.geo.origin
        alt_m = home.alt_amsl_m if scenario.geo.altitude_m is None else scenario.geo.altitude_m
        return GeoOrigin(lat_deg, lon_deg, alt_m, scenario.geo.heading_deg)
    east_m, north_m = cell_to_enu(scenario.start, scenario.cell_size_m)  # no geo: heading 0
    lat, lon, _ = pymap3d.enu2geodetic(-east_m, -north_m, 0.0, home.lat_deg, home.lon_deg, home.alt_amsl_m)
    return GeoOrigin(float(lat), float(lon), home.alt_amsl_m)


@dataclass(frozen=True)
class PlannedMission:
    """A twin plan as a mission: the route L_u(1) .. L_u(k+1) up to arrival, its schedule, the items."""

    route: list[tuple[int, int]]
    schedule: list[int]
    items: list
    slots: int  # k: the slots flown; the rest, after arrival at L_f, only age


def plan_mission(model: Model, actions: list[int], origin: GeoOrigin) -> PlannedMission:
    """The mission that flies `actions` (all tau slots) up to the arrival at the final cell."""
    states, _ = model.rollout(actions)
    arrival = next((k for k, s in enumerate(states) if model.arrived(s)), model.tau)
    route = [s.cell for s in states[: arrival + 1]]
    schedule = [model.decode_action(a)[1] for a in actions[:arrival]]
    items = build_mission(route, schedule, model.scenario.cell_size_m, model.scenario.height_m, origin)
    return PlannedMission(route=route, schedule=schedule, items=items, slots=arrival)


def snapped_nodes(scenario) -> list[str]:
    """One line per node given by position: the cell it was snapped to and how far."""
    return [
        f"node {m}: position ({node.position[0]:.7f}, {node.position[1]:.7f}) snapped "
        f"{node.snap_m:.1f} m to cell {list(node.cell)}"
        for m, node in enumerate(scenario.nodes, start=1)
        if node.position is not None and node.snap_m is not None
    ]


def grid_fence(scenario, origin: GeoOrigin) -> list[tuple[float, float]]:
    """The grid's outline, the outer edges of its corner cells, as (lat_deg, lon_deg) corners."""
    c, last = scenario.cell_size_m, scenario.grid_size - 1
    corners_m = [(-c / 2, -c / 2), (last * c + c / 2, -c / 2), (last * c + c / 2, last * c + c / 2)]
    corners_m.append((-c / 2, last * c + c / 2))
    fence = []
    for x_m, y_m in corners_m:
        east_m, north_m = grid_to_enu(x_m, y_m, origin.heading_deg)
        lat, lon, _ = pymap3d.enu2geodetic(
            east_m, north_m, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
        )
        fence.append((float(lat), float(lon)))
    return fence


def route_latlon(scenario, route: list[tuple[int, int]], origin: GeoOrigin) -> list[list[float]]:
    """The centres of `route`'s cells as [lat_deg, lon_deg]."""
    return [list(cell_to_geodetic(cell, scenario.cell_size_m, origin)) for cell in route]


def plan_features(model: Model, mission: PlannedMission, origin: GeoOrigin) -> list[dict]:
    """The planned mission as GeoJSON features: the route, the nodes, and each scheduled update,
    placed where the UAV sends the schedule from (L_u(n), eq. 5)."""
    scenario = model.scenario
    c = scenario.cell_size_m
    features = [
        line(
            [tuple(p) for p in route_latlon(scenario, mission.route, origin)],
            kind="route",
            cells=[list(cell) for cell in mission.route],
            slots=mission.slots,
            height_m=scenario.height_m,
        )
    ]
    for m, node in enumerate(scenario.nodes, start=1):
        features.append(
            point(
                *cell_to_geodetic(node.cell, c, origin),
                kind="node",
                node=m,
                cell=list(node.cell),
                weight=node.weight,
                battery_quanta=node.battery_quanta,
                aoi_max=node.aoi_max,
            )
        )
    for slot, (cell, node_id) in enumerate(zip(mission.route, mission.schedule), start=1):
        if node_id:
            features.append(
                point(
                    *cell_to_geodetic(cell, c, origin),
                    kind="update",
                    node=node_id,
                    slot=slot,
                    cell=list(cell),
                )
            )
    return features


PLAN_FORMATS = {
    ".waypoints": "QGC WPL 110",
    ".txt": "QGC WPL 110",
    ".plan": "QGroundControl plan",
    ".geojson": "GeoJSON",
}


def write_planned(path, model: Model, mission: PlannedMission, origin: GeoOrigin) -> str:
    """Write `mission` in the format `path`'s extension names; the format's name, or ValueError."""
    suffix = Path(path).suffix.lower()
    if suffix in (".waypoints", ".txt"):
        write_wpl(path, mission.items)
    elif suffix == ".plan":
        write_plan(path, mission.items, origin.alt_amsl_m, fence=grid_fence(model.scenario, origin))
    elif suffix == ".geojson":
        write_geojson(path, plan_features(model, mission, origin))
    else:
        raise ValueError(
            f"--out {path}: expected a file ending in {', '.join(PLAN_FORMATS)}, "
            f"got {suffix or 'no extension'!r}"
        )
    return PLAN_FORMATS[suffix]
