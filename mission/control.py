"""Vehicle control from the ground: one MAVLink link to one vehicle, its telemetry and its commands.

`GroundLink.connect(url)` opens a pymavlink connection as a ground station (system 255,
MAV_TYPE_GCS heartbeat at 1 Hz), waits for the vehicle's heartbeat, then keeps one reader thread
that hands every message to the open inboxes and keeps the latest telemetry. It is a
`mission.channel.Channel`, so the mission protocol runs over it too. Commands follow the command
protocol: resent with `confirmation` counting up until COMMAND_ACK, a refusal raised with the
vehicle's STATUSTEXT (ArduCopter conventions, docs/mavlink.md).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.channel import use_mavlink2
from mission.geo import from_e7, to_e7
from mission.items import command_name
from mission.params import PARAM_TIMEOUT_S, ParamProtocolError, read_param

HEARTBEAT_PERIOD_S = 1.0
COMMAND_TIMEOUT_S = 1.5
COMMAND_RETRIES = 5
MODE_TIMEOUT_S = 3.0  # two heartbeats at 1 Hz and some slack
STATUSTEXT_GRACE_S = 0.3  # ArduPilot may queue the PreArm text behind the COMMAND_ACK
TCP_RETRY_PERIOD_S = 0.2
READ_POLL_S = 0.05
STATUSTEXT_HISTORY = 32
REACHED_HISTORY = 1024
HEARTBEAT_MAVLINK_VERSION = 3  # HEARTBEAT.mavlink_version; pymavlink names no constant for it

# Position only: ignore velocity, acceleration, yaw and yaw rate (0x0DF8).
POSITION_ONLY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)

_REPOSITION_FALLBACK_RESULTS = (mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_DENIED)

ACM_MODES = {name: number for number, name in mavutil.mode_mapping_acm.items()}

_UINT16_UNKNOWN = 65535


class LinkError(Exception):
    """The link to the vehicle could not be opened, or the vehicle stopped answering."""


class CommandRefused(Exception):
    """The vehicle answered a command with a result other than ACCEPTED."""

    def __init__(self, message: str, command: int, result: int, statustext: tuple[str, ...]):
        super().__init__(message)
        self.command = command
        self.result = result
        self.statustext = statustext


@dataclass(frozen=True)
class Position:
    """GLOBAL_POSITION_INT: where the vehicle is."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float  # above home
    heading_deg: float | None  # None when the vehicle does not know it


@dataclass(frozen=True)
class Battery:
    """SYS_STATUS or BATTERY_STATUS: the vehicle's battery; None fields when it does not report them."""

    voltage_v: float | None
    remaining_pct: int | None


@dataclass(frozen=True)
class Telemetry:
    """The latest of what the vehicle reported; None for what it has not reported yet."""

    position: Position | None
    mode: str | None
    armed: bool
    battery: Battery | None
    mission_current: int | None  # MISSION_CURRENT seq
    reached: tuple[int, ...]  # MISSION_ITEM_REACHED seqs, oldest first
    statustext: tuple[str, ...]  # recent STATUSTEXT, oldest first


def result_name(result: int) -> str:
    """The MAV_RESULT name of `result`, or the number when it has none."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


class _QueueInbox:
    """An inbox filled by the reader thread."""

    def __init__(self, msg_types: Collection[str]):
        self.msg_types = frozenset(msg_types)
        self.queue: queue.SimpleQueue[mavlink.MAVLink_message] = queue.SimpleQueue()

    def get(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        try:
            return self.queue.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None


def _battery(voltage_mv: int, remaining_pct: int) -> Battery:
    """A Battery from MAVLink's fields, where UINT16_MAX millivolts and -1 % mean unknown."""
    return Battery(
        voltage_v=None if voltage_mv == _UINT16_UNKNOWN else voltage_mv / 1000.0,
        remaining_pct=None if remaining_pct < 0 else remaining_pct,
    )


def _is_vehicle_heartbeat(message: mavlink.MAVLink_message) -> bool:
    return (
        message.get_type() == "HEARTBEAT"
        and message.type != mavlink.MAV_TYPE_GCS
        and message.autopilot != mavlink.MAV_AUTOPILOT_INVALID
    )


def _open(url: str, source_system: int, source_component: int, deadline: float) -> mavutil.mavfile:
    """A pymavlink connection to `url`; a TCP peer that refuses is retried until `deadline`."""
    while True:
        try:
            # retries=0: one TCP attempt per call, so this loop alone bounds the wait
            return mavutil.mavlink_connection(
                url, source_system=source_system, source_component=source_component, retries=0
            )
        except ConnectionRefusedError as error:
            if time.monotonic() >= deadline:
                raise LinkError(f"cannot connect to {url}: {error.strerror}") from None
            time.sleep(TCP_RETRY_PERIOD_S)
        except (OSError, ValueError) as error:
            reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
            raise LinkError(f"cannot open {url}: {reason}") from None


class GroundLink:
    """A ground station's link to one vehicle: heartbeat, telemetry, inboxes, commands."""

    def __init__(
        self,
        conn: mavutil.mavfile,
        url: str,
        *,
        command_timeout_s: float = COMMAND_TIMEOUT_S,
        command_retries: int = COMMAND_RETRIES,
    ):
        """Start the heartbeat and reader threads on an open connection; the first vehicle heartbeat
        names the target. `connect` is the usual way in."""
        use_mavlink2(conn)
        self.conn = conn
        self.url = url
        self.source_system = conn.source_system
        self.source_component = conn.source_component
        self.target_system = 0
        self.target_component = 0
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.started_s = time.monotonic()
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._inboxes: list[_QueueInbox] = []
        self._stop = threading.Event()
        self._position: Position | None = None
        self._mode: str | None = None
        self._armed = False
        self._battery: Battery | None = None
        self._mission_current: int | None = None
        self._reached: deque[int] = deque(maxlen=REACHED_HISTORY)
        self._statustext: deque[str] = deque(maxlen=STATUSTEXT_HISTORY)
        self._reposition_by_target = False
        self._vehicle_found = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name=f"mavlink-reader {url}", daemon=True)
        self._heartbeat = threading.Thread(
            target=self._heartbeat_loop, name=f"gcs-heartbeat {url}", daemon=True
        )
        self._reader.start()
        self._heartbeat.start()

    @classmethod
    def connect(
        cls,
        url: str,
        *,
        timeout_s: float = 5.0,
        source_system: int = 255,
        source_component: int = mavlink.MAV_COMP_ID_MISSIONPLANNER,
        command_timeout_s: float = COMMAND_TIMEOUT_S,
        command_retries: int = COMMAND_RETRIES,
    ) -> GroundLink:
        """Open `url` (pymavlink's tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT) and wait for
        the vehicle's heartbeat; LinkError when none comes within `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        conn = _open(url, source_system, source_component, deadline)
        link = cls(conn, url, command_timeout_s=command_timeout_s, command_retries=command_retries)
        if not link._vehicle_found.wait(max(deadline - time.monotonic(), 0.0)):
            link.close()
            raise LinkError(f"no vehicle heartbeat at {url} within {timeout_s:.1f} s")
        return link

    def close(self) -> None:
        """Stop the threads and close the connection; safe to call twice."""
        if self._stop.is_set():
            return
        self._stop.set()
        for thread in (self._heartbeat, self._reader):
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        self.conn.close()

    def __enter__(self) -> GroundLink:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def send(self, message: mavlink.MAVLink_message) -> None:
        """Send one message; safe from any thread."""
        with self._send_lock:
            self.conn.mav.send(message)

    @contextmanager
    def inbox(self, msg_types: Collection[str]) -> Iterator[_QueueInbox]:
        """An inbox for every message of `msg_types` from now until the `with` block ends."""
        box = _QueueInbox(msg_types)
        with self._state_lock:
            self._inboxes.append(box)
        try:
            yield box
        finally:
            with self._state_lock:
                self._inboxes.remove(box)

    def wait_for(
        self,
        msg_types: Collection[str],
        predicate: Callable[[mavlink.MAVLink_message], bool] | None = None,
        timeout_s: float = 1.0,
    ) -> mavlink.MAVLink_message | None:
        """The first message of `msg_types` arriving from now on that satisfies `predicate`, or None
        after `timeout_s`. For a reply to something you send, open an `inbox` before sending."""
        deadline = time.monotonic() + timeout_s
        with self.inbox(msg_types) as box:
            while (remaining_s := deadline - time.monotonic()) > 0:
                message = box.get(remaining_s)
                if message is not None and (predicate is None or predicate(message)):
                    return message
        return None

    def telemetry(self) -> Telemetry:
        """A snapshot of the latest telemetry."""
        with self._state_lock:
            return Telemetry(
                position=self._position,
                mode=self._mode,
                armed=self._armed,
                battery=self._battery,
                mission_current=self._mission_current,
                reached=tuple(self._reached),
                statustext=tuple(self._statustext),
            )

    def _heartbeat_loop(self) -> None:
        beat = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            HEARTBEAT_MAVLINK_VERSION,
        )
        while not self._stop.is_set():
            try:
                self.send(beat)
            except OSError:
                return  # the connection was closed under us
            self._stop.wait(HEARTBEAT_PERIOD_S)

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                message = self.conn.recv_match(blocking=True, timeout=READ_POLL_S)
            except (OSError, ValueError):
                return  # the connection was closed under us
            if message is None or message.get_type() == "BAD_DATA":
                continue
            if not self._vehicle_found.is_set() and _is_vehicle_heartbeat(message):
                self.target_system = message.get_srcSystem()
                self.target_component = message.get_srcComponent()
                self._vehicle_found.set()
            self._update_telemetry(message)
            with self._state_lock:
                boxes = [box for box in self._inboxes if message.get_type() in box.msg_types]
            for box in boxes:
                box.queue.put(message)

    def _from_vehicle(self, message: mavlink.MAVLink_message) -> bool:
        return (
            message.get_srcSystem() == self.target_system
            and message.get_srcComponent() == self.target_component
        )

    def _update_telemetry(self, message: mavlink.MAVLink_message) -> None:
        if not self._from_vehicle(message):
            return
        kind = message.get_type()
        with self._state_lock:
            if kind == "HEARTBEAT":
                self._mode = mavutil.mode_string_v10(message)
                self._armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "GLOBAL_POSITION_INT":
                heading = None if message.hdg == _UINT16_UNKNOWN else message.hdg / 100.0
                self._position = Position(
                    lat_deg=from_e7(message.lat),
                    lon_deg=from_e7(message.lon),
                    alt_amsl_m=message.alt / 1000.0,
                    relative_alt_m=message.relative_alt / 1000.0,
                    heading_deg=heading,
                )
            elif kind == "SYS_STATUS":
                self._battery = _battery(message.voltage_battery, message.battery_remaining)
            elif kind == "BATTERY_STATUS":
                self._battery = _battery(message.voltages[0], message.battery_remaining)
            elif kind == "MISSION_CURRENT":
                self._mission_current = message.seq
            elif kind == "MISSION_ITEM_REACHED":
                self._reached.append(message.seq)
            elif kind == "STATUSTEXT":
                self._statustext.append(message.text)

    def _acked(self, message: mavlink.MAVLink_message, command: int) -> bool:
        return (
            self._from_vehicle(message)
            and message.command == command
            and message.target_system in (self.source_system, 0)
        )

    def _command(
        self,
        command: int,
        make: Callable[[int], mavlink.MAVLink_message],
        what: str,
        allowed: Collection[int] = (mavlink.MAV_RESULT_ACCEPTED,),
    ) -> int:
        """Send `make(attempt)` until its COMMAND_ACK comes, at most 1 + `command_retries` times.

        Returns the MAV_RESULT; CommandRefused unless it is in `allowed`."""
        with self.inbox(("COMMAND_ACK", "STATUSTEXT")) as box:
            texts: list[str] = []
            extensions = 0  # waits prolonged by MAV_RESULT_IN_PROGRESS
            for attempt in range(1 + self.command_retries):
                self.send(make(attempt))
                deadline = time.monotonic() + self.command_timeout_s
                while (remaining_s := deadline - time.monotonic()) > 0:
                    message = box.get(remaining_s)
                    if message is None or not self._from_vehicle(message):
                        continue
                    if message.get_type() == "STATUSTEXT":
                        texts.append(message.text)
                    elif self._acked(message, command):
                        if message.result == mavlink.MAV_RESULT_IN_PROGRESS:
                            if extensions < self.command_retries:
                                extensions += 1
                                deadline = time.monotonic() + self.command_timeout_s
                            continue
                        if message.result not in allowed:
                            self._refuse(box, texts, command, message.result, what)
                        return message.result
        raise LinkError(
            f"no COMMAND_ACK for {what} ({command_name(command)}) from the vehicle "
            f"after {self.command_retries} retries"
        )

    def _refuse(self, box: _QueueInbox, texts: list[str], command: int, result: int, what: str) -> None:
        """Raise CommandRefused with the STATUSTEXT that came with the refusal, waiting briefly for it."""
        deadline = time.monotonic() + STATUSTEXT_GRACE_S
        while not texts and (remaining_s := deadline - time.monotonic()) > 0:
            message = box.get(remaining_s)
            if message is not None and message.get_type() == "STATUSTEXT" and self._from_vehicle(message):
                texts.append(message.text)
        detail = f"{what} refused: {result_name(result)}"
        if texts:
            detail += ": " + "; ".join(texts)
        raise CommandRefused(detail, command=command, result=result, statustext=tuple(texts))

    def command_long(
        self,
        command: int,
        what: str,
        *,
        param1: float = 0.0,
        param2: float = 0.0,
        param3: float = 0.0,
        param4: float = 0.0,
        param5: float = 0.0,
        param6: float = 0.0,
        param7: float = 0.0,
        allowed: Collection[int] = (mavlink.MAV_RESULT_ACCEPTED,),
    ) -> int:
        """COMMAND_LONG `command` until acknowledged; the MAV_RESULT, CommandRefused unless `allowed`."""
        return self._command(
            command,
            lambda attempt: mavlink.MAVLink_command_long_message(
                self.target_system,
                self.target_component,
                command,
                attempt % 256,
                param1,
                param2,
                param3,
                param4,
                param5,
                param6,
                param7,
            ),
            what,
            allowed,
        )

    def set_mode(self, name: str) -> None:
        """Switch to ArduCopter flight mode `name` (GUIDED, AUTO, LAND, ...) and see it in a heartbeat."""
        if name not in ACM_MODES:
            raise ValueError(f"unknown ArduCopter mode {name!r}; known: {', '.join(sorted(ACM_MODES))}")
        number = ACM_MODES[name]
        with self.inbox(("HEARTBEAT",)) as box:
            result = self.command_long(
                mavlink.MAV_CMD_DO_SET_MODE,
                f"mode {name}",
                param1=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                param2=number,
                allowed=(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED),
            )
            if result == mavlink.MAV_RESULT_UNSUPPORTED:
                self.send(
                    mavlink.MAVLink_set_mode_message(
                        self.target_system, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number
                    )
                )
            deadline = time.monotonic() + MODE_TIMEOUT_S
            while (remaining_s := deadline - time.monotonic()) > 0:
                message = box.get(remaining_s)
                if message is not None and self._from_vehicle(message) and message.custom_mode == number:
                    return
        raise LinkError(
            f"the vehicle did not switch to {name} within {MODE_TIMEOUT_S:.1f} s "
            f"(it reports {self.telemetry().mode})"
        )

    def arm(self) -> None:
        """Arm the motors (never forced); CommandRefused with the vehicle's PreArm text if it refuses."""
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "arm", param1=1.0)

    def takeoff(self, alt_m: float) -> None:
        """Take off to `alt_m` above home (GUIDED, armed)."""
        self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, "takeoff", param7=alt_m)

    def reposition(
        self,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        speed_m_s: float = -1.0,
        *,
        change_mode: bool = True,
    ) -> None:
        """Fly to a position at `alt_m` above home now, at `speed_m_s` (-1: the vehicle's default).

        MAV_CMD_DO_REPOSITION, with the CHANGE_MODE flag (switch to GUIDED) unless `change_mode` is
        False: then a vehicle out of GUIDED refuses it DENIED (CommandRefused) and stays in its mode.
        A vehicle that answers UNSUPPORTED (or DENIED, with `change_mode`) gets, from then on,
        SET_POSITION_TARGET_GLOBAL_INT (position only, not acknowledged, and at its own speed).
        """
        lat_e7, lon_e7 = to_e7(lat_deg), to_e7(lon_deg)
        if not self._reposition_by_target:

            def reposition(attempt: int) -> mavlink.MAVLink_command_int_message:
                # param4 NaN: keep the current yaw
                return mavlink.MAVLink_command_int_message(
                    self.target_system,
                    self.target_component,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    mavlink.MAV_CMD_DO_REPOSITION,
                    0,
                    0,
                    speed_m_s,
                    mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE if change_mode else 0,
                    0.0,
                    math.nan,
                    lat_e7,
                    lon_e7,
                    alt_m,
                )

            # without CHANGE_MODE, DENIED means "not in GUIDED": no reason to fall back
            fallback = _REPOSITION_FALLBACK_RESULTS if change_mode else (mavlink.MAV_RESULT_UNSUPPORTED,)
            result = self._command(
                mavlink.MAV_CMD_DO_REPOSITION,
                reposition,
                "reposition",
                allowed=(mavlink.MAV_RESULT_ACCEPTED, *fallback),
            )
            if result == mavlink.MAV_RESULT_ACCEPTED:
                return
            self._reposition_by_target = True
        time_boot_ms = int((time.monotonic() - self.started_s) * 1000) % 2**32
        self.send(
            mavlink.MAVLink_set_position_target_global_int_message(
                time_boot_ms,
                self.target_system,
                self.target_component,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                POSITION_ONLY_TYPE_MASK,
                lat_e7,
                lon_e7,
                alt_m,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )

    @property
    def reposition_by_target(self) -> bool:
        """Whether `reposition` has fallen back to SET_POSITION_TARGET_GLOBAL_INT."""
        return self._reposition_by_target

    def send_schedule(self, node: int, slot: int) -> int:
        """Tell the vehicle that node `node` is scheduled in slot `slot` (MAV_CMD_USER_1).

        Returns the MAV_RESULT: ACCEPTED, or UNSUPPORTED from a vehicle (stock ArduPilot) that does
        not know the command, which is no error; any other result raises CommandRefused.
        """
        return self.command_long(
            mavlink.MAV_CMD_USER_1,
            "schedule update",
            param1=node,
            param2=slot,
            allowed=(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED),
        )

    def request_message_interval(self, msg_id: int, hz: float) -> None:
        """Ask the vehicle to stream message `msg_id` at `hz` (0: stop it)."""
        interval_us = 1e6 / hz if hz > 0 else -1.0  # -1 disables the stream
        self.command_long(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            f"message interval for {msg_id}",
            param1=msg_id,
            param2=interval_us,
        )

    def land(self) -> None:
        """Land where the vehicle is: MAV_CMD_NAV_LAND, or mode LAND where that is unsupported."""
        result = self.command_long(
            mavlink.MAV_CMD_NAV_LAND,
            "land",
            allowed=(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED),
        )
        if result == mavlink.MAV_RESULT_UNSUPPORTED:
            self.set_mode("LAND")


WPNAV_SPEED_DEFAULT_CM_S = 1000.0  # ArduCopter's default WPNAV_SPEED


def wpnav_speed_m_s(link: GroundLink, timeout_s: float = PARAM_TIMEOUT_S) -> tuple[float, str]:
    """The vehicle's horizontal waypoint speed WPNAV_SPEED in m/s and where it came from: the
    vehicle, or ArduCopter's default (1000 cm/s) when the vehicle does not answer."""
    try:
        value_cm_s = read_param(
            link, link.target_system, link.target_component, "WPNAV_SPEED", timeout_s=timeout_s, retries=0
        ).value
    except ParamProtocolError:
        value_cm_s = math.nan
    if not math.isfinite(value_cm_s) or value_cm_s <= 0:
        return WPNAV_SPEED_DEFAULT_CM_S / 100.0, "ArduCopter's default, the vehicle did not answer"
    return value_cm_s / 100.0, "read from the vehicle"
