"""Telemetry: the periodic streams, their rates, and the messages that report the vehicle's state.

Stream intervals are simulated time, capped at `max_rate_hz` per message in wall time; HEARTBEAT
also goes out at least once a wall second so that links stay up at any speed-up. The senders
encode the vehicle's state as ArduCopter reports it (HEARTBEAT, GLOBAL_POSITION_INT, SYS_STATUS,
BATTERY_STATUS, MISSION_CURRENT, EXTENDED_SYS_STATE, HOME_POSITION, AUTOPILOT_VERSION,
STATUSTEXT).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twin.vehicle.conventions import (
    AUTO,
    CAPABILITIES,
    DATA_STREAMS,
    FLIGHT_SW_VERSION,
    GUIDED_FLAG_MODES,
    SENSORS_PRESENT,
    STREAM_DEFAULT_HZ,
)
from twin.vehicle.state import _VehicleBase


class TelemetryMixin(_VehicleBase):
    """Streams (MAV_CMD_SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM) and the `_send_*` methods."""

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
        if not self._open_link.connected:
            return
        min_gap_wall_s = 1.0 / self.max_rate_hz
        for message_id, stream in self._streams.items():
            if now_wall_s - stream.last_wall_s < min_gap_wall_s:
                continue
            due = stream.interval_s > 0.0 and self._time_s >= stream.next_s
            is_heartbeat = message_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT
            keepalive = is_heartbeat and now_wall_s - stream.last_wall_s >= 1.0
            if due or keepalive:
                send = self._sender(message_id)
                assert send is not None  # every stream has a sender
                send()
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
        fields = (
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
        self._mav.global_position_int_send(*self._reported_position(fields))

    def _reported_position(self, fields: tuple) -> tuple:
        """GLOBAL_POSITION_INT's fields as they go out; `faults.FaultsMixin` corrupts them on purpose."""
        return fields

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

    def _sensor_flags(self) -> tuple[int, int, int]:
        """SYS_STATUS's (present, enabled, health); the fence adds GEOFENCE (`twin.vehicle.fence`)."""
        present = SENSORS_PRESENT
        enabled = SENSORS_PRESENT & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        health = SENSORS_PRESENT & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not self._armed:
            enabled |= mavlink.MAV_SYS_STATUS_PREARM_CHECK  # ArduPilot runs its pre-arm checks disarmed
            if self.prearm_failure is None:
                health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return present, enabled, health

    def _send_sys_status(self) -> None:
        voltage_mv, current_ca, _, remaining_pct = self._battery_numbers()
        present, enabled, health = self._sensor_flags()
        self._mav.sys_status_send(
            present, enabled, health, 0, voltage_mv, current_ca, remaining_pct, 0, 0, 0, 0, 0, 0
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
            round(lat_deg * 1e7),
            round(lon_deg * 1e7),
            round(self.origin[2] * 1000.0),
            home_n,
            home_e,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
        )

    def _send_autopilot_version(self) -> None:
        no_version = [0] * 8
        self._mav.autopilot_version_send(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, no_version, no_version, no_version, 0, 0, 0
        )
