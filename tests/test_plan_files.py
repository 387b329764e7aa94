"""`planner plan --out`: the format follows the extension; .plan and .geojson carry the same mission."""

import json
import math
import subprocess
import sys

import geojson
import pymap3d
import pytest
import yaml

from mission.geo import from_e7
from mission.qgc_plan import read_plan
from mission.wpl import read_wpl

PLANNER = [sys.executable, "-m", "planner.cli"]


def plan(*args):
    return subprocess.run(PLANNER + ["plan", *args], capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plans")
    out = {}
    for suffix in ("waypoints", "plan", "geojson"):
        out[suffix] = tmp / f"paper-2.{suffix}"
        result = plan("paper-2", "--policy", "exact", "--out", str(out[suffix]))
        assert result.returncode == 0, result.stderr
    return out


def test_a_plan_file_is_qgc_json_with_the_same_items_as_the_waypoints_file(files):
    document = json.loads(files["plan"].read_text())
    assert document["fileType"] == "Plan"
    assert set(document) >= {"mission", "geoFence", "rallyPoints"}
    home, items = read_plan(files["plan"])
    wpl = read_wpl(files["waypoints"])
    assert items == wpl[1:]  # a .plan keeps the home as plannedHomePosition, not as item 0
    assert (home[0], home[1]) == (from_e7(wpl[0].x), from_e7(wpl[0].y))
    assert [i["doJumpId"] for i in document["mission"]["items"]] == list(range(1, len(wpl)))


def test_the_plan_fence_is_the_grid_outline_half_a_cell_outside_the_corner_centres(files):
    (polygon,) = json.loads(files["plan"].read_text())["geoFence"]["polygons"]
    assert polygon["inclusion"] is True
    home, _ = read_plan(files["plan"])  # the start cell (0, 5) on CMAC, 100 m cells, 11 x 11
    corners = [pymap3d.geodetic2enu(lat, lon, home[2], *home) for lat, lon in polygon["polygon"]]
    expected = [(-50, -550), (1050, -550), (1050, 550), (-50, 550)]
    for (east_m, north_m, _), (e, n) in zip(corners, expected, strict=True):
        assert math.hypot(east_m - e, north_m - n) < 0.01


def test_the_geojson_validates_as_a_feature_collection_of_route_nodes_and_updates(files):
    collection = geojson.loads(files["geojson"].read_text())
    assert isinstance(collection, geojson.FeatureCollection)
    assert collection.is_valid, collection.errors()
    kinds = [f["properties"]["kind"] for f in collection["features"]]
    assert kinds.count("route") == 1 and kinds.count("node") == 2
    updates = [f["properties"] for f in collection["features"] if f["properties"]["kind"] == "update"]
    assert [(u["node"], u["slot"]) for u in updates] == [(1, 6), (2, 12)]
    raw = json.loads(files["geojson"].read_text())  # geojson.loads rounds to 6 decimals
    route = next(f for f in raw["features"] if f["properties"]["kind"] == "route")
    waypoints = [i for i in read_wpl(files["waypoints"]) if i.command == 16][1:]  # after the home
    # GeoJSON is [lon, lat]; the route's cells are the mission's slot waypoints, then L_f
    assert [[round(lon * 1e7), round(lat * 1e7)] for lon, lat in route["geometry"]["coordinates"][:-1]] == [
        [w.y, w.x] for w in waypoints
    ]


def test_a_geo_scenario_plans_on_its_origin_not_on_the_home(tmp_path):
    scenario = yaml.safe_load(
        subprocess.run(PLANNER + ["scenarios", "paper-2"], capture_output=True, text=True).stdout
    )
    scenario["geo"] = {"origin": [47.397742, 8.545594], "altitude_m": 488.0, "heading_deg": 30.0}
    path = tmp_path / "zurich.yaml"
    path.write_text(yaml.safe_dump(scenario))
    out = tmp_path / "zurich.waypoints"
    assert plan(str(path), "--out", str(out)).returncode == 0
    land = read_wpl(out)[-1]
    # L_f = (10, 5): 1000 m along x (bearing 120) and 500 m along y (bearing 30)
    east_m = 1000 * math.sin(math.radians(120)) + 500 * math.sin(math.radians(30))
    north_m = 1000 * math.cos(math.radians(120)) + 500 * math.cos(math.radians(30))
    e, n, _ = pymap3d.geodetic2enu(from_e7(land.x), from_e7(land.y), 488.0, 47.397742, 8.545594, 488.0)
    assert math.hypot(e - east_m, n - north_m) < 0.05


def test_an_unknown_extension_is_one_line_naming_the_option(tmp_path):
    result = plan("paper-2", "--out", str(tmp_path / "route.kml"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"planner: error: --out {tmp_path / 'route.kml'}: expected a file ending in .waypoints, .txt, "
        ".plan, .geojson (the format follows it)"
    ]
