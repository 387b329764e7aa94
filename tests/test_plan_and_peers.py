"""`planner plan` files read back intact; MAVSDK, an independent MAVLink implementation, reads what
the planner uploaded to `planner sitl`."""

import socket
import subprocess
import sys

import pytest
from test_fly import start_sitl, stop

from mission.control import GroundLink
from mission.geo import cell_to_geodetic, to_e7
from mission.protocol import upload_mission
from mission.wpl import read_wpl
from planner.flight.plan import grid_origin, plan_mission
from planner.policies.base import run_episode
from planner.policies.baselines import make_policy
from twin.model import Model
from twin.scenario import load_scenario

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402
from test_vehicle_mavsdk import MavsdkStation, position_e7, wait_for  # noqa: E402


def paper_2_mission():
    model = Model(load_scenario("paper-2"))
    _, actions = run_episode(model, make_policy("exact"))
    return plan_mission(model, actions, grid_origin(model.scenario))


def test_planner_plan_writes_a_qgc_wpl_file_that_reads_back_to_the_planned_items(tmp_path):
    out = tmp_path / "paper-2.waypoints"
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "plan", "paper-2", "--policy", "exact", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"{out}: 21 mission items, 16 slots, policy exact, planned G = 82"
    assert out.read_text().splitlines()[0] == "QGC WPL 110"
    assert read_wpl(out) == paper_2_mission().items


def test_the_planned_mission_starts_at_home_and_ends_landing_at_the_final_cell():
    mission = paper_2_mission()
    model = Model(load_scenario("paper-2"))
    origin = grid_origin(model.scenario)
    home = mission.items[0]
    assert (home.x, home.y) == tuple(map(to_e7, cell_to_geodetic((0, 5), 100.0, origin)))
    assert (home.x, home.y) == (to_e7(-35.363261), to_e7(149.165230))  # the start cell on CMAC
    land = mission.items[-1]
    assert (land.x, land.y) == tuple(map(to_e7, cell_to_geodetic((10, 5), 100.0, origin)))
    schedules = [(int(i.param1), int(i.param2)) for i in mission.items if i.command == 217]
    assert schedules == [(1, 6), (2, 12)]


def test_mavsdk_reads_mode_mission_and_position_from_planner_sitl_after_the_planners_upload():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc, url = start_sitl(f"tcp:127.0.0.1:{port}")
    mission = paper_2_mission()
    try:
        with GroundLink.connect(url, timeout_s=10) as link:  # the planner's own client
            upload_mission(link, mission.items, link.target_system, link.target_component)
            link.set_mode("GUIDED")
        station = MavsdkStation(f"tcpout://127.0.0.1:{port}")
        try:
            system = station.autopilot()
            telemetry = Telemetry(system)
            assert wait_for(telemetry.flight_mode, FlightMode.OFFBOARD) == FlightMode.OFFBOARD
            downloaded = MissionRaw(system).download_mission()
            # seq 0 is the vehicle's own home, as on ArduPilot; the rest as the planner sent them
            assert len(downloaded) == len(mission.items)
            assert [(d.seq, d.command, d.x, d.y) for d in downloaded[1:]] == [
                (i.seq, i.command, i.x, i.y) for i in mission.items[1:]
            ]
            assert [(d.param1, d.param2) for d in downloaded if d.command == 217] == [(1.0, 6.0), (2.0, 12.0)]
            home = (to_e7(-35.363261), to_e7(149.165230))
            assert wait_for(lambda: position_e7(telemetry), home) == home
        finally:
            station.close()
    finally:
        stop(proc)
