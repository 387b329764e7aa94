"""The rerun recorder: what a recording holds, read back from the .rrd file."""

from __future__ import annotations

import dataclasses
import functools
import subprocess
import sys
from pathlib import Path

import pytest
import rerun.blueprint as rrb
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rerun.chunk import RrdReader

from mission.geo import GeoOrigin, cell_to_geodetic, grid_m_to_geodetic
from planner.recording.recorder import (
    TRAJECTORY_RADIUS_CELLS,
    Recorder,
    RecorderError,
    blueprint,
    record_trace,
)
from twin.model import Model
from twin.scenario import load_scenario

RERUN = Path(sys.executable).with_name("rerun")


def optimal_actions(model: Model) -> list[int]:
    """An optimal schedule by exhaustive dynamic programming over the twin's reachable states."""

    @functools.cache
    def best(state):
        if model.done(state):
            return 0.0, ()
        if model.arrived(state):
            return model.tail_cost(state), ()
        options = []
        for action in model.feasible_actions(state):
            nxt, cost = model.step(state, action, check=False)
            value, rest = best(nxt)
            options.append((cost + value, (action,) + rest))
        return min(options)

    return model.complete(list(best(model.initial_state())[1]))


def rows(path: Path, entity: str, component: str, timeline: str = "slot") -> list[tuple]:
    """(time, value) of every row of `component` at `entity` on `timeline`, in time order."""
    out = []
    for chunk in RrdReader(path).stream().filter(content=f"/{entity}", has_timeline=timeline):
        batch = chunk.to_record_batch()
        if component in batch.schema.names:
            out += zip(batch.column(timeline).to_pylist(), batch.column(component).to_pylist())
    return sorted(out, key=lambda row: row[0])


def static_value(path: Path, entity: str, component: str):
    for chunk in RrdReader(path).stream().filter(content=f"/{entity}", is_static=True):
        batch = chunk.to_record_batch()
        if component in batch.schema.names:
            return batch.column(component).to_pylist()[-1]
    raise AssertionError(f"no static {component} at {entity}")


def scalars(path: Path, entity: str, timeline: str = "slot") -> list[tuple[int, float]]:
    return [(t, v[0]) for t, v in rows(path, entity, "Scalars:scalars", timeline)]


def events(path: Path) -> list[tuple[int, str]]:
    return [(slot, text[0]) for slot, text in rows(path, "events", "TextLog:text")]


def verify(path: Path) -> None:
    result = subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr


@pytest.fixture(scope="module")
def paper2():
    model = Model(load_scenario("paper-2"))
    actions = optimal_actions(model)
    states, costs = model.rollout(actions)
    return model, actions, states, costs


@pytest.fixture(scope="module")
def paper2_rrd(paper2, tmp_path_factory):
    model, actions, states, costs = paper2
    path = tmp_path_factory.mktemp("rrd") / "paper-2.rrd"
    record_trace(path, model, states, actions, costs, policy="exact", checkpoint="none.pt")
    return path


def test_paper2_recording_verifies(paper2_rrd):
    verify(paper2_rrd)


def test_aoi_series_equal_the_twin_per_slot(paper2, paper2_rrd):
    model, _, states, _ = paper2
    for m in range(1, model.num_nodes + 1):
        assert scalars(paper2_rrd, f"aoi/node_{m}") == [(s.slot, s.aoi[m - 1]) for s in states]


def test_battery_series_equal_the_twin_per_slot(paper2, paper2_rrd):
    model, _, states, _ = paper2
    for m in range(1, model.num_nodes + 1):
        assert scalars(paper2_rrd, f"battery/node_{m}") == [(s.slot, s.battery[m - 1]) for s in states]


def test_every_scheduled_update_is_an_event(paper2, paper2_rrd):
    model, actions, states, _ = paper2
    expected = []
    for state, action in zip(states, actions):
        _, node = model.decode_action(action)
        if node:
            quanta = model.transmit_quanta_at(state.cell)[node - 1]
            expected.append((state.slot, f"slot {state.slot}: schedule node {node} ({quanta} quanta)"))
    assert len(expected) >= 2
    logged = events(paper2_rrd)
    assert [e for e in logged if "schedule" in e[1]] == expected


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(picks=st.lists(st.integers(min_value=0, max_value=10**6), min_size=16, max_size=16))
def test_any_feasible_schedule_records_the_twin_values(picks, tmp_path):
    model = Model(load_scenario("paper-2"))
    state, actions = model.initial_state(), []
    for pick in picks:
        feasible = model.feasible_actions(state)
        actions.append(feasible[pick % len(feasible)])
        state, _ = model.step(state, actions[-1])
    states, costs = model.rollout(actions)
    path = tmp_path / "random.rrd"
    record_trace(path, model, states, actions, costs, policy="random")
    verify(path)
    for m in (1, 2):
        assert scalars(path, f"aoi/node_{m}") == [(s.slot, s.aoi[m - 1]) for s in states]
        assert scalars(path, f"battery/node_{m}") == [(s.slot, s.battery[m - 1]) for s in states]
    assert scalars(path, "cost/sum_aoi")[-1] == (17, model.sum_aoi(actions))
    scheduled = sum(1 for a in actions if model.decode_action(a)[1])
    assert len([e for e in events(path) if ": schedule node " in e[1]]) == scheduled


def test_trajectory_ends_at_the_final_cell_centre(paper2_rrd):
    slot, strips = rows(paper2_rrd, "world/trajectory", "LineStrips3D:strips")[-1]
    assert slot == 17
    assert strips[0][0] == [0.0, 500.0, 100.0]  # L_i = (0, 5) at h = 100 m
    assert strips[0][-1] == [1000.0, 500.0, 100.0]  # L_f = (10, 5)
    assert len(strips[0]) == 17


def test_uav_position_is_the_twin_cell_centre_at_height(paper2, paper2_rrd):
    _, _, states, _ = paper2
    assert rows(paper2_rrd, "world/uav", "Points3D:positions") == [
        (s.slot, [[100.0 * s.cell[0], 100.0 * s.cell[1], 100.0]]) for s in states
    ]


def test_cost_series_are_slot_costs_and_running_sum_aoi(paper2, paper2_rrd):
    model, _, states, costs = paper2
    assert scalars(paper2_rrd, "cost/slot") == [(n, c) for n, c in enumerate(costs, start=1)]
    running = [(n, model.sum_aoi_of_states(states[:n])) for n in range(1, 17)]
    assert scalars(paper2_rrd, "cost/sum_aoi") == running + [(17, 82.0)]


def test_slack_series_is_the_twin_slack(paper2, paper2_rrd):
    model, _, states, _ = paper2
    assert scalars(paper2_rrd, "uav/slack") == [(s.slot, model.slack(s)) for s in states[:-1]]


def test_schedule_links_the_uav_to_the_scheduled_node(paper2, paper2_rrd):
    model, actions, states, _ = paper2
    linked = [(slot, strips) for slot, strips in rows(paper2_rrd, "world/schedule", "LineStrips3D:strips")]
    expected = []
    for state, action in zip(states, actions):
        _, node = model.decode_action(action)
        if node:
            nx, ny = model.scenario.nodes[node - 1].cell
            uav = [100.0 * state.cell[0], 100.0 * state.cell[1], 100.0]
            expected.append((state.slot, [[uav, [100.0 * nx, 100.0 * ny, 0.0]]]))
    assert linked == expected


def test_schedule_link_is_cleared_after_the_update(paper2, paper2_rrd):
    model, actions, states, _ = paper2
    scheduled = [s.slot for s, a in zip(states, actions) if model.decode_action(a)[1]]
    cleared = [slot for slot, _ in rows(paper2_rrd, "world/schedule", "Clear:is_recursive")]
    assert cleared == [slot + 1 for slot in scheduled if slot + 1 not in scheduled]


def test_static_map_holds_the_labelled_nodes_and_the_cells(paper2_rrd):
    assert static_value(paper2_rrd, "world/nodes", "Points3D:positions") == [
        [200.0, 1000.0, 0.0],
        [800.0, 1000.0, 0.0],
    ]
    assert static_value(paper2_rrd, "world/nodes", "Points3D:labels") == ["node 1", "node 2"]
    assert static_value(paper2_rrd, "world/start", "Boxes3D:centers") == [[0.0, 500.0, 0.0]]
    assert static_value(paper2_rrd, "world/final", "Boxes3D:centers") == [[1000.0, 500.0, 0.0]]
    grid = static_value(paper2_rrd, "world/grid", "LineStrips3D:strips")
    assert len(grid) == 24  # 12 boundaries each way for 11 x 11 cells
    assert grid[0] == [[-50.0, -50.0, 0.0], [-50.0, 1050.0, 0.0]]


def test_static_documents_hold_the_scenario_and_the_policy(paper2, paper2_rrd):
    model = paper2[0]
    assert static_value(paper2_rrd, "scenario", "TextDocument:text") == [model.scenario.to_yaml()]
    assert static_value(paper2_rrd, "policy", "TextDocument:text") == ["policy: exact\ncheckpoint: none.pt\n"]


def test_recording_has_a_default_blueprint(paper2_rrd):
    assert len(RrdReader(paper2_rrd).blueprints()) == 1
    assert RrdReader(paper2_rrd).recordings()[0].application_id == "uav-aoi-planner"


def test_final_event_reports_sum_aoi(paper2_rrd):
    assert events(paper2_rrd)[-1] == (17, "after slot 16: at cell [10, 5], G = 82")


def test_flight_recording_has_the_vehicle_position_battery_and_mission_time(tmp_path):
    model = Model(load_scenario("paper-2"))
    path = tmp_path / "flight.rrd"
    actions = optimal_actions(model)[:3]
    state = model.initial_state()
    with Recorder(model, path=path, policy="exact") as recorder:
        for n, action in enumerate(actions, start=1):
            nxt, cost = model.step(state, action)
            recorder.log_slot(
                state,
                action,
                cost,
                cost * n,
                mission_time_s=20.0 * n,
                vehicle_enu_m=(0.5 * n, 500.0 + 10.0 * n, 99.5),
                vehicle_battery_pct=100.0 - n,
            )
            state = nxt
    verify(path)
    assert rows(path, "world/vehicle", "Points3D:positions") == [
        (n, [[0.5 * n, 500.0 + 10.0 * n, 99.5]]) for n in (1, 2, 3)
    ]
    assert scalars(path, "vehicle/battery_pct") == [(1, 99.0), (2, 98.0), (3, 97.0)]
    times = [t.total_seconds() for t, _ in rows(path, "world/vehicle", "Points3D:positions", "mission_time")]
    assert times == [20.0, 40.0, 60.0]


def entities(path: Path) -> set[str]:
    return {chunk.entity_path for chunk in RrdReader(path).stream()}


def test_twin_recording_has_neither_vehicle_nor_training_entities(paper2_rrd):
    assert {"/world/vehicle", "/vehicle/battery_pct", "/train/loss"} & entities(paper2_rrd) == set()


def test_events_default_to_the_last_slot_and_mission_time(tmp_path):
    model = Model(load_scenario("paper-2"))
    path = tmp_path / "events.rrd"
    state = model.initial_state()
    idle = model.encode_action("E", 0)
    with Recorder(model, path=path) as recorder:
        recorder.log_event("-- arming")
        _, cost = model.step(state, idle)
        recorder.log_slot(state, idle, cost, cost, mission_time_s=3.5)
        recorder.log_event("slot 1: MAV_CMD_COMPONENT_ARM_DISARM acked", level="DEBUG")
        recorder.log_event("slot 5: late slot", level="WARN", slot=5, mission_time_s=90.0)
    verify(path)
    assert events(path) == [
        (0, "-- arming"),
        (1, "slot 1: MAV_CMD_COMPONENT_ARM_DISARM acked"),
        (5, "slot 5: late slot"),
    ]
    levels = [level[0] for _, level in rows(path, "events", "TextLog:level")]
    assert levels == ["INFO", "DEBUG", "WARN"]
    times = [t.total_seconds() for t, _ in rows(path, "events", "TextLog:text", "mission_time")]
    assert times == [3.5, 90.0]  # the pre-flight event has no mission time


def test_event_level_must_be_a_rerun_level(tmp_path):
    model = Model(load_scenario("paper-2"))
    with Recorder(model, path=tmp_path / "level.rrd") as recorder:
        with pytest.raises(ValueError, match="event level 'LOUD' is not one of CRITICAL ERROR"):
            recorder.log_event("x", level="LOUD")


def test_arrival_before_tau_is_an_event_once(tmp_path):
    model = Model(load_scenario("paper-4-tau20"))
    actions = model.complete([model.encode_action("E", 0)] * 10)
    states, costs = model.rollout(actions)
    path = tmp_path / "arrival.rrd"
    record_trace(path, model, states, actions, costs, policy="east")
    verify(path)
    assert [e for e in events(path) if "arrived" in e[1]] == [
        (11, "slot 11: arrived at the final cell [10, 5]")
    ]


def test_training_recording_has_the_train_series_on_the_step_timeline(tmp_path):
    model = Model(load_scenario("paper-1-y5"))
    path = tmp_path / "train.rrd"
    with Recorder(model, path=path, kind="training", policy="dqn", checkpoint="runs/a.pt") as recorder:
        for step in (100, 200, 300):
            recorder.log_train(step, loss=1.0 / step, epsilon=0.1)
        recorder.log_train(300, greedy_sum_aoi=14.0, best_known_sum_aoi=12.5)
    verify(path)
    assert scalars(path, "train/loss", "step") == [(100, 0.01), (200, 0.005), (300, 1.0 / 300)]
    assert scalars(path, "train/epsilon", "step") == [(100, 0.1), (200, 0.1), (300, 0.1)]
    assert scalars(path, "train/greedy_sum_aoi", "step") == [(300, 14.0)]
    assert scalars(path, "train/best_known_sum_aoi", "step") == [(300, 12.5)]
    assert scalars(path, "train/lower_bound_sum_aoi", "step") == []  # none given: no line
    assert static_value(path, "policy", "TextDocument:text") == ["policy: dqn\ncheckpoint: runs/a.pt\n"]


def test_a_given_lower_bound_is_its_own_series(tmp_path):
    model = Model(load_scenario("paper-2"))
    path = tmp_path / "bound.rrd"
    with Recorder(model, path=path, kind="training") as recorder:
        recorder.log_train(64, greedy_sum_aoi=90.0, best_known_sum_aoi=82.0, lower_bound_sum_aoi=80.5)
        recorder.log_train(128, greedy_sum_aoi=82.0, best_known_sum_aoi=82.0, lower_bound_sum_aoi=80.5)
    verify(path)
    assert scalars(path, "train/lower_bound_sum_aoi", "step") == [(64, 80.5), (128, 80.5)]
    assert scalars(path, "train/best_known_sum_aoi", "step") == [(64, 82.0), (128, 82.0)]
    assert static_value(path, "train/lower_bound_sum_aoi", "SeriesLines:names") == ["lower bound on G"]


def test_two_recordings_in_one_process_do_not_mix(tmp_path):
    one, two = Model(load_scenario("paper-2")), Model(load_scenario("paper-5-k0"))
    with Recorder(one, path=tmp_path / "one.rrd") as a, Recorder(two, path=tmp_path / "two.rrd") as b:
        for recorder, model in ((a, one), (b, two)):
            state = model.initial_state()
            action = model.encode_action("E", 0)
            _, cost = model.step(state, action)
            recorder.log_slot(state, action, cost, cost)
    for name, m in (("one.rrd", 2), ("two.rrd", 3)):
        verify(tmp_path / name)
        assert len(static_value(tmp_path / name, "world/nodes", "Points3D:labels")) == m
        assert scalars(tmp_path / name, f"aoi/node_{m + 1}") == []
        assert scalars(tmp_path / name, f"aoi/node_{m}") == [(1, 1.0)]


def test_a_recording_needs_a_file_or_a_viewer():
    with pytest.raises(RecorderError, match="needs a file to write or a viewer to spawn"):
        Recorder(Model(load_scenario("paper-2")))


def test_spawn_without_a_display_is_a_one_line_error(monkeypatch):
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is Linux's")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RecorderError, match="cannot open a rerun viewer here: no display"):
        Recorder(Model(load_scenario("paper-2")), spawn=True)


def test_unwritable_path_is_a_one_line_error(tmp_path):
    with pytest.raises(RecorderError, match=rf"^{tmp_path}: cannot write the recording: Is a directory$"):
        Recorder(Model(load_scenario("paper-2")), path=tmp_path)


def views(part) -> list[tuple[str, str, str]]:
    """(view class, origin, name) of every view in a blueprint part, depth first."""
    if isinstance(part, rrb.Blueprint):
        return views(part.root_container)
    if isinstance(part, rrb.Container):
        return [v for child in part.contents for v in views(child)]
    return [(part.class_identifier, str(part.origin), part.name)]


def test_each_kind_of_recording_opens_on_its_own_layout():
    scenario = load_scenario("paper-2")
    flight = views(blueprint("flight", scenario))
    episode = views(blueprint("episode", scenario))
    training = views(blueprint("training", scenario))
    # flight: the 3D map, the events and the geographic map first, then the AoI
    assert [v[:2] for v in flight[:4]] == [
        ("3D", "world"),
        ("TextLog", "events"),
        ("Map", "geo"),
        ("TimeSeries", "aoi"),
    ]
    # evaluation or simulation: the map and the AoI first, no geographic map (no origin)
    assert [v[:2] for v in episode[:2]] == [("3D", "world"), ("TimeSeries", "aoi")]
    assert "Map" not in {v[0] for v in episode}
    # training: the G curves first, then loss and epsilon; no map at all
    assert [v[:2] for v in training[:3]] == [
        ("TimeSeries", "train"),
        ("TimeSeries", "train/loss"),
        ("TimeSeries", "train/epsilon"),
    ]
    assert {"3D", "Map"} & {v[0] for v in training} == set()


def test_an_unknown_recording_kind_is_refused():
    with pytest.raises(ValueError, match="recording kind 'replay' is not one of flight episode training"):
        Recorder(Model(load_scenario("paper-2")), path="/nonexistent/never.rrd", kind="replay")


def test_the_map_camera_looks_down_on_the_centre_of_the_grid():
    scenario = load_scenario("paper-2")  # 11 x 11 cells of 100 m: centre (500, 500)
    map_view = blueprint("flight", scenario).root_container.contents[0].contents[0]
    eye = map_view.properties["EyeControls3D"]
    assert eye.look_target.as_arrow_array().to_pylist() == [[500.0, 500.0, 0.0]]
    x, y, z = eye.position.as_arrow_array().to_pylist()[0]
    assert x == 500.0 and y < 500.0 and z > 1100.0  # above, a little south, far enough for the grid


def test_sizes_scale_with_the_cell(tmp_path):
    radii = {}
    for cell_m in (100.0, 25.0):
        model = Model(dataclasses.replace(load_scenario("paper-2"), cell_size_m=cell_m))
        path = tmp_path / f"{cell_m}.rrd"
        Recorder(model, path=path).close()
        radii[cell_m] = static_value(path, "world/trajectory", "LineStrips3D:radii")[0]
    assert radii[100.0] == pytest.approx(100.0 * TRAJECTORY_RADIUS_CELLS)
    assert radii[25.0] == pytest.approx(25.0 * TRAJECTORY_RADIUS_CELLS)


def test_every_scheduled_update_stays_on_the_map(paper2, paper2_rrd):
    model, actions, states, _ = paper2
    expected = []
    for state, action in zip(states, actions):
        _, node = model.decode_action(action)
        if node:
            nx, ny = model.scenario.nodes[node - 1].cell
            expected.append(
                [[100.0 * state.cell[0], 100.0 * state.cell[1], 100.0], [100.0 * nx, 100.0 * ny, 0.0]]
            )
    slot, strips = rows(paper2_rrd, "world/updates", "LineStrips3D:strips")[-1]
    assert len(expected) >= 2 and strips == expected


def degrees(points) -> list[float]:
    """Latitudes and longitudes, flattened, to compare with pytest.approx."""
    return [float(x) for point in points for x in point]


def test_flight_map_holds_the_grid_nodes_route_and_reported_track(paper2, tmp_path):
    model, actions, states, costs = paper2
    origin = GeoOrigin(47.397742, 8.545594, 488.0, heading_deg=30.0)  # a turned grid too
    path = tmp_path / "geo.rrd"
    reported = [(100.0 * s.cell[0] + 1.5, 100.0 * s.cell[1] - 0.5, 99.0) for s in states[:3]]
    with Recorder(model, path=path, kind="flight") as recorder:
        recorder.log_map(origin, actions)
        for state, action, cost, enu in zip(states, actions, costs, reported):
            recorder.log_slot(state, action, cost, cost, vehicle_enu_m=enu)
    verify(path)
    arrival = next(k for k, s in enumerate(states) if model.arrived(s))
    planned = [cell_to_geodetic(s.cell, 100.0, origin) for s in states[: arrival + 1]]
    route = static_value(path, "geo/route", "GeoLineStrings:line_strings")[0]
    assert degrees(route) == pytest.approx(degrees(planned), abs=1e-9)
    nodes = static_value(path, "geo/nodes", "GeoPoints:positions")
    expected_nodes = [cell_to_geodetic(n.cell, 100.0, origin) for n in model.scenario.nodes]
    assert degrees(nodes) == pytest.approx(degrees(expected_nodes), abs=1e-9)
    assert len(static_value(path, "geo/grid", "GeoLineStrings:line_strings")) == 24
    slot, track = rows(path, "geo/track", "GeoLineStrings:line_strings")[-1]
    assert slot == 3
    flown = [grid_m_to_geodetic(x, y, origin) for x, y, _ in reported]
    assert degrees(track[0]) == pytest.approx(degrees(flown), abs=1e-9)
    first_slot, first = rows(path, "geo/vehicle", "GeoPoints:positions")[0]
    assert first_slot == 1 and degrees(first) == pytest.approx(degrees(flown[:1]), abs=1e-9)


def test_without_a_map_there_is_no_geo_entity(paper2_rrd):
    assert {e for e in entities(paper2_rrd) if e.startswith("/geo")} == set()
