"""The embedded vehicle, as a raw pymavlink ground station sees it over real sockets on 127.0.0.1.

Every test talks MAVLink 2 to a vehicle running in its own thread (one test: its own process).
Flights run at a speed-up, so their times are simulated seconds read from the vehicle.
"""

from __future__ import annotations

import io
import math
import multiprocessing
import random
import socket
import threading
import time

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import twin.vehicle as vehicle_module
import twin.vehicle.mission as vehicle_mission
from twin.vehicle import (
    CMAC_ORIGIN,
    MODE_NUMBERS,
    SCHEDULE_TEXT,
    Battery,
    EmbeddedVehicle,
    MissionItem,
    VehicleError,
    run_vehicle,
)
from twin.vehicle.kinematics import PointMass

GUIDED, AUTO, LOITER, STABILIZE = (MODE_NUMBERS[n] for n in ("GUIDED", "AUTO", "LOITER", "STABILIZE"))
GLOBAL = mavlink.MAV_FRAME_GLOBAL
RELATIVE = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
RELATIVE_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
SCRIPT_MESSAGE = mavlink.MAV_CMD_DO_SEND_SCRIPT_MESSAGE
WAIT_S = 10.0  # the longest any single wait for a message may take


def lat_lon_e7(east_m: float, north_m: float) -> tuple[int, int]:
    """A point `east_m`, `north_m` from the CMAC origin, as MAVLink integers."""
    lat_deg, lon_deg, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, *CMAC_ORIGIN)
    return round(lat_deg * 1e7), round(lon_deg * 1e7)


def distance_m(lat_e7: int, lon_e7: int, target: tuple[int, int]) -> float:
    east_m, north_m, _ = pymap3d.geodetic2enu(lat_e7 * 1e-7, lon_e7 * 1e-7, CMAC_ORIGIN[2], *CMAC_ORIGIN)
    target_east_m, target_north_m, _ = pymap3d.geodetic2enu(
        target[0] * 1e-7, target[1] * 1e-7, CMAC_ORIGIN[2], *CMAC_ORIGIN
    )
    return math.hypot(east_m - target_east_m, north_m - target_north_m)


class Ground:
    """A raw pymavlink ground station (system 255) on a real socket to the vehicle."""

    def __init__(self, url: str):
        kind, host, port = url.split(":")
        self.kind, self.address = kind, (host, int(port))
        if kind == "tcp":
            self.sock = socket.create_connection(self.address, timeout=WAIT_S)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.mav = mavlink.MAVLink(self, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.seen: list = []  # every message received
        self.inbox: list = []  # those no recv has taken yet
        self.heartbeat()

    def write(self, buf: bytes) -> None:
        if self.kind == "tcp":
            self.sock.sendall(buf)
        else:
            self.sock.sendto(buf, self.address)

    def heartbeat(self) -> None:
        gcs, no_autopilot = mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID
        self.mav.heartbeat_send(gcs, no_autopilot, 0, 0, mavlink.MAV_STATE_ACTIVE)

    def poll(self) -> list:
        """Everything waiting on the socket (after up to 20 ms for the first bytes)."""
        messages = []
        for _ in range(10_000):
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError, ConnectionRefusedError):
                break
            messages += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
            self.sock.setblocking(False)
        self.sock.settimeout(0.02)
        self.seen += messages
        self.inbox += messages
        return messages

    def clear(self) -> None:
        """Forget the messages not taken yet: later recv calls see only what arrives from now on."""
        self.poll()
        self.inbox.clear()

    def recv(self, kind: str, condition=lambda m: True, timeout_s: float = WAIT_S):
        """The oldest untaken `kind` message that meets `condition`; None after `timeout_s` (wall)."""
        deadline = time.monotonic() + timeout_s
        while True:
            for index, message in enumerate(self.inbox):
                if message.get_type() == kind and condition(message):
                    del self.inbox[index]
                    return message
            if time.monotonic() >= deadline:
                return None
            self.poll()

    def expect(self, kind: str, condition=lambda m: True, timeout_s: float = WAIT_S):
        message = self.recv(kind, condition, timeout_s)
        assert message is not None, f"no {kind} within {timeout_s} s"
        return message

    def collect(self, kind: str, until, timeout_s: float = WAIT_S) -> list:
        """Every `kind` message up to and including the first that meets `until`."""
        found, deadline = [], time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while self.inbox:
                message = self.inbox.pop(0)
                if message.get_type() == kind:
                    found.append(message)
                    if until(message):
                        return found
            self.poll()
        raise AssertionError(f"{kind} never met the condition within {timeout_s} s")

    def texts(self) -> list[str]:
        self.poll()
        return [m.text for m in self.seen if m.get_type() == "STATUSTEXT"]

    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG to the autopilot; returns the COMMAND_ACK result."""
        padded = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, AUTOPILOT, command, 0, *padded)
        return self.expect("COMMAND_ACK", lambda m: m.command == command).result

    def set_mode(self, mode: int) -> int:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def arm(self) -> int:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def reposition(self, target: tuple[int, int], alt_m: float, flags: int = 0) -> int:
        self.mav.command_int_send(
            1,
            AUTOPILOT,
            RELATIVE_INT,
            mavlink.MAV_CMD_DO_REPOSITION,
            0,
            0,
            -1,
            flags,
            0,
            math.nan,
            target[0],
            target[1],
            alt_m,
        )
        return self.expect("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_REPOSITION).result

    def upload(self, items: list[MissionItem], *, as_float: bool = False) -> int:
        """The mission protocol from the ground: MISSION_COUNT, answer each request, the final ACK type."""
        self.mav.mission_count_send(1, AUTOPILOT, len(items), MISSION)
        for _ in range(4 * len(items) + 4):
            message = self.recv_request()
            assert message is not None, "the vehicle neither asked for an item nor ended the upload"
            if message.get_type() == "MISSION_ACK":
                return message.type
            self.send_item(items[message.seq], as_float=as_float)
        raise AssertionError("the upload never ended")

    def recv_request(self, timeout_s: float = WAIT_S):
        """The vehicle's next MISSION_REQUEST_INT, MISSION_REQUEST or MISSION_ACK."""
        deadline = time.monotonic() + timeout_s
        while True:
            for index, message in enumerate(self.inbox):
                if message.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
                    del self.inbox[index]
                    return message
            if time.monotonic() >= deadline:
                return None
            self.poll()

    def send_item(self, item: MissionItem, *, as_float: bool = False) -> None:
        if as_float:
            self.mav.mission_item_send(
                1,
                AUTOPILOT,
                item.seq,
                item.frame,
                item.command,
                item.current,
                item.autocontinue,
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                item.x * 1e-7,
                item.y * 1e-7,
                item.z,
                item.mission_type,
            )
        else:
            self.mav.mission_item_int_send(1, AUTOPILOT, *item)

    def download(self) -> list[MissionItem]:
        self.mav.mission_request_list_send(1, AUTOPILOT, MISSION)
        count = self.expect("MISSION_COUNT").count
        items = []
        for seq in range(count):
            self.mav.mission_request_int_send(1, AUTOPILOT, seq, MISSION)
            m = self.expect("MISSION_ITEM_INT", lambda m, seq=seq: m.seq == seq)
            items.append(
                MissionItem(
                    m.seq,
                    m.frame,
                    m.command,
                    m.current,
                    m.autocontinue,
                    m.param1,
                    m.param2,
                    m.param3,
                    m.param4,
                    m.x,
                    m.y,
                    m.z,
                    m.mission_type,
                )
            )
        self.mav.mission_ack_send(1, AUTOPILOT, mavlink.MAV_MISSION_ACCEPTED)
        return items

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def udp_vehicle():
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=20.0) as vehicle:
        yield vehicle


@pytest.fixture
def ground(udp_vehicle):
    station = Ground(udp_vehicle.url)
    yield station
    station.close()


def wait_until(condition, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.01)
    raise AssertionError("condition not met in time")


def take_off(ground: Ground, vehicle: EmbeddedVehicle, alt_m: float = 10.0) -> None:
    assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
    assert ground.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == mavlink.MAV_RESULT_ACCEPTED
    wait_until(lambda: vehicle.snapshot().body == PointMass(up_m=alt_m))  # at rest on the altitude


def home_item() -> MissionItem:
    lat, lon = lat_lon_e7(0.0, 0.0)
    return MissionItem(0, GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon, CMAC_ORIGIN[2])


def nav(
    seq: int,
    command: int,
    east_m: float = 0.0,
    north_m: float = 0.0,
    alt_m: float = 10.0,
    param4: float = 0.0,
) -> MissionItem:
    """A NAV item as AP_Mission stores it; (0, 0) is "where the vehicle is"."""
    lat, lon = lat_lon_e7(east_m, north_m) if (east_m, north_m) != (0.0, 0.0) else (0, 0)
    return MissionItem(seq, RELATIVE, command, 0, 1, 0.0, 0.0, 0.0, param4, lat, lon, alt_m)


def schedule_item(seq: int, node: int, slot: int) -> MissionItem:
    return MissionItem(seq, GLOBAL, SCRIPT_MESSAGE, 0, 1, node, slot, 0, 0, 0, 0, 0.0)


def survey_mission() -> list[MissionItem]:
    """Take off, A 100 m east (schedule node 2 slot 1), B 100 m north of A (node 1 slot 2), land at B."""
    return [
        home_item(),
        nav(1, mavlink.MAV_CMD_NAV_TAKEOFF),
        nav(2, mavlink.MAV_CMD_NAV_WAYPOINT, 100.0, 0.0),
        schedule_item(3, 2, 1),
        nav(4, mavlink.MAV_CMD_NAV_WAYPOINT, 100.0, 100.0),
        schedule_item(5, 1, 2),
        nav(6, mavlink.MAV_CMD_NAV_LAND, alt_m=0.0, param4=1.0),
    ]


def test_heartbeat_says_arducopter_quadrotor_in_stabilize_standby(ground):
    heartbeat = ground.expect("HEARTBEAT")
    assert heartbeat.get_srcSystem() == 1 and heartbeat.get_srcComponent() == AUTOPILOT
    assert heartbeat.type == mavlink.MAV_TYPE_QUADROTOR
    assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert heartbeat.custom_mode == STABILIZE
    custom_and_stabilize = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert heartbeat.base_mode == custom_and_stabilize
    assert heartbeat.system_status == mavlink.MAV_STATE_STANDBY


def test_heartbeat_shows_armed_and_active_after_arming_in_guided(ground):
    assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
    heartbeat = ground.expect("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert heartbeat.custom_mode == GUIDED
    assert heartbeat.base_mode == (
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )
    assert heartbeat.system_status == mavlink.MAV_STATE_ACTIVE


def test_set_mode_message_is_acked_with_its_message_id_and_shows_in_heartbeat(ground):
    ground.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
    ack = ground.expect("COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
    assert ground.expect("HEARTBEAT", lambda m: m.custom_mode == LOITER).custom_mode == LOITER


def test_do_set_mode_command_changes_mode(ground, udp_vehicle):
    assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert udp_vehicle.snapshot().mode == "GUIDED"
    assert ground.expect("HEARTBEAT", lambda m: m.custom_mode == GUIDED).custom_mode == GUIDED


def test_mode_not_flown_is_refused_with_a_statustext(ground, udp_vehicle):
    assert ground.set_mode(MODE_NUMBERS["ACRO"]) == mavlink.MAV_RESULT_FAILED
    assert "Mode change to ACRO failed: not flown here" in ground.texts()
    assert udp_vehicle.snapshot().mode == "STABILIZE"


def test_auto_without_a_mission_is_refused(ground, udp_vehicle):
    assert ground.set_mode(AUTO) == mavlink.MAV_RESULT_FAILED
    assert "Mode change to AUTO failed: init failed" in ground.texts()
    assert udp_vehicle.snapshot().mode == "STABILIZE"


def test_arming_in_auto_is_refused_with_mode_not_armable(ground, udp_vehicle):
    assert ground.upload(survey_mission()) == mavlink.MAV_MISSION_ACCEPTED
    assert ground.set_mode(AUTO) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.arm() == mavlink.MAV_RESULT_FAILED
    assert "Arm: Mode not armable" in ground.texts()
    assert udp_vehicle.snapshot().armed is False


def test_prearm_failure_refuses_arming_with_prearm_statustext():
    failure = "Battery 1 below minimum arming voltage"
    with EmbeddedVehicle("udp:127.0.0.1:0", prearm_failure=failure) as vehicle:
        ground = Ground(vehicle.url)
        assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        assert ground.arm() == mavlink.MAV_RESULT_FAILED
        text = ground.expect("STATUSTEXT", lambda m: m.text.startswith("PreArm"))
        assert (text.text, text.severity) == (f"PreArm: {failure}", mavlink.MAV_SEVERITY_CRITICAL)
        assert not ground.expect("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        ground.close()


def test_takeoff_is_refused_when_disarmed_and_in_stabilize(ground):
    assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == mavlink.MAV_RESULT_FAILED
    assert ground.set_mode(STABILIZE) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
    assert ground.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == mavlink.MAV_RESULT_FAILED


def test_takeoff_in_guided_climbs_to_the_altitude_and_holds(ground, udp_vehicle):
    take_off(ground, udp_vehicle, 12.5)
    position = ground.expect("GLOBAL_POSITION_INT", lambda m: m.relative_alt == 12500)
    assert (position.lat, position.lon) == lat_lon_e7(0.0, 0.0)
    assert position.alt == 584000 + 12500
    snapshot = udp_vehicle.snapshot()
    assert (snapshot.landed, snapshot.body.v_up_m_s) == (False, 0.0)


def test_reposition_flies_100_m_within_the_kinematic_envelope():
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=10.0) as vehicle:
        ground = Ground(vehicle.url)
        take_off(ground, vehicle)
        interval_us = 50_000  # 20 Hz of simulated time
        position_id = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
        assert ground.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, position_id, interval_us) == 0
        target = lat_lon_e7(0.0, 100.0)
        ground.clear()
        start_s = vehicle.snapshot().time_s
        assert ground.reposition(target, 10.0) == mavlink.MAV_RESULT_ACCEPTED
        track = ground.collect("GLOBAL_POSITION_INT", lambda m: distance_m(m.lat, m.lon, target) <= 1.0)
        arrival_s = track[-1].time_boot_ms / 1000.0 - start_s
        assert 10.0 <= arrival_s <= 20.0
        assert max(math.hypot(m.vx, m.vy) for m in track) <= 1000.0  # cm/s: never above 10 m/s
        assert max(m.vx for m in track) >= 990  # it does reach cruise speed
        ground.close()


def test_reposition_outside_guided_needs_the_change_mode_flag(ground, udp_vehicle):
    take_off(ground, udp_vehicle)
    assert ground.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
    target = lat_lon_e7(20.0, 0.0)
    assert ground.reposition(target, 10.0) == mavlink.MAV_RESULT_DENIED
    change_mode = mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert ground.reposition(target, 10.0, change_mode) == mavlink.MAV_RESULT_ACCEPTED
    assert udp_vehicle.snapshot().mode == "GUIDED"
    ground.expect("GLOBAL_POSITION_INT", lambda m: (m.lat, m.lon) == target and m.vy == 0)


def test_position_target_global_int_moves_the_vehicle_without_an_ack(ground, udp_vehicle):
    take_off(ground, udp_vehicle)
    target = lat_lon_e7(-30.0, 0.0)
    ground.mav.set_position_target_global_int_send(
        0,
        1,
        AUTOPILOT,
        RELATIVE_INT,
        0x0DF8,
        target[0],
        target[1],
        15.0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    at_rest = ground.expect(
        "GLOBAL_POSITION_INT", lambda m: (m.vx, m.vy, m.vz, m.relative_alt) == (0, 0, 0, 15000)
    )
    assert (at_rest.lat, at_rest.lon) == target
    assert not [m for m in ground.seen if m.get_type() == "COMMAND_ACK" and m.command == 0]


def test_mission_upload_is_driven_with_mission_request_int_and_downloads_exactly(ground):
    lat, lon = lat_lon_e7(100.0, 0.0)
    mission = [
        home_item(),
        MissionItem(1, RELATIVE, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 1, 0, 0, 0, 0, 0, 0, 10.0),
        MissionItem(2, RELATIVE, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 3, 0, 0, 0, lat, lon, 10.0),
        MissionItem(3, GLOBAL, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1, 5.0, 0, 0, 0, 0, 0.0),
        MissionItem(4, GLOBAL, SCRIPT_MESSAGE, 0, 1, 3, 7, 0, 0, 0, 0, 0.0),
        MissionItem(5, GLOBAL, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0.0),
        MissionItem(6, RELATIVE, mavlink.MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0, 1, lat, lon, 0.0),
    ]
    assert ground.upload(mission) == mavlink.MAV_MISSION_ACCEPTED
    requests = [m for m in ground.seen if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")]
    assert [(m.get_type(), m.seq) for m in requests] == [("MISSION_REQUEST_INT", seq) for seq in range(7)]
    assert "Flight plan received" in ground.texts()
    assert ground.download() == mission


def test_download_returns_items_as_ardupilot_stores_them(ground):
    lat, lon = lat_lon_e7(0.0, 50.0)
    waypoint = mavlink.MAV_CMD_NAV_WAYPOINT
    uploaded = MissionItem(1, RELATIVE_INT, waypoint, 1, 0, 2.7, 5.0, 6.0, 7.0, lat, lon, 10.123)
    schedule = MissionItem(2, mavlink.MAV_FRAME_MISSION, SCRIPT_MESSAGE, 0, 1, 4.9, 11, 0.5, 0, 12, 34, 5.0)
    assert ground.upload([home_item(), uploaded, schedule]) == mavlink.MAV_MISSION_ACCEPTED
    items = ground.download()
    # frame 6 comes back as 3, the hold time as whole seconds, alt to the cm, params 2-4 dropped
    alt_m = float(np.float32(10.12))  # 1012 cm, as float32 on the wire
    assert items[1] == MissionItem(1, RELATIVE, waypoint, 0, 1, 2.0, 0, 0, 0, lat, lon, alt_m)
    # DO items keep param1 as a whole uint16 and params 2-4 as float32, and lose frame and position
    assert items[2] == MissionItem(2, GLOBAL, SCRIPT_MESSAGE, 0, 1, 4.0, 11.0, 0.5, 0, 0, 0, 0.0)


def test_seq_0_downloads_as_the_current_home(ground, udp_vehicle):
    away = home_item()._replace(x=1, y=2, z=9.0)
    assert ground.upload([away, nav(1, mavlink.MAV_CMD_NAV_TAKEOFF)]) == mavlink.MAV_MISSION_ACCEPTED
    assert ground.download()[0] == home_item()


def test_mission_item_float_upload_loses_what_float32_loses(ground):
    lat, lon = lat_lon_e7(30.0, 40.0)
    item = MissionItem(1, RELATIVE, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon, 10.0)
    assert ground.upload([home_item(), item], as_float=True) == mavlink.MAV_MISSION_ACCEPTED
    stored = ground.download()[1]
    # float32 on the wire, then ArduPilot's float32 product
    float_lat = np.float32(np.float32(lat * 1e-7) * np.float32(1e7))
    assert stored.x == int(float_lat) and stored.x != lat


def test_unsupported_command_aborts_the_upload(ground):
    user_1 = MissionItem(2, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_USER_1, 0, 1, 2, 3, 0, 0, 0, 0, 0.0)
    land = nav(3, mavlink.MAV_CMD_NAV_LAND, alt_m=0.0)
    mission = [home_item(), nav(1, mavlink.MAV_CMD_NAV_TAKEOFF), user_1, land]
    assert ground.upload(mission) == mavlink.MAV_MISSION_UNSUPPORTED
    assert ground.recv("MISSION_REQUEST_INT", timeout_s=1.5) is None
    assert [item.command for item in ground.download()[1:]] == [mavlink.MAV_CMD_NAV_TAKEOFF]


def test_out_of_order_item_gets_invalid_sequence_and_the_upload_goes_on(ground):
    mission = survey_mission()
    ground.mav.mission_count_send(1, 1, len(mission), mavlink.MAV_MISSION_TYPE_MISSION)
    ground.expect("MISSION_REQUEST_INT", lambda m: m.seq == 0)
    ground.send_item(mission[2])
    assert ground.expect("MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    for seq, item in enumerate(mission):
        ground.expect("MISSION_REQUEST_INT", lambda m, seq=seq: m.seq == seq)
        ground.send_item(item)
    assert ground.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert len(ground.download()) == len(mission)


def test_unanswered_request_is_repeated_after_a_second(ground):
    ground.mav.mission_count_send(1, 1, 2, mavlink.MAV_MISSION_TYPE_MISSION)
    first = ground.expect("MISSION_REQUEST_INT")
    first_wall_s = time.monotonic()
    again = ground.expect("MISSION_REQUEST_INT", timeout_s=3.0)
    assert (first.seq, again.seq) == (0, 0)
    assert time.monotonic() - first_wall_s >= 0.9


def test_upload_without_progress_is_cancelled(ground, monkeypatch):
    monkeypatch.setattr(vehicle_mission, "MISSION_UPLOAD_TIMEOUT_S", 1.5)  # read where it is used
    ground.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_MISSION)
    assert ground.expect("MISSION_ACK", timeout_s=5.0).type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert "Mission upload timeout" in ground.texts()


def test_upload_driven_with_mission_request_when_asked():
    with EmbeddedVehicle("udp:127.0.0.1:0", mission_request_int=False) as vehicle:
        ground = Ground(vehicle.url)
        assert ground.upload(survey_mission(), as_float=True) == mavlink.MAV_MISSION_ACCEPTED
        assert not [m for m in ground.seen if m.get_type() == "MISSION_REQUEST_INT"]
        ground.close()


def test_mission_item_outside_an_upload_is_an_error(ground):
    ground.send_item(nav(1, mavlink.MAV_CMD_NAV_TAKEOFF))
    assert ground.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ERROR


def test_download_past_the_end_answers_count_and_error(ground):
    ground.mav.mission_request_int_send(1, 1, 5, mavlink.MAV_MISSION_TYPE_MISSION)
    assert ground.expect("MISSION_COUNT").count == 1
    assert ground.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ERROR


def test_mission_request_downloads_a_float_mission_item(ground):
    ground.mav.mission_request_send(1, 1, 0, mavlink.MAV_MISSION_TYPE_MISSION)
    item = ground.expect("MISSION_ITEM")
    assert (item.seq, item.command, item.frame) == (0, mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL)
    lat_e7, lon_e7 = lat_lon_e7(0.0, 0.0)
    assert (item.x, item.y) == (np.float32(lat_e7) * np.float32(1e-7), np.float32(lon_e7) * np.float32(1e-7))


def test_clear_all_empties_the_mission(ground):
    assert ground.upload(survey_mission()) == mavlink.MAV_MISSION_ACCEPTED
    ground.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert ground.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    ground.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert ground.expect("MISSION_COUNT").count == 0


def test_set_current_answers_with_mission_current(ground):
    assert ground.upload(survey_mission()) == mavlink.MAV_MISSION_ACCEPTED
    ground.mav.mission_set_current_send(1, 1, 4)
    current = ground.expect("MISSION_CURRENT", lambda m: m.seq == 4)
    assert (current.total, current.mission_state) == (6, mavlink.MISSION_STATE_PAUSED)


def test_rally_upload_is_unsupported(ground):
    ground.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_RALLY)
    ack = ground.expect("MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, mavlink.MAV_MISSION_TYPE_RALLY)


def test_auto_mission_reaches_every_waypoint_in_order_and_schedules_at_them():
    events = []
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=50.0, on_schedule=events.append) as vehicle:
        ground = Ground(vehicle.url)
        assert ground.upload(survey_mission()) == mavlink.MAV_MISSION_ACCEPTED
        assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
        assert ground.set_mode(AUTO) == mavlink.MAV_RESULT_ACCEPTED
        reached = ground.collect("MISSION_ITEM_REACHED", lambda m: m.seq == 6, timeout_s=20.0)
        assert [m.seq for m in reached] == [1, 2, 4, 6]
        wait_until(lambda: not vehicle.snapshot().armed)
        currents = [m.seq for m in ground.seen if m.get_type() == "MISSION_CURRENT"]
        assert [seq for i, seq in enumerate(currents) if i == 0 or seq != currents[i - 1]] == [0, 1, 2, 4, 6]
        assert [t for t in ground.texts() if t.startswith("schedule")] == [
            SCHEDULE_TEXT.format(node=2, slot=1),
            SCHEDULE_TEXT.format(node=1, slot=2),
        ]
        assert [(e.node, e.slot) for e in vehicle.schedule_events] == [(2, 1), (1, 2)]
        assert events == vehicle.schedule_events
        for event, waypoint in zip(vehicle.schedule_events, (survey_mission()[2], survey_mission()[4])):
            lat_e7, lon_e7 = round(event.position.lat_deg * 1e7), round(event.position.lon_deg * 1e7)
            assert distance_m(lat_e7, lon_e7, (waypoint.x, waypoint.y)) <= vehicle.acceptance_radius_m + 0.01
            assert abs(event.position.relative_alt_m - 10.0) < 1e-6
        assert vehicle.schedule_events[0].time_s < vehicle.schedule_events[1].time_s
        snapshot = vehicle.snapshot()
        assert (snapshot.landed, snapshot.body.up_m) == (True, 0.0)
        landed_e7 = round(snapshot.position.lat_deg * 1e7), round(snapshot.position.lon_deg * 1e7)
        assert distance_m(*landed_e7, lat_lon_e7(100.0, 100.0)) <= vehicle.acceptance_radius_m + 0.01
        ground.close()


def test_auto_from_the_ground_needs_a_takeoff_first(ground, udp_vehicle):
    mission = [home_item(), nav(1, mavlink.MAV_CMD_NAV_WAYPOINT, 10.0, 0.0)]
    assert ground.upload(mission) == mavlink.MAV_MISSION_ACCEPTED
    assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
    assert ground.set_mode(AUTO) == mavlink.MAV_RESULT_FAILED
    assert "Auto: Missing Takeoff Cmd" in ground.texts()


def test_schedule_command_is_accepted_and_reported(ground, udp_vehicle):
    assert ground.command(mavlink.MAV_CMD_USER_1, 3, 9) == mavlink.MAV_RESULT_ACCEPTED
    text = ground.expect("STATUSTEXT", lambda m: m.text.startswith("schedule"))
    assert (text.text, text.severity) == ("schedule node 3 slot 9", mavlink.MAV_SEVERITY_INFO)
    [event] = udp_vehicle.schedule_events
    assert (event.node, event.slot) == (3, 9)
    assert (round(event.position.lat_deg * 1e7), round(event.position.lon_deg * 1e7)) == lat_lon_e7(0.0, 0.0)


def test_schedule_command_unsupported_like_stock_ardupilot():
    with EmbeddedVehicle("udp:127.0.0.1:0", schedule_supported=False) as vehicle:
        ground = Ground(vehicle.url)
        assert ground.command(mavlink.MAV_CMD_USER_1, 3, 9) == mavlink.MAV_RESULT_UNSUPPORTED
        assert vehicle.schedule_events == []
        ground.close()


def test_unknown_command_is_unsupported(ground):
    assert ground.command(mavlink.MAV_CMD_DO_SET_SERVO, 5, 1500) == mavlink.MAV_RESULT_UNSUPPORTED


def test_message_interval_turns_a_stream_off_and_unknown_ids_fail(ground):
    off = ground.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1)
    assert off == mavlink.MAV_RESULT_ACCEPTED
    ground.clear()
    assert ground.recv("GLOBAL_POSITION_INT", timeout_s=1.0) is None
    attitude = ground.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    assert attitude == mavlink.MAV_RESULT_FAILED


def test_request_data_stream_sets_the_position_rate(ground):
    ground.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 0, 0)
    ground.recv("HEARTBEAT", timeout_s=1.0)
    ground.clear()
    assert ground.recv("GLOBAL_POSITION_INT", timeout_s=1.0) is None
    ground.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 2, 1)
    ground.expect("GLOBAL_POSITION_INT")


def test_request_message_sends_autopilot_version_and_home(ground):
    ground.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    version = ground.expect("AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert ground.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = ground.expect("HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (*lat_lon_e7(0.0, 0.0), 584000)


def test_battery_drains_with_flight_time():
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=20.0, battery=Battery(endurance_s=100.0)) as vehicle:
        ground = Ground(vehicle.url)
        full = ground.expect("SYS_STATUS")
        assert (full.battery_remaining, full.voltage_battery) == (100, 12600)
        take_off(ground, vehicle)
        wait_until(lambda: vehicle.snapshot().battery_remaining < 0.8)
        status = ground.expect("SYS_STATUS", lambda m: m.battery_remaining < 80)
        assert 10500 < status.voltage_battery < 12600 and status.current_battery == 18000  # 5 Ah over 100 s
        battery = ground.expect("BATTERY_STATUS", lambda m: m.battery_remaining < 80)
        assert battery.voltages[0] > 10500 and battery.current_consumed > 0
        ground.close()


def test_disarm_in_flight_is_refused_unless_forced(ground, udp_vehicle):
    take_off(ground, udp_vehicle)
    assert ground.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_FAILED
    assert ground.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mavlink.MAV_RESULT_ACCEPTED
    snapshot = udp_vehicle.snapshot()
    assert (snapshot.armed, snapshot.landed, snapshot.body.up_m) == (False, True, 0.0)


def test_land_mode_lands_and_disarms(ground, udp_vehicle):
    take_off(ground, udp_vehicle, 3.0)
    assert ground.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert udp_vehicle.snapshot().mode == "LAND"
    wait_until(lambda: not udp_vehicle.snapshot().armed)
    ground.clear()
    assert not ground.expect("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert ground.expect("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_rtl_climbs_flies_home_lands_and_disarms(ground, udp_vehicle):
    take_off(ground, udp_vehicle)
    assert ground.reposition(lat_lon_e7(30.0, 0.0), 10.0) == mavlink.MAV_RESULT_ACCEPTED
    wait_until(lambda: udp_vehicle.snapshot().body.distance_to_m(30.0, 0.0, 10.0) < 0.005)
    ground.clear()
    assert ground.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
    track = ground.collect("GLOBAL_POSITION_INT", lambda m: m.relative_alt == 0 and m.vz == 0, timeout_s=20.0)
    assert max(m.relative_alt for m in track) == 15000  # RTL_ALT
    wait_until(lambda: not udp_vehicle.snapshot().armed)
    body = udp_vehicle.snapshot().body
    assert math.hypot(body.east_m, body.north_m) < 1e-3 and body.up_m == 0.0


def test_change_speed_command_sets_the_cruise_speed(ground, udp_vehicle):
    take_off(ground, udp_vehicle)
    assert ground.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 5.0) == mavlink.MAV_RESULT_ACCEPTED
    target = lat_lon_e7(60.0, 0.0)
    ground.clear()
    assert ground.reposition(target, 10.0) == mavlink.MAV_RESULT_ACCEPTED
    track = ground.collect("GLOBAL_POSITION_INT", lambda m: (m.lat, m.lon) == target and m.vy == 0)
    assert max(m.vy for m in track) == 500  # cm/s


def test_armed_on_the_ground_disarms_after_the_delay():
    with EmbeddedVehicle(
        "udp:127.0.0.1:0", speedup=20.0, disarm_delay_s=2.0, disarm_min_wall_s=0.0
    ) as vehicle:
        ground = Ground(vehicle.url)
        assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        before_s = vehicle.snapshot().time_s
        assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
        after_s = vehicle.snapshot().time_s  # the vehicle armed between before_s and after_s
        snapshots = [vehicle.snapshot()]
        while snapshots[-1].armed and snapshots[-1].time_s < after_s + 10.0:
            time.sleep(0.005)
            snapshots.append(vehicle.snapshot())
        last_armed_s = max(s.time_s for s in snapshots if s.armed)
        first_disarmed_s = min(s.time_s for s in snapshots if not s.armed)
        assert first_disarmed_s >= before_s + 2.0
        assert last_armed_s < after_s + 2.0 + vehicle_module.PHYSICS_STEP_S
        ground.close()


def test_auto_disarm_waits_at_least_the_wall_time_floor():
    with EmbeddedVehicle(
        "udp:127.0.0.1:0", speedup=100.0, disarm_delay_s=1.0, disarm_min_wall_s=1.0
    ) as vehicle:
        ground = Ground(vehicle.url)
        assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
        armed_wall_s = time.monotonic()
        while vehicle.snapshot().armed and time.monotonic() < armed_wall_s + 5.0:
            time.sleep(0.01)
        assert not vehicle.snapshot().armed
        assert time.monotonic() - armed_wall_s >= 1.0  # 1 s simulated is 10 ms at 100x
        ground.close()


def test_random_and_broken_bytes_do_not_stop_the_vehicle(ground, udp_vehicle):
    rng = random.Random(7)
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(ground.mav)
    bad_crc = heartbeat[:-1] + bytes([heartbeat[-1] ^ 0xFF])
    for _ in range(50):
        ground.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
    ground.write(heartbeat[: len(heartbeat) // 2])
    ground.write(bad_crc)
    ground.write(b"\xfd" + bytes(300))
    result = None
    for _ in range(5):  # the first valid packets may be swallowed while the parser resynchronises
        ground.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
        ack = ground.recv("COMMAND_ACK", timeout_s=1.0)
        if ack is not None:
            result = ack.result
            break
    assert result == mavlink.MAV_RESULT_ACCEPTED
    assert udp_vehicle.bad_packets > 0
    assert ground.expect("HEARTBEAT", lambda m: m.custom_mode == GUIDED).type == mavlink.MAV_TYPE_QUADROTOR


def test_udp_vehicle_answers_a_new_client_after_one_disappears(ground, udp_vehicle):
    assert ground.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
    ground.close()
    time.sleep(0.3)  # the vehicle keeps sending into the void meanwhile
    second = Ground(udp_vehicle.url)
    assert second.expect("HEARTBEAT").custom_mode == LOITER
    assert second.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    second.close()


def test_tcp_vehicle_serves_one_client_then_the_next():
    with EmbeddedVehicle("tcp:127.0.0.1:0", speedup=20.0) as vehicle:
        first = Ground(vehicle.url)
        assert first.expect("HEARTBEAT").type == mavlink.MAV_TYPE_QUADROTOR
        assert first.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        first.close()
        second = Ground(vehicle.url)
        assert second.expect("HEARTBEAT").custom_mode == GUIDED
        assert second.arm() == mavlink.MAV_RESULT_ACCEPTED
        second.close()


def _vehicle_in_a_process(port_pipe, stop) -> None:
    with EmbeddedVehicle("udp:127.0.0.1:0", speedup=20.0) as vehicle:
        port_pipe.send(vehicle.port)
        stop.wait(60.0)


def test_vehicle_in_its_own_process_takes_off():
    context = multiprocessing.get_context("spawn")
    receiver, sender = context.Pipe(duplex=False)
    stop = context.Event()
    process = context.Process(target=_vehicle_in_a_process, args=(sender, stop), daemon=True)
    process.start()
    try:
        assert receiver.poll(30.0)
        ground = Ground(f"udp:127.0.0.1:{receiver.recv()}")
        assert ground.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        assert ground.arm() == mavlink.MAV_RESULT_ACCEPTED
        assert ground.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == mavlink.MAV_RESULT_ACCEPTED
        assert ground.expect("GLOBAL_POSITION_INT", lambda m: m.relative_alt == 5000).alt == 589000
        ground.close()
    finally:
        stop.set()
        process.join(10.0)
    assert process.exitcode == 0


def test_run_vehicle_prints_where_it_listens_and_stops():
    out, stop = io.StringIO(), threading.Event()
    options = {"stop_event": stop, "out": out}
    thread = threading.Thread(target=run_vehicle, args=("tcp:127.0.0.1:0", 10.0), kwargs=options)
    thread.start()
    wait_until(lambda: out.getvalue())
    stop.set()
    thread.join(5.0)
    line = out.getvalue()
    assert line.startswith("embedded vehicle listening on tcp:127.0.0.1:")
    assert line.endswith(" (ArduCopter conventions, speed-up 10x)\n")
    assert not thread.is_alive()


URL_FORMS = "vehicle URL must be tcp:HOST:PORT, udp:HOST:PORT or udpout:HOST:PORT"


@pytest.mark.parametrize(
    "url, options, message",
    [
        ("serial:/dev/ttyS0", {}, f"{URL_FORMS}, got 'serial:/dev/ttyS0'"),
        ("tcp:127.0.0.1:99999", {}, f"{URL_FORMS}, got 'tcp:127.0.0.1:99999'"),
        ("udpout:127.0.0.1:0", {}, "udpout needs the ground station's port, got 'udpout:127.0.0.1:0'"),
        ("tcp:127.0.0.1:0", {"speedup": 0.0}, "speedup must be positive, got 0.0"),
    ],
)
def test_bad_options_raise_one_line_errors(url, options, message):
    with pytest.raises(VehicleError) as error:
        EmbeddedVehicle(url, **options)
    assert str(error.value) == message


def test_port_in_use_is_a_one_line_error(udp_vehicle):
    taken = f"udp:127.0.0.1:{udp_vehicle.port}"
    with pytest.raises(VehicleError, match=rf"^cannot open {taken}: Address already in use$"):
        EmbeddedVehicle(taken).start()
