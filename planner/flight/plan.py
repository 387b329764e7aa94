"""Where the grid lies on the map, and the mission a planned episode becomes (`planner plan` and
mission-mode flights)."""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d

from mission.geo import CMAC, GeoOrigin, cell_to_enu
from mission.items import build_mission
from twin.model import Model


def grid_origin(scenario, home: GeoOrigin | None = None) -> GeoOrigin:
    """Where cell (0, 0) is centred so that the start cell L_i sits on the vehicle's `home` (default CMAC)."""
    home = home or CMAC
    east_m, north_m = cell_to_enu(scenario.start, scenario.cell_size_m)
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
