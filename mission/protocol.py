"""The MAVLink mission protocol, ground side: upload, download and clear a vehicle's mission.

Runs over a bare pymavlink connection or any `mission.channel.Channel` (such as
`mission.control.GroundLink`). Timeouts and retries follow the spec and QGroundControl
(docs/mavlink.md): 250 ms per item, 1500 ms for an acknowledgement, 5 retries. Every wait is bounded,
and lost messages are made good by resending, so transfers complete over a lossy link.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.channel import Channel, Inbox, channel_of
from mission.items import MissionItem, from_message, to_message

ITEM_TIMEOUT_S = 0.25
ACK_TIMEOUT_S = 1.5
RETRIES = 5

_REQUESTS = ("MISSION_REQUEST", "MISSION_REQUEST_INT")
# ArduPilot answers an item it did not expect with INVALID_SEQUENCE and keeps going: not a refusal.
_NOT_REFUSALS = (mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_INVALID_SEQUENCE)


class MissionError(Exception):
    """A mission transfer that the vehicle refused or that did not complete."""


def mission_result_name(result: int) -> str:
    """The MAV_MISSION_RESULT name of `result`, or the number when it has none."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


def _addressed(
    message: mavlink.MAVLink_message,
    channel: Channel,
    target_system: int,
    target_component: int,
    mission_type: int,
) -> bool:
    """Whether `message` comes from the vehicle, for us, about this mission type."""
    if message.get_srcSystem() != target_system:
        return False
    if target_component and message.get_srcComponent() != target_component:
        return False
    if message.target_system not in (channel.source_system, 0):
        return False
    return message.mission_type == mission_type


def _next(
    inbox: Inbox, deadline: float, accept: Callable[[mavlink.MAVLink_message], bool]
) -> mavlink.MAVLink_message | None:
    """The next accepted message before `deadline` (time.monotonic), or None."""
    while (remaining_s := deadline - time.monotonic()) > 0:
        message = inbox.get(remaining_s)
        if message is not None and accept(message):
            return message
    return None


def _check_sequence(items: list[MissionItem]) -> None:
    for index, item in enumerate(items):
        if item.seq != index:
            raise ValueError(f"mission item {index} has seq {item.seq}: items must be numbered 0, 1, 2, ...")


def upload_mission(
    conn: mavutil.mavfile | Channel,
    items: list[MissionItem],
    target_system: int,
    target_component: int,
    *,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    item_timeout_s: float = ITEM_TIMEOUT_S,
    ack_timeout_s: float = ACK_TIMEOUT_S,
    retries: int = RETRIES,
) -> None:
    """Write `items` (numbered 0, 1, ...) to the vehicle as its mission; MissionError if it refuses.

    MISSION_COUNT, then every MISSION_REQUEST_INT or MISSION_REQUEST answered with MISSION_ITEM_INT,
    in whatever order and as often as the vehicle asks, until MISSION_ACK. The vehicle drives the
    transfer and re-requests what it lost; no item is sent unasked, since a duplicate item is
    stored twice by MAVSDK. MISSION_COUNT is resent when no request comes within
    `item_timeout_s`, up to `retries` times; the transfer restarts with MISSION_COUNT (up to
    `retries` restarts) when the vehicle falls silent for `retries` waits of `ack_timeout_s` in
    the middle or cancels the transfer (ArduPilot gives up after 8 s without an item, with
    MISSION_ACK OPERATION_CANCELLED), or for one once all items are sent (the
    acknowledgement may have been lost after the vehicle took the mission). A transfer that has
    not ended after (retries + 1) * (len(items) + 1) acknowledgement timeouts fails.
    """
    _check_sequence(items)
    channel = channel_of(conn)
    count = len(items)
    count_message = mavlink.MAVLink_mission_count_message(
        target_system, target_component, count, mission_type
    )

    def accept(message: mavlink.MAVLink_message) -> bool:
        return _addressed(message, channel, target_system, target_component, mission_type)

    with channel.inbox((*_REQUESTS, "MISSION_ACK")) as inbox:
        channel.send(count_message)
        count_resends = restarts = silent_waits = 0
        highest = -1  # the highest seq asked for since the last MISSION_COUNT; -1: none yet
        budget_s = (retries + 1) * (count + 1) * ack_timeout_s
        give_up_at = time.monotonic() + budget_s
        while True:
            if time.monotonic() > give_up_at:
                raise MissionError(f"mission upload failed: not complete after {budget_s:.1f} s")
            wait_s = item_timeout_s if highest < 0 and count else ack_timeout_s
            message = _next(inbox, time.monotonic() + wait_s, accept)
            # the vehicle gave the transfer up (ArduPilot: 8 s without an item, a lossy link): as
            # when it falls silent, the transfer restarts
            cancelled = (
                message is not None
                and message.get_type() == "MISSION_ACK"
                and message.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
                and highest >= 0
            )
            if message is None or cancelled:
                if highest < 0:
                    count_resends += 1
                    if count_resends > retries:
                        raise MissionError(
                            f"mission upload failed: no request for item 0 from the "
                            f"vehicle after {retries} retries"
                        )
                else:
                    silent_waits += 1
                    if not cancelled and highest < count - 1 and silent_waits < retries:
                        continue  # the vehicle re-requests what it lost
                    restarts += 1
                    if restarts > retries:
                        if cancelled:
                            raise MissionError(
                                f"mission upload failed: the vehicle cancelled it "
                                f"(MAV_MISSION_OPERATION_CANCELLED) after {retries} restarts"
                            )
                        waiting_for = (
                            "MISSION_ACK" if highest == count - 1 else f"request for item {highest + 1}"
                        )
                        raise MissionError(
                            f"mission upload failed: no {waiting_for} from the vehicle "
                            f"after {retries} restarts"
                        )
                    highest, silent_waits = -1, 0
                channel.send(count_message)
                continue
            if message.get_type() == "MISSION_ACK":
                if message.type == mavlink.MAV_MISSION_ACCEPTED and highest == count - 1:
                    return
                if message.type in _NOT_REFUSALS:
                    continue  # a stale acceptance, or ArduPilot's answer to an item it did not expect
                raise MissionError(f"vehicle refused the mission: {mission_result_name(message.type)}")
            if not 0 <= message.seq < count:
                continue
            channel.send(to_message(items[message.seq], target_system, target_component, mission_type))
            highest = max(highest, message.seq)
            count_resends = silent_waits = 0


def _item_with_seq(seq: int) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq


def _exchange(
    channel: Channel,
    inbox: Inbox,
    request: mavlink.MAVLink_message,
    addressed: Callable[[mavlink.MAVLink_message], bool],
    is_answer: Callable[[mavlink.MAVLink_message], bool],
    timeout_s: float,
    retries: int,
    what: str,
    refused: str,
) -> mavlink.MAVLink_message:
    """Send `request` until its answer comes, at most 1 + `retries` times.

    A MISSION_ACK other than ACCEPTED (or ArduPilot's non-final INVALID_SEQUENCE) raises
    MissionError("`refused`: RESULT_NAME").
    """
    for _ in range(1 + retries):
        channel.send(request)
        deadline = time.monotonic() + timeout_s
        while (message := _next(inbox, deadline, addressed)) is not None:
            if message.get_type() == "MISSION_ACK" and message.type not in _NOT_REFUSALS:
                raise MissionError(f"{refused}: {mission_result_name(message.type)}")
            if is_answer(message):
                return message
    raise MissionError(f"no {what} from the vehicle after {retries} retries")


def download_mission(
    conn: mavutil.mavfile | Channel,
    target_system: int,
    target_component: int,
    *,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    item_timeout_s: float = ITEM_TIMEOUT_S,
    retries: int = RETRIES,
) -> list[MissionItem]:
    """The vehicle's mission: MISSION_REQUEST_LIST, MISSION_COUNT, a MISSION_REQUEST_INT per item
    (each resent up to `retries` times), then MISSION_ACK ACCEPTED to end the transfer.

    The spec's 5 retries are for good links: with 20% of packets lost each way an exchange fails
    36% of the time, and about one 100-item download in five runs out; 10 retries make it 1 in 750.
    """
    channel = channel_of(conn)

    def addressed(message: mavlink.MAVLink_message) -> bool:
        return _addressed(message, channel, target_system, target_component, mission_type)

    refused = "vehicle refused the mission download"
    with channel.inbox(("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK")) as inbox:
        request_list = mavlink.MAVLink_mission_request_list_message(
            target_system, target_component, mission_type
        )
        listing = _exchange(
            channel,
            inbox,
            request_list,
            addressed,
            lambda m: m.get_type() == "MISSION_COUNT",
            item_timeout_s,
            retries,
            "MISSION_COUNT",
            refused,
        )
        items = []
        for seq in range(listing.count):
            request = mavlink.MAVLink_mission_request_int_message(
                target_system, target_component, seq, mission_type
            )
            reply = _exchange(
                channel,
                inbox,
                request,
                addressed,
                _item_with_seq(seq),
                item_timeout_s,
                retries,
                f"MISSION_ITEM_INT {seq}",
                refused,
            )
            items.append(from_message(reply))
        channel.send(
            mavlink.MAVLink_mission_ack_message(
                target_system, target_component, mavlink.MAV_MISSION_ACCEPTED, mission_type
            )
        )
    return items


def clear_mission(
    conn: mavutil.mavfile | Channel,
    target_system: int,
    target_component: int,
    *,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    ack_timeout_s: float = ACK_TIMEOUT_S,
    retries: int = RETRIES,
) -> None:
    """Delete the vehicle's mission: MISSION_CLEAR_ALL until MISSION_ACK ACCEPTED."""
    channel = channel_of(conn)

    def addressed(message: mavlink.MAVLink_message) -> bool:
        return _addressed(message, channel, target_system, target_component, mission_type)

    with channel.inbox(("MISSION_ACK",)) as inbox:
        _exchange(
            channel,
            inbox,
            mavlink.MAVLink_mission_clear_all_message(target_system, target_component, mission_type),
            addressed,
            lambda m: m.type == mavlink.MAV_MISSION_ACCEPTED,
            ack_timeout_s,
            retries,
            "MISSION_ACK",
            "vehicle refused to clear the mission",
        )
