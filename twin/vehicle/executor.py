"""The mission executor: flying the stored mission in AUTO, as AP_Mission and Copter's ModeAuto do.

NAV items (take-off, waypoint with hold time, land, RTL) become legs; the DO items before each
one run as it starts (DO_CHANGE_SPEED, and the schedule command DO_SEND_SCRIPT_MESSAGE); a
mission with no NAV item left is complete and the vehicle holds, or disarms on the ground.
The schedule command (also MAV_CMD_USER_1, in `commands`) is recorded as a `ScheduleEvent`,
passed to `on_schedule` and announced as the STATUSTEXT `SCHEDULE_TEXT`.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import ABSOLUTE_ALT_FRAMES, NAV_COMMANDS, SCHEDULE_TEXT
from twin.vehicle.flight import FlightMixin
from twin.vehicle.items import MissionItem
from twin.vehicle.state import ScheduleEvent, _Leg
from twin.vehicle.telemetry import TelemetryMixin


class ExecutorMixin(TelemetryMixin, FlightMixin):
    """AUTO missions: start or resume, advance through NAV and DO items, complete, jump (set current)."""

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
        for item in self._items[max(start_seq, 1) :]:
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
                target = self._resolve(item.frame, item.x, item.y, item.z)
                assert target is not None  # stored items are in GLOBAL or GLOBAL_RELATIVE_ALT
                self._legs = [_Leg(target)]
        elif command == mavlink.MAV_CMD_NAV_LAND:
            if not self._landed:
                if item.x == 0 and item.y == 0:
                    self._legs = self._landing_legs()
                else:
                    target = self._resolve(item.frame, item.x, item.y, 0.0)
                    assert target is not None  # stored items are in GLOBAL or GLOBAL_RELATIVE_ALT
                    east_m, north_m, _ = target
                    self._legs = [
                        _Leg((east_m, north_m, self._body.up_m)),
                        _Leg((east_m, north_m, 0.0), landing=True),
                    ]
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH and not self._landed:
            self._legs = self._rtl_legs()

    def _nav_complete(self, item: MissionItem) -> bool:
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
        item = self._nav_item
        if item is None or not self._nav_complete(item):
            return
        seq = item.seq  # _start_nav set _nav_seq to it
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
        if item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and 0.0 < item.param2 < math.inf:
            self._speed_m_s = item.param2
        elif item.command == mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE and math.isfinite(item.param2):
            self._schedule(int(item.param1), round(item.param2))  # a NaN slot schedules nothing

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
