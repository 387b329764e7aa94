"""The embedded vehicle answers hostile commands by the protocol (real UDP on 127.0.0.1)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_vehicle import Ground, take_off

from twin.vehicle import GUIDED, EmbeddedVehicle

DENIED = mavlink.MAV_RESULT_DENIED
NAN, INF = math.nan, math.inf


@pytest.fixture
def vehicle():
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=20.0) as vehicle:
        yield vehicle


@pytest.fixture
def ground(vehicle):
    station = Ground(vehicle.url)
    yield station
    station.close()


@pytest.mark.parametrize(
    "command, params",
    [
        (mavlink.MAV_CMD_DO_SET_MODE, (NAN, GUIDED)),
        (mavlink.MAV_CMD_DO_SET_MODE, (1, INF)),
        (mavlink.MAV_CMD_DO_SET_MODE, (1, -4)),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,)),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (2,)),
        (mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, INF)),
        (mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1e9)),
        (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, (-INF,)),
        (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, (70000,)),
        (mavlink.MAV_CMD_DO_CHANGE_SPEED, (0, INF)),
        (mavlink.MAV_CMD_USER_1, (1, NAN)),
        (mavlink.MAV_CMD_USER_1, (INF, 3)),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1000)),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (33, -INF)),
        (mavlink.MAV_CMD_REQUEST_MESSAGE, (1e30,)),
    ],
)
def test_non_finite_or_out_of_range_parameters_are_denied(ground, vehicle, command, params):
    before = vehicle.snapshot()
    assert ground.command(command, *params) == DENIED
    after = vehicle.snapshot()
    assert (after.mode, after.armed, after.landed) == (before.mode, before.armed, before.landed)


def test_a_reposition_to_a_non_finite_altitude_is_denied_and_the_vehicle_holds(ground, vehicle):
    take_off(ground, vehicle)
    for alt_m, flags in ((NAN, 0), (INF, 0), (-1e9, 0), (10.0, NAN)):
        ground.mav.command_int_send(
            1, 1, 6, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, flags, 0, NAN, 0, 0, alt_m
        )
        ack = ground.expect("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_REPOSITION)
        assert ack.result == DENIED
    assert math.isfinite(vehicle.snapshot().body.up_m)


def test_a_position_target_with_a_nan_altitude_is_ignored(ground, vehicle):
    take_off(ground, vehicle, alt_m=10.0)
    ground.mav.set_position_target_global_int_send(0, 1, 1, 6, 0x0DF8, 0, 0, NAN, *[0.0] * 8)
    ground.expect("HEARTBEAT")
    assert vehicle.snapshot().body.up_m == 10.0


def test_unknown_commands_are_unsupported(ground):
    assert ground.command(4242) == mavlink.MAV_RESULT_UNSUPPORTED


def test_mission_start_during_an_upload_is_temporarily_rejected(ground):
    ground.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_MISSION)
    ground.expect("MISSION_REQUEST_INT")
    rejected = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert ground.command(mavlink.MAV_CMD_MISSION_START) == rejected
    assert ground.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1) == rejected


def test_a_count_over_capacity_is_no_space(ground):
    ground.mav.mission_count_send(1, 1, 65535, mavlink.MAV_MISSION_TYPE_MISSION)
    assert ground.expect("MISSION_ACK").type == mavlink.MAV_MISSION_NO_SPACE


def test_a_script_message_item_with_an_infinite_node_is_stored_clamped(ground, vehicle):
    ground.mav.mission_count_send(1, 1, 2, mavlink.MAV_MISSION_TYPE_MISSION)
    ground.expect("MISSION_REQUEST_INT", lambda m: m.seq == 0)
    ground.mav.mission_item_int_send(1, 1, 0, 0, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    ground.expect("MISSION_REQUEST_INT", lambda m: m.seq == 1)
    script = mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE
    ground.mav.mission_item_int_send(1, 1, 1, 0, script, 0, 1, INF, NAN, 0, 0, 0, 0, 0, 0)
    assert ground.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    ground.mav.mission_request_int_send(1, 1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    item = ground.expect("MISSION_ITEM_INT", lambda m: m.seq == 1)
    assert item.param1 == 65535 and math.isnan(item.param2)
