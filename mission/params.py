"""The MAVLink parameter protocol, ground side: read one, set one, fetch them all.

Runs over any `mission.channel.Channel` (a `mission.control.GroundLink`, or a bare pymavlink
connection). Every wait is bounded and lost messages are made good by asking again: PARAM_SET is
resent until the vehicle echoes the parameter with PARAM_VALUE, PARAM_REQUEST_READ until it
answers, and after PARAM_REQUEST_LIST each index still missing is asked for by PARAM_REQUEST_READ.
Values travel as float, which ArduPilot casts to the parameter's type (MAV_PARAM_TYPE).
"""

from __future__ import annotations

import time
from typing import NamedTuple

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.channel import Channel, channel_of

PARAM_TIMEOUT_S = 1.0
PARAM_RETRIES = 5
LIST_QUIET_S = 1.0  # after PARAM_REQUEST_LIST, this long without a PARAM_VALUE ends the burst


class ParamValue(NamedTuple):
    """One parameter as PARAM_VALUE reports it."""

    value: float
    param_type: int  # MAV_PARAM_TYPE
    param_index: int
    param_count: int


class ParamProtocolError(Exception):
    """A parameter the vehicle does not answer for: unknown to it, or the link is down."""


def _param_id(raw: str | bytes) -> str:
    text = raw.decode("ascii", errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]


def _from_vehicle(message, target_system: int) -> bool:
    return message.get_srcSystem() == target_system


def _value(message) -> ParamValue:
    return ParamValue(message.param_value, message.param_type, message.param_index, message.param_count)


def _send_until_answered(
    channel: Channel, request, target_system: int, name: str, timeout_s: float, retries: int
) -> ParamValue | None:
    """Send `request` up to 1 + `retries` times until the vehicle's PARAM_VALUE for `name` comes."""
    with channel.inbox(("PARAM_VALUE",)) as box:
        for _ in range(1 + retries):
            channel.send(request)
            deadline = time.monotonic() + timeout_s
            while (remaining_s := deadline - time.monotonic()) > 0:
                message = box.get(remaining_s)
                if (
                    message is not None
                    and _from_vehicle(message, target_system)
                    and _param_id(message.param_id) == name
                ):
                    return _value(message)
    return None


def read_param(
    conn: mavutil.mavfile | Channel,
    target_system: int,
    target_component: int,
    name: str,
    *,
    timeout_s: float = PARAM_TIMEOUT_S,
    retries: int = PARAM_RETRIES,
) -> ParamValue:
    """Parameter `name` (PARAM_REQUEST_READ by name); ParamProtocolError when it never comes."""
    channel = channel_of(conn)
    request = mavlink.MAVLink_param_request_read_message(target_system, target_component, name.encode(), -1)
    answer = _send_until_answered(channel, request, target_system, name, timeout_s, retries)
    if answer is not None:
        return answer
    raise ParamProtocolError(f"parameter {name}: no answer from the vehicle after {retries} retries")


def set_param(
    conn: mavutil.mavfile | Channel,
    target_system: int,
    target_component: int,
    name: str,
    value: float,
    param_type: int = mavlink.MAV_PARAM_TYPE_REAL32,
    *,
    timeout_s: float = PARAM_TIMEOUT_S,
    retries: int = PARAM_RETRIES,
) -> ParamValue:
    """Set `name` to `value` (PARAM_SET until the PARAM_VALUE echo); returns what the vehicle stored.

    ArduPilot answers a set of a parameter it does not have with nothing: ParamProtocolError.
    """
    channel = channel_of(conn)
    request = mavlink.MAVLink_param_set_message(
        target_system, target_component, name.encode(), value, param_type
    )
    answer = _send_until_answered(channel, request, target_system, name, timeout_s, retries)
    if answer is not None:
        return answer
    raise ParamProtocolError(
        f"parameter {name}: the vehicle did not echo the set after {retries} retries (no such parameter?)"
    )


def fetch_params(
    conn: mavutil.mavfile | Channel,
    target_system: int,
    target_component: int,
    *,
    timeout_s: float = PARAM_TIMEOUT_S,
    retries: int = PARAM_RETRIES,
) -> dict[str, ParamValue]:
    """Every parameter: PARAM_REQUEST_LIST, then each missing index asked for by PARAM_REQUEST_READ."""
    channel = channel_of(conn)
    found: dict[int, tuple[str, ParamValue]] = {}
    count: int | None = None
    with channel.inbox(("PARAM_VALUE",)) as box:

        def drain(quiet_s: float) -> None:
            nonlocal count
            while (message := box.get(quiet_s)) is not None:
                if not _from_vehicle(message, target_system):
                    continue
                count = message.param_count
                found[message.param_index] = (_param_id(message.param_id), _value(message))

        channel.send(mavlink.MAVLink_param_request_list_message(target_system, target_component))
        drain(timeout_s + LIST_QUIET_S)
        for _ in range(retries):
            if count is None:
                channel.send(mavlink.MAVLink_param_request_list_message(target_system, target_component))
            else:
                missing = [index for index in range(count) if index not in found]
                if not missing:
                    break
                for index in missing:
                    channel.send(
                        mavlink.MAVLink_param_request_read_message(
                            target_system, target_component, b"", index
                        )
                    )
            drain(timeout_s)
    if count is None:
        raise ParamProtocolError(f"no parameters from the vehicle after {retries} retries")
    missing = [index for index in range(count) if index not in found]
    if missing:
        raise ParamProtocolError(
            f"{len(missing)} of {count} parameters never came (indices {missing[:5]} ...)"
        )
    return dict(found[index] for index in range(count))
