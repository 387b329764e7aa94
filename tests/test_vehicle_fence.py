"""The fence mission type on the embedded vehicle: storage, validation, SYS_STATUS's GEOFENCE flags."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.control import CommandRefused, GroundLink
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


def test_a_fence_with_home_outside_the_grid_is_the_hull_of_both():
    origin = GeoOrigin(*CMAC_ORIGIN)
    home = pymap3d.enu2geodetic(-300.0, 400.0, 0.0, *CMAC_ORIGIN)[:2]  # 500 m from cell (0, 0)
    items = grid_fence(3, 100.0, origin, 20.0, home=(float(home[0]), float(home[1])))
    polygon = [
        tuple(pymap3d.geodetic2enu(i.x / 1e7, i.y / 1e7, CMAC_ORIGIN[2], *CMAC_ORIGIN)[:2]) for i in items
    ]
    assert all(i.param1 == len(items) for i in items)
    for east_m, north_m in [(-300.0, 400.0), (-50.0, -50.0), (250.0, 250.0), (-150.0, 200.0)]:
        assert point_in_polygon((east_m, north_m), polygon)  # home, the grid's corners, the ferry leg
    assert not point_in_polygon((-340.0, 400.0), polygon)  # beyond home's margin
    # counter-clockwise, as the unturned square is: the shoelace area is positive
    area = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(polygon, polygon[1:] + polygon[:1]))
    assert area > 0


def test_an_enabled_fence_the_vehicle_is_outside_refuses_arming(link):
    # a 3 x 3 grid of 10 m cells whose cell (0, 0) is 200 m east of the vehicle: home is outside
    away = pymap3d.enu2geodetic(200.0, 0.0, 0.0, *CMAC_ORIGIN)
    fence = grid_fence(3, 10.0, GeoOrigin(float(away[0]), float(away[1]), CMAC_ORIGIN[2]), 5.0)
    target = (link.target_system, link.target_component)
    upload_mission(link, fence, *target, mission_type=FENCE)
    set_param(link, *target, "FENCE_ENABLE", 1.0, mavlink.MAV_PARAM_TYPE_INT8)
    link.set_mode("GUIDED")
    with link.inbox(("STATUSTEXT",)) as box:
        with pytest.raises(CommandRefused):
            link.arm()
        texts = [m.text for m in iter(lambda: box.get(0.5), None)]
    assert "PreArm: Fence: vehicle outside fence" in texts
    assert not link.vehicle.snapshot().armed


def test_a_fence_item_read_as_legacy_mission_item_has_ardupilots_float32_degrees(link):
    def legacy(e7: int) -> float:  # ArduPilot's float32 product
        return float(np.float32(np.float32(e7) * np.float32(1e-7)))

    grid = grid_fence(3, 10.0, GeoOrigin(*CMAC_ORIGIN), 5.0)
    # moved by under a metre to where the double product rounds to another float32
    offset = next(d for d in range(200) if np.float32((grid[1].x + d) * 1e-7) != legacy(grid[1].x + d))
    fence = [replace(item, x=item.x + offset, y=item.y + offset) for item in grid]
    target = (link.target_system, link.target_component)
    upload_mission(link, fence, *target, mission_type=FENCE)
    stored = fence[1]
    with link.inbox(("MISSION_ITEM",)) as box:
        link.send(mavlink.MAVLink_mission_request_message(*target, stored.seq, FENCE))
        answer = box.get(3.0)
    assert answer is not None and answer.mission_type == FENCE and answer.seq == stored.seq
    # the same float32 product the mission's legacy answer gives, not the double one
    assert answer.x == legacy(stored.x) and answer.y == legacy(stored.y)


@pytest.mark.parametrize("lat_deg", [float("inf"), float("nan"), 91.0])
def test_a_float_fence_item_with_no_latitude_is_refused_not_a_crash(link, lat_deg):
    target = (link.target_system, link.target_component)
    with link.inbox(("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")) as box:
        link.send(mavlink.MAVLink_mission_count_message(*target, 1, FENCE))
        assert box.get(3.0) is not None  # the request for item 0
        vertex = mavlink.MAVLink_mission_item_message(
            *target,
            0,
            0,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            0,
            1,
            1.0,
            0,
            0,
            0,
            lat_deg,
            149.0,
            0,
            FENCE,
        )
        link.send(vertex)
        answer = box.get(3.0)
    assert answer is not None and answer.get_type() == "MISSION_ACK"
    assert answer.type == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert download_mission(link, *target, mission_type=FENCE) == []  # and it still answers
