"""mission.items: named mission commands, MissionItem records, MISSION_ITEM_INT, and build_mission."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geo import CMAC, GeoOrigin, cell_to_geodetic, to_e7
from mission.items import (
    Land,
    MissionItem,
    ScheduleUpdate,
    Takeoff,
    Waypoint,
    build_mission,
    float32,
    from_message,
    from_record,
    to_message,
    to_record,
    waypoint_slots,
)

REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def record(seq, frame, command, param1=0.0, param2=0.0, x=0, y=0, z=0.0):
    return MissionItem(
        seq=seq,
        frame=frame,
        command=command,
        current=0,
        autocontinue=1,
        param1=param1,
        param2=param2,
        param3=0.0,
        param4=0.0,
        x=x,
        y=y,
        z=z,
    )


def cell_xy(cell):
    """x and y of a 100 m cell's centre around CMAC, as integer degrees * 1e7."""
    lat_deg, lon_deg = cell_to_geodetic(cell, 100.0, CMAC)
    return dict(x=to_e7(lat_deg), y=to_e7(lon_deg))


def test_takeoff_is_nav_takeoff_at_relative_altitude_where_the_vehicle_stands():
    assert to_record(Takeoff(alt_m=100.0), 1) == record(1, REL, mavlink.MAV_CMD_NAV_TAKEOFF, z=100.0)


def test_waypoint_is_nav_waypoint_with_hold_in_param1_and_e7_position():
    assert to_record(Waypoint(-35.3587548, 149.16523, 100.0, hold_s=2.5), 4) == record(
        4, REL, mavlink.MAV_CMD_NAV_WAYPOINT, param1=2.5, x=-353587548, y=1491652300, z=100.0
    )


def test_schedule_update_is_do_send_script_message_in_the_mission_frame():
    item = to_record(ScheduleUpdate(node=2, slot=7), 5)
    assert item == record(
        5, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=2.0, param2=7.0
    )
    assert (item.frame, item.command) == (2, 217)


def test_land_is_nav_land_at_a_position():
    assert to_record(Land(-35.3587543, 149.1762316), 15) == record(
        15, REL, mavlink.MAV_CMD_NAV_LAND, x=-353587543, y=1491762316
    )


def test_current_is_carried():
    assert to_record(Takeoff(10.0), 0, current=1).current == 1


def test_records_hold_float32_params_as_the_link_does():
    item = to_record(Waypoint(0.0, 0.0, 100.1, hold_s=0.1), 0)
    assert item.param1 == float32(0.1) == 0.10000000149011612
    assert item.z == float32(100.1) == 100.0999984741211


@pytest.mark.parametrize(
    "command",
    [
        Takeoff(alt_m=100.0),
        Waypoint(lat_deg=-35.3587548, lon_deg=149.16523, alt_m=100.0, hold_s=2.0),
        ScheduleUpdate(node=3, slot=12),
        Land(lat_deg=-35.3587543, lon_deg=149.1762316),
    ],
)
def test_named_commands_come_back_from_their_records(command):
    assert from_record(to_record(command, 3)) == command


def test_schedule_update_with_a_fractional_node_is_an_error():
    expected = r"mission item 4: the node \(param1\) must be a whole number, got 1.5"
    with pytest.raises(ValueError, match=expected):
        from_record(record(4, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=1.5))


def test_a_command_the_planner_does_not_use_is_named_in_the_error():
    expected = "mission item 2: command MAV_CMD_DO_CHANGE_SPEED is not one the planner uses"
    with pytest.raises(ValueError, match=expected):
        from_record(record(2, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED))


records = st.builds(
    MissionItem,
    seq=st.integers(0, 65535),
    frame=st.sampled_from([0, 2, 3, 6]),
    command=st.integers(0, 65535),
    current=st.integers(0, 1),
    autocontinue=st.integers(0, 1),
    param1=st.floats(-1e6, 1e6),
    param2=st.floats(-1e6, 1e6),
    param3=st.floats(-1e6, 1e6),
    param4=st.floats(-1e6, 1e6),
    x=st.integers(-900_000_000, 900_000_000),
    y=st.integers(-1_800_000_000, 1_800_000_000),
    z=st.floats(-1e4, 1e4),
)


@given(records, st.integers(0, 255), st.integers(0, 255), st.sampled_from([0, 1, 2]))
def test_records_survive_a_packed_mission_item_int(item, target_system, target_component, mission_type):
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    packet = to_message(item, target_system, target_component, mission_type).pack(mav)
    decoded = mavlink.MAVLink(None).decode(bytearray(packet))
    assert decoded.get_type() == "MISSION_ITEM_INT"
    assert (decoded.target_system, decoded.target_component, decoded.mission_type) == (
        target_system,
        target_component,
        mission_type,
    )
    assert from_message(decoded) == item


def test_build_mission_lays_out_home_takeoff_slot_waypoints_updates_and_land():
    route = [(0, 5), (0, 6), (1, 6), (1, 6)]  # L_u(1) .. L_u(4): the last slot idles
    schedule = [1, 0, 2]
    items = build_mission(route, schedule, 100.0, 100.0, CMAC)
    assert items == [
        record(0, REL, mavlink.MAV_CMD_NAV_WAYPOINT, x=-353587548, y=1491652300, z=0.0),  # L_u(1)
        record(1, REL, mavlink.MAV_CMD_NAV_TAKEOFF, z=100.0),
        record(2, REL, mavlink.MAV_CMD_NAV_WAYPOINT, x=-353587548, y=1491652300, z=100.0),
        record(3, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=1.0, param2=1.0),
        record(4, REL, mavlink.MAV_CMD_NAV_WAYPOINT, **cell_xy((0, 6)), z=100.0),
        record(5, REL, mavlink.MAV_CMD_NAV_WAYPOINT, **cell_xy((1, 6)), z=100.0),
        record(6, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE, param1=2.0, param2=3.0),
        record(7, REL, mavlink.MAV_CMD_NAV_LAND, **cell_xy((1, 6))),
    ]


def test_build_mission_without_home_starts_with_takeoff_for_px4():
    items = build_mission([(0, 0), (1, 0)], [0], 100.0, 50.0, CMAC, home=False)
    assert [from_record(item) for item in items] == [
        Takeoff(50.0),
        Waypoint(CMAC.lat_deg, CMAC.lon_deg, 50.0),
        Land(*(v / 1e7 for v in cell_xy((1, 0)).values())),
    ]


def test_build_mission_uses_the_given_origin():
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    home = from_record(build_mission([(0, 0), (0, 0)], [0], 100.0, 30.0, origin)[0])
    assert home == Waypoint(47.397742, 8.545594, 0.0)


def test_build_mission_needs_one_more_cell_than_slots():
    expected = r"a route of tau \+ 1 cells needs a schedule of tau slots: got 3 cells and 3 slots"
    with pytest.raises(ValueError, match=expected):
        build_mission([(0, 5), (0, 6), (1, 6)], [1, 0, 2], 100.0, 100.0)


def test_build_mission_rejects_a_negative_node():
    with pytest.raises(ValueError, match="slot 2: node -1 is not 0"):
        build_mission([(0, 5), (0, 6), (1, 6)], [1, -1], 100.0, 100.0)


def test_waypoint_slots_maps_each_slot_waypoint_seq_to_its_slot():
    items = build_mission([(0, 5), (0, 6), (1, 6), (1, 6)], [1, 0, 2], 100.0, 100.0)
    assert waypoint_slots(items) == {2: 1, 4: 2, 5: 3}
    assert waypoint_slots(build_mission([(0, 5), (0, 6)], [1], 100.0, 100.0, home=False)) == {1: 1}


def test_float32_of_a_nan_is_a_nan():
    assert math.isnan(float32(math.nan))
