"""MAVSDK, an independent MAVLink implementation, as the embedded vehicle's ground station."""

from __future__ import annotations

import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_fly import fly, start_sitl, stop
from test_vehicle import GUIDED, Ground, lat_lon_e7, survey_mission

from mission.fence import grid_fence
from planner.flight.plan import grid_origin
from twin.scenario import load_scenario
from twin.vehicle import EmbeddedVehicle, MissionItem
from twin.vehicle.params import PARAMS, REAL32

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem as MavsdkMissionItem  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

WAIT_S = 10.0


class MavsdkStation:
    """A MAVSDK ground station on one connection URL."""

    def __init__(self, connection_url: str):
        configuration = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        self.mavsdk = mavsdk.Mavsdk(configuration)
        assert self.mavsdk.add_any_connection(connection_url) == mavsdk.ConnectionResult.SUCCESS

    def autopilot(self):
        system = self.mavsdk.first_autopilot(WAIT_S)
        assert system is not None, "MAVSDK found no autopilot"
        return system

    def close(self) -> None:
        self.mavsdk.destroy()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_for(read, expected, timeout_s: float = WAIT_S):
    deadline = time.monotonic() + timeout_s
    value = read()
    while value != expected and time.monotonic() < deadline:
        time.sleep(0.05)
        value = read()
    return value


def position_e7(telemetry) -> tuple[int, int] | None:
    """MAVSDK's latest position as MAVLink integers, None before the first GLOBAL_POSITION_INT."""
    position = telemetry.position()
    if math.isnan(position.latitude_deg):
        return None
    return round(position.latitude_deg * 1e7), round(position.longitude_deg * 1e7)


def as_tuple(item) -> MissionItem:
    return MissionItem(
        item.seq,
        item.frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.x,
        item.y,
        item.z,
        item.mission_type,
    )


def test_mavsdk_over_tcp_sees_guided_downloads_the_mission_and_reads_the_position():
    with EmbeddedVehicle("tcp:127.0.0.1:0", speedup=20.0) as vehicle:
        ground = Ground(vehicle.url)
        assert ground.upload(survey_mission()) == 0
        assert ground.set_mode(GUIDED) == 0
        ground.close()
        station = MavsdkStation(f"tcpout://127.0.0.1:{vehicle.port}")
        try:
            system = station.autopilot()
            telemetry = Telemetry(system)
            # MAVSDK calls ArduCopter's GUIDED OFFBOARD and AUTO MISSION
            assert wait_for(telemetry.flight_mode, FlightMode.OFFBOARD) == FlightMode.OFFBOARD
            assert [as_tuple(item) for item in MissionRaw(system).download_mission()] == survey_mission()
            home = lat_lon_e7(0.0, 0.0)
            assert wait_for(lambda: position_e7(telemetry), home) == home
            assert telemetry.position().absolute_altitude_m == 584.0
        finally:
            station.close()


def test_mavsdk_over_udp_uploads_arms_takes_off_and_flies_the_mission():
    port = free_udp_port()
    station = MavsdkStation(f"udpin://127.0.0.1:{port}")
    try:
        with EmbeddedVehicle(f"udpout:127.0.0.1:{port}", speedup=50.0) as vehicle:
            system = station.autopilot()
            telemetry, action, mission = Telemetry(system), Action(system), MissionRaw(system)
            # MAVSDK insists on one item marked current
            items = [item._replace(current=1) if item.seq == 0 else item for item in survey_mission()]
            mission.upload_mission([MavsdkMissionItem(*item) for item in items])
            assert vehicle.snapshot().mission_count == len(items)
            action.set_takeoff_altitude(5.0)
            action.arm()
            action.takeoff()
            assert wait_for(telemetry.flight_mode, FlightMode.OFFBOARD) == FlightMode.OFFBOARD
            assert wait_for(lambda: round(telemetry.position().relative_altitude_m, 2), 5.0) == 5.0
            mission.start_mission()
            assert wait_for(telemetry.flight_mode, FlightMode.MISSION) == FlightMode.MISSION
            assert wait_for(lambda: len(vehicle.schedule_events), 2) == 2
            assert [(e.node, e.slot) for e in vehicle.schedule_events] == [(2, 1), (1, 2)]
            assert wait_for(telemetry.armed, False) is False  # NAV_LAND lands and disarms
            landed_at = vehicle.snapshot().position
            landed_e7 = (round(landed_at.lat_deg * 1e7), round(landed_at.lon_deg * 1e7))
            assert wait_for(lambda: position_e7(telemetry), landed_e7) == landed_e7
    finally:
        station.close()


def test_mavsdk_on_planner_sitl_fetches_every_parameter_sets_one_and_reads_it_back():
    proc, url = start_sitl("tcp:127.0.0.1:0", speedup="20")
    station = MavsdkStation(f"tcpout://127.0.0.1:{url.rsplit(':', 1)[1]}")
    try:
        param = Param(station.autopilot())
        every = param.get_all_params()
        fetched = {p.name: p.value for p in every.int_params} | {p.name: p.value for p in every.float_params}
        assert set(fetched) == {spec.name for spec in PARAMS}
        assert {p.name for p in every.float_params} == {s.name for s in PARAMS if s.param_type == REAL32}
        assert fetched["WPNAV_SPEED"] == 1000.0 and fetched["FENCE_ACTION"] == 1
        param.set_param_float("WPNAV_SPEED", 750.0)
        assert param.get_param_float("WPNAV_SPEED") == 750.0
        param.set_param_int("FS_GCS_ENABLE", 5)
        assert param.get_param_int("FS_GCS_ENABLE") == 5
    finally:
        station.close()
        stop(proc)


@pytest.mark.slow
def test_mavsdk_downloads_the_fence_the_planner_uploaded_before_arming():
    proc, url = start_sitl("tcp:127.0.0.1:0", speedup="100")
    station = None
    try:
        result = fly("--connect", url)
        assert result.returncode == 0, result.stderr
        assert "-- Fence: the grid plus 20 m (4 vertices), FENCE_TYPE = 4, FENCE_ENABLE = 1" in result.stdout
        station = MavsdkStation(f"tcpout://127.0.0.1:{url.rsplit(':', 1)[1]}")
        fence = MissionRaw(station.autopilot()).download_geofence()
        scenario = load_scenario("paper-2")
        expected = grid_fence(scenario.grid_size, scenario.cell_size_m, grid_origin(scenario), 20.0)
        assert [(i.seq, i.command, i.param1, i.x, i.y, i.mission_type) for i in fence] == [
            (e.seq, e.command, e.param1, e.x, e.y, mavlink.MAV_MISSION_TYPE_FENCE) for e in expected
        ]
    finally:
        if station is not None:
            station.close()
        stop(proc)
