"""The scenario's `geo` block: the grid on the map, nodes given by position, and the errors for bad input."""

import math

import pymap3d
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.scenario import Geo, ScenarioError, load_scenario

ORIGIN = (-35.36, 149.16)


def scenario(**changes):
    data = {
        "grid_size": 11,
        "cell_size_m": 100,
        "height_m": 100,
        "start": [0, 5],
        "final": [10, 5],
        "tau": 16,
        "geo": {"origin": list(ORIGIN)},
        "nodes": [{"cell": [2, 10], "battery_quanta": 5}, {"cell": [8, 10], "battery_quanta": 5}],
    }
    data.update(changes)
    return data


def load(tmp_path, data):
    path = tmp_path / "geo.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_scenario(path)


def position_at(east_m, north_m, origin=ORIGIN):
    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, *origin, 0.0)
    return [float(lat), float(lon)]


def test_a_geo_block_is_read_with_its_defaults(tmp_path):
    s = load(tmp_path, scenario())
    assert s.geo == Geo(origin=ORIGIN, altitude_m=None, heading_deg=0.0)
    s = load(tmp_path, scenario(geo={"origin": list(ORIGIN), "altitude_m": 584, "heading_deg": 30}))
    assert s.geo == Geo(origin=ORIGIN, altitude_m=584.0, heading_deg=30.0)


def test_a_position_snaps_to_the_nearest_cell_and_reports_the_distance(tmp_path):
    # 12 m east and 5 m south of cell (2, 10)'s centre, heading 0: x east, y north
    nodes = [{"position": position_at(212, 995), "battery_quanta": 5}, {"cell": [8, 10], "battery_quanta": 5}]
    s = load(tmp_path, scenario(nodes=nodes))
    assert s.nodes[0].cell == (2, 10)
    assert s.nodes[0].snap_m == pytest.approx(13.0, abs=0.01)
    assert s.nodes[1].snap_m is None


def test_the_heading_turns_the_grid_clockwise_from_north(tmp_path):
    # heading 90: +y points east and +x south, so cell (2, 10) is 1000 m east and 200 m south
    geo = {"origin": list(ORIGIN), "heading_deg": 90}
    nodes = [{"position": position_at(1003, -204), "battery_quanta": 5}]
    s = load(tmp_path, scenario(geo=geo, nodes=nodes))
    assert s.nodes[0].cell == (2, 10)
    assert s.nodes[0].snap_m == pytest.approx(5.0, abs=0.01)


def test_a_geo_scenario_reads_back_the_same_and_hashes_as_the_same_model(tmp_path):
    nodes = [{"position": position_at(212, 995), "battery_quanta": 5}, {"cell": [8, 10], "battery_quanta": 5}]
    s = load(tmp_path, scenario(nodes=nodes, name="paper-2"))
    again = load(tmp_path, yaml.safe_load(s.to_yaml()))
    assert again == s
    # the same cells as paper-2: the shipped checkpoint still matches
    assert s.content_hash() == load_scenario("paper-2").content_hash()


def test_a_position_beyond_half_a_cell_diagonal_from_every_cell_is_refused_naming_the_node(tmp_path):
    inside = math.sqrt(2) * 50 - 1  # just within half the diagonal of the corner cell (10, 10)
    nodes = [
        {
            "position": position_at(1000 + inside / math.sqrt(2), 1000 + inside / math.sqrt(2)),
            "battery_quanta": 5,
        }
    ]
    assert load(tmp_path, scenario(nodes=nodes)).nodes[0].cell == (10, 10)
    nodes = [
        {"cell": [2, 10], "battery_quanta": 5},
        {"position": position_at(1052, 1052), "battery_quanta": 5},
    ]
    with pytest.raises(
        ScenarioError, match=r"field 'nodes\[1\]\.position': expected a position on the 11 x 11 grid"
    ):
        load(tmp_path, scenario(nodes=nodes))


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"geo": {"origin": [91, 149]}}, r"field 'geo\.origin\[0\]': expected a latitude in \[-90, 90\]"),
        ({"geo": {"origin": [-35, 181]}}, r"field 'geo\.origin\[1\]': expected a longitude in \[-180, 180\]"),
        (
            {"geo": {"origin": [-35.0, 149.0], "heading": 3}},
            r"field 'geo\.heading': expected one of the known keys",
        ),
        ({"geo": {"altitude_m": 3}}, r"field 'geo\.origin': expected a value \(required"),
        ({"geo": {"origin": "here"}}, r"field 'geo\.origin': expected a position \[LAT, LON\]"),
        (
            {"nodes": [{"cell": [2, 10], "position": [-35.36, 149.16], "battery_quanta": 5}]},
            r"field 'nodes\[0\]': expected either a cell \[x, y\] or a position \[LAT, LON\], "
            r"not both or neither",
        ),
        (
            {"nodes": [{"battery_quanta": 5}]},
            r"field 'nodes\[0\]': expected either a cell \[x, y\] or a position",
        ),
        (
            {"geo": None, "nodes": [{"position": [-35.36, 149.16], "battery_quanta": 5}]},
            r"field 'nodes\[0\]\.position': expected a geo block",
        ),
    ],
)
def test_bad_geo_input_is_one_line_naming_the_field(tmp_path, changes, message):
    with pytest.raises(ScenarioError, match=message) as caught:
        load(tmp_path, scenario(**changes))
    assert "\n" not in str(caught.value) and str(caught.value).startswith(str(tmp_path / "geo.yaml"))


def test_the_cli_reports_a_bad_geo_block_in_one_line_and_exits_2(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "geo.yaml"
    path.write_text(yaml.safe_dump(scenario(geo={"origin": [-135.0, 149.0]})))
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "plan", str(path), "--out", str(tmp_path / "x.plan")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"planner: error: {path}: field 'geo.origin[0]': expected a latitude in [-90, 90] degrees, got -135.0"
    ]


@settings(max_examples=40, deadline=None)
@given(
    heading_deg=st.floats(-360, 360),
    cell=st.tuples(st.integers(0, 10), st.integers(0, 10)),
    offset=st.tuples(st.floats(-0.45, 0.45), st.floats(-0.45, 0.45)),
)
def test_the_scenarios_snap_and_the_ground_sides_cells_agree_at_any_heading(heading_deg, cell, offset):
    """A position inside a cell snaps to it in the twin, and mission.geo puts it in the same cell."""
    from mission.geo import GeoOrigin, geodetic_to_cell
    from twin.geodesy import grid_to_enu
    from twin.scenario import scenario_from_dict

    x_m, y_m = (100 * (cell[0] + offset[0]), 100 * (cell[1] + offset[1]))
    east_m, north_m = grid_to_enu(x_m, y_m, heading_deg)
    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, *ORIGIN, 0.0)
    data = scenario(
        geo={"origin": list(ORIGIN), "altitude_m": 0.0, "heading_deg": heading_deg},
        nodes=[{"position": [float(lat), float(lon)], "battery_quanta": 5}],
    )
    node = scenario_from_dict(data).nodes[0]
    assert node.cell == cell
    assert node.snap_m == pytest.approx(100 * math.hypot(*offset), abs=1e-3)
    origin = GeoOrigin(*ORIGIN, 0.0, heading_deg)
    assert geodetic_to_cell(float(lat), float(lon), 100.0, origin, 11) == cell
