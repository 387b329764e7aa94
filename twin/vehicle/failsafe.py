"""Failsafes as ArduCopter does them: the ground station's heartbeat lost, and a low battery.

GCS failsafe (Copter::failsafe_gcs_check): once a HEARTBEAT from system SYSID_MYGCS has been
seen, FS_GCS_TIMEOUT seconds without one starts it when FS_GCS_ENABLE is not 0. Disarmed, it is
only announced ("GCS Failsafe"); on the ground it disarms ("GCS Failsafe - Disarming"); in flight
"GCS Failsafe" goes out and then the action: 1, 2 RTL; 3 SmartRTL, else RTL; 4 SmartRTL, else
LAND; 5 LAND; 6 AUTO's DO_LAND_START, else RTL; 7 BRAKE, else LAND. A heartbeat again clears it
("GCS Failsafe Cleared"). The timeout is simulated time, and never shorter than
`GCS_MIN_WALL_S` of wall time: a ground station's heartbeat comes once a wall second at any
speed-up (a departure that only matters above a speed-up of FS_GCS_TIMEOUT / GCS_MIN_WALL_S).

Battery failsafe (AP_BattMonitor::check_failsafes, Copter::handle_battery_failsafe), armed only:
the battery is low when its voltage stays below BATT_LOW_VOLT for BATT_LOW_TIMER seconds, or at
once when the remaining capacity falls below BATT_LOW_MAH. "Battery 1 is low 11.89V used 100 mAh",
then as GCS: on the ground it disarms ("Battery Failsafe - Disarming"), in flight "Battery
Failsafe" and BATT_FS_LOW_ACT: 0 none, 1 LAND, 2 RTL, 3 SmartRTL else RTL, 4 SmartRTL else LAND,
5 disarm (terminate), 6 DO_LAND_START else RTL, 7 BRAKE else LAND. It happens once, until the
vehicle restarts (AP_BattMonitor keeps its failsafe state).

SmartRTL and AUTO_RTL are not flown here, so their fallbacks are taken with ArduCopter's texts
("SmartRTL Unavailable, Trying RTL Mode"). Every failsafe's text goes out before its mode change,
so a ground station that sees the change already has the reason.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.commands import CommandsMixin
from twin.vehicle.conventions import BRAKE, LAND, RTL
from twin.vehicle.params import ParamsMixin

GCS_MIN_WALL_S = 2.5  # more than two missed heartbeats of a 1 Hz ground station

# Copter's FailsafeAction, which BATT_FS_LOW_ACT uses directly.
NONE, ACTION_LAND, ACTION_RTL, SMARTRTL, SMARTRTL_LAND, TERMINATE, AUTO_DO_LAND_START, BRAKE_LAND = range(8)
# FS_GCS_ENABLE to FailsafeAction (Copter::failsafe_gcs_on_event); other values fall back to RTL.
GCS_ACTIONS = {
    0: NONE,
    1: ACTION_RTL,
    2: ACTION_RTL,
    3: SMARTRTL,
    4: SMARTRTL_LAND,
    5: ACTION_LAND,
    6: AUTO_DO_LAND_START,
    7: BRAKE_LAND,
}


class FailsafeMixin(ParamsMixin, CommandsMixin):
    """The GCS and battery failsafes, checked every physics step, and Copter's failsafe actions."""

    _gcs_seen_s: float | None
    _gcs_seen_wall_s: float
    _gcs_failsafe: bool
    _battery_failsafe: bool
    _battery_low_since_s: float | None

    def _init_failsafes(self) -> None:
        self._gcs_seen_s = None
        self._gcs_seen_wall_s = 0.0
        self._gcs_failsafe = False
        self._battery_failsafe = False
        self._battery_low_since_s = None

    @property
    def failsafe_active(self) -> dict[str, bool]:
        """Which failsafes are on now: {"gcs": ..., "battery": ...}."""
        with self._lock:
            return {"gcs": self._gcs_failsafe, "battery": self._battery_failsafe}

    def _on_heartbeat(self, msg) -> None:
        if msg.get_srcSystem() == round(self._params["SYSID_MYGCS"]):
            self._gcs_seen_s = self._time_s
            self._gcs_seen_wall_s = time.monotonic()

    def _failsafe_action(self, action: int) -> None:
        """Copter::do_failsafe_action, with the fallbacks for the modes not flown here."""
        if action == ACTION_LAND:
            self._set_mode(LAND)
        elif action in (ACTION_RTL, SMARTRTL, AUTO_DO_LAND_START):
            if action == SMARTRTL:
                self._text(mavlink.MAV_SEVERITY_WARNING, "SmartRTL Unavailable, Trying RTL Mode")
            elif action == AUTO_DO_LAND_START:
                self._text(mavlink.MAV_SEVERITY_WARNING, "Trying RTL Mode")
            if not self._set_mode(RTL):
                self._set_mode(LAND)
        elif action == SMARTRTL_LAND:
            self._text(mavlink.MAV_SEVERITY_WARNING, "SmartRTL Unavailable, Using Land Mode")
            self._set_mode(LAND)
        elif action == TERMINATE:
            self._disarm()
            self._send_heartbeat()
        elif action == BRAKE_LAND:
            if not self._set_mode(BRAKE):
                self._set_mode(LAND)

    def _announce(self, kind: str, undertaken: str | None = None) -> None:
        text = f"{kind} Failsafe" if undertaken is None else f"{kind} Failsafe - {undertaken}"
        self._text(mavlink.MAV_SEVERITY_WARNING, text)

    def _check_failsafes(self) -> None:
        self._check_gcs_failsafe()
        self._check_battery_failsafe()

    def _check_gcs_failsafe(self) -> None:
        enable = round(self._params["FS_GCS_ENABLE"])
        if enable == 0 or self._gcs_seen_s is None:
            return
        timeout_s = max(self._params["FS_GCS_TIMEOUT"], 0.0)
        silent_s = self._time_s - self._gcs_seen_s
        silent_wall_s = time.monotonic() - self._gcs_seen_wall_s
        lost = silent_s > timeout_s and silent_wall_s > max(timeout_s / self.speedup, GCS_MIN_WALL_S)
        if not lost:
            if self._gcs_failsafe:
                self._gcs_failsafe = False
                self._text(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
            return
        if self._gcs_failsafe:
            return
        self._gcs_failsafe = True
        if not self._armed:
            self._announce("GCS")
        elif self._landed:
            self._announce("GCS", "Disarming")
            self._disarm()
            self._send_heartbeat()
        else:
            self._announce("GCS")
            self._failsafe_action(GCS_ACTIONS.get(enable, ACTION_RTL))

    def _battery_low(self) -> bool:
        p = self._params
        remaining_mah = self.battery.capacity_mah * self._battery_remaining()
        if p["BATT_LOW_MAH"] > 0.0 and remaining_mah < p["BATT_LOW_MAH"]:
            return True  # capacity: at once
        voltage_v = self._battery_numbers()[0] / 1000.0
        if p["BATT_LOW_VOLT"] > 0.0 and voltage_v < p["BATT_LOW_VOLT"]:
            if self._battery_low_since_s is None:
                self._battery_low_since_s = self._time_s
            return self._time_s - self._battery_low_since_s >= p["BATT_LOW_TIMER"]
        self._battery_low_since_s = None
        return False

    def _check_battery_failsafe(self) -> None:
        if self._battery_failsafe or not self._armed or not self._battery_low():
            return
        self._battery_failsafe = True
        voltage_mv, _, consumed_mah, _ = self._battery_numbers()
        self._text(
            mavlink.MAV_SEVERITY_WARNING,
            f"Battery 1 is low {voltage_mv / 1000.0:.2f}V used {consumed_mah:.0f} mAh",
        )
        if self._landed:
            self._announce("Battery", "Disarming")
            self._disarm()
            self._send_heartbeat()
            return
        self._announce("Battery")
        self._failsafe_action(round(self._params["BATT_FS_LOW_ACT"]))
