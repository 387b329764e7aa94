"""The vehicle's state: the records it reports and keeps, and `_VehicleBase`, which every part shares.

`_VehicleBase` declares the attributes that `EmbeddedVehicle.__init__` sets and the parts (the
mixins in `flight`, `telemetry`, `executor`, `mission` and `commands`) read and change, and holds
what they all use to read that state: ENU to geodetic and back, commanded positions, the battery,
the HOME item.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import ABSOLUTE_ALT_FRAMES, RELATIVE_ALT_FRAMES
from twin.vehicle.items import MissionItem, _f32, _stored_alt_m
from twin.vehicle.kinematics import Limits, PointMass
from twin.vehicle.link import _Link
from twin.vehicle.wind import Wind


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


class _VehicleBase:
    """The state every part of `EmbeddedVehicle` shares, and the reads of it that they all make.

    Times in simulated seconds unless named `_wall_`; positions in ENU metres about `origin`.
    A mixin that calls another one's methods derives from it (ExecutorMixin from TelemetryMixin
    and FlightMixin; MissionMixin and CommandsMixin from ExecutorMixin), so that every call is
    type-checked; `EmbeddedVehicle` derives from them all.
    """

    # Configuration (EmbeddedVehicle's arguments)
    _url: str
    origin: tuple[float, float, float]
    speedup: float
    limits: Limits
    acceptance_radius_m: float
    rtl_alt_m: float  # RTL_ALT
    land_speed_m_s: float  # LAND_SPEED
    land_alt_low_m: float  # LAND_ALT_LOW
    wind: Wind  # SIM_WIND_*
    battery: Battery
    prearm_failure: str | None
    schedule_supported: bool
    mission_request_int: bool
    disarm_delay_s: float
    disarm_min_wall_s: float
    max_rate_hz: float
    system_id: int
    on_schedule: Callable[[ScheduleEvent], None] | None

    # The thread and the link
    _lock: threading.RLock
    _stop: threading.Event
    _thread: threading.Thread | None
    _link: _Link | None  # opened by start()
    _encoder: mavlink.MAVLink | None  # made by start(): MAVLink 2 to the link
    _parser: mavlink.MAVLink | None  # made afresh for each peer
    _generation: int  # the link generation the parser belongs to
    bad_packets: int

    # The airframe
    _time_s: float
    _body: PointMass
    _heading_deg: float
    _mode: int
    _armed: bool
    _landed: bool
    _on_ground_since_s: float
    _on_ground_since_wall_s: float
    _flight_time_s: float
    _home: tuple[float, float]  # ENU, where the vehicle armed
    _legs: list[_Leg]
    _speed_m_s: float
    _schedule_events: list[ScheduleEvent]

    # The mission
    _items: list[MissionItem]
    _upload: _Upload | None
    _mission_state: str
    _nav_seq: int | None
    _nav_item: MissionItem | None
    _nav_reached_s: float | None

    # Telemetry and the message handlers
    _streams: dict[int, _Stream]
    _handlers: dict[str, Callable]

    @property
    def _mav(self) -> mavlink.MAVLink:
        """The encoder on the link. Only the vehicle's thread sends, and start() makes it first."""
        if self._encoder is None:
            raise RuntimeError("the vehicle has not been started")
        return self._encoder

    def _send_item(self, dest: tuple[int, int], item: MissionItem, as_int: bool) -> None:
        """One stored item (mission or fence) as MISSION_ITEM_INT, or as the legacy MISSION_ITEM
        whose degrees ArduPilot computes in float32 (`lat * 1e-7` on the stored int)."""
        if as_int:
            self._mav.mission_item_int_send(dest[0], dest[1], *item)
            return
        self._mav.mission_item_send(
            dest[0],
            dest[1],
            item.seq,
            item.frame,
            item.command,
            item.current,
            item.autocontinue,
            item.param1,
            item.param2,
            item.param3,
            item.param4,
            float(_f32(item.x) * _f32(1e-7)),
            float(_f32(item.y) * _f32(1e-7)),
            item.z,
            item.mission_type,
        )

    @property
    def _open_link(self) -> _Link:
        """The link start() opened, for the vehicle's thread."""
        if self._link is None:
            raise RuntimeError("the vehicle has not been started")
        return self._link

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

    def _home_item(self) -> MissionItem:
        """Seq 0 as AP_Mission reads it: the current home, absolute altitude."""
        lat_deg, lon_deg = self._geo(*self._home)
        return MissionItem(
            0,
            mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0.0,
            0.0,
            0.0,
            0.0,
            round(lat_deg * 1e7),
            round(lon_deg * 1e7),
            _stored_alt_m(self.origin[2]),
        )
