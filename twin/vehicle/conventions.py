"""ArduCopter's conventions as the embedded vehicle follows them, and the vehicle's own constants.

Mode numbers and the modes it flies, the mission commands and frames it stores, AP_Mission's
limits, the physics and link timing, the default stream rates and REQUEST_DATA_STREAM groups, and
what SYS_STATUS and AUTOPILOT_VERSION report.
"""

from __future__ import annotations

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

CMAC_ORIGIN = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default home: lat, lon, alt AMSL (m)
CMAC_HEADING_DEG = 353.0

MODE_NUMBERS = {name: number for number, name in mavutil.mode_mapping_acm.items()}
STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = (
    MODE_NUMBERS[name] for name in ("STABILIZE", "AUTO", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE")
)
FLOWN_MODES = frozenset({STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE})
ARMABLE_MODES = frozenset({STABILIZE, GUIDED, LOITER})  # AUTO refuses arming (AUTO_OPTIONS = 0)
USER_TAKEOFF_MODES = frozenset({GUIDED, LOITER})  # Mode::has_user_takeoff
# GCS_MAVLINK_Copter::base_mode sets GUIDED_ENABLED in these.
GUIDED_FLAG_MODES = frozenset({AUTO, GUIDED, LOITER, RTL, BRAKE})

FORCE_ARM_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces it (no pymavlink constant)
SCHEDULE_TEXT = "schedule node {node} slot {slot}"

NAV_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    }
)
DO_COMMANDS = frozenset({mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE})
MISSION_COMMANDS = NAV_COMMANDS | DO_COMMANDS
# AP_Mission::stored_in_location, restricted to MISSION_COMMANDS.
LOCATION_COMMANDS = frozenset(
    {mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND}
)
RELATIVE_ALT_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
# AP_Mission reads MAV_FRAME_MISSION positions as absolute.
ABSOLUTE_ALT_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_MISSION}
)
LOCATION_ALT_MAX_M = 83000.0  # Location.alt is 24 bits of centimetres
LAT_E7_MAX = 90 * 10**7  # check_lat, check_lng: degrees * 1e7
LON_E7_MAX = 180 * 10**7
MAX_MISSION_ITEMS = 700

PHYSICS_STEP_S = 0.02  # simulated seconds per physics step
TICK_WALL_S = 0.005  # longest wait for the link between physics updates
MAX_STEPS_PER_TICK = 1000  # beyond this the host cannot keep up: simulated time slows instead
LAND_ALT_LOW_M = 10.0  # LAND_ALT_LOW: below it a landing descends at LAND_SPEED
LAND_SPEED_M_S = 0.5  # LAND_SPEED
RTL_ALT_M = 15.0  # RTL_ALT
MISSION_REREQUEST_S = 1.0  # ArduPilot asks again for an item after 1 s
MISSION_UPLOAD_TIMEOUT_S = 8.0  # and cancels the upload after 8 s without one
TCP_BUFFER_BYTES = 1 << 16  # a client that stops reading loses packets beyond this, as a serial link would
HEADING_MIN_SPEED_M_S = 0.1  # slower than this the heading holds

STREAM_DEFAULT_HZ = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.0,
}
DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_POSITION: (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA3: (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(m for ids in DATA_STREAMS.values() for m in ids)

HEALTHY_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
# SYS_STATUS as ArduCopter fills it (GCS_MAVLINK::update_sensor_status_flags) for what is simulated
# here: no RC receiver (no pilot), the pre-arm check enabled while disarmed, GEOFENCE from the fence.
SENSORS_PRESENT = (
    HEALTHY_SENSORS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
# What it serves, and no more: missions (float and int), the fence, COMMAND_INT, global position
# targets, MAVLink 2, parameters as C-cast floats. Not rally points, FTP, local or attitude targets.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
# ArduCopter 4.5.7, official release
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
POSITION_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
