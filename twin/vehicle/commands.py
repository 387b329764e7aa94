"""Commands from the ground station: COMMAND_LONG, COMMAND_INT, SET_MODE and GUIDED position targets.

Arming follows ArduCopter's rules, refusals announced with "PreArm:"/"Arm:" STATUSTEXTs; modes
change as Copter::set_mode does (the modes flown: STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND,
BRAKE; others are refused), with a HEARTBEAT at once on every change. Every command is answered
with a COMMAND_ACK; REQUEST_MESSAGE and its kin send the message after the acknowledgement.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import (
    ARMABLE_MODES,
    AUTO,
    FLOWN_MODES,
    FORCE_ARM_DISARM,
    GUIDED,
    LAND,
    POSITION_IGNORED,
    RTL,
    USER_TAKEOFF_MODES,
)
from twin.vehicle.executor import ExecutorMixin
from twin.vehicle.state import _Leg
from twin.vehicle.validate import UINT32_MAX, denied_params, finite_in, position_ok

# Commands that read or change the stored mission: rejected while an upload replaces it.
MISSION_CHANGING_COMMANDS = frozenset({mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT})


class CommandsMixin(ExecutorMixin):
    """The command handlers, arming, and mode changes."""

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
        if denied_params(command, p) is not None:
            return mavlink.MAV_RESULT_DENIED
        if command in MISSION_CHANGING_COMMANDS and self._upload is not None:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # the mission is being replaced
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            ok = int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and self._set_mode(int(p[1]))
            return accepted if ok else failed
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            forced = p[1] == FORCE_ARM_DISARM
            if p[0] == 1:
                return self._arm(forced)
            if p[0] != 0:
                return mavlink.MAV_RESULT_DENIED  # neither arm (1) nor disarm (0)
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
        if not finite_in(msg.param2, 0, UINT32_MAX):
            return mavlink.MAV_RESULT_DENIED  # the flags are a bitmask
        change_mode = int(msg.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self._mode != GUIDED and not change_mode:
            return mavlink.MAV_RESULT_DENIED
        if not position_ok(msg.x, msg.y, msg.z):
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
        if not position_ok(msg.lat_int, msg.lon_int, msg.alt):
            return  # no ack for this message: a bad target is ignored
        target = self._resolve(msg.coordinate_frame, msg.lat_int, msg.lon_int, msg.alt)
        if target is not None:
            self._legs = [_Leg(target)]
