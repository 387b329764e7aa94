"""Fault injection: the embedded vehicle misbehaving on purpose, to test what a ground station does.

A fault is `KIND[:ARG]@SECONDS` (`planner sitl --fault`, `EmbeddedVehicle(faults=...)`): it fires
SECONDS of simulated time after the vehicle first leaves the ground, once, optionally after a
STATUSTEXT (`text`, severity WARNING) as a failsafe would send. The kinds:

    mode:NAME         the vehicle switches itself to mode NAME (LOITER, STABILIZE, RTL, ...), as a
                      pilot's mode switch, another ground station or a failsafe would.
    position-nan      GLOBAL_POSITION_INT reports no position: latitude and longitude INT32_MAX,
                      MAVLink's "unknown" (the message has integers only: this is its NaN).
    position-jump[:M] the reported position jumps M metres north (default 5000) and stays off.
    position-freeze   the reported position stops changing: the last report is repeated, only its
                      time_boot_ms goes on, while the vehicle flies on.
    link-drop[:S]     the link drops for S seconds of wall time (default 4): nothing sent, nothing
                      read, while the vehicle flies on (a radio out of range).
    reboot            the vehicle falls silent for REBOOT_SILENCE_WALL_S of wall time (motors off:
                      it is on the ground at once), then comes back disarmed, in STABILIZE, with a
                      new boot time (time_boot_ms from 0), its stored mission kept.
    mission-clear     the stored mission is cleared, as by another ground station; in AUTO the
                      vehicle holds where it is (the mission is complete).
    mission-replace   the stored mission is replaced, as by another ground station, by a flight to
                      `REPLACED_ALT_M` over home and a landing there; in AUTO it flies that at once.
    gust:SPEED,FROM   the wind becomes SPEED m/s from FROM degrees (SIM_WIND_SPD, SIM_WIND_DIR, as a
                      PARAM_SET would make it): beyond the airframe's top airspeed it is blown off.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.commands import CommandsMixin
from twin.vehicle.conventions import FLOWN_MODES, MODE_NUMBERS, STABILIZE, STREAM_DEFAULT_HZ
from twin.vehicle.items import MissionItem, stored_mission_item
from twin.vehicle.link import VehicleError
from twin.vehicle.params import ParamsMixin
from twin.vehicle.state import GeoPoint, _Stream

log = logging.getLogger(__name__)

FAULT_KINDS = (
    "mode",
    "position-nan",
    "position-jump",
    "position-freeze",
    "link-drop",
    "reboot",
    "mission-clear",
    "mission-replace",
    "gust",
)
REBOOT_SILENCE_WALL_S = 5.0  # longer than a ground station's link-lost timeout (3 s in the planner)
JUMP_DEFAULT_M = 5000.0
LINK_DROP_DEFAULT_WALL_S = 4.0
REPLACED_ALT_M = 30.0
INT32_MAX = (1 << 31) - 1
_SPEC = re.compile(r"^(?P<kind>[a-z-]+)(?::(?P<arg>[^@]+))?@(?P<after>[0-9.]+)$")


@dataclass(frozen=True)
class Fault:
    """One fault: `kind` (FAULT_KINDS), its argument, when (simulated s after take-off), a STATUSTEXT."""

    kind: str
    after_s: float
    arg: str | None = None
    text: str | None = None


def parse_fault(spec: str, text: str | None = None) -> Fault:
    """`KIND[:ARG]@SECONDS` as a Fault; VehicleError, one line, for anything else."""
    usage = f"--fault must be KIND[:ARG]@SECONDS with KIND one of {', '.join(FAULT_KINDS)}, got {spec!r}"
    match = _SPEC.match(spec.strip())
    if match is None or match["kind"] not in FAULT_KINDS:
        raise VehicleError(usage)
    kind, arg = match["kind"], match["arg"]
    try:
        after_s = float(match["after"])
    except ValueError:
        raise VehicleError(usage) from None
    if kind == "mode":
        flown = sorted(name for name, number in MODE_NUMBERS.items() if number in FLOWN_MODES)
        if arg is None or arg.upper() not in flown:
            raise VehicleError(
                f"--fault mode:NAME needs a mode the vehicle flies ({', '.join(flown)}), got {spec!r}"
            )
        arg = arg.upper()
    elif kind in ("position-jump", "link-drop"):
        try:
            if arg is not None and not float(arg) > 0:
                raise ValueError
        except ValueError:
            unit = "METRES" if kind == "position-jump" else "SECONDS"
            raise VehicleError(f"--fault {kind}:{unit} needs a positive number, got {spec!r}") from None
    elif kind == "gust":
        try:
            speed_m_s, from_deg = (float(x) for x in (arg or "").split(","))
            if not (speed_m_s >= 0 and -360.0 <= from_deg <= 360.0):
                raise ValueError
        except ValueError:
            raise VehicleError(
                f"--fault gust:SPEED,FROM_DEG needs a speed >= 0 m/s and a direction in degrees, got {spec!r}"
            ) from None
    elif arg is not None:
        raise VehicleError(f"--fault {kind} takes no argument, got {spec!r}")
    return Fault(kind, after_s, arg, text)


class _NoLink:
    """Where the encoder writes while the vehicle is silent (rebooting)."""

    def write(self, buf: bytes) -> None:
        pass


class FaultsMixin(ParamsMixin, CommandsMixin):
    """Fires the configured faults and corrupts what the vehicle reports while one is active."""

    _faults: list[Fault]
    _airborne_at_s: float | None  # when the vehicle first left the ground
    _position_fault: Fault | None
    _frozen_position: tuple | None
    _silent_until_wall_s: float | None
    _silence_reboots: bool  # the silence ends in a boot (reboot) or just ends (link-drop)
    _boot_at_s: float  # simulated time of the last boot: time_boot_ms counts from it
    faults_fired: list[tuple[Fault, float, GeoPoint]]  # each fault fired: when, where the vehicle truly was

    def _init_faults(self, faults: tuple[Fault, ...] | list[Fault]) -> None:
        self._faults = sorted(faults, key=lambda fault: fault.after_s)
        self._airborne_at_s = None
        self._position_fault = None
        self._frozen_position = None
        self._silent_until_wall_s = None
        self._silence_reboots = False
        self._boot_at_s = 0.0
        self.faults_fired = []

    @property
    def _silent(self) -> bool:
        return self._silent_until_wall_s is not None

    def _faults_tick(self) -> None:
        """Once a physics step: fire what is due, end a reboot's silence."""
        if self._silent_until_wall_s is not None and time.monotonic() >= self._silent_until_wall_s:
            self._silent_until_wall_s = None
            self._mav.file = self._open_link
            if self._silence_reboots:
                self._boot()
        if not self._faults:
            return
        if self._airborne_at_s is None:
            if not (self._armed and not self._landed):
                return
            self._airborne_at_s = self._time_s
        while self._faults and self._time_s - self._airborne_at_s >= self._faults[0].after_s:
            self._fire(self._faults.pop(0))

    def _fire(self, fault: Fault) -> None:
        log.warning(
            "fault injected at t = %.1f s: %s%s",
            self._time_s,
            fault.kind,
            f":{fault.arg}" if fault.arg else "",
        )
        self.faults_fired.append((fault, self._time_s, self._position()))
        if fault.text:
            self._text(mavlink.MAV_SEVERITY_WARNING, fault.text)
        if fault.kind == "mode":
            assert fault.arg is not None  # parse_fault insists on it
            self._set_mode(MODE_NUMBERS[fault.arg])
        elif fault.kind.startswith("position-"):
            self._position_fault, self._frozen_position = fault, None
        elif fault.kind == "reboot":
            self._reboot()
        elif fault.kind == "link-drop":
            drop_s = float(fault.arg) if fault.arg is not None else LINK_DROP_DEFAULT_WALL_S
            self._silence(drop_s, reboots=False)
        elif fault.kind == "mission-clear":
            self._items = [self._home_item()]
            if self._mission_state == "running":
                self._complete_mission()  # AUTO holds: no NAV item left
            self._nav_seq, self._nav_item = None, None
        elif fault.kind == "gust":
            assert fault.arg is not None  # parse_fault checked SPEED,FROM
            speed_m_s, from_deg = (float(x) for x in fault.arg.split(","))
            self._set_param("SIM_WIND_SPD", speed_m_s)
            self._set_param("SIM_WIND_DIR", from_deg)
        elif fault.kind == "mission-replace":
            self._items = self._replacement_mission()
            if self._mission_state == "running":
                self._advance_mission(1)

    def _replacement_mission(self) -> list[MissionItem]:
        home = self._home_item()
        items = [home]
        for seq, command, alt_m in (
            (1, mavlink.MAV_CMD_NAV_WAYPOINT, REPLACED_ALT_M),
            (2, mavlink.MAV_CMD_NAV_LAND, 0.0),
        ):
            relative = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
            item = MissionItem(seq, relative, command, 0, 1, 0.0, 0.0, 0.0, 0.0, home.x, home.y, alt_m)
            _, stored = stored_mission_item(item)
            assert stored is not None  # a waypoint and a landing over home always store
            items.append(stored)
        return items

    def _reboot(self) -> None:
        self._disarm()  # the motors stop: on the ground at once
        self._mode = STABILIZE  # INITIAL_MODE
        self._legs = []
        self._upload = None
        self._mission_state, self._nav_seq, self._nav_item = "stopped", None, None
        self._position_fault, self._frozen_position = None, None
        self._silence(REBOOT_SILENCE_WALL_S, reboots=True)

    def _silence(self, wall_s: float, *, reboots: bool) -> None:
        self._silent_until_wall_s = time.monotonic() + wall_s
        self._silence_reboots = reboots
        self._mav.file = _NoLink()

    def _boot(self) -> None:
        self._boot_at_s = self._time_s
        self._streams = {message_id: _Stream(hz) for message_id, hz in STREAM_DEFAULT_HZ.items()}
        self._speed_m_s = self.limits.speed_m_s
        self._generation = -1  # a fresh parser, as after a power cycle
        self._text(mavlink.MAV_SEVERITY_INFO, "ArduCopter V4.5.7 (embedded vehicle)")

    def _reported_position(self, fields: tuple) -> tuple:
        """GLOBAL_POSITION_INT's fields as reported: the boot time, and the active position fault."""
        time_boot_ms = int((self._time_s - self._boot_at_s) * 1000.0)
        fields = (time_boot_ms, *fields[1:])
        fault = self._position_fault
        if fault is None:
            return fields
        if fault.kind == "position-nan":
            return (time_boot_ms, INT32_MAX, INT32_MAX, *fields[3:])
        if fault.kind == "position-jump":
            jump_m = float(fault.arg) if fault.arg is not None else JUMP_DEFAULT_M
            lat_deg, lon_deg = self._geo(self._body.east_m, self._body.north_m + jump_m)
            return (time_boot_ms, round(lat_deg * 1e7), round(lon_deg * 1e7), *fields[3:])
        if self._frozen_position is None:  # position-freeze: from the first report after it fired
            self._frozen_position = fields[1:]
        return (time_boot_ms, *self._frozen_position)
