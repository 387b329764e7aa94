"""Command parameters checked before a command runs, so that every command gets a COMMAND_ACK.

ArduPilot converts each float parameter it reads to the integer field it needs (a mode, a
sequence number, a message id) or uses it as a physical quantity; a NaN, an infinity or a value
outside that field's range would be undefined there and raised an exception here. Such a command
is answered MAV_RESULT_DENIED before it runs. `denied_params` names the parameters each command
reads (COMMAND_LONG's param1..param7; COMMAND_INT's x, y, z in their places) and their ranges;
a command not listed reads none, or checks its own (DO_REPOSITION).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import LAT_E7_MAX, LOCATION_ALT_MAX_M, LON_E7_MAX

UINT8_MAX = (1 << 8) - 1
UINT16_MAX = (1 << 16) - 1
UINT32_MAX = (1 << 32) - 1
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
MESSAGE_ID_MAX = (1 << 24) - 1  # MAVLink 2 message ids are 24 bits

# command: {parameter index (0 = param1): (lowest, highest)}, both inclusive.
PARAM_RANGES: dict[int, dict[int, tuple[float, float]]] = {
    mavlink.MAV_CMD_DO_SET_MODE: {0: (0, UINT8_MAX), 1: (0, UINT32_MAX)},  # base mode, custom mode
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: {0: (0, 1)},  # 1 arm, 0 disarm; param2 is compared only
    mavlink.MAV_CMD_NAV_TAKEOFF: {6: (-LOCATION_ALT_MAX_M, LOCATION_ALT_MAX_M)},  # altitude (m)
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: {0: (0, UINT16_MAX)},  # mission seq
    mavlink.MAV_CMD_DO_CHANGE_SPEED: {1: (-math.inf, math.inf)},  # speed (m/s): finite
    mavlink.MAV_CMD_USER_1: {0: (0, UINT16_MAX), 1: (INT32_MIN, INT32_MAX)},  # node id, slot
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: {0: (0, MESSAGE_ID_MAX), 1: (INT32_MIN, INT32_MAX)},  # id, us
    mavlink.MAV_CMD_REQUEST_MESSAGE: {0: (0, MESSAGE_ID_MAX)},  # message id
}


def finite_in(value: float, lowest: float, highest: float) -> bool:
    """Whether `value` is a finite number in [lowest, highest]."""
    return math.isfinite(value) and lowest <= value <= highest


def denied_params(command: int, params: tuple[float, ...]) -> str | None:
    """Why `command` with `params` is MAV_RESULT_DENIED (which parameter, what it must be), or None."""
    for index, (lowest, highest) in PARAM_RANGES.get(command, {}).items():
        value = params[index]
        if not finite_in(value, lowest, highest):
            return f"param{index + 1} {value!r} is not a finite number in [{lowest:g}, {highest:g}]"
    return None


def position_ok(x_e7: int, y_e7: int, z_m: float) -> bool:
    """A commanded position: latitude and longitude in range, a finite altitude a Location can hold."""
    in_range = abs(x_e7) <= LAT_E7_MAX and abs(y_e7) <= LON_E7_MAX
    return in_range and finite_in(z_m, -LOCATION_ALT_MAX_M, LOCATION_ALT_MAX_M)
