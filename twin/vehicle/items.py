"""The mission items the vehicle stores, and how ArduPilot converts what it receives into them.

`stored_mission_item` follows AP_Mission's round trip through its storage (frames, centimetre
altitudes, the parameters it keeps); `mission_item_from_float` turns a MISSION_ITEM's float
latitude and longitude into MISSION_ITEM_INT's integers the way ArduPilot does, in float32.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import (
    ABSOLUTE_ALT_FRAMES,
    LAT_E7_MAX,
    LOCATION_ALT_MAX_M,
    LOCATION_COMMANDS,
    LON_E7_MAX,
    MISSION_COMMANDS,
    RELATIVE_ALT_FRAMES,
)


class MissionItem(NamedTuple):
    """The fields of MISSION_ITEM_INT, as the vehicle stores and returns them."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION


def _f32(value: float) -> np.float32:
    return np.float32(value)


def _stored_uint(value: float, bits: int) -> int:
    """A float parameter as AP_Mission keeps it in an unsigned field: truncated, clamped."""
    if math.isnan(value):
        return 0
    highest = (1 << bits) - 1
    if math.isinf(value):
        return highest if value > 0 else 0
    return min(max(int(value), 0), highest)


def _stored_alt_m(z: float) -> float:
    """An altitude through AP_Mission's int32 centimetres and back (float32 on the wire)."""
    alt_cm = int(_f32(z) * _f32(100.0))
    return float(_f32(alt_cm) * _f32(0.01))


def stored_mission_item(item: MissionItem) -> tuple[int, MissionItem | None]:
    """`item` as ArduPilot stores it: (MAV_MISSION_RESULT, the item a download returns, or None).

    Follows AP_Mission::mavlink_int_to_mission_cmd and mission_cmd_to_mavlink_int for the
    commands in MISSION_COMMANDS; any other command is MAV_MISSION_UNSUPPORTED.
    """
    command = item.command
    if command not in MISSION_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED, None
    params = [0.0, 0.0, 0.0, 0.0]
    if command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF):
        params[0] = float(_stored_uint(item.param1, 16))  # hold time (s); pitch for planes
    elif command == mavlink.MAV_CMD_NAV_LAND:
        params[0] = float(_stored_uint(item.param1, 16))  # abort altitude (planes)
        params[3] = -1.0 if item.param4 < 0 else 1.0  # stored as the yaw direction flag
    elif command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        params[0] = float(_stored_uint(item.param1, 8))  # speed type
        params[1] = float(_f32(item.param2))  # m/s
        params[2] = float(_stored_uint(item.param3, 8))  # throttle %
    elif command == mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE:
        params[0] = float(_stored_uint(item.param1, 16))  # node id
        params[1:] = (float(_f32(p)) for p in (item.param2, item.param3, item.param4))
    frame, x, y, z = mavlink.MAV_FRAME_GLOBAL, 0, 0, 0.0
    if command in LOCATION_COMMANDS:
        if abs(item.x) > LAT_E7_MAX:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X, None
        if abs(item.y) > LON_E7_MAX:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y, None
        if math.isnan(item.z) or abs(item.z) >= LOCATION_ALT_MAX_M:
            return mavlink.MAV_MISSION_INVALID_PARAM7, None
        if item.frame in RELATIVE_ALT_FRAMES:
            frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        elif item.frame not in ABSOLUTE_ALT_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, None
        x, y, z = item.x, item.y, _stored_alt_m(item.z)
    p1, p2, p3, p4 = params
    stored = MissionItem(item.seq, frame, command, 0, 1, p1, p2, p3, p4, x, y, z, item.mission_type)
    return mavlink.MAV_MISSION_ACCEPTED, stored


def mission_item_from_float(msg) -> tuple[int, MissionItem | None]:
    """A MISSION_ITEM (float lat/lon) as MISSION_ITEM_INT, the way ArduPilot converts it."""
    if not abs(msg.x) <= 90.0:  # NaN fails too
        return mavlink.MAV_MISSION_INVALID_PARAM5_X, None
    if not abs(msg.y) <= 180.0:
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y, None
    x = int(_f32(msg.x) * _f32(1e7))  # float32 arithmetic: where the 13 cm go
    y = int(_f32(msg.y) * _f32(1e7))
    item = MissionItem(
        msg.seq,
        msg.frame,
        msg.command,
        msg.current,
        msg.autocontinue,
        msg.param1,
        msg.param2,
        msg.param3,
        msg.param4,
        x,
        y,
        msg.z,
        msg.mission_type,
    )
    return mavlink.MAV_MISSION_ACCEPTED, item
