"""The parameter protocol, the vehicle's side, and the table of every ArduPilot parameter it uses.

PARAM_REQUEST_LIST sends every parameter as PARAM_VALUE, in index order; PARAM_REQUEST_READ
sends one, by name or by index; PARAM_SET changes one and echoes it with PARAM_VALUE, as
ArduPilot does: an unknown name gets no answer, NaN or infinity is ignored, an integer parameter
is rounded and clamped to its type's range. A value the vehicle cannot fly with (a negative wind
speed or turbulence) is refused with "Param write denied (NAME)", and the echo carries the value
kept. Values travel as float (MAV_PARAM_TYPE says what they
are: ArduPilot's C-cast encoding, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST).

Each parameter is in ArduPilot's units (WPNAV_SPEED in cm/s, RTL_ALT in cm); a set takes effect
at once (`_apply_params`): the position controller's limits, the acceptance radius, RTL's
altitude, the landing, DISARM_DELAY, the battery, the failsafes, the fence and the simulated
wind (SIM_WIND_*). A new WPNAV_SPEED also replaces a DO_CHANGE_SPEED in force, as AC_WPNav does
when it sees the parameter change.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Mapping
from dataclasses import replace
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.kinematics import Limits
from twin.vehicle.telemetry import TelemetryMixin
from twin.vehicle.wind import Wind, WindError

log = logging.getLogger(__name__)

INT8, INT16, INT32, REAL32 = (
    mavlink.MAV_PARAM_TYPE_INT8,
    mavlink.MAV_PARAM_TYPE_INT16,
    mavlink.MAV_PARAM_TYPE_INT32,
    mavlink.MAV_PARAM_TYPE_REAL32,
)
_INT_RANGES = {INT8: (-(2**7), 2**7 - 1), INT16: (-(2**15), 2**15 - 1), INT32: (-(2**31), 2**31 - 1)}
WPNAV_SPEED_MIN_CM_S = 20.0  # AC_WPNav's WPNAV_WP_SPEED_MIN
WPNAV_ACCEL_MIN_CM_S2 = 50.0  # AC_WPNav's WPNAV_ACCELERATION_MIN
SPEED_MIN_CM_S = 10.0  # a floor for the climb, descent and landing speeds: a zero would never arrive


class ParamSpec(NamedTuple):
    """One parameter: ArduPilot's name and MAV_PARAM_TYPE, and what it means here."""

    name: str
    param_type: int
    meaning: str


# Every parameter the vehicle uses, ArduPilot's names, types and units; sorted, as ArduPilot lists them.
PARAMS = (
    ParamSpec("BATT_CAPACITY", INT32, "battery capacity (mAh)"),
    ParamSpec("BATT_FS_LOW_ACT", INT8, "low battery action: 0 none, 1 LAND, 2 RTL, 3 RTL, 4 LAND, 5 disarm"),
    ParamSpec("BATT_LOW_MAH", REAL32, "low battery when the remaining capacity is below this (mAh; 0: off)"),
    ParamSpec("BATT_LOW_TIMER", INT8, "seconds below BATT_LOW_VOLT before it is low"),
    ParamSpec("BATT_LOW_VOLT", REAL32, "low battery voltage (V; 0: off)"),
    ParamSpec("DISARM_DELAY", INT8, "disarm after this many seconds armed on the ground (0: never)"),
    ParamSpec("FENCE_ACTION", INT8, "breach action: 0 report, 1 RTL or LAND, 2 LAND, 3 RTL, 4 BRAKE, 5 LAND"),
    ParamSpec("FENCE_ENABLE", INT8, "1: the fence is enforced"),
    ParamSpec("FENCE_TYPE", INT8, "fence types, a bitmask: 4 polygon (the only one flown here)"),
    ParamSpec("FS_GCS_ENABLE", INT8, "GCS failsafe: 0 off, 1 RTL, 3 RTL, 4 LAND, 5 LAND, 6 RTL, 7 BRAKE"),
    ParamSpec("FS_GCS_TIMEOUT", REAL32, "GCS failsafe after this many seconds without its heartbeat"),
    ParamSpec("LAND_ALT_LOW", INT16, "below this a landing descends at LAND_SPEED (cm)"),
    ParamSpec("LAND_SPEED", INT16, "final descent speed of a landing (cm/s)"),
    ParamSpec("RTL_ALT", INT32, "RTL climbs to at least this above home (cm)"),
    ParamSpec("SIM_WIND_DIR", REAL32, "simulated wind: the direction it comes from (deg)"),
    ParamSpec("SIM_WIND_SPD", REAL32, "simulated wind speed (m/s)"),
    ParamSpec("SIM_WIND_TURB", REAL32, "simulated wind turbulence (m/s)"),
    ParamSpec(
        "SYSID_MYGCS", INT16, "the ground station's system id: its heartbeats keep the GCS failsafe off"
    ),
    ParamSpec("WPNAV_ACCEL", REAL32, "horizontal acceleration (cm/s/s)"),
    ParamSpec("WPNAV_ACCEL_Z", REAL32, "vertical acceleration (cm/s/s)"),
    ParamSpec("WPNAV_RADIUS", REAL32, "a waypoint is reached within this distance (cm)"),
    ParamSpec("WPNAV_SPEED", REAL32, "horizontal speed (cm/s)"),
    ParamSpec("WPNAV_SPEED_DN", REAL32, "descent speed (cm/s)"),
    ParamSpec("WPNAV_SPEED_UP", REAL32, "climb speed (cm/s)"),
)
PARAM_INDEX = {spec.name: index for index, spec in enumerate(PARAMS)}
SPECS = {spec.name: spec for spec in PARAMS}

# ArduCopter's defaults where the vehicle has no constructor argument for them.
FIXED_DEFAULTS = {
    "BATT_FS_LOW_ACT": 0.0,
    "BATT_LOW_MAH": 0.0,
    "BATT_LOW_TIMER": 10.0,
    "BATT_LOW_VOLT": 10.5,
    "FENCE_ACTION": 1.0,
    "FENCE_ENABLE": 0.0,
    "FENCE_TYPE": 4.0,  # ArduCopter's default is 7 (also max altitude and circle), which are not flown here
    "FS_GCS_ENABLE": 0.0,
    "FS_GCS_TIMEOUT": 5.0,
    "LAND_ALT_LOW": 1000.0,
    "LAND_SPEED": 50.0,
    "RTL_ALT": 1500.0,
    "SIM_WIND_DIR": 180.0,
    "SIM_WIND_SPD": 0.0,
    "SIM_WIND_TURB": 0.0,
    "SYSID_MYGCS": 255.0,
}


class ParamError(ValueError):
    """A parameter name the vehicle does not have, or a value it cannot take."""


def stored_value(name: str, value: float) -> float:
    """`value` as parameter `name` stores it (AP_Param::set_float): integers rounded and clamped."""
    spec = SPECS.get(name)
    if spec is None:
        raise ParamError(f"unknown parameter {name!r}")
    if not math.isfinite(value):
        raise ParamError(f"parameter {name} must be a finite number, got {value}")
    if spec.param_type in _INT_RANGES:
        low, high = _INT_RANGES[spec.param_type]
        return float(min(max(round(value), low), high))
    return float(struct_f32(value))


def struct_f32(value: float) -> float:
    """`value` rounded to float32, as a REAL32 parameter holds it."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def default_params(
    limits: Limits, acceptance_radius_m: float, disarm_delay_s: float, capacity_mah: float
) -> dict[str, float]:
    """The table's starting values: ArduCopter's defaults, and the vehicle's arguments in ArduPilot units."""
    values = dict(FIXED_DEFAULTS)
    values.update(
        {
            "BATT_CAPACITY": capacity_mah,
            "DISARM_DELAY": disarm_delay_s,
            "WPNAV_ACCEL": limits.accel_m_s2 * 100.0,
            "WPNAV_ACCEL_Z": limits.accel_z_m_s2 * 100.0,
            "WPNAV_RADIUS": acceptance_radius_m * 100.0,
            "WPNAV_SPEED": limits.speed_m_s * 100.0,
            "WPNAV_SPEED_DN": limits.descent_m_s * 100.0,
            "WPNAV_SPEED_UP": limits.climb_m_s * 100.0,
        }
    )
    return {name: stored_value(name, values[name]) for name in PARAM_INDEX}


def check_params(values: Mapping[str, float]) -> dict[str, float]:
    """`values` checked against the table and stored as the parameters hold them; ParamError if not."""
    return {name: stored_value(name, float(value)) for name, value in values.items()}


class ParamsMixin(TelemetryMixin):
    """PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET, and what a parameter changes."""

    _params: dict[str, float]

    def param(self, name: str) -> float:
        """Parameter `name`'s value now (ArduPilot units)."""
        with self._lock:
            return self._params[name]

    def _apply_params(self) -> None:
        """Derive the vehicle's working values from the table (on start and after every set)."""
        p = self._params
        self.limits = Limits(
            speed_m_s=max(p["WPNAV_SPEED"], WPNAV_SPEED_MIN_CM_S) / 100.0,
            accel_m_s2=max(p["WPNAV_ACCEL"], WPNAV_ACCEL_MIN_CM_S2) / 100.0,
            climb_m_s=max(p["WPNAV_SPEED_UP"], SPEED_MIN_CM_S) / 100.0,
            descent_m_s=max(p["WPNAV_SPEED_DN"], SPEED_MIN_CM_S) / 100.0,
            accel_z_m_s2=max(p["WPNAV_ACCEL_Z"], WPNAV_ACCEL_MIN_CM_S2) / 100.0,
        )
        self.acceptance_radius_m = max(p["WPNAV_RADIUS"], 5.0) / 100.0  # AC_WPNav: at least 5 cm
        self.disarm_delay_s = max(p["DISARM_DELAY"], 0.0)
        self.rtl_alt_m = max(p["RTL_ALT"], 0.0) / 100.0
        self.land_speed_m_s = max(p["LAND_SPEED"], SPEED_MIN_CM_S) / 100.0
        self.land_alt_low_m = max(p["LAND_ALT_LOW"], 0.0) / 100.0
        self.battery = replace(self.battery, capacity_mah=max(p["BATT_CAPACITY"], 1.0))
        wind = (p["SIM_WIND_SPD"], p["SIM_WIND_DIR"] % 360.0, p["SIM_WIND_TURB"])
        if wind != (self.wind.speed_m_s, self.wind.from_deg, self.wind.turbulence_m_s):
            self.wind = Wind(*wind, seed=self.wind.seed)  # a new wind; the gusts go on otherwise

    def _set_param(self, name: str, value: float) -> None:
        """Store and apply `value`; ParamError (and the old value kept) if the vehicle cannot take it."""
        old = self._params[name]
        self._params[name] = stored_value(name, value)
        try:
            self._apply_params()
        except WindError as error:  # a negative wind speed or turbulence
            self._params[name] = old
            self._apply_params()
            raise ParamError(str(error)) from None
        if name == "WPNAV_SPEED":
            self._speed_m_s = self.limits.speed_m_s  # AC_WPNav picks up a changed WPNAV_SPEED at once

    def _send_param(self, index: int) -> None:
        spec = PARAMS[index]
        self._mav.param_value_send(
            spec.name.encode("ascii"), self._params[spec.name], spec.param_type, len(PARAMS), index
        )

    def _on_param_request_list(self, msg) -> None:
        for index in range(len(PARAMS)):
            self._send_param(index)

    def _on_param_request_read(self, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(PARAMS):
                self._send_param(msg.param_index)
            return
        index = PARAM_INDEX.get(_param_id(msg.param_id))
        if index is not None:
            self._send_param(index)

    def _on_param_set(self, msg) -> None:
        name = _param_id(msg.param_id)
        if name not in PARAM_INDEX:
            return  # ArduPilot does not answer a set of a parameter it does not have
        if not math.isfinite(msg.param_value):
            return  # AP_Param::set_float ignores NaN and infinity
        try:
            self._set_param(name, msg.param_value)
        except ParamError as error:
            self._text(mavlink.MAV_SEVERITY_WARNING, f"Param write denied ({name})")
            log.info("PARAM_SET %s refused: %s", name, error)
        self._send_param(PARAM_INDEX[name])  # the value now: the new one, or the old one kept


def _param_id(raw: str | bytes) -> str:
    text = raw.decode("ascii", errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]
