"""An embedded MAVLink vehicle that stands in for ArduCopter SITL.

`EmbeddedVehicle(listen_url)` flies a simulated quadrotor in a background thread and speaks
MAVLink 2 on one link with ArduCopter's conventions for everything the planner uses (MAVLINK.md):
HEARTBEAT with the ArduCopter mode number, arming rules with "PreArm:"/"Arm:" STATUSTEXTs, GUIDED
take-off and repositioning, the mission protocol with seq 0 as HOME, AUTO missions, telemetry at
requested rates and the schedule command. The airframe is a point mass under ArduCopter's speed
and acceleration limits (`twin.kinematics`), in an east-north-up frame about `origin`, on flat
ground at the origin's altitude.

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
loiter; only the MISSION mission type is served (fence and rally: UNSUPPORTED); a HEARTBEAT goes
out at once on every mode change. As in AP_Mission, an upload that fails keeps the items it had
received, and the mission is truncated to the new count as soon as MISSION_COUNT arrives.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, TextIO

import numpy as np
import pymap3d
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin import kinematics
from twin.kinematics import Limits, PointMass

log = logging.getLogger(__name__)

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
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
# ArduCopter 4.5.7, official release
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
POSITION_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)


class VehicleError(ValueError):
    """A vehicle that cannot start: bad URL, port in use, bad option. One line, for the user."""


@dataclass(frozen=True)
class Battery:
    """A linear battery: it drains from full to empty over `endurance_s` of flight."""

    capacity_mah: float = 5000.0
    endurance_s: float = 1200.0  # flight time from full to empty
    voltage_full_v: float = 12.6
    voltage_empty_v: float = 10.5


class GeoPoint(NamedTuple):
    """A position: latitude and longitude (degrees), altitude above home (m)."""

    lat_deg: float
    lon_deg: float
    relative_alt_m: float


class ScheduleEvent(NamedTuple):
    """One schedule command executed: simulated time (s), node id, slot, where the vehicle was."""

    time_s: float
    node: int
    slot: int
    position: GeoPoint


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


@dataclass(frozen=True)
class VehicleSnapshot:
    """The vehicle's state at one instant, for tests and callers on the host."""

    time_s: float  # simulated time since start
    mode: str  # ArduCopter mode name
    armed: bool
    landed: bool
    position: GeoPoint
    body: PointMass  # ENU position and velocity about the origin
    battery_remaining: float  # 1.0 full .. 0.0 empty
    mission_seq: int  # the current NAV item (0: none)
    mission_count: int  # items including HOME at seq 0


class _Leg(NamedTuple):
    """One target of a flight: fly to `target` (ENU, m); `landing` descends to the ground there."""

    target: tuple[float, float, float]
    landing: bool = False


def _f32(value: float) -> np.float32:
    return np.float32(value)


def _stored_uint(value: float, bits: int) -> int:
    """A float parameter as AP_Mission keeps it in an unsigned field: truncated, clamped."""
    if math.isnan(value):
        return 0
    return min(max(int(value), 0), (1 << bits) - 1)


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
    stored = MissionItem(item.seq, frame, command, 0, 1, *params, x, y, z, item.mission_type)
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
        msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
        msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z, msg.mission_type,
    )
    return mavlink.MAV_MISSION_ACCEPTED, item


def _parse_url(url: str) -> tuple[str, str, int]:
    kind, _, rest = url.partition(":")
    host, _, port_text = rest.rpartition(":")
    kind = {"udpin": "udp"}.get(kind, kind)
    if kind not in ("tcp", "udp", "udpout") or not host or not port_text.isdigit() or int(port_text) > 65535:
        raise VehicleError(
            f"vehicle URL must be tcp:HOST:PORT, udp:HOST:PORT or udpout:HOST:PORT, got {url!r}"
        )
    if kind == "udpout" and int(port_text) == 0:
        raise VehicleError(f"udpout needs the ground station's port, got {url!r}")
    return kind, host, int(port_text)


class _Link:
    """One MAVLink transport: a TCP server with one client at a time, a UDP listener or a UDP sender.

    `write` is what pymavlink's encoder calls; `generation` changes whenever the peer does, so the
    parser can start afresh.
    """

    def __init__(self, url: str):
        self.kind, host, port = _parse_url(url)
        self.generation = 0
        self._client: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._out = bytearray()
        try:
            if self.kind == "tcp":
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((host, port))
                self._sock.listen(4)
            else:
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                if self.kind == "udp":
                    self._sock.bind((host, port))
                else:
                    self._sock.bind(("0.0.0.0", 0))
                    self._peer = (socket.gethostbyname(host), port)
        except OSError as error:
            raise VehicleError(f"cannot open {url}: {error.strerror or error}") from None
        self._sock.setblocking(False)
        self.host = host
        self.port = self._sock.getsockname()[1]
        self._url_port = port if self.kind == "udpout" else self.port

    @property
    def url(self) -> str:
        return f"{self.kind}:{self.host}:{self._url_port}"

    @property
    def connected(self) -> bool:
        return self._client is not None if self.kind == "tcp" else self._peer is not None

    def readers(self) -> list[socket.socket]:
        if self.kind == "tcp":
            return [self._client] if self._client is not None else [self._sock]
        return [self._sock]

    def writers(self) -> list[socket.socket]:
        return [self._client] if self._client is not None and self._out else []

    def read(self, sock: socket.socket) -> bytes:
        """Bytes that arrived on `sock` (possibly none); accepts and drops TCP clients as they come and go."""
        if self.kind == "tcp":
            if sock is self._sock:
                self._accept()
                return b""
            try:
                data = sock.recv(65536)
            except BlockingIOError:
                return b""
            except OSError:
                data = b""
            if not data:
                self._drop_client()
            return data
        try:
            data, address = sock.recvfrom(65536)
        except (BlockingIOError, ConnectionRefusedError):
            return b""  # ICMP port unreachable from a peer that left: keep going
        except OSError:
            return b""
        if self.kind == "udp" and address != self._peer:
            self._peer = address
            self.generation += 1
        return data

    def write(self, buf: bytes) -> None:
        if self.kind == "tcp":
            if self._client is None or len(self._out) + len(buf) > TCP_BUFFER_BYTES:
                return
            self._out += buf
            self.flush()
        elif self._peer is not None:
            try:
                self._sock.sendto(buf, self._peer)
            except OSError:
                pass  # the peer went away; UDP keeps going

    def flush(self) -> None:
        if self._client is None or not self._out:
            return
        try:
            sent = self._client.send(self._out)
        except BlockingIOError:
            return
        except OSError:
            self._drop_client()
            return
        del self._out[:sent]

    def close(self) -> None:
        self._drop_client()
        self._sock.close()

    def _accept(self) -> None:
        try:
            client, _ = self._sock.accept()
        except OSError:
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self.generation += 1

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
            self._out.clear()
            self.generation += 1


class _Stream:
    """One periodic message: its interval in simulated seconds (0: off) and when it is next due."""

    def __init__(self, rate_hz: float):
        self.interval_s = 1.0 / rate_hz if rate_hz > 0.0 else 0.0
        self.next_s = 0.0
        self.last_wall_s = -math.inf


class _Upload:
    """A mission upload in progress (MissionItemProtocol's receiving state)."""

    def __init__(self, src: tuple[int, int], count: int, now_s: float):
        self.src = src
        self.count = count
        self.next_seq = 0
        self.last_item_s = now_s
        self.last_request_s = now_s


class EmbeddedVehicle:
    """A simulated ArduCopter on one MAVLink link (see the module docstring for the conventions).

    `start()` opens the link and starts the vehicle's thread; `stop()` ends it; the vehicle is also
    a context manager. Speeds in m/s, accelerations in m/s^2, times in simulated seconds unless
    named `_wall_`. `prearm_failure` makes arming fail with "PreArm: <text>". With
    `schedule_supported=False` MAV_CMD_USER_1 is answered UNSUPPORTED, as stock ArduPilot does.
    With `mission_request_int=False` uploads are driven with the older MISSION_REQUEST.
    `disarm_delay_s` (DISARM_DELAY, simulated seconds; 0 never) disarms a vehicle left armed on the
    ground, but never sooner than `disarm_min_wall_s` of wall time: a ground station whose lost
    acknowledgement costs a 1.5 s retry can still take off at a high speed-up. `on_schedule` is called on the vehicle's thread for every schedule command executed.
    """

    def __init__(
        self,
        listen_url: str = "tcp:127.0.0.1:5760",
        *,
        origin: tuple[float, float, float] = CMAC_ORIGIN,
        speedup: float = 1.0,
        speed_m_s: float = 10.0,
        accel_m_s2: float = 2.5,
        climb_m_s: float = 2.5,
        descent_m_s: float = 1.5,
        accel_z_m_s2: float = 1.0,
        acceptance_radius_m: float = 1.0,
        battery: Battery = Battery(),
        prearm_failure: str | None = None,
        schedule_supported: bool = True,
        mission_request_int: bool = True,
        disarm_delay_s: float = 10.0,
        disarm_min_wall_s: float = 2.0,
        max_rate_hz: float = 50.0,
        system_id: int = 1,
        on_schedule: Callable[[ScheduleEvent], None] | None = None,
    ):
        _parse_url(listen_url)
        positive = {
            "speedup": speedup,
            "speed_m_s": speed_m_s,
            "accel_m_s2": accel_m_s2,
            "climb_m_s": climb_m_s,
            "descent_m_s": descent_m_s,
            "accel_z_m_s2": accel_z_m_s2,
            "acceptance_radius_m": acceptance_radius_m,
            "max_rate_hz": max_rate_hz,
            "battery.endurance_s": battery.endurance_s,
        }
        for name, value in positive.items():
            if not value > 0.0:
                raise VehicleError(f"{name} must be positive, got {value}")
        if not 1 <= system_id <= 255:
            raise VehicleError(f"system_id must be 1..255, got {system_id}")
        self._url = listen_url
        self.origin = origin
        self.speedup = float(speedup)
        self.limits = Limits(speed_m_s, accel_m_s2, climb_m_s, descent_m_s, accel_z_m_s2)
        self.acceptance_radius_m = acceptance_radius_m
        self.battery = battery
        self.prearm_failure = prearm_failure
        self.schedule_supported = schedule_supported
        self.mission_request_int = mission_request_int
        self.disarm_delay_s = disarm_delay_s
        self.disarm_min_wall_s = disarm_min_wall_s
        self.max_rate_hz = max_rate_hz
        self.system_id = system_id
        self.on_schedule = on_schedule

        self._lock = threading.RLock()  # re-entrant: on_schedule may call snapshot()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._link: _Link | None = None
        self._mav: mavlink.MAVLink | None = None
        self._parser: mavlink.MAVLink | None = None
        self._generation = -1
        self.bad_packets = 0

        self._time_s = 0.0
        self._body = PointMass()
        self._heading_deg = CMAC_HEADING_DEG
        self._mode = STABILIZE
        self._armed = False
        self._landed = True
        self._on_ground_since_s = 0.0
        self._on_ground_since_wall_s = 0.0
        self._flight_time_s = 0.0
        self._home = (0.0, 0.0)
        self._legs: list[_Leg] = []
        self._speed_m_s = speed_m_s
        self._schedule_events: list[ScheduleEvent] = []

        self._items: list[MissionItem] = [self._home_item()]
        self._upload: _Upload | None = None
        self._mission_state = "stopped"  # AP_Mission: stopped, running or complete
        self._nav_seq: int | None = None
        self._nav_item: MissionItem | None = None
        self._nav_reached_s: float | None = None

        self._streams = {message_id: _Stream(hz) for message_id, hz in STREAM_DEFAULT_HZ.items()}
        self._handlers = self._message_handlers()

    @property
    def port(self) -> int:
        """The local port the vehicle's socket is bound to (for udpout, where replies come back)."""
        if self._link is None:
            raise RuntimeError("the vehicle has not been started")
        return self._link.port

    @property
    def url(self) -> str:
        """The link's URL with the bound port."""
        return self._link.url if self._link is not None else self._url

    @property
    def schedule_events(self) -> list[ScheduleEvent]:
        """Every schedule command executed so far, in order."""
        with self._lock:
            return list(self._schedule_events)

    def snapshot(self) -> VehicleSnapshot:
        """The vehicle's state now."""
        with self._lock:
            return VehicleSnapshot(
                time_s=self._time_s,
                mode=mavutil.mode_mapping_acm[self._mode],
                armed=self._armed,
                landed=self._landed,
                position=self._position(),
                body=self._body,
                battery_remaining=self._battery_remaining(),
                mission_seq=self._nav_seq or 0,
                mission_count=len(self._items),
            )

    def start(self) -> EmbeddedVehicle:
        """Open the link and start flying in a background thread."""
        if self._thread is not None:
            raise RuntimeError("the vehicle is already running")
        self._link = _Link(self._url)
        self._mav = mavlink.MAVLink(
            self._link, srcSystem=self.system_id, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        self._thread = threading.Thread(
            target=self._run, name=f"embedded-vehicle-{self._link.port}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the vehicle's thread and close the link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._link is not None:
            self._link.close()

    def __enter__(self) -> EmbeddedVehicle:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def _run(self) -> None:
        wall_anchor_s = time.monotonic()
        sim_anchor_s = 0.0
        while not self._stop.is_set():
            link = self._link
            try:
                readable, writable, _ = select.select(link.readers(), link.writers(), [], TICK_WALL_S)
            except OSError:
                readable, writable = [], []
            with self._lock:
                if writable:
                    link.flush()
                for sock in readable:
                    self._receive(link.read(sock))
                now_wall_s = time.monotonic()
                target_s = sim_anchor_s + (now_wall_s - wall_anchor_s) * self.speedup
                steps = 0
                while self._time_s + PHYSICS_STEP_S <= target_s and steps < MAX_STEPS_PER_TICK:
                    self._physics_step()
                    steps += 1
                if steps == MAX_STEPS_PER_TICK:
                    wall_anchor_s, sim_anchor_s = now_wall_s, self._time_s
                self._send_streams(now_wall_s)
                self._poll_upload(now_wall_s)

    def _receive(self, data: bytes) -> None:
        if self._link.generation != self._generation:
            self._generation = self._link.generation
            self._parser = mavlink.MAVLink(None)
            self._parser.robust_parsing = True
            self._upload = None
        if not data:
            return
        try:
            messages = self._parser.parse_buffer(data) or []
        except Exception:  # robust parsing should not raise; a bug in it must not stop the vehicle
            log.exception("MAVLink parser failed; resetting it")
            self._generation = -1
            return
        for msg in messages:
            try:
                self._dispatch(msg)
            except Exception:
                log.exception("failed to handle %s", msg.get_type())

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.bad_packets += 1
            return
        if getattr(msg, "target_system", 0) not in (0, self.system_id):
            return
        handler = self._handlers.get(kind)
        if handler is not None:
            handler(msg)

    def _message_handlers(self) -> dict[str, Callable]:
        return {
            "SET_MODE": self._on_set_mode,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
        }

    def _geo(self, east_m: float, north_m: float) -> tuple[float, float]:
        lat_deg, lon_deg, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, *self.origin)
        return float(lat_deg), float(lon_deg)

    def _enu(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        east_m, north_m, _ = pymap3d.geodetic2enu(lat_deg, lon_deg, self.origin[2], *self.origin)
        return float(east_m), float(north_m)

    def _position(self) -> GeoPoint:
        lat_deg, lon_deg = self._geo(self._body.east_m, self._body.north_m)
        return GeoPoint(lat_deg, lon_deg, self._body.up_m)

    def _battery_remaining(self) -> float:
        return max(0.0, 1.0 - self._flight_time_s / self.battery.endurance_s)

    def _resolve(self, frame: int, x_e7: int, y_e7: int, z_m: float) -> tuple[float, float, float] | None:
        """A commanded position in ENU; lat = lon = 0 and alt = 0 mean "where I am" (Location::sanitize)."""
        if frame in RELATIVE_ALT_FRAMES:
            up_m = z_m
        elif frame in ABSOLUTE_ALT_FRAMES:
            up_m = z_m - self.origin[2]
        else:
            return None
        if x_e7 == 0 and y_e7 == 0:
            east_m, north_m = self._body.east_m, self._body.north_m
        else:
            east_m, north_m = self._enu(x_e7 * 1e-7, y_e7 * 1e-7)
        if z_m == 0.0:
            up_m = self._body.up_m
        return east_m, north_m, max(0.0, up_m)

    def _physics_step(self) -> None:
        self._time_s += PHYSICS_STEP_S
        if self._armed and not self._landed and self._legs:
            leg = self._legs[0]
            slow_landing = leg.landing and self._body.up_m <= LAND_ALT_LOW_M
            self._body = kinematics.step(
                self._body,
                leg.target,
                self.limits,
                PHYSICS_STEP_S,
                speed_m_s=self._speed_m_s,
                descent_m_s=LAND_SPEED_M_S if slow_landing else None,
            )
            self._flight_time_s += PHYSICS_STEP_S
            body = self._body
            if body.ground_speed_m_s > HEADING_MIN_SPEED_M_S:
                self._heading_deg = math.degrees(math.atan2(body.v_east_m_s, body.v_north_m_s)) % 360.0
            self._follow_legs()
        if self._mode == AUTO and self._mission_state == "running" and self._armed:
            self._run_mission()
        waited_s = self._time_s - self._on_ground_since_s
        waited_wall_s = time.monotonic() - self._on_ground_since_wall_s
        if (self._armed and self._landed and self.disarm_delay_s > 0.0 and waited_s >= self.disarm_delay_s
                and waited_wall_s >= self.disarm_min_wall_s):
            self._disarm()  # DISARM_DELAY: armed on the ground without taking off

    def _follow_legs(self) -> None:
        leg = self._legs[0]
        if leg.landing:
            if self._body.up_m <= 0.0 and self._body.v_up_m_s == 0.0:
                self._touch_down()
                if self._mode in (LAND, RTL):
                    self._disarm()  # LAND and RTL disarm as soon as they are down
            return
        if len(self._legs) > 1 and self._body.distance_to_m(*leg.target) <= self.acceptance_radius_m:
            self._legs.pop(0)

    def _legs_reached(self) -> bool:
        if len(self._legs) != 1 or self._legs[0].landing:
            return False
        return self._body.distance_to_m(*self._legs[0].target) <= self.acceptance_radius_m

    def _touch_down(self) -> None:
        self._landed = True
        self._legs = []
        self._body = PointMass(self._body.east_m, self._body.north_m, 0.0)
        self._on_ground_since_s = self._time_s
        self._on_ground_since_wall_s = time.monotonic()

    def _hold(self) -> None:
        """Brake to the stopping point and hold there (LOITER, BRAKE, GUIDED entry)."""
        if not self._landed:
            self._legs = [_Leg(kinematics.stopping_point(self._body, self.limits))]

    def _landing_legs(self) -> list[_Leg]:
        return [_Leg((self._body.east_m, self._body.north_m, 0.0), landing=True)]

    def _rtl_legs(self) -> list[_Leg]:
        up_m = max(self._body.up_m, RTL_ALT_M)
        home_e, home_n = self._home
        return [
            _Leg((self._body.east_m, self._body.north_m, up_m)),
            _Leg((home_e, home_n, up_m)),
            _Leg((home_e, home_n, 0.0), landing=True),
        ]

    def _take_off(self, up_m: float) -> None:
        self._landed = False
        self._legs = [_Leg((self._body.east_m, self._body.north_m, up_m))]

    def _arm(self, forced: bool) -> int:
        if self._armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if self.prearm_failure is not None and not forced:
            self._text(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {self.prearm_failure}")
            return mavlink.MAV_RESULT_FAILED
        if self._mode not in ARMABLE_MODES:
            self._text(mavlink.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
            return mavlink.MAV_RESULT_FAILED
        self._armed = True
        self._on_ground_since_s = self._time_s
        self._on_ground_since_wall_s = time.monotonic()
        self._home = (self._body.east_m, self._body.north_m)  # home is set where the vehicle arms
        if not self._items:
            self._items = [self._home_item()]
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self) -> None:
        self._armed = False
        if not self._landed:
            self._touch_down()  # motors stop: the vehicle is on the ground at once
        self._legs = []

    def _set_mode(self, mode: int) -> bool:
        """Copter::set_mode: switch to `mode`, or say why not (STATUSTEXT) and keep the current one."""
        if mode == self._mode:
            return True
        name = mavutil.mode_mapping_acm.get(mode)
        if mode not in FLOWN_MODES:
            self._text(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {name or mode} failed: not flown here")
            return False
        if mode == AUTO:
            if len(self._items) <= 1:
                self._text(mavlink.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: init failed")
                return False
            if self._armed and self._landed and not self._starts_with_takeoff():
                self._text(mavlink.MAV_SEVERITY_WARNING, "Auto: Missing Takeoff Cmd")
                self._text(mavlink.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: init failed")
                return False
        if self._mode == AUTO and self._mission_state == "running":
            self._mission_state = "stopped"
        self._mode = mode
        self._speed_m_s = self.limits.speed_m_s  # a new mode flies at WPNAV_SPEED again
        if mode == AUTO:
            self._start_or_resume_mission()
        elif mode == LAND:
            if self._landed:
                if self._armed:
                    self._disarm()
            else:
                self._legs = self._landing_legs()
        elif mode == RTL:
            if self._landed:
                if self._armed:
                    self._disarm()
            else:
                self._legs = self._rtl_legs()
        else:
            self._hold()
        self._send_heartbeat()
        return True

    def _starts_with_takeoff(self) -> bool:
        start = self._nav_seq if self._mission_state == "stopped" and self._nav_seq else 1
        for item in self._items[start:]:
            if item.command in NAV_COMMANDS:
                return item.command == mavlink.MAV_CMD_NAV_TAKEOFF
        return False

    def _start_or_resume_mission(self) -> None:
        if self._mission_state == "complete" or self._nav_seq is None:
            self._nav_seq = None
            self._mission_state = "running"
            self._advance_mission(1)
        else:
            self._mission_state = "running"
            self._advance_mission(self._nav_seq)

    def _advance_mission(self, start_seq: int) -> None:
        """Run the DO items from `start_seq` up to the next NAV item and start that one.

        As AP_Mission::advance_current_nav_cmd: if no NAV item follows, the mission is complete and
        only the first of the trailing DO items runs.
        """
        pending: list[MissionItem] = []
        for item in self._items[max(start_seq, 1):]:
            if item.command in NAV_COMMANDS:
                for do_item in pending:
                    self._run_do(do_item)
                self._start_nav(item)
                return
            pending.append(item)
        if pending:
            self._run_do(pending[0])
        self._complete_mission()

    def _start_nav(self, item: MissionItem) -> None:
        self._nav_seq, self._nav_item, self._nav_reached_s = item.seq, item, None
        self._send_mission_current()
        command = item.command
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            up_m = item.z - self.origin[2] if item.frame in ABSOLUTE_ALT_FRAMES else item.z
            if self._landed:
                if self._armed:
                    self._take_off(max(up_m, 0.0))
            else:
                self._legs = [_Leg((self._body.east_m, self._body.north_m, max(up_m, self._body.up_m)))]
        elif command == mavlink.MAV_CMD_NAV_WAYPOINT:
            if not self._landed:
                self._legs = [_Leg(self._resolve(item.frame, item.x, item.y, item.z))]
        elif command == mavlink.MAV_CMD_NAV_LAND:
            if not self._landed:
                if item.x == 0 and item.y == 0:
                    self._legs = self._landing_legs()
                else:
                    east_m, north_m, _ = self._resolve(item.frame, item.x, item.y, 0.0)
                    self._legs = [
                        _Leg((east_m, north_m, self._body.up_m)),
                        _Leg((east_m, north_m, 0.0), landing=True),
                    ]
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH and not self._landed:
            self._legs = self._rtl_legs()

    def _nav_complete(self) -> bool:
        item = self._nav_item
        if item.command in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            return self._landed
        if self._landed or not self._legs_reached():
            return False
        if item.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return True
        if self._nav_reached_s is None:
            self._nav_reached_s = self._time_s
        return self._time_s - self._nav_reached_s >= item.param1 - 1e-9  # param1: hold time (s)

    def _run_mission(self) -> None:
        if self._nav_item is None or not self._nav_complete():
            return
        seq = self._nav_seq
        self._mav.mission_item_reached_send(seq)
        self._text(mavlink.MAV_SEVERITY_INFO, f"Reached command #{seq}")
        self._advance_mission(seq + 1)

    def _complete_mission(self) -> None:
        self._mission_state = "complete"
        self._nav_item = None
        self._send_mission_current()
        if self._landed:
            if self._armed:
                self._disarm()
        else:
            self._hold()

    def _run_do(self, item: MissionItem) -> None:
        if item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0.0:
            self._speed_m_s = item.param2
        elif item.command == mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE:
            self._schedule(int(item.param1), round(item.param2))

    def _schedule(self, node: int, slot: int) -> None:
        event = ScheduleEvent(self._time_s, node, slot, self._position())
        self._schedule_events.append(event)
        self._text(mavlink.MAV_SEVERITY_INFO, SCHEDULE_TEXT.format(node=node, slot=slot))
        if self.on_schedule is not None:
            self.on_schedule(event)

    def _set_current(self, seq: int) -> bool:
        """AP_Mission::set_current_cmd: jump to `seq` now in AUTO, or resume from it later."""
        if seq >= len(self._items) or len(self._items) <= 1:
            return False
        seq = max(seq, 1)
        if self._mission_state == "running":
            self._advance_mission(seq)
        else:
            self._mission_state = "stopped"
            self._nav_seq, self._nav_item = seq, None
            self._send_mission_current()
        return True

    def _ack(self, msg, command: int, result: int) -> None:
        self._mav.command_ack_send(
            command, result, target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()
        )

    def _on_set_mode(self, msg) -> None:
        ok = msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and self._set_mode(msg.custom_mode)
        # ArduPilot acks the SET_MODE message with a COMMAND_ACK whose command is the message id.
        result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED
        self._ack(msg, mavlink.MAVLINK_MSG_ID_SET_MODE, result)

    def _on_command_long(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._answer_command(msg, params)

    def _on_command_int(self, msg) -> None:
        if msg.command == mavlink.MAV_CMD_DO_REPOSITION:
            self._ack(msg, msg.command, self._reposition(msg))
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._answer_command(msg, params)

    def _answer_command(self, msg, params: tuple[float, ...]) -> None:
        command = msg.command
        followup: list[Callable[[], None]] = []
        result = self._command(command, params, followup)
        self._ack(msg, command, result)
        for send in followup:
            send()

    def _command(self, command: int, p: tuple[float, ...], followup: list[Callable[[], None]]) -> int:
        accepted, failed = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            ok = int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and self._set_mode(int(p[1]))
            return accepted if ok else failed
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            forced = round(p[1]) == FORCE_ARM_DISARM
            if round(p[0]) == 1:
                return self._arm(forced)
            if self._armed and not self._landed and not forced:
                return failed  # no disarming in flight from a GCS without force
            if self._armed:
                self._disarm()
            return accepted
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            up_m = p[6]
            if not (self._armed and self._landed and self._mode in USER_TAKEOFF_MODES and up_m > 0.0):
                return failed
            self._take_off(up_m)
            return accepted
        if command == mavlink.MAV_CMD_NAV_LAND:
            return accepted if self._set_mode(LAND) else failed
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return accepted if self._set_mode(RTL) else failed
        if command == mavlink.MAV_CMD_MISSION_START:
            return accepted if self._armed and self._set_mode(AUTO) else failed
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            return accepted if self._set_current(int(p[0])) else failed
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if not p[1] > 0.0:
                return failed
            self._speed_m_s = p[1]
            return accepted
        if command == mavlink.MAV_CMD_USER_1:
            if not self.schedule_supported:
                return mavlink.MAV_RESULT_UNSUPPORTED
            self._schedule(int(p[0]), round(p[1]))
            return accepted
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1])
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            send = self._sender(int(p[0]))
            if send is None:
                return failed
            followup.append(send)
            return accepted
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            followup.append(self._send_autopilot_version)
            return accepted
        if command == mavlink.MAV_CMD_GET_HOME_POSITION:
            followup.append(self._send_home_position)
            return accepted
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _reposition(self, msg) -> int:
        """GCS_MAVLINK_Copter::handle_command_int_do_reposition."""
        change_mode = int(msg.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self._mode != GUIDED and not change_mode:
            return mavlink.MAV_RESULT_DENIED
        if abs(msg.x) > LAT_E7_MAX or abs(msg.y) > LON_E7_MAX:
            return mavlink.MAV_RESULT_DENIED
        target = self._resolve(msg.frame, msg.x, msg.y, msg.z)
        if target is None:
            return mavlink.MAV_RESULT_DENIED
        if self._mode != GUIDED and not self._set_mode(GUIDED):
            return mavlink.MAV_RESULT_FAILED
        if not self._landed:
            self._legs = [_Leg(target)]
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_position_target(self, msg) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: position targets in GUIDED, unacknowledged as in ArduPilot."""
        if self._mode != GUIDED or self._landed or msg.type_mask & POSITION_IGNORED:
            return
        target = self._resolve(msg.coordinate_frame, msg.lat_int, msg.lon_int, msg.alt)
        if target is not None:
            self._legs = [_Leg(target)]

    def _set_interval(self, message_id: int, interval_us: float) -> int:
        stream = self._streams.get(message_id)
        if stream is None:
            self._text(mavlink.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({message_id})")
            return mavlink.MAV_RESULT_FAILED
        if interval_us < 0:
            stream.interval_s = 0.0
        elif interval_us == 0:
            default_hz = STREAM_DEFAULT_HZ[message_id]
            stream.interval_s = 1.0 / default_hz if default_hz > 0.0 else 0.0
        else:
            stream.interval_s = interval_us * 1e-6
        stream.next_s = self._time_s
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg) -> None:
        for message_id in DATA_STREAMS.get(msg.req_stream_id, ()):
            stream = self._streams[message_id]
            on = msg.start_stop and msg.req_message_rate > 0
            stream.interval_s = 1.0 / msg.req_message_rate if on else 0.0
            stream.next_s = self._time_s

    def _send_streams(self, now_wall_s: float) -> None:
        if not self._link.connected:
            return
        min_gap_wall_s = 1.0 / self.max_rate_hz
        for message_id, stream in self._streams.items():
            if now_wall_s - stream.last_wall_s < min_gap_wall_s:
                continue
            due = stream.interval_s > 0.0 and self._time_s >= stream.next_s
            is_heartbeat = message_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT
            keepalive = is_heartbeat and now_wall_s - stream.last_wall_s >= 1.0
            if due or keepalive:
                self._sender(message_id)()
                stream.last_wall_s = now_wall_s
                stream.next_s = self._time_s + stream.interval_s

    def _sender(self, message_id: int) -> Callable[[], None] | None:
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._send_heartbeat,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._send_position,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._send_battery_status,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self._send_mission_current,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._send_home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._send_autopilot_version,
        }.get(message_id)

    def _text(self, severity: int, text: str) -> None:
        self._mav.statustext_send(severity, text.encode("ascii", errors="replace")[:50])

    def _send_heartbeat(self) -> None:
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self._mode in GUIDED_FLAG_MODES:
            base_mode |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self._armed:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self._armed else mavlink.MAV_STATE_STANDBY
        self._mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode, self._mode, status, 3
        )

    def _send_position(self) -> None:
        body = self._body
        lat_deg, lon_deg = self._geo(body.east_m, body.north_m)
        self._mav.global_position_int_send(
            int(self._time_s * 1000.0),
            round(lat_deg * 1e7),
            round(lon_deg * 1e7),
            round((self.origin[2] + body.up_m) * 1000.0),  # mm AMSL
            round(body.up_m * 1000.0),  # mm above home
            round(body.v_north_m_s * 100.0),  # NED, cm/s
            round(body.v_east_m_s * 100.0),
            round(-body.v_up_m_s * 100.0),
            round(self._heading_deg * 100.0) % 36000,
        )

    def _battery_numbers(self) -> tuple[int, int, int, int]:
        """(voltage mV, current cA, consumed mAh, remaining %)."""
        remaining = self._battery_remaining()
        battery = self.battery
        voltage_v = battery.voltage_empty_v + (battery.voltage_full_v - battery.voltage_empty_v) * remaining
        flying = self._armed and not self._landed
        current_a = battery.capacity_mah * 3.6 / battery.endurance_s if flying and remaining > 0.0 else 0.0
        consumed_mah = battery.capacity_mah * (1.0 - remaining)
        return (
            round(voltage_v * 1000.0),
            round(current_a * 100.0),
            round(consumed_mah),
            round(remaining * 100.0),
        )

    def _send_sys_status(self) -> None:
        voltage_mv, current_ca, _, remaining_pct = self._battery_numbers()
        sensors = HEALTHY_SENSORS
        self._mav.sys_status_send(
            sensors, sensors, sensors, 0, voltage_mv, current_ca, remaining_pct, 0, 0, 0, 0, 0, 0
        )

    def _send_battery_status(self) -> None:
        voltage_mv, current_ca, consumed_mah, remaining_pct = self._battery_numbers()
        cells_mv = [voltage_mv] + [np.iinfo(np.uint16).max] * 9  # the whole pack in cell 0, the rest unknown
        remaining = self._battery_remaining()
        if remaining > 0.0:
            charge_state = mavlink.MAV_BATTERY_CHARGE_STATE_OK
        else:
            charge_state = mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        self._mav.battery_status_send(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            np.iinfo(np.int16).max,  # temperature unknown
            cells_mv,
            current_ca,
            consumed_mah,
            -1,  # energy consumed unknown
            remaining_pct,
            round(remaining * self.battery.endurance_s),
            charge_state,
        )

    def _send_mission_current(self) -> None:
        count = len(self._items)
        if count <= 1:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self._mission_state == "complete":
            state = mavlink.MISSION_STATE_COMPLETE
        elif self._mission_state == "running":
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = mavlink.MISSION_STATE_PAUSED if self._nav_seq else mavlink.MISSION_STATE_NOT_STARTED
        total = count - 1 if count > 1 else np.iinfo(np.uint16).max  # HOME is not counted
        mission_mode = 1 if self._mode == AUTO else 2  # 1: in mission mode, 2: suspended
        self._mav.mission_current_send(self._nav_seq or 0, total, state, mission_mode)

    def _send_extended_sys_state(self) -> None:
        if self._landed:
            landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif self._legs and self._legs[0].landing:
            landed_state = mavlink.MAV_LANDED_STATE_LANDING
        else:
            landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
        self._mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state)

    def _send_home_position(self) -> None:
        home_e, home_n = self._home
        lat_deg, lon_deg = self._geo(home_e, home_n)
        self._mav.home_position_send(
            round(lat_deg * 1e7), round(lon_deg * 1e7), round(self.origin[2] * 1000.0),
            home_n, home_e, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        )

    def _send_autopilot_version(self) -> None:
        no_version = [0] * 8
        self._mav.autopilot_version_send(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, no_version, no_version, no_version, 0, 0, 0
        )

    def _home_item(self) -> MissionItem:
        """Seq 0 as AP_Mission reads it: the current home, absolute altitude."""
        lat_deg, lon_deg = self._geo(*self._home)
        return MissionItem(
            0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
            round(lat_deg * 1e7), round(lon_deg * 1e7), _stored_alt_m(self.origin[2]),
        )

    def _mission_ack(
        self, dest: tuple[int, int], result: int, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION
    ) -> None:
        self._mav.mission_ack_send(dest[0], dest[1], result, mission_type)

    def _request_item(self) -> None:
        upload = self._upload
        mav = self._mav
        send = mav.mission_request_int_send if self.mission_request_int else mav.mission_request_send
        send(upload.src[0], upload.src[1], upload.next_seq, mavlink.MAV_MISSION_TYPE_MISSION)
        upload.last_request_s = time.monotonic()

    def _on_mission_count(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._upload is not None and self._upload.src != src:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        if msg.count > MAX_MISSION_ITEMS:
            self._mission_ack(src, mavlink.MAV_MISSION_NO_SPACE)
            self._text(mavlink.MAV_SEVERITY_WARNING, f"Only {MAX_MISSION_ITEMS} items are supported")
            return
        del self._items[msg.count:]  # AP_Mission::truncate
        self._upload = None
        if msg.count == 0:
            self._upload_complete(src)
            return
        self._upload = _Upload(src, msg.count, time.monotonic())
        self._request_item()

    def _on_mission_item(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if msg.get_type() == "MISSION_ITEM":
            result, item = mission_item_from_float(msg)
            if item is None:
                self._mission_ack(src, result)
                return
        else:
            item = MissionItem(
                msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, msg.mission_type,
            )
        upload = self._upload
        if upload is None:
            self._mission_ack(src, mavlink.MAV_MISSION_ERROR)
            return
        if item.seq != upload.next_seq:
            self._mission_ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        if src != upload.src:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        result, stored = stored_mission_item(item)
        if stored is None:
            self._mission_ack(src, result)
            self._upload = None
            return
        if item.seq < len(self._items):
            self._items[item.seq] = stored
        else:
            self._items.append(stored)
        upload.last_item_s = time.monotonic()
        upload.next_seq += 1
        if upload.next_seq == upload.count:
            self._upload = None
            self._upload_complete(src)
        else:
            self._request_item()

    def _upload_complete(self, src: tuple[int, int]) -> None:
        self._text(mavlink.MAV_SEVERITY_INFO, "Flight plan received")
        self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED)
        stale = self._nav_seq is not None and self._nav_seq >= len(self._items)
        if stale and self._mission_state != "running":
            self._nav_seq, self._nav_item = None, None  # resume from the start of the new mission

    def _poll_upload(self, now_wall_s: float) -> None:
        upload = self._upload
        if upload is None:
            return
        if now_wall_s - upload.last_item_s > MISSION_UPLOAD_TIMEOUT_S:
            self._upload = None
            self._text(mavlink.MAV_SEVERITY_WARNING, "Mission upload timeout")
            self._mission_ack(upload.src, mavlink.MAV_MISSION_OPERATION_CANCELLED)
        elif now_wall_s - upload.last_request_s > MISSION_REREQUEST_S:
            self._request_item()

    def _on_mission_request_list(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
        elif self._upload is not None:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
        else:
            self._mav.mission_count_send(src[0], src[1], len(self._items), mavlink.MAV_MISSION_TYPE_MISSION)

    def _on_mission_request(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._upload is not None:
            self._mission_ack(src, mavlink.MAV_MISSION_DENIED)
            return
        if msg.seq != 0 and msg.seq >= len(self._items):  # HOME can always be read
            self._mav.mission_count_send(src[0], src[1], len(self._items), mavlink.MAV_MISSION_TYPE_MISSION)
            self._mission_ack(src, mavlink.MAV_MISSION_ERROR)
            return
        item = self._home_item() if msg.seq == 0 else self._items[msg.seq]
        if msg.get_type() == "MISSION_REQUEST_INT":
            self._mav.mission_item_int_send(src[0], src[1], *item)
        else:
            self._mav.mission_item_send(
                src[0], src[1], item.seq, item.frame, item.command, item.current, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4,
                float(_f32(item.x) * _f32(1e-7)), float(_f32(item.y) * _f32(1e-7)), item.z, item.mission_type,
            )

    def _on_mission_clear_all(self, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._upload is not None or self._mission_state == "running":
            self._mission_ack(src, mavlink.MAV_MISSION_ERROR)
            return
        self._items = []
        self._nav_seq, self._nav_item, self._mission_state = None, None, "stopped"
        self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_set_current(self, msg) -> None:
        self._set_current(msg.seq)  # a message, not a command: MISSION_CURRENT is the only answer


def run_vehicle(
    listen_url: str = "tcp:127.0.0.1:5760",
    speedup: float = 1.0,
    *,
    stop_event: threading.Event | None = None,
    out: TextIO | None = None,
    **options,
) -> None:
    """Run an `EmbeddedVehicle` until Ctrl-C (or `stop_event`), after one line saying where it listens.

    `options` are `EmbeddedVehicle`'s keyword arguments. Raises `VehicleError` with a one-line
    message for a bad URL or option, or a port that cannot be opened.
    """
    out = sys.stdout if out is None else out
    with EmbeddedVehicle(listen_url, speedup=speedup, **options) as vehicle:
        verb = "sending to" if vehicle.url.startswith("udpout:") else "listening on"
        line = f"embedded vehicle {verb} {vehicle.url} (ArduCopter conventions, speed-up {speedup:g}x)"
        print(line, file=out, flush=True)
        try:
            while not (stop_event is not None and stop_event.is_set()):
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
