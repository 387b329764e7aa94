"""Mission items: named commands, the neutral `MissionItem` record, MISSION_ITEM_INT, the planner's mission.

`Takeoff`, `Waypoint`, `ScheduleUpdate` and `Land` are what a mission says; `MissionItem` is how
MAVLink carries any item (the fields of MISSION_ITEM_INT), and what the protocol client and the
WPL files exchange. `build_mission` lays out a planned route and schedule the ArduPilot way.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geo import CMAC, GeoOrigin, cell_to_geodetic, from_e7, to_e7


def command_name(command: int) -> str:
    """The MAV_CMD name of `command`, or the number when it has none."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


def float32(value: float) -> float:
    """`value` rounded to the float32 that MAVLink's float fields carry."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it; params and z are rounded to float32."""

    seq: int
    frame: int  # MAV_FRAME
    command: int  # MAV_CMD
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # latitude, degrees * 1e7, for positioned items
    y: int  # longitude, degrees * 1e7, for positioned items
    z: float  # altitude, m, in `frame`

    def __post_init__(self):
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, float32(getattr(self, name)))


@dataclass(frozen=True)
class Takeoff:
    """Climb to `alt_m` above home where the vehicle stands."""

    alt_m: float


@dataclass(frozen=True)
class Waypoint:
    """Fly to a position at `alt_m` above home and hold there for `hold_s`."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    hold_s: float = 0.0


@dataclass(frozen=True)
class ScheduleUpdate:
    """Schedule ground node `node` (1..M) to send its status update in slot `slot`."""

    node: int
    slot: int


@dataclass(frozen=True)
class Land:
    """Land at a position."""

    lat_deg: float
    lon_deg: float


MissionCommand = Takeoff | Waypoint | ScheduleUpdate | Land

_RELATIVE = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def to_record(command: MissionCommand, seq: int, *, current: int = 0) -> MissionItem:
    """The `MissionItem` that carries `command` at position `seq` of a mission."""
    common = dict(seq=seq, current=current, autocontinue=1)
    match command:
        case Takeoff(alt_m=alt_m):
            # x = y = 0: take off where the vehicle stands
            return MissionItem(
                frame=_RELATIVE,
                command=mavlink.MAV_CMD_NAV_TAKEOFF,
                param1=0.0,
                param2=0.0,
                param3=0.0,
                param4=0.0,
                x=0,
                y=0,
                z=alt_m,
                **common,
            )
        case Waypoint(lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m, hold_s=hold_s):
            return MissionItem(
                frame=_RELATIVE,
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                param1=hold_s,
                param2=0.0,
                param3=0.0,
                param4=0.0,
                x=to_e7(lat_deg),
                y=to_e7(lon_deg),
                z=alt_m,
                **common,
            )
        case ScheduleUpdate(node=node, slot=slot):
            return MissionItem(
                frame=mavlink.MAV_FRAME_MISSION,
                command=mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE,
                param1=node,
                param2=slot,
                param3=0.0,
                param4=0.0,
                x=0,
                y=0,
                z=0.0,
                **common,
            )
        case Land(lat_deg=lat_deg, lon_deg=lon_deg):
            return MissionItem(
                frame=_RELATIVE,
                command=mavlink.MAV_CMD_NAV_LAND,
                param1=0.0,
                param2=0.0,
                param3=0.0,
                param4=0.0,
                x=to_e7(lat_deg),
                y=to_e7(lon_deg),
                z=0.0,
                **common,
            )
    raise TypeError(f"not a mission command: {command!r}")


def _whole(value: float, what: str, record: MissionItem) -> int:
    if value != int(value):
        raise ValueError(f"mission item {record.seq}: {what} must be a whole number, got {value}")
    return int(value)


def from_record(record: MissionItem) -> MissionCommand:
    """The named command that `record` carries; ValueError for a command this planner does not use."""
    match record.command:
        case mavlink.MAV_CMD_NAV_TAKEOFF:
            return Takeoff(alt_m=record.z)
        case mavlink.MAV_CMD_NAV_WAYPOINT:
            return Waypoint(
                lat_deg=from_e7(record.x), lon_deg=from_e7(record.y), alt_m=record.z, hold_s=record.param1
            )
        case mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE:
            return ScheduleUpdate(
                node=_whole(record.param1, "the node (param1)", record),
                slot=_whole(record.param2, "the slot (param2)", record),
            )
        case mavlink.MAV_CMD_NAV_LAND:
            return Land(lat_deg=from_e7(record.x), lon_deg=from_e7(record.y))
    raise ValueError(
        f"mission item {record.seq}: command {command_name(record.command)} is not one the planner uses"
    )


def to_message(
    record: MissionItem,
    target_system: int,
    target_component: int,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
) -> mavlink.MAVLink_mission_item_int_message:
    """MISSION_ITEM_INT carrying `record` to a vehicle."""
    return mavlink.MAVLink_mission_item_int_message(
        target_system=target_system,
        target_component=target_component,
        seq=record.seq,
        frame=record.frame,
        command=record.command,
        current=record.current,
        autocontinue=record.autocontinue,
        param1=record.param1,
        param2=record.param2,
        param3=record.param3,
        param4=record.param4,
        x=record.x,
        y=record.y,
        z=record.z,
        mission_type=mission_type,
    )


def from_message(message: mavlink.MAVLink_mission_item_int_message) -> MissionItem:
    """The record that a received MISSION_ITEM_INT carries."""
    return MissionItem(
        seq=message.seq,
        frame=message.frame,
        command=message.command,
        current=message.current,
        autocontinue=message.autocontinue,
        param1=message.param1,
        param2=message.param2,
        param3=message.param3,
        param4=message.param4,
        x=message.x,
        y=message.y,
        z=message.z,
    )


def build_mission(
    route_cells: list[tuple[int, int]],
    schedule: list[int],
    cell_size_m: float,
    height_m: float,
    origin: GeoOrigin = CMAC,
    *,
    home: bool = True,
) -> list[MissionItem]:
    """The mission that flies `route_cells` at `height_m` and schedules `schedule`, ArduPilot's way.

    `route_cells` is L_u(1) .. L_u(tau + 1) and `schedule[n - 1]` the node scheduled in slot n
    (0: nobody). From a twin rollout: the cells of the states s(1) .. s(tau + 1), and the node part
    `action % (M + 1)` of each action. Layout: home at L_u(1) (seq 0, overwritten by ArduPilot;
    leave it out with `home=False` for PX4), take off, then per slot n a waypoint at L_u(n)
    followed by that slot's `ScheduleUpdate` (a DO command after a NAV item runs when the vehicle
    reaches it, and the update is sent from L_u(n), before the move), then land at L_u(tau + 1).
    """
    if len(route_cells) != len(schedule) + 1:
        raise ValueError(
            f"a route of tau + 1 cells needs a schedule of tau slots: got "
            f"{len(route_cells)} cells and {len(schedule)} slots"
        )
    commands: list[MissionCommand] = []
    if home:  # the vehicle's home is where the route starts
        commands.append(Waypoint(*cell_to_geodetic(route_cells[0], cell_size_m, origin), 0.0))
    commands.append(Takeoff(height_m))
    for slot, (cell, node) in enumerate(zip(route_cells, schedule), start=1):
        if node < 0:
            raise ValueError(f"slot {slot}: node {node} is not 0 (nobody) or a node id 1..M")
        commands.append(Waypoint(*cell_to_geodetic(cell, cell_size_m, origin), height_m))
        if node:
            commands.append(ScheduleUpdate(node=node, slot=slot))
    commands.append(Land(*cell_to_geodetic(route_cells[-1], cell_size_m, origin)))
    return [to_record(command, seq) for seq, command in enumerate(commands)]


def waypoint_slots(records: list[MissionItem]) -> dict[int, int]:
    """{seq: slot} for the slot waypoints of a `build_mission` mission: those after the takeoff."""
    slots: dict[int, int] = {}
    taken_off = False
    for record in records:
        if record.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            taken_off = True
        elif taken_off and record.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            slots[record.seq] = len(slots) + 1
    return slots
