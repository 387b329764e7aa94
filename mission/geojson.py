"""GeoJSON (RFC 7946) for GIS tools: a FeatureCollection of the route, the nodes and the updates.

Positions are [longitude, latitude] (GeoJSON's order, not MAVLink's), in WGS 84 degrees.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def point(lat_deg: float, lon_deg: float, **properties: Any) -> dict[str, Any]:
    """A Point feature at a position."""
    return {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [lon_deg, lat_deg]},
        "properties": properties,
    }


def line(positions: list[tuple[float, float]], **properties: Any) -> dict[str, Any]:
    """A LineString feature through (lat_deg, lon_deg) positions; one position is drawn twice
    (a LineString needs two)."""
    coordinates = [[lon_deg, lat_deg] for lat_deg, lon_deg in positions]
    if len(coordinates) == 1:
        coordinates.append(list(coordinates[0]))
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coordinates},
        "properties": properties,
    }


def write_geojson(path: str | Path, features: list[dict[str, Any]]) -> None:
    """Write `features` as one GeoJSON FeatureCollection at `path`."""
    document = {"type": "FeatureCollection", "features": features}
    Path(path).write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
