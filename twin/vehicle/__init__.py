"""An embedded MAVLink vehicle that stands in for ArduCopter SITL.

`EmbeddedVehicle(listen_url)` flies a simulated quadrotor in a background thread and speaks
MAVLink 2 on one link with ArduCopter's conventions for everything the planner uses
(docs/mavlink.md): HEARTBEAT with the ArduCopter mode number, arming rules with "PreArm:"/"Arm:"
STATUSTEXTs, GUIDED take-off and repositioning, the mission protocol with seq 0 as HOME, AUTO
missions, telemetry at requested rates and the schedule command. The airframe is a point mass
under ArduCopter's speed and acceleration limits (`twin.vehicle.kinematics`), in an
east-north-up frame about `origin`, on flat ground at the origin's altitude.

Links (`listen_url`):
    tcp:HOST:PORT     a TCP server, as SITL's SERIAL0 on 5760: one client at a time, the next
                      one is accepted when it goes.
    udp:HOST:PORT     a UDP listener (`udpin:` too), answering whoever sent the last datagram,
                      as pymavlink's `udpin:` does.
    udpout:HOST:PORT  a UDP sender to a ground station listening there (MAVSDK `udpin://`).
Port 0 binds a free port; `vehicle.port` and `vehicle.url` give the bound one. The vehicle speaks
MAVLink 2 only, as SITL does on SERIAL0.

Time: simulated time runs `speedup` times faster than wall time, in fixed physics steps of
`PHYSICS_STEP_S` simulated seconds, so a flight comes out the same at any speed-up. Telemetry
intervals (the defaults, MAV_CMD_SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM) are simulated time,
capped at `max_rate_hz` per message in wall time; HEARTBEAT also goes out at least once a wall
second so that links stay up at any speed-up. Mission-protocol timeouts (re-request an item after
1 s, cancel after 8 s) are wall time: they belong to the link. GLOBAL_POSITION_INT.time_boot_ms is
simulated time.

The schedule command: a mission item MAV_CMD_DO_SEND_SCRIPT_MESSAGE (217) or a COMMAND_LONG
MAV_CMD_USER_1 (31010), param1 = node id, param2 = slot. Each one executed is appended to
`vehicle.schedule_events`, passed to `on_schedule`, and announced on the link as a STATUSTEXT
(severity INFO) "schedule node N slot K" (`SCHEDULE_TEXT`).

Missions are stored as ArduPilot stores them, so a download returns what SITL would: positions
come back in MAV_FRAME_GLOBAL_RELATIVE_ALT (3) or MAV_FRAME_GLOBAL (0), altitudes to the
centimetre, only the parameters AP_Mission keeps, autocontinue 1, and seq 0 is the current home.

Where it differs from ArduCopter SITL, on purpose: the modes flown are STABILIZE, AUTO, GUIDED,
LOITER, RTL, LAND and BRAKE (others are refused); with no pilot, STABILIZE holds position like
LOITER; there are no terrain frames; velocity targets are ignored; a forced disarm in flight puts
the vehicle on the ground at once; RTL climbs to `RTL_ALT_M`, flies home and lands without the
loiter; the MISSION and FENCE mission types are served (rally: UNSUPPORTED), and only the
polygon fence type is flown; a HEARTBEAT goes out at once on every mode change.

Parameters (`params`): every ArduPilot parameter the vehicle uses, served over the parameter
protocol; a PARAM_SET takes effect at once. `EmbeddedVehicle(params={...})` sets them at start.
Wind (SIM_WIND_*) holds the airframe back within its top airspeed (`wind`); the GCS and battery
failsafes (`failsafe`) and the polygon fence (`fence`) switch to RTL or LAND as configured, after
ArduCopter's STATUSTEXT. As in AP_Mission, an upload that fails keeps the items it had
received, and the mission is truncated to the new count as soon as MISSION_COUNT arrives.

The package, one concept a module (`EmbeddedVehicle` is composed from the mixins):
    conventions  ArduCopter's constants: modes, command sets, frames, stream rates, sensor
                 flags, capabilities, AP_Mission's limits, the physics step and link timing.
    link         the listen URL and `_Link`, the socket (TCP server, UDP listener or sender);
                 `VehicleError`.
    items        `MissionItem` as the vehicle stores it, and ArduPilot's conversions into it.
    kinematics   the point-mass airframe under speed and acceleration limits.
    state        the records the vehicle reports and keeps (`Battery`, `GeoPoint`,
                 `ScheduleEvent`, `VehicleSnapshot`) and `_VehicleBase`, which declares the
                 state every mixin shares and holds the geodetic and HOME helpers.
    flight       `FlightMixin`: the legs flown, take-off, touch-down, hold, landing, RTL, disarm.
    telemetry    `TelemetryMixin`: the streams, their rates and every `_send_*` message.
    executor     `ExecutorMixin`: AUTO missions, their NAV and DO items, the schedule command.
    mission      `MissionMixin`: the mission protocol (upload, download, clear, set current).
    commands     `CommandsMixin`: COMMAND_LONG/COMMAND_INT/SET_MODE/position targets, arming,
                 mode changes.
    params       the parameter table and `ParamsMixin`, the parameter protocol.
    wind         `Wind` (SIM_WIND_*) and the airspeed cap the position controller flies under.
    failsafe     `FailsafeMixin`: the GCS heartbeat and low battery failsafes, Copter's actions.
    fence        `FenceMixin`: the FENCE mission type, the breach check, SYS_STATUS's GEOFENCE.
    validate     the parameter checks that answer a hostile command DENIED before it runs.
    faults       `FaultsMixin` and `parse_fault`: faults injected on purpose (a mode switched by
                 someone else, a NaN, jumping or frozen position, a reboot, a mission cleared or
                 replaced), to test a ground station.
    vehicle      `EmbeddedVehicle` (life cycle, the thread's loop, receive and dispatch, the
                 physics step) and `run_vehicle`.
The names below are re-exported here. The constants are read where they are used: a test that
changes one patches the module that uses it (`twin.vehicle.mission.MISSION_UPLOAD_TIMEOUT_S`),
not this package.
"""

from __future__ import annotations

from twin.vehicle.conventions import (
    ABSOLUTE_ALT_FRAMES,
    ARMABLE_MODES,
    AUTO,
    BRAKE,
    CAPABILITIES,
    CMAC_HEADING_DEG,
    CMAC_ORIGIN,
    DATA_STREAMS,
    DO_COMMANDS,
    FLIGHT_SW_VERSION,
    FLOWN_MODES,
    FORCE_ARM_DISARM,
    GUIDED,
    GUIDED_FLAG_MODES,
    HEADING_MIN_SPEED_M_S,
    HEALTHY_SENSORS,
    LAND,
    LAND_ALT_LOW_M,
    LAND_SPEED_M_S,
    LAT_E7_MAX,
    LOCATION_ALT_MAX_M,
    LOCATION_COMMANDS,
    LOITER,
    LON_E7_MAX,
    MAX_MISSION_ITEMS,
    MAX_STEPS_PER_TICK,
    MISSION_COMMANDS,
    MISSION_REREQUEST_S,
    MISSION_UPLOAD_TIMEOUT_S,
    MODE_NUMBERS,
    NAV_COMMANDS,
    PHYSICS_STEP_S,
    POSITION_IGNORED,
    RELATIVE_ALT_FRAMES,
    RTL,
    RTL_ALT_M,
    SCHEDULE_TEXT,
    STABILIZE,
    STREAM_DEFAULT_HZ,
    TCP_BUFFER_BYTES,
    TICK_WALL_S,
    USER_TAKEOFF_MODES,
)
from twin.vehicle.faults import FAULT_KINDS, Fault, parse_fault
from twin.vehicle.items import MissionItem, mission_item_from_float, stored_mission_item
from twin.vehicle.kinematics import Limits, PointMass
from twin.vehicle.link import VehicleError
from twin.vehicle.state import Battery, GeoPoint, ScheduleEvent, VehicleSnapshot
from twin.vehicle.vehicle import EmbeddedVehicle, run_vehicle

__all__ = [
    "ABSOLUTE_ALT_FRAMES",
    "FAULT_KINDS",
    "ARMABLE_MODES",
    "AUTO",
    "BRAKE",
    "CAPABILITIES",
    "CMAC_HEADING_DEG",
    "CMAC_ORIGIN",
    "DATA_STREAMS",
    "DO_COMMANDS",
    "FLIGHT_SW_VERSION",
    "FLOWN_MODES",
    "FORCE_ARM_DISARM",
    "GUIDED",
    "GUIDED_FLAG_MODES",
    "HEADING_MIN_SPEED_M_S",
    "HEALTHY_SENSORS",
    "LAND",
    "LAND_ALT_LOW_M",
    "LAND_SPEED_M_S",
    "LAT_E7_MAX",
    "LOCATION_ALT_MAX_M",
    "LOCATION_COMMANDS",
    "LOITER",
    "LON_E7_MAX",
    "MAX_MISSION_ITEMS",
    "MAX_STEPS_PER_TICK",
    "MISSION_COMMANDS",
    "MISSION_REREQUEST_S",
    "MISSION_UPLOAD_TIMEOUT_S",
    "MODE_NUMBERS",
    "NAV_COMMANDS",
    "PHYSICS_STEP_S",
    "POSITION_IGNORED",
    "RELATIVE_ALT_FRAMES",
    "RTL",
    "RTL_ALT_M",
    "SCHEDULE_TEXT",
    "STABILIZE",
    "STREAM_DEFAULT_HZ",
    "TCP_BUFFER_BYTES",
    "TICK_WALL_S",
    "USER_TAKEOFF_MODES",
    "Battery",
    "EmbeddedVehicle",
    "Fault",
    "GeoPoint",
    "Limits",
    "MissionItem",
    "PointMass",
    "ScheduleEvent",
    "VehicleError",
    "VehicleSnapshot",
    "mission_item_from_float",
    "parse_fault",
    "run_vehicle",
    "stored_mission_item",
]
