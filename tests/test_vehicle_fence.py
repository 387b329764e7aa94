"""The fence mission type on the embedded vehicle: storage, validation, SYS_STATUS's GEOFENCE flags."""

from __future__ import annotations

from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.control import GroundLink
from mission.fence import grid_fence, grid_fence_enu
from mission.geo import GeoOrigin
from mission.params import set_param
from mission.protocol import MissionError, clear_mission, download_mission, upload_mission
from twin.vehicle import CMAC_ORIGIN, EmbeddedVehicle
from twin.vehicle.fence import point_in_polygon

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


@pytest.fixture
def link():
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=20.0) as vehicle:
        with GroundLink.connect(f"udpout:127.0.0.1:{vehicle.port}") as ground:
            ground.vehicle = vehicle
            yield ground


def flags(link: GroundLink) -> tuple[bool, bool, bool]:
    link.wait_for(("SYS_STATUS",), timeout_s=3.0)  # one after the change
    status = link.wait_for(("SYS_STATUS",), timeout_s=3.0)
    assert status is not None
    return (
        bool(status.onboard_control_sensors_present & GEOFENCE),
        bool(status.onboard_control_sensors_enabled & GEOFENCE),
        bool(status.onboard_control_sensors_health & GEOFENCE),
    )


def test_point_in_polygon():
    square = grid_fence_enu(2, 10.0, 0.0)  # -5 .. 15 on both axes
    assert point_in_polygon((0.0, 0.0), square) and point_in_polygon((14.9, -4.9), square)
    assert not point_in_polygon((15.1, 0.0), square) and not point_in_polygon((0.0, -5.1), square)


def test_a_fence_round_trips_and_clears_and_an_invalid_one_keeps_the_old(link):
    fence = grid_fence(3, 10.0, GeoOrigin(*CMAC_ORIGIN), 5.0)
    target = (link.target_system, link.target_component)
    upload_mission(link, fence, *target, mission_type=FENCE)
    assert download_mission(link, *target, mission_type=FENCE) == fence
    two_vertices = [replace(item, param1=2.0) for item in fence[:2]]
    with pytest.raises(MissionError, match="INVALID"):
        upload_mission(link, two_vertices, *target, mission_type=FENCE)
    assert download_mission(link, *target, mission_type=FENCE) == fence
    assert download_mission(link, *target) != []  # the mission (HOME) is apart from the fence
    clear_mission(link, *target, mission_type=FENCE)
    assert download_mission(link, *target, mission_type=FENCE) == []


def test_geofence_flags_follow_the_fence_and_a_breach_disarmed_only_clears_health(link):
    target = (link.target_system, link.target_component)
    assert flags(link) == (False, False, True)  # no fence: nothing to breach
    # a fence 200 m north of home: the vehicle, on the ground at home, is outside it
    away = grid_fence(2, 10.0, GeoOrigin(-35.361461, 149.165230, 584.0), 0.0)
    upload_mission(link, away, *target, mission_type=FENCE)
    assert flags(link) == (True, False, True)  # stored, FENCE_ENABLE 0
    set_param(link, *target, "FENCE_ENABLE", 1, mavlink.MAV_PARAM_TYPE_INT8)
    assert flags(link) == (True, True, False)  # enabled and breached
    assert link.telemetry().mode == "STABILIZE"  # disarmed: no action
    set_param(link, *target, "FENCE_ACTION", 0, mavlink.MAV_PARAM_TYPE_INT8)
    assert flags(link)[:2] == (True, False)  # report only is not "enabled" in SYS_STATUS
